"""The floor plane, found in an empty scene's stereo points, so its points can be dropped.

Stereo points of the floor around a person's feet fall inside the (dilated) silhouette
and would pull the model's feet into the ground. The floor is found once, in frames with
nobody in view, by RANSAC over planes roughly perpendicular to the camera's up direction,
refined by least squares on the inliers. The floor is the lowest surface in view, so the
candidate planes are drawn through the lowest points: where the floor is a small share of
the cloud (a person and a wall fill most of the image) three points drawn from all of
them would rarely all lie on it.
"""

from dataclasses import dataclass

import numpy as np

from bodyfit_ros.errors import InputError


@dataclass(frozen=True)
class Plane:
    """A plane ``n · x = offset`` with unit normal ``n`` pointing up (toward the camera).

    Attributes
    ----------
    normal : ndarray, shape (3,)
    offset : float, metres
    inliers : int
        Points that supported it.
    """

    normal: np.ndarray
    offset: float
    inliers: int

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed height of points above the plane, metres, shape (N,)."""
        return np.asarray(points, dtype=float) @ self.normal - self.offset


def fit_floor(points, up=(0.0, -1.0, 0.0), max_tilt_rad: float = 0.35,
              tolerance_m: float = 0.02, iterations: int = 200, min_inliers: int = 500,
              seed: int = 0, low_fraction: float = 0.25) -> Plane | None:
    """The dominant plane whose normal is within ``max_tilt_rad`` of ``up``.

    Parameters
    ----------
    points : ndarray, shape (N, 3) or (H, W, 3)
        Stereo points (NaN allowed) in the camera's optical frame.
    up : array_like, shape (3,)
        The up direction in that frame (−y for an upright camera).
    max_tilt_rad : float
    tolerance_m : float
        Inlier distance.
    iterations : int
    min_inliers : int
        Fewer supporting points: no floor (None).
    seed : int
        RANSAC's random seed (the result is deterministic).
    low_fraction : float
        Candidate planes go through three of this lowest share of the points (along
        ``up``); every point counts as support.

    Returns
    -------
    Plane or None
    """
    cloud = np.asarray(points, dtype=float).reshape(-1, 3)
    cloud = cloud[np.all(np.isfinite(cloud), axis=1)]
    up = np.asarray(up, dtype=float)
    if up.shape != (3,) or not np.linalg.norm(up) > 0:
        raise InputError(f'up must be a nonzero 3-vector, got {up}')
    up = up / np.linalg.norm(up)
    if not 0.0 < low_fraction <= 1.0:
        raise InputError(f'low_fraction must be in (0, 1], got {low_fraction}')
    if len(cloud) < max(3, min_inliers):
        return None
    rng = np.random.default_rng(seed)
    sample = cloud if len(cloud) <= 20000 else cloud[rng.choice(len(cloud), 20000, False)]
    heights = sample @ up
    low = sample[heights <= np.quantile(heights, low_fraction)]
    if len(low) < 3:
        low = sample
    best, best_count = None, 0
    for _ in range(iterations):
        a, b, c = low[rng.choice(len(low), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = np.linalg.norm(normal)
        if norm < 1e-9:
            continue
        normal /= norm
        if normal @ up < 0:
            normal = -normal
        if np.arccos(np.clip(normal @ up, -1.0, 1.0)) > max_tilt_rad:
            continue
        count = int(np.count_nonzero(np.abs(sample @ normal - normal @ a) < tolerance_m))
        if count > best_count:
            best, best_count = (normal, float(normal @ a)), count
    if best is None:
        return None
    inliers = cloud[np.abs(cloud @ best[0] - best[1]) < tolerance_m]
    if len(inliers) < min_inliers:
        return None
    centre = inliers.mean(axis=0)
    _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
    normal = vt[2] if vt[2] @ up > 0 else -vt[2]
    return Plane(normal, float(normal @ centre), len(inliers))
