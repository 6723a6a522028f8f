"""One frame's data turned into observations: stereo points, outline rays, silhouettes.

This is the glue between the vision core and the fitter, shared by the tracker node and
the offline tools so both fit exactly the same observations. Everything is in the fit's
world frame: the left *rectified* optical frame, the frame of the point cloud.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.inside import SilhouetteView
from bodyfit_ros.fit.observations import even_subsample
from bodyfit_ros.settings import check_settings, setting
from bodyfit_ros.vision.camera import Rays, StereoCameraModel
from bodyfit_ros.vision.silhouette import doubtful_pixels, outline_pixels


@dataclass(frozen=True)
class FrameConfig:
    """How much of a frame's data to use.

    Each field is a :func:`~bodyfit_ros.settings.setting` (description, unit and range
    declared with it; the ``frame.<field>`` parameters of tracker_node), checked on
    construction (:class:`~bodyfit_ros.errors.InputError`).
    """

    max_points: int = setting(
        4000, 'Stereo points kept per frame (an even subsample; the paper\'s "about '
        '4000").', min=1, max=10000000)
    max_rays_per_camera: int = setting(
        300, 'Outline pixels kept per silhouette (evenly along the contour).', min=0,
        max=1000000)
    max_silhouette_fraction: float = setting(
        0.6, 'A silhouette covering more of its image than this is not believed (a mask '
        'stream gone all-foreground): the frame is fitted without it, and says so.',
        min=0.01, max=1.0)
    doubtful_outline_px: int = setting(
        0, 'Outline pixels without a depth edge within this radius (the stereo depths '
        'around them span less than doubtful_depth_m) are doubtful and left out: the '
        'silhouette\'s edge is not where the person meets what lies behind (0 = every '
        'outline pixel used).', unit='pixels', min=0, max=100)
    doubtful_depth_m: float = setting(
        0.3, 'Depth step that counts as an edge for doubtful_outline_px.', unit='metres',
        min=0.0, max=100.0)
    use_doubtful_labels: bool = setting(
        False, 'Use the silhouette pixels marked doubtful (mono8 128: the person only '
        'because the model\'s projection at the previous fit says so, the background there '
        'unknown) like the others; off = their outline pixels are left out and no coverage '
        'ray goes through them (they repeat the previous fit, they do not observe this '
        'frame).')
    mask_points: bool = setting(
        True, 'Keep only stereo points whose left pixel lies on the (dilated) silhouette.')
    mask_dilation_px: int = setting(3, 'Dilation of the silhouette for mask_points.',
                                    unit='pixels', min=0, max=1000)
    min_depth_m: float = setting(0.3, 'Stereo points nearer than this are dropped.',
                                 unit='metres', min=0.0, max=1000.0)
    max_depth_m: float = setting(8.0, 'Stereo points farther than this are dropped.',
                                 unit='metres', min=0.0, max=1000.0)
    floor_margin_m: float = setting(
        0.04, 'With a known floor plane, points less than this above it are dropped.',
        unit='metres', min=0.0, max=10.0)
    body_gate_m: float = setting(
        0.15, 'Without a silhouette, stereo points farther than this outside the predicted '
        "body's metaballs (or the clicked key points' reach) are dropped.", unit='metres',
        min=0.0, max=10.0)

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class FrameObservations:
    """The data of one stereo frame, in the fit's world frame.

    Attributes
    ----------
    points : ndarray, shape (N, 3)
        Finite stereo points, metres.
    rays : tuple of Rays
        Outline rays per camera with a silhouette.
    views : tuple of SilhouetteView
        Rectified silhouettes per camera (for the inside term).
    stereo : StereoCameraModel, optional
        The pair the points come from (their depth resolution), when known.
    """

    points: np.ndarray
    rays: tuple = ()
    views: tuple = ()
    stereo: StereoCameraModel | None = None


@dataclass(frozen=True)
class BodyRegion:
    """Where the person can be: a union of balls (the predicted metaballs, dilated).

    Attributes
    ----------
    centres : ndarray, shape (K, 3)
        Ball centres, metres.
    radii : ndarray, shape (K,)
        Ball radii, metres.
    """

    centres: np.ndarray
    radii: np.ndarray

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Which of ``points`` (N, 3) lie in at least one ball; bool, shape (N,)."""
        inside = np.zeros(len(points), bool)
        for centre, radius in zip(self.centres, self.radii, strict=True):
            out = ~inside
            d = points[out] - centre
            inside[out] = np.einsum('ij,ij->i', d, d) <= radius * radius
        return inside


def build_frame_observations(stereo: StereoCameraModel, points, left_mask=None,
                             right_mask=None, config: FrameConfig = FrameConfig(),
                             masks_rectified: bool = False, floor=None,
                             region: BodyRegion | None = None) -> FrameObservations:
    """Turn a point cloud and silhouettes into observations for the fitter.

    Parameters
    ----------
    stereo : StereoCameraModel
        The pair's calibration.
    points : ndarray, shape (N, 3) or (H, W, 3)
        Stereo points in the left rectified optical frame (NaN = invalid); an organized
        cloud (H, W, 3) lets ``mask_points`` gate by pixel.
    left_mask, right_mask : ndarray, shape (H, W), optional
        Silhouettes (nonzero = person; mono8 values between 0 and 255 = a doubtful person
        pixel, :func:`~bodyfit_ros.vision.silhouette.to_mono8`) of the raw images, or of
        the rectified images when ``masks_rectified``.
    config : FrameConfig
    masks_rectified : bool
    floor : Plane, optional
        The floor (:func:`bodyfit_ros.vision.floor.fit_floor`); its points are dropped.
    region : BodyRegion, optional
        Where the person can be; points outside it are dropped (the 3-D gate of frames
        without a silhouette).

    Returns
    -------
    FrameObservations
    """
    cloud = np.asarray(points, dtype=float)
    if cloud.ndim not in (2, 3) or cloud.shape[-1] != 3:
        raise InputError(f'points must have shape (N, 3) or (H, W, 3), got {cloud.shape}')
    masks, doubtful = [], []
    for mask, camera in ((left_mask, stereo.left), (right_mask, stereo.right)):
        if mask is None:
            masks.append(None)
            doubtful.append(None)
            continue
        mask = np.asarray(mask)
        if mask.shape != (camera.height, camera.width):
            raise InputError(f'silhouette is {mask.shape[1]}x{mask.shape[0]}, the camera '
                             f'{camera.width}x{camera.height}')
        labelled = mask.dtype != bool and not config.use_doubtful_labels
        if not masks_rectified:   # nearest: the mono8 labels (0, 128, 255) stay as they are
            mask = camera.rectify(mask.astype(np.uint8), cv2.INTER_NEAREST)
        unsure = doubtful_pixels(mask) if labelled else None
        masks.append(mask.astype(bool))
        doubtful.append(unsure if unsure is not None and unsure.any() else None)
    organized = cloud.ndim == 3
    depths = (None, None)
    if organized and config.doubtful_outline_px > 0:
        depths = _depth_images(stereo, cloud)
    gate = None
    if config.mask_points and masks[0] is not None:
        gate = masks[0]
        if config.mask_dilation_px > 0:
            size = 2 * config.mask_dilation_px + 1
            gate = cv2.dilate(gate.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
    if organized and gate is not None:
        if cloud.shape[:2] != gate.shape:
            raise InputError(f'organized cloud is {cloud.shape[1]}x{cloud.shape[0]}, the '
                             f'silhouette {gate.shape[1]}x{gate.shape[0]}')
        cloud = cloud[gate]
    cloud = cloud.reshape(-1, 3)
    good = np.all(np.isfinite(cloud), axis=1)
    good[good] &= (cloud[good, 2] >= config.min_depth_m) & (cloud[good, 2] <= config.max_depth_m)
    if gate is not None and not organized:
        # An unorganized cloud is gated by projecting it into the left rectified mask.
        P = stereo.left.calibration.P
        h = cloud[good] @ P[:3, :3].T + P[:, 3]
        u = np.round(h[:, 0] / h[:, 2]).astype(int)
        v = np.round(h[:, 1] / h[:, 2]).astype(int)
        inside = (u >= 0) & (u < gate.shape[1]) & (v >= 0) & (v < gate.shape[0])
        keep = np.zeros(len(u), bool)
        keep[inside] = gate[v[inside], u[inside]]
        good[good] = keep
    cloud = cloud[good]
    if floor is not None:
        cloud = cloud[floor.height(cloud) > config.floor_margin_m]
    if region is not None:
        cloud = cloud[region.contains(cloud)]
    cloud = cloud[even_subsample(len(cloud), config.max_points)]

    rays, views = [], []
    for mask, unsure, camera, depth in zip(masks, doubtful, (stereo.left, stereo.right),
                                           depths, strict=True):
        if mask is None or not mask.any():
            continue
        uv = outline_pixels(mask)
        if depth is not None:
            uv = uv[depth_edge_near(depth, uv, config.doubtful_outline_px,
                                    config.doubtful_depth_m)]
        if unsure is not None:
            uv = uv[~unsure[uv[:, 1].astype(int), uv[:, 0].astype(int)]]
        uv = uv[even_subsample(len(uv), config.max_rays_per_camera)]
        rays.append(camera.rays(uv, rectified=True))
        views.append(SilhouetteView.from_mask(camera.calibration.P, mask, unsure))
    return FrameObservations(cloud, tuple(rays), tuple(views), stereo)


def _depth_images(stereo: StereoCameraModel, cloud: np.ndarray):
    """Depth per pixel of both rectified images from an organized cloud (NaN = none).

    The left one is the cloud's Z; the right one the cloud projected by the right
    camera's rectified ``P`` (nearest point per pixel).
    """
    left = np.asarray(cloud[..., 2], dtype=np.float64)
    height, width = left.shape
    points = cloud.reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    P = stereo.right.calibration.P
    h = points @ P[:3, :3].T + P[:, 3]
    with np.errstate(invalid='ignore', divide='ignore'):
        u = np.round(h[:, 0] / h[:, 2])
        v = np.round(h[:, 1] / h[:, 2])
    inside = (h[:, 2] > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    right = np.full((height, width), np.inf)
    np.minimum.at(right, (v[inside].astype(int), u[inside].astype(int)),
                  points[inside, 2].astype(np.float64))
    right[np.isinf(right)] = np.nan
    return left, right


def depth_edge_near(depth: np.ndarray, uv: np.ndarray, radius_px: int,
                    step_m: float) -> np.ndarray:
    """Which pixels have a depth edge within ``radius_px``.

    ``edge(u, v) = max Z - min Z >= step_m`` over the depths of the square window of half
    width ``radius_px`` around the pixel; a window with a pixel without depth counts as an
    edge (no evidence against one: the band beside a person that only one camera sees has
    no disparity).

    Parameters
    ----------
    depth : ndarray, shape (H, W), metres (NaN = none)
    uv : ndarray, shape (N, 2), int
        Pixels (column, row).
    radius_px : int
    step_m : float

    Returns
    -------
    ndarray, shape (N,), bool
    """
    valid = np.isfinite(depth)
    size = 2 * int(radius_px) + 1
    kernel = np.ones((size, size), np.uint8)
    high = cv2.dilate(np.where(valid, depth, -np.inf).astype(np.float32), kernel)
    low = cv2.erode(np.where(valid, depth, np.inf).astype(np.float32), kernel)
    gap = cv2.dilate((~valid).astype(np.uint8), kernel) > 0
    u, v = uv[:, 0].astype(int), uv[:, 1].astype(int)
    return gap[v, u] | (high[v, u] - low[v, u] >= step_m)


def merge_rays(rays: tuple) -> Rays:
    """All cameras' outline rays as one set."""
    if not rays:
        return Rays(np.zeros((0, 3)), np.zeros((0, 3)))
    return Rays(np.vstack([r.origins for r in rays]), np.vstack([r.directions for r in rays]))
