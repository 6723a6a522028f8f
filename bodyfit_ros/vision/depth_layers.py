"""Person or wall by photo-consistency: which of two disparities explains a pixel.

Where the background was never seen (the person stood there from the first frame) and the
clothes look like the wall, colours cannot place the outline; SGBM's disparity can, but
its block aggregation and the occluded band widen the person by a few pixels. Near the
outline each pixel has two candidate disparities: the person's (``d_near``, the largest
disparity of the near region within ``radius`` pixels) and the scene's behind it
(``d_far``, the smallest disparity outside the near region within ``2 radius``). The pixel
belongs to the layer whose disparity matches the two images better: ::

    cost(d)   = box_3x3 mean over channels |I_ref(u, v) - I_other(u -/+ (d + delta_cx), v)|
    log_odds  = clip((cost(d_far) - cost(d_near)) / sigma, -clip, clip)

(positive: the person). A textured wall behind the person gives a clear answer even when
the clothes wear the wall's pattern (the pattern sits at another disparity); flat regions
give ~0 and leave the decision to colours and the prior. Pixels the other camera cannot
see (the occluded band) match neither: ~0 as well.

Computed on the rectified pair for both cameras (the left image as reference with the
right one, and the other way round), returned in the raw images.
"""

from __future__ import annotations

import cv2
import numpy as np

from bodyfit_ros.vision.camera import StereoCameraModel

#: Disparity standing for "none" in the grey-level dilations and erosions.
_NO_DISPARITY = -1.0e4


def _grey_max(values: np.ndarray, radius: float) -> np.ndarray:
    r = max(int(round(radius)), 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(values, kernel)


def _as_float(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image, dtype=np.float32)
    return image if image.ndim == 3 else image[..., None]


def _cost(reference: np.ndarray, other: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Box-filtered mean absolute difference of ``reference(u)`` and ``other(u + shift)``."""
    height, width = shift.shape
    map_x = np.arange(width, dtype=np.float32)[None, :] + shift
    map_y = np.repeat(np.arange(height, dtype=np.float32)[:, None], width, axis=1)
    warped = cv2.remap(other, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    warped = warped if warped.ndim == 3 else warped[..., None]
    difference = np.mean(np.abs(reference - warped), axis=2)
    return cv2.blur(difference, (3, 3))


def layer_disparities(disparity: np.ndarray, near: np.ndarray,
                      radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The person's and the scene's disparity around each pixel (left rectified).

    Parameters
    ----------
    disparity : ndarray, shape (H, W), float32, pixels (NaN invalid)
    near : ndarray, shape (H, W), bool
        The near region (left rectified).
    radius : float, pixels

    Returns
    -------
    d_near, d_far : ndarray, shape (H, W), float32
        NaN where no such disparity lies within reach.
    """
    valid = np.isfinite(disparity)
    near_values = np.where(near & valid, disparity, _NO_DISPARITY).astype(np.float32)
    far_values = np.where(~near & valid, -disparity, _NO_DISPARITY).astype(np.float32)
    d_near = _grey_max(near_values, radius)
    d_far = -_grey_max(far_values, 2.0 * radius)
    d_near[d_near <= _NO_DISPARITY / 2] = np.nan
    d_far[d_far >= -_NO_DISPARITY / 2] = np.nan
    return d_near, d_far


def depth_layer_log_odds(stereo: StereoCameraModel, left_raw: np.ndarray,
                         right_raw: np.ndarray, disparity: np.ndarray,
                         near_rectified: np.ndarray, radius_px: float,
                         sigma: float = 8.0,
                         clip: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Log odds person / scene behind by photo-consistency, in both raw images.

    Parameters
    ----------
    stereo : StereoCameraModel
    left_raw, right_raw : ndarray, shape (H, W) or (H, W, C)
    disparity : ndarray, shape (H, W), float32, pixels
        Left rectified disparity (message convention: ``u_right = u - d - delta_cx``).
    near_rectified : ndarray, shape (H, W), bool
        The near region in the left rectified image.
    radius_px : float
        How far from the near region its disparity is tried.
    sigma : float
        Cost difference (intensity units, 0-255) worth one unit of log odds.
    clip : float

    Returns
    -------
    left, right : ndarray, shape (H, W), float32
        0 where a layer's disparity is not known.
    """
    d = np.asarray(disparity, dtype=np.float32)
    d_near, d_far = layer_disparities(d, near_rectified, radius_px)
    left = _as_float(stereo.left.rectify(np.asarray(left_raw)))
    right = _as_float(stereo.right.rectify(np.asarray(right_raw)))
    offset = np.float32(stereo.delta_cx)
    out = []
    # left reference: the right image at u - d - delta_cx
    known = np.isfinite(d_near) & np.isfinite(d_far)
    near_shift = np.where(known, -(d_near + offset), 0.0).astype(np.float32)
    far_shift = np.where(known, -(d_far + offset), 0.0).astype(np.float32)
    odds = (_cost(left, right, far_shift) - _cost(left, right, near_shift)) / sigma
    out.append(np.where(known, np.clip(odds, -clip, clip), 0.0).astype(np.float32))
    # right reference: the layers' disparities carried over by the person's disparity
    person = np.nanmedian(d[near_rectified]) if np.any(near_rectified & np.isfinite(d)) \
        else 0.0
    carry = int(round(float(person) + float(offset)))
    d_near_r, d_far_r = (np.full_like(m, np.nan) for m in (d_near, d_far))
    if 0 <= carry < d.shape[1]:
        d_near_r[:, :d.shape[1] - carry] = d_near[:, carry:]
        d_far_r[:, :d.shape[1] - carry] = d_far[:, carry:]
    known_r = np.isfinite(d_near_r) & np.isfinite(d_far_r)
    near_shift = np.where(known_r, d_near_r + offset, 0.0).astype(np.float32)
    far_shift = np.where(known_r, d_far_r + offset, 0.0).astype(np.float32)
    odds = (_cost(right, left, far_shift) - _cost(right, left, near_shift)) / sigma
    out.append(np.where(known_r, np.clip(odds, -clip, clip), 0.0).astype(np.float32))
    return (stereo.left.unrectify(out[0], cv2.INTER_LINEAR),
            stereo.right.unrectify(out[1], cv2.INTER_LINEAR))
