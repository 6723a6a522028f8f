"""A stand-in for a fit's projected body mask, made from a rendered frame's true mask."""

import cv2
import numpy as np


def model_mask_stand_in(mask: np.ndarray, seed: int) -> np.ndarray:
    """The true person mask as an imperfect fit would project it.

    Shifted by up to 2 pixels in x and y, then grown or shrunk by one pixel (a 3×3
    dilation or erosion, each with probability 1/2): what the silhouette stage gets from
    the tracker when the fit is close but not exact, without running a tracker.

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool
        True person pixels (``SyntheticFrame.left_mask`` / ``right_mask``).
    seed : int
        Seed of the shift and of the grow-or-shrink draw.

    Returns
    -------
    ndarray, shape (H, W), bool
    """
    rng = np.random.default_rng(seed)
    shift = np.float32([[1, 0, rng.integers(-2, 3)], [0, 1, rng.integers(-2, 3)]])
    moved = cv2.warpAffine(mask.astype(np.uint8), shift, mask.shape[::-1],
                           flags=cv2.INTER_NEAREST)
    kernel = np.ones((3, 3), np.uint8)
    grown = cv2.dilate(moved, kernel) if rng.random() < 0.5 else cv2.erode(moved, kernel)
    return grown.astype(bool)
