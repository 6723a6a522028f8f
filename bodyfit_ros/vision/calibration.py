"""Camera calibration as plain arrays: the content of a sensor_msgs/CameraInfo.

This is the one calibration record the core, the renderer and the bag tools share; the
ROS layer converts it to and from ``sensor_msgs/CameraInfo``.
"""

from dataclasses import dataclass, field

import numpy as np

from bodyfit_ros.errors import CalibrationError

#: Distortion models understood by the camera model (CameraInfo ``distortion_model``).
DISTORTION_MODELS = ('plumb_bob', 'rational_polynomial', 'equidistant', '')


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics, rectification and projection of one camera (REP-104 CameraInfo).

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    K : ndarray, shape (3, 3)
        Raw-image intrinsic matrix.
    D : ndarray, shape (n,)
        Distortion coefficients of ``distortion_model`` (5 for plumb_bob, 8 for
        rational_polynomial).
    R : ndarray, shape (3, 3)
        Rectification rotation (raw camera frame → rectified frame).
    P : ndarray, shape (3, 4)
        Rectified projection; for the right camera of a pair ``P[0, 3] = -fx' * B`` with
        the baseline ``B`` in metres.
    distortion_model : str
        One of :data:`DISTORTION_MODELS`.
    frame_id : str
        The optical frame's name.
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    P: np.ndarray | None = None
    distortion_model: str = 'plumb_bob'
    frame_id: str = ''

    def __post_init__(self):
        K = _matrix('K', self.K, (3, 3))
        R = _matrix('R', self.R, (3, 3))
        P = (np.hstack([K, np.zeros((3, 1))]) if self.P is None
             else _matrix('P', self.P, (3, 4)))
        D = np.asarray(self.D, dtype=float).reshape(-1)
        if not np.all(np.isfinite(D)):
            raise CalibrationError('D contains NaN or inf')
        if self.distortion_model not in DISTORTION_MODELS:
            raise CalibrationError(f'unsupported distortion_model {self.distortion_model!r}; '
                                   f'supported: {", ".join(m for m in DISTORTION_MODELS if m)}')
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(f'image size must be positive, got '
                                   f'{self.width}x{self.height}')
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(f'K must have positive focal lengths, got '
                                   f'fx={K[0, 0]}, fy={K[1, 1]}')
        if P[0, 0] <= 0 or P[1, 1] <= 0:
            raise CalibrationError(f'P must have positive focal lengths, got '
                                   f'fx={P[0, 0]}, fy={P[1, 1]}')
        object.__setattr__(self, 'width', int(self.width))
        object.__setattr__(self, 'height', int(self.height))
        object.__setattr__(self, 'K', K)
        object.__setattr__(self, 'R', R)
        object.__setattr__(self, 'P', P)
        object.__setattr__(self, 'D', D)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return self.width, self.height

    @property
    def baseline_m(self) -> float:
        """Baseline in metres implied by ``P`` (0 for a left or mono camera)."""
        return float(-self.P[0, 3] / self.P[0, 0])


def _matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.size != shape[0] * shape[1]:
        raise CalibrationError(f'{name} must have {shape[0]}x{shape[1]} entries, '
                               f'got {array.size}')
    array = array.reshape(shape)
    if not np.all(np.isfinite(array)):
        raise CalibrationError(f'{name} contains NaN or inf')
    if not np.any(array):
        raise CalibrationError(f'{name} is all zero (uncalibrated camera?)')
    return array
