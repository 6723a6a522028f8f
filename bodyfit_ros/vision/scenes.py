"""Small ray-cast stereo scenes with exact truth, for tests and benchmarks.

Not the project's renderer (``bodyfit_ros.synth``): a textured background plane and
textured ellipsoids seen by a calibrated (optionally distorted) stereo pair, rendered
exactly by casting every raw pixel's ray. What is returned is exact: the person mask of
each raw image and the depth of every left raw pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.vision.calibration import CameraCalibration
from bodyfit_ros.vision.camera import CameraModel, StereoCameraModel


def make_rig(width: int = 320, height: int = 240, f_px: float | None = None,
             baseline_m: float = 0.12, distortion: tuple = (), rotate_rad: float = 0.0,
             model: str = 'plumb_bob') -> tuple[CameraCalibration, CameraCalibration]:
    """A horizontal stereo pair's calibrations.

    Parameters
    ----------
    width, height : int
        Image size, pixels.
    f_px : float, optional
        Focal length (default ``0.9 * width``).
    baseline_m : float
        Right camera's offset along the left camera's x axis, metres.
    distortion : tuple of float
        ``D`` of both raw cameras (empty = none).
    rotate_rad : float
        Small rotation of the raw cameras about their y axes (the rectification ``R``
        undoes it), radians.
    model : str
        ``distortion_model``.

    Returns
    -------
    left, right : CameraCalibration
        Frames ``left_optical`` and ``right_optical``.
    """
    f = float(f_px or 0.9 * width)
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0, 0, 1.0]])
    D = np.asarray(distortion, dtype=float)
    c, s = np.cos(rotate_rad), np.sin(rotate_rad)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    P_left = np.hstack([K, np.zeros((3, 1))])
    P_right = P_left.copy()
    P_right[0, 3] = -f * baseline_m
    left = CameraCalibration(width, height, K, D, R=R, P=P_left, distortion_model=model,
                             frame_id='left_optical')
    right = CameraCalibration(width, height, K, D, R=R.T, P=P_right, distortion_model=model,
                              frame_id='right_optical')
    return left, right


@dataclass(frozen=True)
class Ellipsoid:
    """A textured ellipsoid in the stereo frame (axes aligned), metres."""

    center: tuple
    radii: tuple
    seed: int = 1


def _texture(seed: int, size: int = 512, contrast: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.random((size, size, 3)).astype(np.float32)
    fine = cv2.GaussianBlur(noise, (0, 0), 1.0)
    coarse = cv2.GaussianBlur(rng.random((size, size, 3)).astype(np.float32), (0, 0), 6.0)
    tex = 0.5 + contrast * (1.6 * (fine - 0.5) + 2.0 * (coarse - 0.5))
    return np.clip(tex * 255.0, 0, 255).astype(np.float32)


def _sample(texture: np.ndarray, a: np.ndarray, b: np.ndarray, scale: float) -> np.ndarray:
    size = texture.shape[0]
    mx = np.mod(a * scale, size - 1).astype(np.float32)
    my = np.mod(b * scale, size - 1).astype(np.float32)
    return cv2.remap(texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _hit_ellipsoids(origin: np.ndarray, dirs: np.ndarray, objects):
    best_t = np.full(dirs.shape[0], np.inf)
    best_i = np.full(dirs.shape[0], -1)
    for i, e in enumerate(objects):
        r = np.asarray(e.radii, dtype=float)
        o = (origin - np.asarray(e.center, dtype=float)) / r
        d = dirs / r
        a = np.sum(d * d, axis=1)
        b = 2 * d @ o
        c = o @ o - 1.0
        disc = b * b - 4 * a * c
        hit = disc >= 0
        t = np.full(dirs.shape[0], np.inf)
        t[hit] = (-b[hit] - np.sqrt(disc[hit])) / (2 * a[hit])
        t[t <= 0] = np.inf
        closer = t < best_t
        best_t[closer] = t[closer]
        best_i[closer] = i
    return best_t, best_i


def render_view(camera: CameraModel, objects, background_depth_m: float = 4.0,
                noise_sigma: float = 0.0, seed: int = 0, brightness: float = 1.0):
    """Ray-cast one raw image of the scene.

    Parameters
    ----------
    camera : CameraModel
        The camera (its rays are in the stereo frame).
    objects : sequence of Ellipsoid
        The foreground ("person").
    background_depth_m : float
        Depth of the textured background plane ``Z = const`` in the stereo frame.
    noise_sigma : float
        Gaussian sensor noise, intensity units.
    seed : int
        Noise seed.
    brightness : float
        Global gain (lighting changes).

    Returns
    -------
    image : ndarray, shape (H, W, 3), uint8, RGB
    mask : ndarray, shape (H, W), bool
        Pixels showing an object.
    depth : ndarray, shape (H, W), float64
        Z in the stereo frame of the surface each pixel sees, metres.
    """
    h, w = camera.height, camera.width
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = camera.rays(np.column_stack([u.ravel(), v.ravel()]))
    origin = rays.origins[0]
    dirs = rays.directions
    t_obj, which = _hit_ellipsoids(origin, dirs, objects)
    t_bg = (background_depth_m - origin[2]) / dirs[:, 2]
    use_obj = t_obj < t_bg
    t = np.where(use_obj, t_obj, t_bg)
    pts = origin + dirs * t[:, None]
    image = _sample(_texture(1000), pts[:, 0].reshape(h, w) + 3.0,
                    pts[:, 1].reshape(h, w) + 3.0, 60.0).reshape(-1, 3)
    for i, e in enumerate(objects):
        sel = which == i
        if not np.any(sel):
            continue
        rel = pts - np.asarray(e.center, dtype=float)
        tex = _sample(_texture(e.seed, contrast=0.8), (rel[:, 0] + 1.0).reshape(h, w),
                      (rel[:, 1] + 1.0).reshape(h, w) + 0.3 * rel[:, 2].reshape(h, w),
                      120.0).reshape(-1, 3)
        tint = np.array([1.0, 0.55, 0.35], dtype=np.float32)
        image[sel & use_obj] = tex[sel & use_obj] * tint
    image = image * brightness
    if noise_sigma:
        image = image + np.random.default_rng(seed).normal(0.0, noise_sigma, image.shape)
    image = np.clip(image, 0, 255).astype(np.uint8).reshape(h, w, 3)
    return image, use_obj.reshape(h, w), pts[:, 2].reshape(h, w)


def default_person() -> list[Ellipsoid]:
    """A crude upright "person" of ellipsoids about 2.5 m in front of the rig."""
    return [Ellipsoid((0.0, 0.05, 2.5), (0.22, 0.45, 0.15), seed=11),
            Ellipsoid((0.0, -0.52, 2.5), (0.11, 0.13, 0.11), seed=12),
            Ellipsoid((-0.25, 0.0, 2.45), (0.06, 0.35, 0.06), seed=13)]


def render_pair(stereo: StereoCameraModel, objects=None, background_depth_m: float = 4.0,
                noise_sigma: float = 0.0, seed: int = 0):
    """Both raw images, masks and the left depth of a scene.

    Returns
    -------
    dict
        ``left``, ``right`` (uint8 RGB), ``left_mask``, ``right_mask`` (bool),
        ``left_depth`` (float64, metres, stereo frame Z).
    """
    objects = default_person() if objects is None else objects
    left, lmask, ldepth = render_view(stereo.left, objects, background_depth_m, noise_sigma, seed)
    right, rmask, _ = render_view(stereo.right, objects, background_depth_m, noise_sigma,
                                  seed + 1)
    return {'left': left, 'right': right, 'left_mask': lmask, 'right_mask': rmask,
            'left_depth': ldepth}
