"""The synthetic stereo rig: calibrations (CameraInfo content) and per-pixel rays.

The left raw optical frame is the reference frame of everything (truth keypoints, depth,
the scene). Rectification keeps the left frame (``R_left = I``) and rotates the right
camera into it, so a point cloud computed from the rectified pair is in the same frame as
the truth.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.synth.config import StereoRigConfig
from bodyfit_ros.vision.calibration import CameraCalibration

LEFT_FRAME = 'stereo_left_optical_frame'
RIGHT_FRAME = 'stereo_right_optical_frame'

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)


@dataclass(frozen=True)
class RawCamera:
    """One raw (distorted) camera of the rig, posed in the left optical frame.

    Attributes
    ----------
    calibration : CameraCalibration
    R_left_camera : ndarray, shape (3, 3)
        Rotation of this camera's axes into the left frame.
    centre : ndarray, shape (3,)
        Optical centre in the left frame, metres.
    """

    calibration: CameraCalibration
    R_left_camera: np.ndarray
    centre: np.ndarray

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """Left-frame points → this camera's raw optical frame, shape (N, 3)."""
        return (np.asarray(points, dtype=float) - self.centre) @ self.R_left_camera

    def project(self, points: np.ndarray) -> np.ndarray:
        """Raw (distorted) pixel coordinates of left-frame points, shape (N, 2)."""
        pts = self.to_camera(np.asarray(points, dtype=float).reshape(-1, 3))
        uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                  self.calibration.K, self.calibration.D)
        return uv.reshape(-1, 2)

    def pixel_rays(self) -> np.ndarray:
        """Directions through every raw pixel centre, left frame, shape (H*W, 3).

        Row-major over the image; each direction has ``z = 1`` in *this* camera's frame,
        so the ray parameter of a hit is its depth in this camera.
        """
        cal = self.calibration
        u, v = np.meshgrid(np.arange(cal.width, dtype=float),
                           np.arange(cal.height, dtype=float))
        pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        norm = cv2.undistortPointsIter(pix, cal.K, cal.D, None, None, _CRITERIA).reshape(-1, 2)
        dirs = np.column_stack([norm, np.ones(len(norm))])
        return dirs @ self.R_left_camera.T


def build_rig(cfg: StereoRigConfig) -> tuple[RawCamera, RawCamera]:
    """The left and right raw cameras of ``cfg`` with their rectified calibrations.

    Returns
    -------
    left, right : RawCamera
    """
    w, h = int(cfg.width_px), int(cfg.height_px)
    f = cfg.focal_px
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    K_left = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    fr = f * cfg.right_focal_scale
    K_right = np.array([[fr, 0.0, cx + cfg.right_principal_offset_px[0]],
                        [0.0, fr, cy + cfg.right_principal_offset_px[1]], [0.0, 0.0, 1.0]])
    R_lr, _ = cv2.Rodrigues(np.asarray(cfg.right_rotation_rad, dtype=float).reshape(3, 1))
    # Rectified intrinsics: the left raw focal length and the image centre.
    P_left = np.array([[f, 0.0, cx, 0.0], [0.0, f, cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
    P_right = P_left.copy()
    P_right[0, 3] = -f * cfg.baseline_m
    left = CameraCalibration(w, h, K_left, np.asarray(cfg.left_distortion, dtype=float),
                             np.eye(3), P_left, 'plumb_bob', LEFT_FRAME)
    right = CameraCalibration(w, h, K_right, np.asarray(cfg.right_distortion, dtype=float),
                              R_lr, P_right, 'plumb_bob', RIGHT_FRAME)
    return (RawCamera(left, np.eye(3), np.zeros(3)),
            RawCamera(right, R_lr, np.array([cfg.baseline_m, 0.0, 0.0])))
