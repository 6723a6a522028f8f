"""Person silhouettes: background models, clean-up, outlines and their camera rays.

Silhouette edges are the paper's second kind of observation (Plänkers & Fua §2.3): every
outline pixel defines a camera ray that must be tangent to the body's skin, which stops the
model from drifting off the person and inflating (their Figure 1).

Three ways to find the person, all giving a boolean mask per camera in that camera's RAW
image (the image the silhouette message accompanies):

(a) colour background: per-pixel mean and spread learned from frames with nobody in view
    (:meth:`ColorBackground.from_frames`, or incrementally with :meth:`ColorBackground.learn`)
    or a single given background image (:meth:`ColorBackground.from_image`);
(b) disparity: what stands in front of the learned background disparity by a margin, or
    what lies in a depth band (:class:`DisparityForeground`); it works in the left
    rectified image and the mask is carried to the right image through the disparity
    (:func:`warp_left_to_right`) and back to the raw images (``CameraModel.unrectify``).
    This bare test blurs the outline; the strategy the node uses,
    :class:`~bodyfit_ros.vision.disparity_silhouette.DisparitySilhouette`, adds the floor
    (by height) and locates the outline by the appearance change near the depth mask;
(c) offline: the temporal median of a sequence as the background image
    (:func:`median_background`), for sequences without empty leading frames.

Masks are cleaned (:func:`clean_mask`: opening, closing, the largest components, holes
filled). Outline pixels (:func:`outline_pixels`) and their rays (:func:`outline_rays`, in
the stereo frame of :mod:`bodyfit_ros.vision.camera`) are what the tracker consumes.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.errors import ImageError, InputError
from bodyfit_ros.settings import check_settings, setting
from bodyfit_ros.vision.camera import CameraModel, Rays


def _describe(shape) -> str:
    """``'96x72, 3 channels'`` for an image shape (H, W) or (H, W, C)."""
    channels = shape[2] if len(shape) > 2 else 1
    return f'{shape[1]}x{shape[0]}, {channels} channel{"s" if channels != 1 else ""}'


def _image(image, name: str = 'image') -> np.ndarray:
    array = np.asarray(image)
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3 or array.shape[2] not in (1, 3):
        raise ImageError(f'{name} must have shape (H, W) or (H, W, 3), got {np.shape(image)}')
    return array


def _mask(mask, name: str = 'mask') -> np.ndarray:
    array = np.asarray(mask)
    if array.ndim != 2:
        raise InputError(f'{name} must have shape (H, W), got {array.shape}')
    return array.astype(bool, copy=False)


# -- clean-up ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class CleanupConfig:
    """Morphological clean-up of a raw foreground mask (each field a setting)."""

    open_radius_px: int = setting(1, 'Opening radius (speckle removal; 0 = none).',
                                  unit='pixels', min=0, max=50)
    close_radius_px: int = setting(0, 'Closing radius (gap bridging; 0 = none).',
                                   unit='pixels', min=0, max=50)
    max_components: int = setting(1, 'Largest connected components kept (0 = all).',
                                  min=0, max=100)
    min_area_fraction: float = setting(0.002, 'Smallest component kept, fraction of the '
                                       'image.', min=0.0, max=0.99)
    fill_holes: bool = setting(True, 'Fill holes (background regions not connected to the '
                               'image border) inside the silhouette.')
    max_hole_area_fraction: float = setting(
        0.001, 'Largest hole filled, fraction of the image (a real gap, such as between a '
        'hand on the hip and the body, stays open; 0 = fill all holes).', min=0.0,
        max=0.99)

    def __post_init__(self):
        check_settings(self)


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def fill_holes(mask, max_area_px: int = 0) -> np.ndarray:
    """Fill the holes of a mask (background regions not connected to the border).

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool
    max_area_px : int
        Only fill holes with fewer pixels (0 = every hole).

    Returns
    -------
    ndarray, shape (H, W), bool
    """
    m = _mask(mask)
    background = (~m).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(background, connectivity=4)
    if n <= 1:
        return m.copy()
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    fill = np.ones(n, dtype=bool)
    fill[0] = False
    fill[border] = False
    if max_area_px:
        fill &= stats[:, cv2.CC_STAT_AREA] < max_area_px
    return m | fill[labels]


def largest_components(mask, max_components: int = 1, min_area_px: int = 0) -> np.ndarray:
    """Keep the largest 8-connected components of a mask.

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool
    max_components : int
        How many to keep (0 = all that are large enough).
    min_area_px : int
        Components with fewer pixels are dropped.

    Returns
    -------
    ndarray, shape (H, W), bool
    """
    m = _mask(mask)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(m)
    areas = stats[1:, cv2.CC_STAT_AREA]
    order = np.argsort(-areas, kind='stable')
    if max_components:
        order = order[:max_components]
    keep = [i + 1 for i in order if areas[i] >= min_area_px]
    if not keep:
        return np.zeros_like(m)
    lut = np.zeros(n, dtype=bool)
    lut[keep] = True
    return lut[labels]


def clean_mask(mask, config: CleanupConfig | None = None) -> np.ndarray:
    """Opening, closing, largest components and hole filling, in that order.

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool
        Raw foreground.
    config : CleanupConfig, optional

    Returns
    -------
    ndarray, shape (H, W), bool
    """
    c = config or CleanupConfig()
    m = _mask(mask).astype(np.uint8)
    if c.open_radius_px:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(c.open_radius_px))
    if c.close_radius_px:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(c.close_radius_px))
    out = m.astype(bool)
    min_area = int(np.ceil(c.min_area_fraction * out.size))
    if c.max_components or min_area:
        out = largest_components(out, c.max_components, min_area)
    if c.fill_holes:
        out = fill_holes(out, int(np.ceil(c.max_hole_area_fraction * out.size)))
    return out


# -- (a) colour background --------------------------------------------------------------------
@dataclass(frozen=True)
class ColorBackgroundConfig:
    """Per-pixel colour background test (each field a setting)."""

    threshold: float = setting(
        3.0, 'Foreground when the RMS over channels of (I - mean) / spread exceeds this '
        'many per-pixel spreads.', min=0.1, max=100.0)
    min_spread: float = setting(
        4.0, 'Floor of the per-pixel spread (sensor noise, and the spread of a single '
        'given background image).', unit='intensity units (0-255)', min=0.1, max=255.0)
    shadow_min_ratio: float = setting(
        1.0, 'Darker pixels with the background chromaticity down to this brightness ratio '
        'count as shadow, i.e. background (1 = off).', min=0.05, max=1.0)
    shadow_max_chroma: float = setting(
        0.03, 'Largest chromaticity difference (of rgb / sum) still counted as a shadow.',
        min=0.0, max=1.0)

    def __post_init__(self):
        check_settings(self)


class ColorBackground:
    """Per-pixel mean and spread of the empty scene; foreground = what differs.

    Parameters
    ----------
    config : ColorBackgroundConfig, optional
    """

    def __init__(self, config: ColorBackgroundConfig | None = None):
        self._config = config or ColorBackgroundConfig()
        self._count = 0
        self._mean: np.ndarray | None = None
        self._m2: np.ndarray | None = None
        self._spread: np.ndarray | None = None

    @property
    def config(self) -> ColorBackgroundConfig:
        """The test's configuration (settable; the spread is recomputed)."""
        return self._config

    @config.setter
    def config(self, value: ColorBackgroundConfig) -> None:
        if value != self._config:
            self._config = value
            self._spread = None

    @property
    def frames_learned(self) -> int:
        """How many frames the model has seen."""
        return self._count

    @property
    def ready(self) -> bool:
        """True once at least one frame or image was learned."""
        return self._count > 0

    @property
    def mean(self) -> np.ndarray:
        """The background image, shape (H, W, C), float32."""
        if self._mean is None:
            raise InputError('the background model has learned nothing yet')
        return self._mean.astype(np.float32)

    @classmethod
    def from_image(cls, image, config: ColorBackgroundConfig | None = None) -> ColorBackground:
        """A model from one background image (spread = ``min_spread`` everywhere)."""
        model = cls(config)
        model.learn(image)
        return model

    @classmethod
    def from_frames(cls, frames, config: ColorBackgroundConfig | None = None) -> ColorBackground:
        """A model from frames with nobody in view (per-pixel mean and standard deviation).

        Parameters
        ----------
        frames : iterable of ndarray, each shape (H, W) or (H, W, 3)
        config : ColorBackgroundConfig, optional
        """
        model = cls(config)
        for frame in frames:
            model.learn(frame)
        if not model.ready:
            raise InputError('no frames given to learn the background from')
        return model

    def learn(self, frame) -> None:
        """Add one empty-scene frame (Welford's running mean and variance).

        Parameters
        ----------
        frame : ndarray, shape (H, W) or (H, W, 3)
        """
        image = _image(frame, 'background frame').astype(np.float64)
        if self._mean is not None and image.shape != self._mean.shape:
            # (H, W, C) both: a change of size or of channels (a mono frame after colour)
            raise ImageError(f'background frame is {_describe(image.shape)}, the model '
                             f'learned {_describe(self._mean.shape)} (size or channels '
                             'changed)')
        self._count += 1
        if self._mean is None:
            self._mean = image.copy()
            self._m2 = np.zeros_like(image)
        else:
            delta = image - self._mean
            self._mean += delta / self._count
            self._m2 += delta * (image - self._mean)
        self._spread = None

    def spread(self) -> np.ndarray:
        """Per-pixel spread (standard deviation floored at ``min_spread``), (H, W, C)."""
        if self._mean is None:
            raise InputError('the background model has learned nothing yet')
        if self._spread is None:
            var = self._m2 / max(1, self._count - 1)
            self._spread = np.maximum(np.sqrt(var), self.config.min_spread).astype(np.float32)
        return self._spread

    def foreground(self, image) -> np.ndarray:
        """Raw foreground mask of an image (before :func:`clean_mask`).

        Parameters
        ----------
        image : ndarray, shape (H, W) or (H, W, C), same size and channels as learned

        Returns
        -------
        ndarray, shape (H, W), bool
        """
        img = _image(image).astype(np.float32)
        mean = self.mean
        if img.shape != mean.shape:
            raise ImageError(f'image has shape {img.shape}, the background model '
                             f'{mean.shape}')
        z = (img - mean) / self.spread()
        score = np.sqrt(np.mean(z * z, axis=2))
        fg = score > self.config.threshold
        c = self.config
        if c.shadow_min_ratio < 1.0 and img.shape[2] == 3:
            bright_img = img.sum(axis=2) + 1e-3
            bright_bg = mean.sum(axis=2) + 1e-3
            ratio = bright_img / bright_bg
            chroma = np.abs(img / bright_img[..., None] - mean / bright_bg[..., None]).max(axis=2)
            shadow = (ratio >= c.shadow_min_ratio) & (ratio < 1.0) & (
                chroma <= c.shadow_max_chroma)
            fg &= ~shadow
        return fg


def median_background(frames, max_frames: int = 50) -> np.ndarray:
    """The temporal median of a sequence: the background wherever the person moves on.

    Parameters
    ----------
    frames : sequence of ndarray, each shape (H, W) or (H, W, 3)
        The sequence (evenly subsampled to at most ``max_frames``).
    max_frames : int

    Returns
    -------
    ndarray, same shape and dtype as a frame
    """
    frames = list(frames)
    if not frames:
        raise InputError('no frames given for the median background')
    if len(frames) > max_frames:
        pick = np.linspace(0, len(frames) - 1, max_frames).round().astype(int)
        frames = [frames[i] for i in pick]
    shapes = {np.shape(f) for f in frames}
    if len(shapes) != 1:
        raise ImageError(f'frames differ in shape: {sorted(shapes)}')
    stack = np.stack([np.asarray(f) for f in frames])
    return np.median(stack, axis=0).astype(stack.dtype)


# -- (b) disparity foreground ---------------------------------------------------------------
@dataclass(frozen=True)
class DisparityForegroundConfig:
    """What stands in front of the background, from disparity (each field a setting)."""

    margin_px: float = setting(
        2.0, 'Foreground when the disparity exceeds the learned background disparity by '
        'this.', unit='pixels', min=0.01, max=1000.0)
    min_depth_m: float = setting(
        0.3, 'Nearest foreground depth where no background disparity is known (or '
        'everywhere when none was learned).', unit='metres', min=0.0, max=1000.0)
    max_depth_m: float = setting(
        float('inf'), 'Farthest foreground depth there (inf accepts everything nearer).',
        unit='metres', min=0.0)

    def __post_init__(self):
        check_settings(self)
        if not self.min_depth_m < self.max_depth_m:
            raise InputError(f'need min_depth_m < max_depth_m, got '
                             f'{self.min_depth_m}, {self.max_depth_m}')


class DisparityForeground:
    """Foreground in the LEFT rectified image from disparity (``u_l - u_r``, pixels).

    Parameters
    ----------
    focal_baseline : float, pixels × metres
        ``f * B`` of the rig (depth = ``f B / d``).
    config : DisparityForegroundConfig, optional
    """

    def __init__(self, focal_baseline: float, config: DisparityForegroundConfig | None = None):
        if not focal_baseline > 0:
            raise InputError(f'focal_baseline must be > 0, got {focal_baseline}')
        self.focal_baseline = float(focal_baseline)
        self.config = config or DisparityForegroundConfig()
        self._frames: list[np.ndarray] = []
        self._background: np.ndarray | None = None

    @property
    def frames_learned(self) -> int:
        """Empty-scene disparity maps seen."""
        return len(self._frames)

    def learn(self, disparity) -> None:
        """Add one empty-scene disparity map (NaN = invalid); the last 30 are kept."""
        d = np.asarray(disparity, dtype=np.float32)
        if d.ndim != 2:
            raise InputError(f'disparity must have shape (H, W), got {d.shape}')
        if self._frames and d.shape != self._frames[0].shape:
            raise ImageError(f'disparity has shape {d.shape}, the model {self._frames[0].shape}')
        self._frames.append(d)
        if len(self._frames) > 30:
            self._frames.pop(0)
        self._background = None

    def background(self) -> np.ndarray | None:
        """Per-pixel background disparity (median of the learned maps, NaN unknown)."""
        if not self._frames:
            return None
        if self._background is None:
            stack = np.stack(self._frames)
            with warnings.catch_warnings():
                warnings.simplefilter('ignore', RuntimeWarning)  # all-NaN pixels stay NaN
                self._background = np.nanmedian(stack, axis=0).astype(np.float32)
        return self._background

    def foreground(self, disparity) -> np.ndarray:
        """Raw foreground mask of the left rectified image.

        Parameters
        ----------
        disparity : ndarray, shape (H, W), float32, pixels; NaN invalid

        Returns
        -------
        ndarray, shape (H, W), bool
        """
        d = np.asarray(disparity, dtype=np.float32)
        c = self.config
        with np.errstate(invalid='ignore', divide='ignore'):
            depth = self.focal_baseline / d
            in_band = (d > 0) & (depth >= c.min_depth_m) & (depth <= c.max_depth_m)
            bg = self.background()
            if bg is None:
                return in_band
            if bg.shape != d.shape:
                raise ImageError(f'disparity has shape {d.shape}, the background {bg.shape}')
            known = np.isfinite(bg)
            return np.where(known, in_band & (d > bg + c.margin_px), in_band)


def warp_left_to_right(mask_left, disparity, delta_cx: float = 0.0,
                       close_radius_px: int = 2) -> np.ndarray:
    """Carry a left rectified mask into the right rectified image through the disparity.

    Each masked pixel ``(u, v)`` with disparity ``d`` lands at ``(u - d - delta_cx, v)``;
    a small horizontal closing fills the rounding gaps.

    Parameters
    ----------
    mask_left : ndarray, shape (H, W), bool
    disparity : ndarray, shape (H, W), float32, pixels (message convention, NaN invalid)
    delta_cx : float, pixels
        ``cx_left - cx_right``.
    close_radius_px : int

    Returns
    -------
    ndarray, shape (H, W), bool
    """
    m = _mask(mask_left)
    d = np.asarray(disparity, dtype=np.float32)
    if d.shape != m.shape:
        raise InputError(f'mask {m.shape} and disparity {d.shape} differ in shape')
    vs, us = np.nonzero(m & np.isfinite(d))
    ur = np.rint(us - d[vs, us] - delta_cx).astype(np.int64)
    inside = (ur >= 0) & (ur < m.shape[1])
    out = np.zeros(m.shape, dtype=np.uint8)
    out[vs[inside], ur[inside]] = 1
    if close_radius_px:
        kernel = np.ones((1, 2 * close_radius_px + 1), np.uint8)
        out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, kernel)
    return out.astype(bool)


# -- outlines ------------------------------------------------------------------------------
def outline_pixels(mask, step: int = 1) -> np.ndarray:
    """Pixels on the outer boundary of every component of a mask.

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool
    step : int
        Keep every ``step``-th pixel along each contour.

    Returns
    -------
    ndarray, shape (N, 2), float64
        ``(u, v)`` pixel coordinates (column, row) of foreground pixels on the boundary,
        contour by contour in OpenCV's order.
    """
    if step < 1:
        raise InputError(f'step must be >= 1, got {step}')
    m = _mask(mask).astype(np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    return np.concatenate([c.reshape(-1, 2)[::step] for c in contours]).astype(np.float64)


def outline_rays(mask, camera: CameraModel, step: int = 1, rectified: bool = False) -> Rays:
    """Camera rays of a silhouette's outline pixels, in the stereo frame.

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool
        A silhouette in the camera's raw image (``rectified=False``) or rectified image.
    camera : CameraModel
    step : int
        Subsampling along the contours.
    rectified : bool
        Which image the mask belongs to.

    Returns
    -------
    Rays
        One ray per outline pixel (origins = the camera centre in the stereo frame).
    """
    m = _mask(mask)
    if m.shape != (camera.height, camera.width):
        raise ImageError(f'mask is {m.shape[1]}x{m.shape[0]}, the camera '
                         f'{camera.width}x{camera.height}')
    uv = outline_pixels(m, step)
    if len(uv) == 0:
        return Rays(np.zeros((0, 3)), np.zeros((0, 3)))
    return camera.rays(uv, rectified=rectified)


def iou(a, b) -> float:
    """Intersection over union of two masks (1.0 for two empty masks)."""
    a, b = _mask(a, 'a'), _mask(b, 'b')
    if a.shape != b.shape:
        raise InputError(f'masks differ in shape: {a.shape} vs {b.shape}')
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


#: mono8 silhouette values: the person; the person where only the model's projection says
#: so (a doubtful label, :func:`doubtful_pixels`); not the person.
PERSON, PERSON_DOUBTFUL, NOT_PERSON = 255, 128, 0


def to_mono8(mask, doubtful=None) -> np.ndarray:
    """A boolean mask as a mono8 image: 255 = person, 0 = background.

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool
    doubtful : ndarray, shape (H, W), bool, optional
        Person pixels whose label is doubtful: they become ``PERSON_DOUBTFUL`` (128).
    """
    mask = _mask(mask)
    out = np.where(mask, np.uint8(PERSON), np.uint8(NOT_PERSON))
    if doubtful is not None:
        doubtful = _mask(doubtful, 'doubtful')
        if doubtful.shape != mask.shape:
            raise InputError(f'doubtful pixels have shape {doubtful.shape}, the mask '
                             f'{mask.shape}')
        out[doubtful & mask] = PERSON_DOUBTFUL
    return out


def doubtful_pixels(mask) -> np.ndarray | None:
    """The doubtful person pixels of a mono8 silhouette (``0 < value < 255``), or None.

    A boolean mask has none (None).
    """
    array = np.asarray(mask)
    if array.dtype == bool:
        return None
    return (array > NOT_PERSON) & (array < PERSON)
