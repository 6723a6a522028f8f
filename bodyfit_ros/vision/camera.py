"""Pinhole camera with lens distortion and stereo rectification, from a CameraCalibration.

Frames (REP-103/REP-104 optical frames: x right, y down, z forward, metres):

``raw`` frame of a camera
    The physical camera's optical frame; the raw (distorted) image is formed in it through
    ``K`` and ``D``.
``rectified`` frame of a camera
    The raw frame rotated by the rectification rotation ``R``: ``X_rect = R @ X_raw``.
    Its image is the rectified image, formed through ``P[:, :3]``.
``stereo`` frame (the reference frame of a rectified pair)
    The LEFT camera's rectified frame. Every rectified camera of the pair projects a point
    of this frame with its own ``P``: ``[u v 1]^T ~ P @ [X 1]^T``; the right camera's centre
    in it is ``(B, 0, 0)`` with the baseline ``B = -P_right[0, 3] / P_right[0, 0]``.

The stereo point cloud (``points2``) and the disparity image are in the stereo frame, which
is what ``stereo_image_proc`` does too: it stamps ``points2`` with the left image's
``frame_id`` although, strictly, the points are in the left *rectified* frame, which differs
from the left raw frame by ``R_left`` (the identity for an already rectified camera). All
rays returned here are in the stereo frame unless a name says otherwise, so silhouette
outline rays and stereo points share one frame.

The camera model's ``P`` conventions follow REP-104: ``P = [[fx', 0, cx', Tx], [0, fy',
cy', Ty], [0, 0, 1, 0]]`` with ``Tx = -fx' B`` for the right camera.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.errors import CalibrationError, ImageError, InputError
from bodyfit_ros.vision.calibration import CameraCalibration

#: Distortion models this camera model implements.
SUPPORTED_DISTORTION_MODELS = ('plumb_bob', 'rational_polynomial', 'equidistant', '')

#: Number of coefficients OpenCV accepts for the non-fisheye models.
_OPENCV_D_LENGTHS = (4, 5, 8, 12, 14)


@dataclass(frozen=True)
class Rays:
    """Camera rays ``X(s) = origin + s * direction`` (``s >= 0``) in the stereo frame.

    Attributes
    ----------
    origins : ndarray, shape (N, 3), float64, metres
        Centre of the camera the ray leaves from.
    directions : ndarray, shape (N, 3), float64
        Unit direction vectors.
    """

    origins: np.ndarray
    directions: np.ndarray

    def __len__(self) -> int:
        return int(self.directions.shape[0])


def _pixels(uv, name: str = 'uv') -> np.ndarray:
    array = np.asarray(uv, dtype=np.float64)
    if array.ndim == 1 and array.shape[0] == 2:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 2:
        raise InputError(f'{name} must have shape (N, 2), got {np.shape(uv)}')
    if not np.all(np.isfinite(array)):
        raise InputError(f'{name} contains NaN or inf')
    return array


def _points3(points, name: str = 'points') -> np.ndarray:
    array = np.asarray(points, dtype=np.float64)
    if array.ndim == 1 and array.shape[0] == 3:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f'{name} must have shape (N, 3), got {np.shape(points)}')
    return array


class CameraModel:
    """Projection, back-projection, rays and rectification maps of one calibrated camera.

    Parameters
    ----------
    calibration : CameraCalibration
        The camera's CameraInfo content.

    Notes
    -----
    Rectification maps are computed on first use and cached on the instance (one model per
    calibration; :func:`camera_model` caches models per calibration object). Thread safe.
    """

    def __init__(self, calibration: CameraCalibration):
        if not isinstance(calibration, CameraCalibration):
            raise CalibrationError(
                f'expected a CameraCalibration, got {type(calibration).__name__}')
        model = calibration.distortion_model
        if model not in SUPPORTED_DISTORTION_MODELS:
            raise CalibrationError(f'unsupported distortion_model {model!r}; supported: '
                                   f'{", ".join(m for m in SUPPORTED_DISTORTION_MODELS if m)}')
        D = np.asarray(calibration.D, dtype=np.float64).reshape(-1)
        if model == 'equidistant':
            if D.size not in (0, 4):
                raise CalibrationError(f'equidistant needs 4 coefficients in D, got {D.size}')
            D = np.zeros(4) if D.size == 0 else D
        elif D.size == 0 or not np.any(D):
            D = np.zeros(5)
        elif D.size not in _OPENCV_D_LENGTHS:
            raise CalibrationError(f'{model or "distortion"} D must have one of '
                                   f'{_OPENCV_D_LENGTHS} coefficients, got {D.size}')
        P = calibration.P
        M = P[:, :3]
        if abs(np.linalg.det(M)) < 1e-12:
            raise CalibrationError('P[:, :3] is singular')
        if abs(np.linalg.det(calibration.K)) < 1e-12:
            raise CalibrationError('K is singular')
        R = calibration.R
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise CalibrationError('R is not a rotation matrix')
        self.calibration = calibration
        self.fisheye = model == 'equidistant'
        self.D = D
        self._M_inv = np.linalg.inv(M)
        #: Camera centre in the stereo frame, shape (3,), metres (eq. C = -M^-1 p4).
        self.center = -self._M_inv @ P[:, 3]
        self._maps: dict = {}
        self._lock = threading.Lock()

    # -- properties ----------------------------------------------------------------------
    @property
    def width(self) -> int:
        """Image width in pixels."""
        return self.calibration.width

    @property
    def height(self) -> int:
        """Image height in pixels."""
        return self.calibration.height

    @property
    def frame_id(self) -> str:
        """The optical frame's name from the calibration."""
        return self.calibration.frame_id

    @property
    def fx(self) -> float:
        """Rectified focal length ``P[0, 0]`` in pixels."""
        return float(self.calibration.P[0, 0])

    @property
    def fy(self) -> float:
        """Rectified focal length ``P[1, 1]`` in pixels."""
        return float(self.calibration.P[1, 1])

    @property
    def cx(self) -> float:
        """Rectified principal point ``P[0, 2]`` in pixels."""
        return float(self.calibration.P[0, 2])

    @property
    def cy(self) -> float:
        """Rectified principal point ``P[1, 2]`` in pixels."""
        return float(self.calibration.P[1, 2])

    @property
    def is_rectified_identity(self) -> bool:
        """True when raw and rectified images coincide (no distortion, R = I, P = [K|t])."""
        c = self.calibration
        return (not np.any(self.D) and np.allclose(c.R, np.eye(3))
                and np.allclose(c.P[:, :3], c.K))

    # -- rectification -------------------------------------------------------------------
    def rectify_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """Maps for ``cv2.remap`` from the raw image to the rectified image (cached).

        Returns
        -------
        map1, map2 : ndarray
            Fixed-point maps (``CV_16SC2`` and ``CV_16UC1``) of the rectified image size.
        """
        return self._cached('rectify', self._make_rectify_maps)

    def rectify_maps_nearest(self) -> tuple[np.ndarray, np.ndarray]:
        """Float maps to the nearest raw pixel of every rectified pixel (cached).

        Used for nearest-neighbour resampling (masks): with OpenCV's fixed-point maps, or
        unrounded float maps, ``INTER_NEAREST`` truncates the source coordinates, which
        shifts a mask by up to a pixel.
        """
        return self._cached('rectify_nearest', self._make_rectify_maps_nearest)

    def _make_rectify_maps_nearest(self):
        c = self.calibration
        if self.fisheye:
            map_x, map_y = cv2.fisheye.initUndistortRectifyMap(
                c.K, self.D, c.R, c.P[:, :3], c.size, cv2.CV_32FC1)
        else:
            map_x, map_y = cv2.initUndistortRectifyMap(c.K, self.D, c.R, c.P[:, :3], c.size,
                                                       cv2.CV_32FC1)
        return np.floor(map_x + 0.5), np.floor(map_y + 0.5)

    def _make_rectify_maps(self):
        c = self.calibration
        if self.fisheye:
            return cv2.fisheye.initUndistortRectifyMap(
                c.K, self.D, c.R, c.P[:, :3], c.size, cv2.CV_16SC2)
        return cv2.initUndistortRectifyMap(c.K, self.D, c.R, c.P[:, :3], c.size,
                                           cv2.CV_16SC2)

    def unrectify_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """Maps for ``cv2.remap`` from the rectified image back to the raw image (cached).

        Returns
        -------
        map_x, map_y : ndarray, shape (height, width), float32
            For every raw pixel, where it lies in the rectified image.
        """
        return self._cached('unrectify', self._make_unrectify_maps)

    def _make_unrectify_maps(self):
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64),
                           np.arange(self.height, dtype=np.float64))
        rect = self.raw_to_rectified_pixels(np.column_stack([u.ravel(), v.ravel()]))
        shape = (self.height, self.width)
        return (rect[:, 0].reshape(shape).astype(np.float32),
                rect[:, 1].reshape(shape).astype(np.float32))

    def _cached(self, key, make):
        with self._lock:
            if key not in self._maps:
                self._maps[key] = make()
            return self._maps[key]

    def _check_image(self, image: np.ndarray, what: str) -> np.ndarray:
        image = np.asarray(image)
        if image.ndim not in (2, 3) or image.shape[:2] != (self.height, self.width):
            raise ImageError(f'{what} must be {self.width}x{self.height} (the calibration '
                             f'size), got shape {image.shape}')
        return image

    def rectify(self, image: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
        """Undistort and rectify a raw image.

        Parameters
        ----------
        image : ndarray, shape (height, width) or (height, width, C)
            The raw image.
        interpolation : int
            An OpenCV interpolation flag (``cv2.INTER_NEAREST`` for masks).

        Returns
        -------
        ndarray, same shape and dtype
            The rectified image.
        """
        image = self._check_image(image, 'raw image')
        if interpolation == cv2.INTER_NEAREST:
            map1, map2 = self.rectify_maps_nearest()
        else:
            map1, map2 = self.rectify_maps()
        return cv2.remap(image, map1, map2, interpolation, borderMode=cv2.BORDER_CONSTANT)

    def unrectify(self, image: np.ndarray, interpolation: int = cv2.INTER_NEAREST) -> np.ndarray:
        """Resample a rectified image (e.g. a mask) onto the raw image's pixels.

        Parameters
        ----------
        image : ndarray, shape (height, width) or (height, width, C)
            An image in rectified coordinates.
        interpolation : int
            An OpenCV interpolation flag.

        Returns
        -------
        ndarray, same shape and dtype
            The image in raw (distorted) coordinates.
        """
        image = self._check_image(image, 'rectified image')
        map_x, map_y = self.unrectify_maps()
        return cv2.remap(image, map_x, map_y, interpolation, borderMode=cv2.BORDER_CONSTANT)

    # -- pixels ⇄ pixels ----------------------------------------------------------------
    def raw_to_rectified_pixels(self, uv_raw) -> np.ndarray:
        """Undistort and rectify pixel coordinates.

        Parameters
        ----------
        uv_raw : array_like, shape (N, 2)
            Raw image pixels ``(u, v)``.

        Returns
        -------
        ndarray, shape (N, 2), float64
            The same points in the rectified image.
        """
        uv = _pixels(uv_raw, 'uv_raw')
        if uv.shape[0] == 0:
            return uv
        c = self.calibration
        src = uv.reshape(-1, 1, 2)
        if self.fisheye:
            out = cv2.fisheye.undistortPoints(src, c.K, self.D, R=c.R, P=c.P[:, :3])
        else:
            out = cv2.undistortPointsIter(
                src, c.K, self.D, c.R, c.P[:, :3],
                (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
        return out.reshape(-1, 2).astype(np.float64)

    def rectified_to_raw_pixels(self, uv_rect) -> np.ndarray:
        """Pixel coordinates of the rectified image mapped to the raw image.

        Parameters
        ----------
        uv_rect : array_like, shape (N, 2)
            Rectified image pixels.

        Returns
        -------
        ndarray, shape (N, 2), float64
            Raw (distorted) image pixels.
        """
        uv = _pixels(uv_rect, 'uv_rect')
        homog = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(
            self.calibration.P[:, :3]).T
        raw_dirs = homog @ self.calibration.R  # rows: R^T @ x_rect
        return self.project_raw(raw_dirs)

    # -- projection ------------------------------------------------------------------------
    def project_raw(self, points_raw) -> np.ndarray:
        """Project points given in this camera's RAW frame into the raw image (eq. K, D).

        Parameters
        ----------
        points_raw : array_like, shape (N, 3), metres
            Points in the raw optical frame (``z > 0`` in front).

        Returns
        -------
        ndarray, shape (N, 2), float64
            Raw pixels; NaN for points with ``z <= 0``.
        """
        pts = _points3(points_raw, 'points_raw')
        out = np.full((pts.shape[0], 2), np.nan)
        front = pts[:, 2] > 0
        if np.any(front):
            c = self.calibration
            src = pts[front].reshape(-1, 1, 3)
            zero = np.zeros(3)
            if self.fisheye:
                uv, _ = cv2.fisheye.projectPoints(src, zero, zero, c.K, self.D)
            else:
                uv, _ = cv2.projectPoints(src, zero, zero, c.K, self.D)
            out[front] = uv.reshape(-1, 2)
        return out

    def stereo_to_raw_frame(self, points) -> np.ndarray:
        """Express points of the stereo frame in this camera's raw frame.

        ``X_raw = R^T (X_stereo - C)`` with the camera centre ``C`` in the stereo frame
        (the rectified frames of a pair differ only by the translation ``C``).

        Parameters
        ----------
        points : array_like, shape (N, 3), metres

        Returns
        -------
        ndarray, shape (N, 3)
        """
        pts = _points3(points)
        return (pts - self.center) @ self.calibration.R

    def project(self, points, rectified: bool = False) -> np.ndarray:
        """Project points of the stereo frame into this camera's image.

        Parameters
        ----------
        points : array_like, shape (N, 3), metres
            Points in the stereo frame (the left rectified frame).
        rectified : bool
            ``True``: pixels of the rectified image (through ``P``); ``False``: pixels of
            the raw image (through ``R``, ``K``, ``D``).

        Returns
        -------
        ndarray, shape (N, 2), float64
            Pixels; NaN for points behind the camera.
        """
        pts = _points3(points)
        if not rectified:
            return self.project_raw(self.stereo_to_raw_frame(pts))
        homog = np.column_stack([pts, np.ones(len(pts))]) @ self.calibration.P.T
        out = np.full((pts.shape[0], 2), np.nan)
        front = (pts - self.center)[:, 2] > 0
        out[front] = homog[front, :2] / homog[front, 2:3]
        return out

    # -- back-projection ---------------------------------------------------------------------
    def rays(self, uv, rectified: bool = False) -> Rays:
        """Rays through pixels, in the stereo frame.

        For a rectified pixel ``x = (u, v, 1)`` the direction is ``M^-1 x`` with
        ``M = P[:, :3]``, and every ray starts at the camera centre ``C = -M^-1 P[:, 3]``.
        A raw pixel is first undistorted and rectified.

        Parameters
        ----------
        uv : array_like, shape (N, 2)
            Pixels of the raw image (``rectified=False``) or of the rectified image.
        rectified : bool
            Which image ``uv`` belongs to.

        Returns
        -------
        Rays
            Unit directions and origins, shape (N, 3) each, in the stereo frame.
        """
        uv = _pixels(uv)
        if not rectified:
            uv = self.raw_to_rectified_pixels(uv)
        homog = np.column_stack([uv, np.ones(len(uv))])
        directions = homog @ self._M_inv.T
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        origins = np.broadcast_to(self.center, directions.shape).copy()
        return Rays(origins=origins, directions=directions)

    def rays_raw_frame(self, uv_raw) -> np.ndarray:
        """Unit ray directions of raw pixels in this camera's RAW frame.

        Parameters
        ----------
        uv_raw : array_like, shape (N, 2)

        Returns
        -------
        ndarray, shape (N, 3)
            ``R^T`` times the stereo-frame directions of :meth:`rays`.
        """
        return self.rays(uv_raw).directions @ self.calibration.R

    def back_project(self, uv, depth, rectified: bool = False) -> np.ndarray:
        """Points at a given depth along the rays of pixels.

        Parameters
        ----------
        uv : array_like, shape (N, 2)
            Pixels (raw or rectified, see ``rectified``).
        depth : array_like, shape (N,) or scalar, metres
            The z coordinate in this camera's rectified frame.
        rectified : bool
            Which image ``uv`` belongs to.

        Returns
        -------
        ndarray, shape (N, 3)
            Points in the stereo frame.
        """
        rays = self.rays(uv, rectified=rectified)
        depth = np.broadcast_to(np.asarray(depth, dtype=np.float64), (len(rays),))
        scale = depth / rays.directions[:, 2]
        return rays.origins + rays.directions * scale[:, None]


_MODEL_CACHE: dict[int, tuple[CameraCalibration, CameraModel]] = {}
_MODEL_CACHE_LOCK = threading.Lock()


def camera_model(calibration: CameraCalibration) -> CameraModel:
    """The cached :class:`CameraModel` of a calibration (maps are built once per record).

    Parameters
    ----------
    calibration : CameraCalibration

    Returns
    -------
    CameraModel
    """
    key = id(calibration)
    with _MODEL_CACHE_LOCK:
        hit = _MODEL_CACHE.get(key)
        if hit is not None and hit[0] is calibration:
            return hit[1]
    model = CameraModel(calibration)
    with _MODEL_CACHE_LOCK:
        if len(_MODEL_CACHE) > 16:
            _MODEL_CACHE.clear()
        _MODEL_CACHE[key] = (calibration, model)
    return model


class StereoCameraModel:
    """A rectified stereo pair: the two camera models and the pair's geometry.

    Parameters
    ----------
    left, right : CameraCalibration
        Calibrations of the left and right camera (the right ``P`` carries the baseline).

    Raises
    ------
    CalibrationError
        Different image sizes, a baseline that is not positive, or rectified projections
        that do not form a horizontal rectified pair (different ``fx'``, ``fy'``, ``cy'``).
    """

    def __init__(self, left: CameraCalibration, right: CameraCalibration):
        if left.size != right.size:
            raise CalibrationError(f'left and right calibrations differ in size: '
                                   f'{left.width}x{left.height} vs {right.width}x{right.height}')
        self.left = camera_model(left)
        self.right = camera_model(right)
        if abs(left.P[0, 3]) > 1e-9 * max(1.0, left.P[0, 0]):
            raise CalibrationError(f'left P[0, 3] must be 0 (the left camera is the stereo '
                                   f'frame), got {left.P[0, 3]}')
        baseline = right.baseline_m
        if not baseline > 0:
            raise CalibrationError(f'baseline must be positive (the right P[0, 3] = -fx * B '
                                   f'must be < 0), got B = {baseline + 0.0:.6g} m')
        for name, i, j in (('fx', 0, 0), ('fy', 1, 1), ('cy', 1, 2)):
            a, b = left.P[i, j], right.P[i, j]
            if abs(a - b) > 1e-6 * max(1.0, abs(a)):
                raise CalibrationError(f'left and right P are not a rectified pair: '
                                       f'{name} {a} vs {b}')
        #: Baseline in metres.
        self.baseline_m = float(baseline)
        #: Rectified focal length in pixels.
        self.f_px = float(left.P[0, 0])
        #: Principal point offset ``cx_left - cx_right`` in pixels (0 unless verged).
        self.delta_cx = float(left.P[0, 2] - right.P[0, 2])

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` of both images."""
        return self.left.calibration.size

    def depth_from_disparity(self, disparity: np.ndarray) -> np.ndarray:
        """Depth ``Z = f B / d`` of disparities ``d = u_l - u_r - (cx_l - cx_r)``.

        Parameters
        ----------
        disparity : ndarray, float, pixels
            NaN or non-positive entries give NaN.

        Returns
        -------
        ndarray, same shape, float32, metres
        """
        d = np.asarray(disparity, dtype=np.float32)
        with np.errstate(divide='ignore', invalid='ignore'):
            z = np.float32(self.f_px * self.baseline_m) / d
        z[~(d > 0)] = np.nan
        return z

    def disparity_from_depth(self, depth) -> np.ndarray:
        """Inverse of :meth:`depth_from_disparity`: ``d = f B / Z``."""
        z = np.asarray(depth, dtype=np.float64)
        with np.errstate(divide='ignore', invalid='ignore'):
            return self.f_px * self.baseline_m / z

    def points_from_disparity(self, disparity: np.ndarray) -> np.ndarray:
        """3-D points of every pixel of a left rectified disparity image, stereo frame.

        ``Z = f B / d``, ``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy`` (the ``Q`` matrix
        of ``cv2.reprojectImageTo3D`` written out).

        Parameters
        ----------
        disparity : ndarray, shape (height, width), float32, pixels
            Disparity with the principal point offset already removed; NaN or ``<= 0`` for
            invalid pixels.

        Returns
        -------
        ndarray, shape (height, width, 3), float32, metres
            NaN where the disparity is invalid.
        """
        d = np.asarray(disparity, dtype=np.float32)
        h, w = d.shape
        c = self.left
        z = self.depth_from_disparity(d)
        u = (np.arange(w, dtype=np.float32) - np.float32(c.cx)) / np.float32(c.fx)
        v = (np.arange(h, dtype=np.float32) - np.float32(c.cy)) / np.float32(c.fy)
        out = np.empty((h, w, 3), dtype=np.float32)
        np.multiply(z, u[None, :], out=out[..., 0])
        np.multiply(z, v[:, None], out=out[..., 1])
        out[..., 2] = z
        return out


class StereoModelCache:
    """The :class:`StereoCameraModel` of the latest calibration pair (thread safe).

    Nodes receive camera infos continuously; the model is rebuilt only when one of the
    two calibrations changes (by identity, as ``CameraInfoCache`` keeps the object of an
    unchanged calibration). An invalid pair raises the same ``CalibrationError`` on every
    call until a calibration changes.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._key = None
        self._value: StereoCameraModel | CalibrationError | None = None

    def get(self, left: CameraCalibration, right: CameraCalibration) -> StereoCameraModel:
        """The model of ``(left, right)``, built once per pair."""
        with self._lock:
            key = (id(left), id(right))
            if key != self._key:
                self._key = key
                try:
                    self._value = StereoCameraModel(left, right)
                except CalibrationError as err:
                    self._value = err
            if isinstance(self._value, CalibrationError):
                raise self._value
            return self._value
