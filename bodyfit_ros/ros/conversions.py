"""Messages ⇄ numpy: Image, PointCloud2, DisparityImage, CameraInfo, stamps.

Reading uses ``np.frombuffer`` on the message's ``data`` (no per-element Python work; the
returned arrays may share memory with the message — copy them to keep them past the
message's lifetime if the message is reused). Writing fills ``msg.data`` with
``array.array('B').frombytes(array)``, the fast path of rclpy's ``uint8[]`` setter
(DESIGN.md §2); assigning a list or a memoryview is ~1000× slower.
"""

from __future__ import annotations

import array

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField, RegionOfInterest
from std_msgs.msg import Header
from stereo_msgs.msg import DisparityImage

from bodyfit_ros.errors import CalibrationError, ImageError, InputError
from bodyfit_ros.vision.calibration import CameraCalibration

#: Image encodings the conversions understand: encoding → (dtype, channels).
IMAGE_ENCODINGS: dict[str, tuple[np.dtype, int]] = {
    'rgb8': (np.dtype(np.uint8), 3),
    'bgr8': (np.dtype(np.uint8), 3),
    'mono8': (np.dtype(np.uint8), 1),
    'mono16': (np.dtype(np.uint16), 1),
    '32FC1': (np.dtype(np.float32), 1),
}
#: Human-readable list for error messages.
SUPPORTED_ENCODINGS_TEXT = ', '.join(IMAGE_ENCODINGS)


# -- stamps -------------------------------------------------------------------------------
def stamp_to_ns(stamp) -> int:
    """A ``builtin_interfaces/Time``, a Header or a message with a header, as integer ns."""
    if hasattr(stamp, 'header'):
        stamp = stamp.header
    if hasattr(stamp, 'stamp'):
        stamp = stamp.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds as a ``builtin_interfaces/Time``."""
    ns = int(ns)
    if ns < 0:
        raise InputError(f'stamp must be >= 0 ns, got {ns}')
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def make_header(stamp, frame_id: str) -> Header:
    """A Header from a Time message or integer nanoseconds."""
    if isinstance(stamp, int):
        stamp = ns_to_stamp(stamp)
    return Header(stamp=stamp, frame_id=frame_id)


def _fill(data_owner_array: np.ndarray) -> array.array:
    buffer = array.array('B')
    buffer.frombytes(np.ascontiguousarray(data_owner_array).reshape(-1).view(np.uint8))
    return buffer


# -- Image --------------------------------------------------------------------------------
def image_to_numpy(msg: Image) -> np.ndarray:
    """The pixels of a ``sensor_msgs/Image``.

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        Encoding one of :data:`IMAGE_ENCODINGS`; row padding (``step``) and big-endian
        data are handled.

    Returns
    -------
    ndarray, shape (height, width) or (height, width, 3)
        dtype per encoding (uint8, uint16 or float32). Colour images keep the message's
        channel order (rgb8 → RGB, bgr8 → BGR).

    Raises
    ------
    ImageError
        Unsupported encoding (the message names the supported ones), or a ``step`` /
        ``data`` size that does not fit ``width``, ``height`` and the encoding.
    """
    encoding = msg.encoding
    if encoding not in IMAGE_ENCODINGS:
        raise ImageError(f'unsupported image encoding {encoding!r}; supported: '
                         f'{SUPPORTED_ENCODINGS_TEXT}')
    dtype, channels = IMAGE_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = width * channels * dtype.itemsize
    if height <= 0 or width <= 0:
        raise ImageError(f'image has no pixels ({width}x{height})')
    if step < row_bytes:
        raise ImageError(f'image step {step} is smaller than width*channels*bytes = '
                         f'{row_bytes} for {width}x{height} {encoding}')
    raw = np.frombuffer(msg.data, dtype=np.uint8)
    if raw.size < step * height:
        raise ImageError(f'image data has {raw.size} bytes, expected step*height = '
                         f'{step * height} for {width}x{height} {encoding}')
    rows = raw[:step * height].reshape(height, step)[:, :row_bytes]
    pixels = rows.view(dtype.newbyteorder('>') if msg.is_bigendian else dtype)
    if msg.is_bigendian and dtype.itemsize > 1:
        pixels = pixels.astype(dtype)
    if channels == 1:
        return pixels.reshape(height, width)
    return pixels.reshape(height, width, channels)


def numpy_to_image(pixels: np.ndarray, encoding: str, stamp=None, frame_id: str = '',
                   msg: Image | None = None) -> Image:
    """A ``sensor_msgs/Image`` from an array.

    Parameters
    ----------
    pixels : ndarray, shape (H, W) or (H, W, 3)
        dtype and channel count must match ``encoding``.
    encoding : str
        One of :data:`IMAGE_ENCODINGS`.
    stamp : builtin_interfaces.msg.Time or int (ns), optional
    frame_id : str
    msg : Image, optional
        A message to fill in place (reuse).

    Returns
    -------
    sensor_msgs.msg.Image
    """
    if encoding not in IMAGE_ENCODINGS:
        raise ImageError(f'unsupported image encoding {encoding!r}; supported: '
                         f'{SUPPORTED_ENCODINGS_TEXT}')
    dtype, channels = IMAGE_ENCODINGS[encoding]
    pixels = np.asarray(pixels)
    shape_ok = (pixels.ndim == 2 and channels == 1) or (
        pixels.ndim == 3 and pixels.shape[2] == channels)
    if not shape_ok or pixels.dtype != dtype:
        raise ImageError(f'{encoding} needs shape (H, W{", 3" if channels == 3 else ""}) '
                         f'{dtype}, got {pixels.shape} {pixels.dtype}')
    msg = msg if msg is not None else Image()
    if stamp is not None:
        msg.header = make_header(stamp, frame_id)
    else:
        msg.header.frame_id = frame_id
    msg.height, msg.width = int(pixels.shape[0]), int(pixels.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * channels * dtype.itemsize
    msg.data = _fill(pixels.astype(dtype.newbyteorder('<'), copy=False))
    return msg


# -- PointCloud2 ----------------------------------------------------------------------------
def points_to_pointcloud2(xyz: np.ndarray, rgb: np.ndarray | None = None, stamp=None,
                          frame_id: str = '', valid: np.ndarray | None = None) -> PointCloud2:
    """A ``sensor_msgs/PointCloud2`` with float32 ``x, y, z`` (and packed ``rgb``).

    Parameters
    ----------
    xyz : ndarray, shape (H, W, 3) (organized) or (N, 3) (unorganized), metres
        NaN marks invalid points (``is_dense`` is False when there are any).
    rgb : ndarray, same leading shape + (3,), uint8, optional
        Colours; written as the PCL-style ``rgb`` FLOAT32 field holding the bits of the
        uint32 ``0x00RRGGBB``.
    stamp : Time or int (ns), optional
    frame_id : str
    valid : ndarray of bool, shape ``xyz.shape[:-1]``, optional
        Keep only these points, as an unorganized cloud (one pass, no temporary copies of
        the selected points: the fast path for a stereo cloud).

    Returns
    -------
    sensor_msgs.msg.PointCloud2
        ``point_step`` 12 (x, y, z) or 16 (x, y, z, rgb), little endian.
    """
    xyz = np.asarray(xyz)
    if xyz.ndim not in (2, 3) or xyz.shape[-1] != 3:
        raise InputError(f'xyz must have shape (N, 3) or (H, W, 3), got {xyz.shape}')
    n_fields = 3 if rgb is None else 4
    flat = np.empty((int(np.prod(xyz.shape[:-1])), n_fields), dtype='<f4')
    flat[:, :3] = xyz.reshape(-1, 3)
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != xyz.shape or rgb.dtype != np.uint8:
            raise InputError(f'rgb must have shape {xyz.shape} uint8, got {rgb.shape} '
                             f'{rgb.dtype}')
        # RGB → BGRA bytes with A = 0 are the little-endian uint32 0x00RRGGBB
        if flat.shape[0]:
            bgra = cv2.cvtColor(np.ascontiguousarray(rgb.reshape(1, -1, 3)),
                                cv2.COLOR_RGB2BGRA)
            bgra[..., 3] = 0
            flat[:, 3] = bgra.reshape(-1).view('<f4')
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != xyz.shape[:-1]:
            raise InputError(f'valid must have shape {xyz.shape[:-1]}, got {valid.shape}')
        rows = flat.view(np.dtype((np.void, 4 * n_fields))).reshape(-1)[valid.reshape(-1)]
        flat = rows.view('<f4').reshape(-1, n_fields)
        height, width = 1, flat.shape[0]
    else:
        height, width = (xyz.shape[0], xyz.shape[1]) if xyz.ndim == 3 else (1, xyz.shape[0])
    msg = PointCloud2()
    msg.header = make_header(stamp if stamp is not None else 0, frame_id)
    msg.height, msg.width = int(height), int(width)
    names = ('x', 'y', 'z', 'rgb')[:n_fields]
    msg.fields = [PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, name in enumerate(names)]
    msg.is_bigendian = False
    msg.point_step = 4 * n_fields
    msg.row_step = msg.point_step * msg.width
    # np.min propagates NaN: one contiguous reduction instead of a boolean temporary (the
    # rgb field's float bits have exponent 0 or 1, so it never reads as NaN)
    msg.is_dense = bool(flat.shape[0] == 0 or not np.isnan(np.min(flat)))
    msg.data = _fill(flat)
    return msg


_POINT_FIELD_DTYPES = {
    PointField.INT8: 'i1', PointField.UINT8: 'u1', PointField.INT16: 'i2',
    PointField.UINT16: 'u2', PointField.INT32: 'i4', PointField.UINT32: 'u4',
    PointField.FLOAT32: 'f4', PointField.FLOAT64: 'f8',
}


def pointcloud2_to_numpy(msg: PointCloud2, organized: bool = False,
                         remove_invalid: bool = False
                         ) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and colours of a ``sensor_msgs/PointCloud2``.

    Parameters
    ----------
    msg : PointCloud2
        Needs ``x``, ``y``, ``z`` fields (any numeric type); an ``rgb`` or ``rgba`` field
        (FLOAT32 or UINT32 holding ``0x00RRGGBB``) is read when present.
    organized : bool
        Keep the (height, width) layout: shape (H, W, 3); otherwise (H·W, 3).
    remove_invalid : bool
        Drop points with a non-finite coordinate (implies unorganized output).

    Returns
    -------
    xyz : ndarray, float32, metres
    rgb : ndarray, uint8, same leading shape + (3,), or None without a colour field
    """
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in 'xyz' if n not in fields]
    if missing:
        raise InputError(f'point cloud lacks field(s) {missing}; has {list(fields)}')
    endian = '>' if msg.is_bigendian else '<'
    names, formats, offsets = [], [], []
    color = fields.get('rgb') or fields.get('rgba')
    for name, f in [(n, fields[n]) for n in 'xyz'] + ([('rgb', color)] if color else []):
        if f.datatype not in _POINT_FIELD_DTYPES:
            raise InputError(f'point field {f.name!r} has unknown datatype {f.datatype}')
        names.append(name)
        formats.append(endian + _POINT_FIELD_DTYPES[f.datatype])
        offsets.append(f.offset)
    point_step, width, height = int(msg.point_step), int(msg.width), int(msg.height)
    end = max(o + np.dtype(t).itemsize for o, t in zip(offsets, formats, strict=True))
    if point_step <= 0 or end > point_step:
        raise InputError(f'point_step {point_step} does not hold the fields')
    row_step = int(msg.row_step) or point_step * width
    raw = np.frombuffer(msg.data, dtype=np.uint8)
    if row_step < point_step * width or raw.size < row_step * height:
        raise InputError(f'point cloud data has {raw.size} bytes, expected row_step*height ='
                         f' {row_step * height} (row_step {row_step}, width {width})')
    rows = raw[:row_step * height].reshape(height, row_step)[:, :point_step * width]
    dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                      'itemsize': point_step})
    records = np.ascontiguousarray(rows).view(dtype).reshape(height * width)
    xyz = np.empty((height * width, 3), dtype=np.float32)
    for i, n in enumerate('xyz'):
        xyz[:, i] = records[n]
    rgb = None
    if color is not None:
        bits = records['rgb']
        bits = bits.astype(np.float32).view(np.uint32) if bits.dtype.kind == 'f' \
            else bits.astype(np.uint32)
        rgb = np.stack([(bits >> 16) & 255, (bits >> 8) & 255, bits & 255],
                       axis=1).astype(np.uint8)
    if remove_invalid:
        keep = np.isfinite(xyz).all(axis=1)
        return xyz[keep], (rgb[keep] if rgb is not None else None)
    if organized:
        xyz = xyz.reshape(height, width, 3)
        rgb = rgb.reshape(height, width, 3) if rgb is not None else None
    return xyz, rgb


# -- DisparityImage -----------------------------------------------------------------------
def disparity_to_msg(disparity: np.ndarray, f_px: float, baseline_m: float,
                     min_disparity: float, max_disparity: float, delta_d: float,
                     valid_window: tuple[int, int, int, int], stamp=None,
                     frame_id: str = '') -> DisparityImage:
    """A ``stereo_msgs/DisparityImage`` (32FC1) filled as ``stereo_image_proc`` does.

    Parameters
    ----------
    disparity : ndarray, shape (H, W), float32, pixels
        NaN = invalid; written as ``min_disparity - 1`` (below the valid range, the
        message's convention for invalid pixels).
    f_px : float
        Rectified focal length, pixels.
    baseline_m : float
        Baseline ``t``, metres.
    min_disparity, max_disparity, delta_d : float, pixels
        Search range and sub-pixel step.
    valid_window : tuple of int
        ``(x_offset, y_offset, width, height)``.
    stamp, frame_id
        Header; the frame is the left camera's optical frame.

    Returns
    -------
    stereo_msgs.msg.DisparityImage
    """
    d = np.asarray(disparity, dtype=np.float32)
    if d.ndim != 2:
        raise InputError(f'disparity must have shape (H, W), got {d.shape}')
    out = np.where(np.isnan(d), np.float32(min_disparity - 1.0), d).astype('<f4')
    msg = DisparityImage()
    msg.header = make_header(stamp if stamp is not None else 0, frame_id)
    numpy_to_image(out, '32FC1', msg=msg.image)
    msg.image.header = msg.header
    msg.f = float(f_px)
    msg.t = float(baseline_m)
    x, y, w, h = (int(v) for v in valid_window)
    msg.valid_window = RegionOfInterest(x_offset=x, y_offset=y, width=w, height=h,
                                        do_rectify=False)
    msg.min_disparity = float(min_disparity)
    msg.max_disparity = float(max_disparity)
    msg.delta_d = float(delta_d)
    return msg


def msg_to_disparity(msg: DisparityImage) -> np.ndarray:
    """The disparity of a ``stereo_msgs/DisparityImage``, NaN where invalid.

    Parameters
    ----------
    msg : DisparityImage

    Returns
    -------
    ndarray, shape (H, W), float32, pixels
        Values below ``min_disparity`` or non-finite are NaN.
    """
    d = image_to_numpy(msg.image)
    if d.dtype != np.float32:
        raise ImageError(f'disparity image must be 32FC1, got {msg.image.encoding!r}')
    d = d.astype(np.float32, copy=True)
    d[~(d >= np.float32(msg.min_disparity))] = np.nan
    return d


# -- CameraInfo ----------------------------------------------------------------------------
def camera_info_to_calibration(msg: CameraInfo) -> CameraCalibration:
    """A :class:`CameraCalibration` from a ``sensor_msgs/CameraInfo``.

    Raises
    ------
    CalibrationError
        Uncalibrated (K or P all zero), NaN entries, unsupported distortion model,
        binning or a region of interest (not supported).
    """
    if int(msg.binning_x) > 1 or int(msg.binning_y) > 1:
        raise CalibrationError(f'camera_info binning {msg.binning_x}x{msg.binning_y} is not '
                               f'supported')
    roi = msg.roi
    if roi.width and (roi.x_offset or roi.y_offset or roi.width != msg.width
                      or roi.height != msg.height):
        raise CalibrationError('camera_info with a region of interest is not supported')
    R = np.asarray(msg.r, dtype=float)
    if not np.any(R):
        R = np.eye(3)  # some mono drivers leave R empty: no rectification
    return CameraCalibration(
        width=int(msg.width), height=int(msg.height), K=np.asarray(msg.k, dtype=float),
        D=np.asarray(msg.d, dtype=float), R=R, P=np.asarray(msg.p, dtype=float),
        distortion_model=str(msg.distortion_model), frame_id=str(msg.header.frame_id))


def calibration_to_camera_info(calibration: CameraCalibration, stamp=None,
                               frame_id: str | None = None) -> CameraInfo:
    """A ``sensor_msgs/CameraInfo`` from a :class:`CameraCalibration`.

    Parameters
    ----------
    calibration : CameraCalibration
    stamp : Time or int (ns), optional
    frame_id : str, optional
        Defaults to ``calibration.frame_id``.
    """
    c = calibration
    msg = CameraInfo()
    msg.header = make_header(stamp if stamp is not None else 0,
                             c.frame_id if frame_id is None else frame_id)
    msg.width, msg.height = c.width, c.height
    msg.distortion_model = c.distortion_model
    msg.d = [float(v) for v in c.D]
    msg.k = c.K.reshape(-1).astype(float)
    msg.r = c.R.reshape(-1).astype(float)
    msg.p = c.P.reshape(-1).astype(float)
    return msg


class CameraInfoCache:
    """The latest calibration of one camera_info topic, rebuilt only when it changes.

    Rebuilding a :class:`CameraCalibration` on every message would also rebuild the
    rectification maps (cached per calibration object), so identical messages map to the
    same object.

    Attributes
    ----------
    calibration : CameraCalibration or None
        The latest valid calibration, None before any or after an invalid message.
    error : str or None
        Why the latest message was rejected.
    received : int
        Messages seen.
    """

    def __init__(self):
        self.calibration: CameraCalibration | None = None
        self.error: str | None = None
        self.received = 0
        self._key = None

    def update_reporting(self, msg: CameraInfo) -> str | None:
        """Take a new message; returns its rejection reason only when it is new.

        A node logs a rejected camera_info once, not for every repeat of the same fault.
        """
        before = self.error
        self.update(msg)
        return self.error if self.error is not None and self.error != before else None

    def update(self, msg: CameraInfo) -> CameraCalibration | None:
        """Take a new message; returns the calibration or None (see :attr:`error`)."""
        self.received += 1
        key = (msg.width, msg.height, msg.distortion_model, msg.header.frame_id,
               np.asarray(msg.d, dtype=float).tobytes(), np.asarray(msg.k).tobytes(),
               np.asarray(msg.r).tobytes(), np.asarray(msg.p).tobytes(), msg.binning_x,
               msg.binning_y, msg.roi.x_offset, msg.roi.y_offset, msg.roi.width,
               msg.roi.height)
        if key == self._key:
            return self.calibration
        self._key = key
        try:
            self.calibration = camera_info_to_calibration(msg)
            self.error = None
        except CalibrationError as err:
            self.calibration = None
            self.error = str(err)
        return self.calibration
