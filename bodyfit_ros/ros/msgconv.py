"""The one conversion layer between ROS messages and numpy, for rclpy and rosbags alike.

Reading (``*_to_*`` functions) works on any message object with the standard field names:
rclpy's messages (nodes) and rosbags' deserialized messages (bag tools) go through the same
code, with the same checks. Building (``*_msg`` functions) fills the fields once, with the
message classes of the caller's side passed as a :class:`MessageTypes`:
``bodyfit_ros.ros.conversions.RCLPY_TYPES`` for nodes, ``bodyfit_ros.tools.bagio``'s
typestore classes for bags. This module imports no ROS package (neither rclpy nor
rosbags), so either side can use it without the other installed.

Channel order — one rule for every path: **arrays are RGB**. A colour image message
(``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``) reads as an (H, W, 3) uint8 RGB array (alpha
dropped); building a message of one of those encodings takes an (H, W, 3) RGB array and
stores it in the encoding's byte order (alpha 255). The generic ``8UC3`` has no colour
semantics: its channels are kept as stored. One-channel encodings (``mono8``, ``8UC1``,
``mono16``, ``16UC1``, ``32FC1``) read as (H, W) arrays of their dtype.

Reading uses ``np.frombuffer`` on ``data`` after every size check (nothing is allocated
for a message whose header fields do not fit its payload); arrays that need no conversion
share memory with the message. Building fills byte fields through
:attr:`MessageTypes.bytes_field` — for rclpy ``array.array('B').frombytes(...)``, the fast
path of its ``uint8[]`` setter (DESIGN.md §2, ~1000× faster than a list); for rosbags a
numpy uint8 array.

Every rejected message raises one error of the project's family with one line saying what
is wrong: :class:`~bodyfit_ros.errors.ImageError` (images, disparity images),
:class:`~bodyfit_ros.errors.CalibrationError` (camera infos),
:class:`~bodyfit_ros.errors.InputError` (point clouds, arrays, stamps).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.errors import CalibrationError, ImageError, InputError
from bodyfit_ros.vision.calibration import CameraCalibration

#: Largest accepted image width or height, pixels.
MAX_IMAGE_SIDE = 1 << 15
#: Largest accepted image or point-cloud payload (``height * step``), bytes (1 GiB).
MAX_PAYLOAD_BYTES = 1 << 30


@dataclass(frozen=True)
class Encoding:
    """How one ``sensor_msgs/Image`` encoding is stored.

    Attributes
    ----------
    dtype : numpy.dtype
        Element type of one channel.
    channels : int
        Channels stored per pixel.
    order : str or None
        Colour channel order as stored (``'rgb'``, ``'bgr'``, ``'rgba'``, ``'bgra'``), or
        None for one-channel and generic encodings (channels kept as stored).
    """

    dtype: np.dtype
    channels: int
    order: str | None = None

    @property
    def array_channels(self) -> int:
        """Channels of the array side: 3 for colour (RGB), else the stored channels."""
        return 3 if self.order is not None else self.channels


_U8, _U16, _F32 = np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32)

#: Image encodings the conversions understand.
IMAGE_ENCODINGS: dict[str, Encoding] = {
    'rgb8': Encoding(_U8, 3, 'rgb'),
    'bgr8': Encoding(_U8, 3, 'bgr'),
    'rgba8': Encoding(_U8, 4, 'rgba'),
    'bgra8': Encoding(_U8, 4, 'bgra'),
    'mono8': Encoding(_U8, 1),
    '8UC1': Encoding(_U8, 1),
    '8UC3': Encoding(_U8, 3),
    'mono16': Encoding(_U16, 1),
    '16UC1': Encoding(_U16, 1),
    '32FC1': Encoding(_F32, 1),
}
#: Encodings of camera images (what the stereo and silhouette stages take).
RAW_IMAGE_ENCODINGS = tuple(e for e in IMAGE_ENCODINGS if e != '32FC1')

# stored order → array (RGB) and back
_TO_RGB = {'bgr': cv2.COLOR_BGR2RGB, 'rgba': cv2.COLOR_RGBA2RGB, 'bgra': cv2.COLOR_BGRA2RGB}
_FROM_RGB = {'bgr': cv2.COLOR_RGB2BGR, 'rgba': cv2.COLOR_RGB2RGBA, 'bgra': cv2.COLOR_RGB2BGRA}

#: ``sensor_msgs/PointField`` datatypes → numpy type codes (the values are the message's).
POINT_FIELD_DTYPES = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}
_FLOAT32 = 7


@dataclass(frozen=True)
class MessageTypes:
    """The message classes (and two field converters) of one side: rclpy or rosbags.

    Every class is constructed with all of its fields as keywords, which both rclpy's
    classes and rosbags' (dataclasses without defaults) accept.

    Attributes
    ----------
    Time, Header, Image, CameraInfo, RegionOfInterest, PointCloud2, PointField,
    DisparityImage, JointState : type
        ``builtin_interfaces/Time``, ``std_msgs/Header``, ``sensor_msgs/*``,
        ``stereo_msgs/DisparityImage``.
    bytes_field : callable
        C-contiguous uint8 ndarray, shape (n,) → the value of a ``uint8[]`` field.
    floats_field : callable
        float64 ndarray, shape (n,) → the value of an unbounded ``float64[]`` field
        (fixed-size arrays such as ``CameraInfo.k`` take the ndarray on both sides).
    """

    Time: type
    Header: type
    Image: type
    CameraInfo: type
    RegionOfInterest: type
    PointCloud2: type
    PointField: type
    DisparityImage: type
    JointState: type
    bytes_field: Callable[[np.ndarray], object]
    floats_field: Callable[[np.ndarray], object]


# -- stamps -------------------------------------------------------------------------------
def stamp_to_ns(stamp) -> int:
    """A ``builtin_interfaces/Time``, a Header or a message with a header, as integer ns."""
    if hasattr(stamp, 'header'):
        stamp = stamp.header
    if hasattr(stamp, 'stamp'):
        stamp = stamp.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def time_msg(types: MessageTypes, stamp):
    """A ``builtin_interfaces/Time`` of ``types`` from integer ns or any Time-like object.

    Raises
    ------
    InputError
        A negative stamp.
    """
    ns = int(stamp) if isinstance(stamp, int | np.integer) else stamp_to_ns(stamp)
    if ns < 0:
        raise InputError(f'stamp must be >= 0 ns, got {ns}')
    return types.Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header_msg(types: MessageTypes, stamp=None, frame_id: str = ''):
    """A ``std_msgs/Header``; ``stamp`` in integer ns or a Time (None = 0)."""
    return types.Header(stamp=time_msg(types, 0 if stamp is None else stamp),
                        frame_id=str(frame_id))


# -- Image --------------------------------------------------------------------------------
def _encoding(name: str, allowed: Collection[str] | None = None) -> Encoding:
    supported = IMAGE_ENCODINGS if allowed is None else allowed
    if name not in supported or name not in IMAGE_ENCODINGS:
        raise ImageError(f'unsupported image encoding {name!r}; supported: '
                         f'{", ".join(supported)}')
    return IMAGE_ENCODINGS[name]


def _payload_size(data) -> int:
    # the byte count of a uint8[] field without touching its content: a numpy array
    # (rosbags), an array.array('B') (rclpy), bytes, or a plain list of byte values
    if isinstance(data, np.ndarray):
        return int(data.nbytes)
    if isinstance(data, list | tuple):
        return len(data)
    return memoryview(data).nbytes


def _payload(data) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data).reshape(-1).view(np.uint8)
    if isinstance(data, list | tuple):
        return np.asarray(data, dtype=np.uint8)
    return np.frombuffer(data, dtype=np.uint8)


def _payload_rows(data, height: int, step: int, row_bytes: int, what: str, error,
                  step_name: str = 'step', row_name: str = 'width*channels*bytes'
                  ) -> np.ndarray:
    """The first ``row_bytes`` of each of ``height`` rows of ``step`` bytes of ``data``.

    Every size is checked against the payload before anything is allocated.

    Raises
    ------
    error
        ``step`` below ``row_bytes``, a payload above :data:`MAX_PAYLOAD_BYTES`, or
        ``data`` shorter than ``height * step``.
    """
    if step < row_bytes:
        raise error(f'{what} {step_name} {step} is smaller than {row_name} = {row_bytes}')
    if step * height > MAX_PAYLOAD_BYTES:
        raise error(f'{what} needs {step * height} bytes, more than the '
                    f'{MAX_PAYLOAD_BYTES} accepted')
    size = _payload_size(data)
    if size < step * height:
        raise error(f'{what} data has {size} bytes, expected {step_name}*height = '
                    f'{step * height}')
    return _payload(data)[:step * height].reshape(height, step)[:, :row_bytes]


def image_to_array(msg, encodings: Collection[str] | None = None) -> np.ndarray:
    """The pixels of a ``sensor_msgs/Image`` (rclpy or rosbags), colour as RGB.

    Parameters
    ----------
    msg : sensor_msgs/Image
        Row padding (``step``) and big-endian data are handled.
    encodings : collection of str, optional
        Accept only these (e.g. :data:`RAW_IMAGE_ENCODINGS`); default all of
        :data:`IMAGE_ENCODINGS`.

    Returns
    -------
    ndarray, shape (H, W) or (H, W, 3), C-contiguous
        uint8, uint16 or float32 per encoding; colour encodings as RGB (see the module
        doc). May share memory with ``msg.data``.

    Raises
    ------
    ImageError
        Unsupported encoding (the supported ones are named); no pixels; a side above
        :data:`MAX_IMAGE_SIDE` or a payload above :data:`MAX_PAYLOAD_BYTES`; a ``step``
        below ``width * bytes per pixel``; ``data`` shorter than ``height * step``.
    """
    encoding = str(msg.encoding)
    enc = _encoding(encoding, encodings)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    what = f'{width}x{height} {encoding}'
    if height <= 0 or width <= 0:
        raise ImageError(f'image has no pixels ({what})')
    if height > MAX_IMAGE_SIDE or width > MAX_IMAGE_SIDE:
        raise ImageError(f'image {what} is larger than {MAX_IMAGE_SIDE} pixels per side')
    rows = _payload_rows(msg.data, height, step, width * enc.channels * enc.dtype.itemsize,
                         f'image {what}', ImageError)
    big = bool(msg.is_bigendian) and enc.dtype.itemsize > 1
    pixels = rows.view(enc.dtype.newbyteorder('>') if big else enc.dtype)
    pixels = pixels.reshape((height, width, enc.channels) if enc.channels > 1
                            else (height, width))
    if big:
        pixels = pixels.astype(enc.dtype)
    if enc.order in _TO_RGB:
        return cv2.cvtColor(pixels, _TO_RGB[enc.order])
    return np.ascontiguousarray(pixels)


def image_msg(types: MessageTypes, pixels: np.ndarray, encoding: str, stamp=None,
              frame_id: str = ''):
    """A ``sensor_msgs/Image`` of ``types`` from an array (little endian, no padding).

    Parameters
    ----------
    types : MessageTypes
    pixels : ndarray, shape (H, W) or (H, W, 3)
        dtype and channels as ``encoding`` reads (colour encodings take RGB).
    encoding : str
        One of :data:`IMAGE_ENCODINGS`.
    stamp : int (ns) or Time, optional
    frame_id : str

    Raises
    ------
    ImageError
        Unsupported encoding, or an array whose shape or dtype does not fit it.
    """
    enc = _encoding(encoding)
    pixels = np.asarray(pixels)
    channels = enc.array_channels
    shape_ok = (pixels.ndim == 2 and channels == 1) or (
        pixels.ndim == 3 and channels > 1 and pixels.shape[2] == channels)
    if not shape_ok or pixels.dtype != enc.dtype or min(pixels.shape[:2], default=0) <= 0:
        raise ImageError(f'{encoding} needs shape (H, W{f", {channels}" if channels > 1 else ""})'
                         f' {enc.dtype} with H, W > 0, got {pixels.shape} {pixels.dtype}')
    if enc.order in _FROM_RGB:
        pixels = cv2.cvtColor(np.ascontiguousarray(pixels), _FROM_RGB[enc.order])
    height, width = int(pixels.shape[0]), int(pixels.shape[1])
    stored = np.ascontiguousarray(pixels, dtype=enc.dtype.newbyteorder('<'))
    return types.Image(header=header_msg(types, stamp, frame_id), height=height, width=width,
                       encoding=encoding, is_bigendian=0,
                       step=width * enc.channels * enc.dtype.itemsize,
                       data=types.bytes_field(stored.reshape(-1).view(np.uint8)))


# -- DisparityImage -----------------------------------------------------------------------
def disparity_msg_to_array(msg) -> np.ndarray:
    """The disparity of a ``stereo_msgs/DisparityImage``, NaN where invalid.

    Parameters
    ----------
    msg : stereo_msgs/DisparityImage
        Its ``image`` must be 32FC1.

    Returns
    -------
    ndarray, shape (H, W), float32, pixels
        Values below ``min_disparity`` or non-finite are NaN (a copy, never shared).

    Raises
    ------
    ImageError
        Not 32FC1, or an inconsistent image (see :func:`image_to_array`).
    """
    if str(msg.image.encoding) != '32FC1':
        raise ImageError(f'disparity image must be 32FC1, got {msg.image.encoding!r}')
    d = image_to_array(msg.image).astype(np.float32, copy=True)
    with np.errstate(invalid='ignore'):
        d[~(d >= np.float32(msg.min_disparity))] = np.nan
    d[~np.isfinite(d)] = np.nan
    return d


def disparity_msg(types: MessageTypes, disparity: np.ndarray, f_px: float, baseline_m: float,
                  min_disparity: float, max_disparity: float, delta_d: float,
                  valid_window: tuple[int, int, int, int], stamp=None, frame_id: str = ''):
    """A ``stereo_msgs/DisparityImage`` (32FC1) filled as ``stereo_image_proc`` does.

    Parameters
    ----------
    types : MessageTypes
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
        Header (of the message and of its image); the left camera's optical frame.

    Raises
    ------
    InputError
        ``disparity`` is not two-dimensional.
    """
    d = np.asarray(disparity, dtype=np.float32)
    if d.ndim != 2:
        raise InputError(f'disparity must have shape (H, W), got {d.shape}')
    out = np.where(np.isnan(d), np.float32(min_disparity - 1.0), d).astype(np.float32)
    x, y, w, h = (int(v) for v in valid_window)
    return types.DisparityImage(
        header=header_msg(types, stamp, frame_id),
        image=image_msg(types, out, '32FC1', stamp, frame_id), f=float(f_px),
        t=float(baseline_m),
        valid_window=types.RegionOfInterest(x_offset=x, y_offset=y, height=h, width=w,
                                            do_rectify=False),
        min_disparity=float(min_disparity), max_disparity=float(max_disparity),
        delta_d=float(delta_d))


# -- CameraInfo ---------------------------------------------------------------------------
def camera_info_to_calibration(msg) -> CameraCalibration:
    """A :class:`CameraCalibration` from a ``sensor_msgs/CameraInfo`` (rclpy or rosbags).

    An empty or all-zero R (some mono drivers leave it so) is read as the identity (no
    rectification).

    Raises
    ------
    CalibrationError
        Binning above 1 or a region of interest other than the full image (not
        supported); a side above :data:`MAX_IMAGE_SIDE` (nothing sized by it is ever
        allocated); an R that is neither empty nor 9 entries; and what
        :class:`CameraCalibration` rejects: K or P all zero (uncalibrated), NaN or inf
        entries, an unsupported distortion model, a non-positive size.
    """
    bx, by = int(msg.binning_x), int(msg.binning_y)
    if bx > 1 or by > 1:
        raise CalibrationError(f'camera_info binning {bx}x{by} is not supported')
    width, height = int(msg.width), int(msg.height)
    if width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE:
        raise CalibrationError(f'camera_info size {width}x{height} is larger than '
                               f'{MAX_IMAGE_SIDE} pixels per side')
    roi = msg.roi
    box = (int(roi.x_offset), int(roi.y_offset), int(roi.width), int(roi.height))
    if box not in ((0, 0, 0, 0), (0, 0, width, height)):
        raise CalibrationError(f'camera_info with a region of interest is not supported '
                               f'(x {box[0]}, y {box[1]}, {box[2]}x{box[3]} of '
                               f'{width}x{height})')
    R = np.asarray(msg.r, dtype=float).reshape(-1)
    if R.size not in (0, 9):
        raise CalibrationError(f'R must have 3x3 entries, got {R.size}')
    if R.size == 0 or not np.any(R):
        R = np.eye(3)
    return CameraCalibration(
        width=width, height=height, K=np.asarray(msg.k, dtype=float),
        D=np.asarray(msg.d, dtype=float), R=R, P=np.asarray(msg.p, dtype=float),
        distortion_model=str(msg.distortion_model), frame_id=str(msg.header.frame_id))


def camera_info_msg(types: MessageTypes, calibration: CameraCalibration, stamp=None,
                    frame_id: str | None = None):
    """A ``sensor_msgs/CameraInfo`` with the full K, D, R, P of ``calibration``.

    Parameters
    ----------
    types : MessageTypes
    calibration : CameraCalibration
    stamp : int (ns) or Time, optional
    frame_id : str, optional
        Defaults to ``calibration.frame_id``.

    Returns
    -------
    sensor_msgs/CameraInfo
        No binning (0) and no region of interest (all zero).
    """
    c = calibration
    roi = types.RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return types.CameraInfo(
        header=header_msg(types, stamp, c.frame_id if frame_id is None else frame_id),
        height=int(c.height), width=int(c.width), distortion_model=str(c.distortion_model),
        d=types.floats_field(np.asarray(c.D, dtype=np.float64).reshape(-1)),
        k=c.K.reshape(-1).astype(np.float64), r=c.R.reshape(-1).astype(np.float64),
        p=c.P.reshape(-1).astype(np.float64), binning_x=0, binning_y=0, roi=roi)


class CameraInfoCache:
    """The latest calibration of one camera_info topic, rebuilt only when it changes.

    Rebuilding a :class:`CameraCalibration` on every message would also rebuild the
    rectification maps (cached per calibration object), so identical messages map to the
    same object. Takes rclpy or rosbags messages.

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

    def update_reporting(self, msg) -> str | None:
        """Take a new message; returns its rejection reason only when it is new.

        A node logs a rejected camera_info once, not for every repeat of the same fault.
        """
        before = self.error
        self.update(msg)
        return self.error if self.error is not None and self.error != before else None

    def update(self, msg) -> CameraCalibration | None:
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


# -- PointCloud2 --------------------------------------------------------------------------
def pointcloud2_to_arrays(msg, organized: bool = False, remove_invalid: bool = False
                          ) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and colours of a ``sensor_msgs/PointCloud2`` (rclpy or rosbags).

    Parameters
    ----------
    msg : sensor_msgs/PointCloud2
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

    Raises
    ------
    InputError
        A missing coordinate field, an unknown datatype, fields beyond ``point_step``, a
        ``point_step`` above :data:`MAX_PAYLOAD_BYTES`, a ``row_step`` below
        ``point_step * width``, a payload above :data:`MAX_PAYLOAD_BYTES` or ``data``
        shorter than ``row_step * height``.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in 'xyz' if n not in fields]
    if missing:
        raise InputError(f'point cloud lacks field(s) {missing}; has {list(fields)}')
    endian = '>' if msg.is_bigendian else '<'
    names, formats, offsets = [], [], []
    color = fields.get('rgb') or fields.get('rgba')
    for name, f in [(n, fields[n]) for n in 'xyz'] + ([('rgb', color)] if color else []):
        if int(f.datatype) not in POINT_FIELD_DTYPES:
            raise InputError(f'point field {f.name!r} has unknown datatype {f.datatype}')
        names.append(name)
        formats.append(endian + POINT_FIELD_DTYPES[int(f.datatype)])
        offsets.append(int(f.offset))
    point_step, width, height = int(msg.point_step), int(msg.width), int(msg.height)
    end = max(o + np.dtype(t).itemsize for o, t in zip(offsets, formats, strict=True))
    if point_step <= 0 or end > point_step:
        raise InputError(f'point_step {point_step} does not hold the fields (need {end})')
    if point_step > MAX_PAYLOAD_BYTES:
        raise InputError(f'point_step {point_step} is larger than the {MAX_PAYLOAD_BYTES} '
                         f'bytes accepted')
    row_step = int(msg.row_step) or point_step * width
    rows = _payload_rows(msg.data, height, row_step, point_step * width,
                         f'point cloud {width}x{height}', InputError, 'row_step',
                         'point_step*width')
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


def pointcloud2_msg(types: MessageTypes, xyz: np.ndarray, rgb: np.ndarray | None = None,
                    stamp=None, frame_id: str = '', valid: np.ndarray | None = None):
    """A ``sensor_msgs/PointCloud2`` with float32 ``x, y, z`` (and packed ``rgb``).

    Parameters
    ----------
    types : MessageTypes
    xyz : ndarray, shape (H, W, 3) (organized) or (N, 3) (unorganized), metres
        NaN marks invalid points (``is_dense`` is False when there are any).
    rgb : ndarray, same shape as ``xyz``, uint8 RGB, optional
        Colours; written as the PCL-style ``rgb`` FLOAT32 field holding the bits of the
        uint32 ``0x00RRGGBB``.
    stamp : int (ns) or Time, optional
    frame_id : str
    valid : ndarray of bool, shape ``xyz.shape[:-1]``, optional
        Keep only these points, as an unorganized cloud (one pass, no temporary copies of
        the selected points: the fast path for a stereo cloud).

    Returns
    -------
    sensor_msgs/PointCloud2
        ``point_step`` 12 (x, y, z) or 16 (x, y, z, rgb), little endian.

    Raises
    ------
    InputError
        Wrong shapes or dtypes.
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
    names = ('x', 'y', 'z', 'rgb')[:n_fields]
    point_step = 4 * n_fields
    # np.min propagates NaN: one contiguous reduction instead of a boolean temporary (the
    # rgb field's float bits have exponent 0 or 1, so it never reads as NaN)
    dense = bool(flat.shape[0] == 0 or not np.isnan(np.min(flat)))
    return types.PointCloud2(
        header=header_msg(types, stamp, frame_id), height=int(height), width=int(width),
        fields=[types.PointField(name=name, offset=4 * i, datatype=_FLOAT32, count=1)
                for i, name in enumerate(names)],
        is_bigendian=False, point_step=point_step, row_step=point_step * int(width),
        data=types.bytes_field(np.ascontiguousarray(flat).reshape(-1).view(np.uint8)),
        is_dense=dense)


# -- JointState ---------------------------------------------------------------------------
def joint_state_msg(types: MessageTypes, stamp, names: Sequence[str],
                    positions: Sequence[float], velocities: Sequence[float] = (),
                    efforts: Sequence[float] = (), frame_id: str = ''):
    """A ``sensor_msgs/JointState`` (positions in radians or metres).

    Raises
    ------
    InputError
        Not one position per name, or velocities/efforts neither empty nor one per name.
    """
    arrays = {}
    for label, values in (('position', positions), ('velocity', velocities),
                          ('effort', efforts)):
        a = np.asarray(values, dtype=np.float64).reshape(-1)
        if len(a) != len(names) and (label == 'position' or len(a)):
            raise InputError(f'JointState needs one {label} per name: {len(names)} names, '
                             f'{len(a)} {label}s')
        arrays[label] = types.floats_field(a)
    return types.JointState(header=header_msg(types, stamp, frame_id),
                            name=[str(n) for n in names], **arrays)
