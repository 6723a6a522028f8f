"""Sub-pixel refinement of a disparity map by local 1-D image registration.

Semi-global matching interpolates its sub-pixel disparity from the matching costs of the
neighbouring integer disparities, which pulls estimates toward integers ("pixel
locking"). At 320×240 and 2.7 m with a 12 cm baseline the disparity is about 11 px, so a
0.2 px lock is 5 cm of depth — enough to push a fitted body back by that much. One
Lucas–Kanade step on the rectified images removes most of it: for every pixel, with the
right image warped by the current disparity ``d``, ::

    δ = Σ_w g (R(x − d) − L(x)) / Σ_w g²,      g = ∂R/∂x at x − d,

summed over a ``window_px`` × ``window_px`` window (after removing the window's mean
brightness difference), and ``d ← d + clip(δ, ±max_step_px)``. Pixels the matcher left
invalid stay invalid; low-texture windows (``Σ g²`` below ``min_texture``) keep their value.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.errors import ImageError, InputError
from bodyfit_ros.settings import check_settings, setting


@dataclass(frozen=True)
class SubpixelConfig:
    """Settings of :func:`refine_disparity` (each a :func:`~bodyfit_ros.settings.setting`)."""

    iterations: int = setting(
        1, 'Gauss-Newton steps (1 is enough after SGBM; more amplifies noise).', min=0,
        max=1000)
    window_px: int = setting(9, 'Odd side of the summation window.', unit='pixels', min=3,
                             max=255)
    max_step_px: float = setting(0.5, 'Largest correction per step.', unit='pixels',
                                 min=1e-6)
    min_texture: float = setting(
        1.0, 'Smallest sum of squared gradients in the window for a correction.',
        unit='grey levels squared per pixel squared', min=0.0)

    def __post_init__(self):
        check_settings(self)
        if self.window_px % 2 == 0:
            raise InputError(f'window_px must be odd and >= 3, got {self.window_px}')


def refine_disparity(left_gray: np.ndarray, right_gray: np.ndarray, disparity: np.ndarray,
                     config: SubpixelConfig = SubpixelConfig()) -> np.ndarray:
    """Refine a disparity map on a rectified grey pair (see the module doc).

    Parameters
    ----------
    left_gray, right_gray : ndarray, shape (H, W), uint8 or float
        Rectified images.
    disparity : ndarray, shape (H, W), float32
        ``u_left − u_right`` in pixels, NaN where invalid.
    config : SubpixelConfig

    Returns
    -------
    ndarray, shape (H, W), float32
        The refined disparity (NaN where the input was invalid).
    """
    left = np.asarray(left_gray, dtype=np.float32)
    right = np.asarray(right_gray, dtype=np.float32)
    disparity = np.asarray(disparity, dtype=np.float32)
    if left.ndim != 2 or left.shape != right.shape or disparity.shape != left.shape:
        raise ImageError(f'refine_disparity needs equal (H, W) images and disparity, got '
                         f'{left.shape}, {right.shape}, {disparity.shape}')
    valid = np.isfinite(disparity)
    if config.iterations == 0 or not valid.any():
        return disparity.copy()
    left = cv2.GaussianBlur(left, (3, 3), 0)
    right = cv2.GaussianBlur(right, (3, 3), 0)
    gradient = cv2.Sobel(right, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    h, w = left.shape
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    d = np.where(valid, disparity, 0.0).astype(np.float32)
    window = (config.window_px, config.window_px)
    for _ in range(config.iterations):
        map_x = xs - d
        warped = cv2.remap(right, map_x, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        g = cv2.remap(gradient, map_x, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        error = warped - left
        error -= cv2.boxFilter(error, -1, window)
        numerator = cv2.boxFilter(g * error, -1, window, normalize=False)
        denominator = cv2.boxFilter(g * g, -1, window, normalize=False)
        textured = denominator > config.min_texture
        step = np.where(textured, numerator / np.maximum(denominator, 1e-6), 0.0)
        d += np.clip(step, -config.max_step_px, config.max_step_px).astype(np.float32)
    return np.where(valid, d, np.nan).astype(np.float32)
