"""Silhouettes without an empty scene: disparity at start, then guided by the fitted model.

The colour background of :class:`~bodyfit_ros.vision.silhouette.ColorBackground` must see
the empty scene first; with the person in view from the first frame it learns the person.
:class:`GuidedSilhouettes` needs no empty scene. Per frame it has a *prior* of where the
person is, in each camera's raw image:

1. **the model's projection** at the latest fit (the tracker's model masks, see
   :func:`bodyfit_ros.driver.stages.model_masks`), when one is given; else
2. **the near region** of the disparity (:func:`near_region`): what stands clearly in
   front of the scene's far layer, the floor removed (found once by
   :func:`~bodyfit_ros.vision.floor.fit_floor`), the largest component; the left mask is
   carried to the right image through the disparity.

A per-pixel colour background (:class:`LearnedBackground`) learns only from pixels OUTSIDE
the dilated model projection and the dilated mask just found, so it fills in as the
person moves and never learns the person. Before the first fit it learns outside the
near region by a wider margin (``near_learn_margin_px``); with an empty lead-in the near
region is empty and the whole frame is learned. With the model as the prior, the near
region (dilated by ``near_blocks_learning_px``) is not learned either: a projection that
lags the person would otherwise teach the background the person's uncovered side (with
clothes like the wall, the silhouettes then shrank frame after frame). A given background
image starts it. A floor plane with points clearly below it is not the floor (it was
fitted through the person) and is refused.

The mask is then decided around the prior's outline, in a band of ``band_px``
(scaled with the image width from 320 px): ::

    far outside the band (dist > band)        background, unless the learned background
                                              differs there and it is within reach_px
    in the band, background known             the per-pixel test decides (probably)
    in the band, background unknown           colours and the prior decide (below)
    deep inside (eroded by band)              person, unless the known background matches

where the background is unknown, colour histograms of the person (inside the prior, or
differing from the known background) and of the background (a ring outside the band, and
known background pixels) decide, with the prior's vote (:func:`appearance_log_odds`, log
odds smoothed over ``smooth_px``; optionally also the depth layers' vote,
``depth_layer_log_odds``, :mod:`bodyfit_ros.vision.depth_layers`). Then what differs
from the known background and is connected to the mask within ``reach_px`` joins it (a
limb that moved since the fit). The result is cleaned by
:func:`~bodyfit_ros.vision.silhouette.clean_mask`. (A graph cut, OpenCV's GrabCut, seeded
the same way was tried first: it cut the thin arms off, IoU 0.82 against 0.95 with a known
background on the ``plain`` preset.)

Everything works on the RAW images (the silhouette topics' geometry); the disparity is the
left rectified one of :class:`~bodyfit_ros.vision.stereo.StereoResult` (and of the
``disparity`` message).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from bodyfit_ros.errors import ImageError
from bodyfit_ros.settings import check_settings, setting
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.depth_layers import depth_layer_log_odds
from bodyfit_ros.vision.floor import Plane, fit_floor
from bodyfit_ros.vision.silhouette import CleanupConfig, clean_mask, warp_left_to_right

SIDES = ('left', 'right')

#: Image width the pixel settings refer to; they scale with the actual width.
REFERENCE_WIDTH_PX = 320

#: Where a frame's prior came from (:attr:`GuidedMasks.prior`).
PRIOR_MODEL, PRIOR_DISPARITY, PRIOR_NONE = 'model', 'disparity', 'none'


@dataclass(frozen=True)
class NearRegionConfig:
    """The near region of a disparity map: the person before any fit (each a setting)."""

    far_percentile: float = setting(
        80.0, 'Percentile of the depths of the off-floor points taken as the far layer '
        '(the scene behind the person).', unit='percent', min=1.0, max=100.0)
    depth_margin_m: float = setting(
        0.5, 'A point is near when it lies this much in front of the far layer.',
        unit='metres', min=0.01, max=100.0)
    min_depth_m: float = setting(0.3, 'Nearest depth accepted.', unit='metres', min=0.0,
                                 max=100.0)
    floor_min_height_m: float = setting(
        0.05, 'Points this high above the floor plane (found once) are not floor.',
        unit='metres', min=0.0, max=2.0)
    floor_tries: int = setting(10, 'Disparity maps searched for the floor before giving up.',
                               unit='frames', min=0, max=10000)
    min_area_fraction: float = setting(
        0.01, 'Smallest near region kept, fraction of the image (a person at 2.7 m covers '
        'about 0.06; blobs of matching noise on an empty scene about 0.003).', min=0.0,
        max=0.99)

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class GuidedSilhouetteConfig:
    """Settings of :class:`GuidedSilhouettes` (see the module doc)."""

    near: NearRegionConfig = field(default_factory=NearRegionConfig)
    band_px: float = setting(
        8.0, 'Half width of the band around the prior\'s outline where the outline is '
        'searched, at 320 px image width (scales with the width).', unit='pixels', min=1.0,
        max=200.0)
    reach_px: float = setting(
        64.0, 'Beyond the band, pixels that differ from the learned background are still '
        'the person up to this far from the prior (a limb that moved), at 320 px.',
        unit='pixels', min=0.0, max=500.0)
    reach_close_px: float = setting(
        2.0, 'Closing radius bridging gaps in what differs from the background before it is '
        'followed out to reach_px, at 320 px.', unit='pixels', min=0.0, max=50.0)
    learn_margin_px: float = setting(
        6.0, 'The background learns only pixels farther than this from the prior, the '
        'near region and the mask, at 320 px.', unit='pixels', min=0.0, max=500.0)
    near_learn_margin_px: float = setting(
        10.0, 'Before the first fit (the near region as the prior) the background learns '
        'only pixels farther than this from it, at 320 px.', unit='pixels', min=0.0,
        max=500.0)
    near_blocks_learning_px: float = setting(
        1.0, 'With the model as the prior, pixels of the near region (in front of the '
        'scene in the disparity) dilated by this are not learned either, at 320 px '
        '(-1 = the near region does not block learning).', unit='pixels', min=-1.0,
        max=500.0)
    threshold: float = setting(
        2.5, 'A pixel differs from the learned background when the RMS over channels of '
        '(I - mean) / spread exceeds this.', min=0.1, max=100.0)
    min_spread: float = setting(
        5.0, 'Floor of the per-pixel spread of the learned background.',
        unit='intensity units (0-255)', min=0.1, max=255.0)
    adapt_frames: int = setting(
        30, 'The background averages over about this many frames per pixel (then adapts, '
        'as an exponential average).', unit='frames', min=1, max=10000)
    histogram_bits: int = setting(
        4, 'Bits per channel of the colour histograms of person and background.', min=1,
        max=6)
    colour_log_odds_clip: float = setting(
        3.0, 'Where the background is unknown: the colours\' log odds are clipped to this '
        '(above prior_log_odds: a clearly person-like or wall-like colour overrules the '
        'model prior, where the person moved out of the previous fit\'s projection).',
        min=0.0, max=50.0)
    prior_log_odds: float = setting(
        2.5, 'Where the background is unknown: the model prior\'s vote (log odds for the '
        'person inside it, against outside) added to the colours\' log odds.', min=0.0,
        max=20.0)
    near_prior_log_odds: float = setting(
        1.0, 'The same for the near region (before a fit: SGBM widens it, the colours must '
        'be able to overrule it).', min=0.0, max=20.0)
    near_log_odds: float = setting(
        2.0, 'Where the background is unknown: the near region\'s vote (disparity: in front '
        'of the scene or not), log odds; with the colours it can overrule the model prior '
        'where the person moved out of the previous fit\'s projection.', min=0.0, max=20.0)
    depth_layer_log_odds: float = setting(
        0.0, 'Where the background is unknown: the largest vote of the depth layers '
        '(which of the person\'s and the scene\'s disparity matches the two images better '
        'near the near region, bodyfit_ros.vision.depth_layers), log odds (0 = not used).',
        min=0.0, max=20.0)
    depth_layer_radius_px: float = setting(
        6.0, 'How far from the near region the depth layers are tried, at 320 px.',
        unit='pixels', min=1.0, max=100.0)
    depth_layer_sigma: float = setting(
        8.0, 'Matching cost difference worth one unit of the depth layers\' log odds.',
        unit='intensity units (0-255)', min=0.1, max=255.0)
    smooth_px: float = setting(
        1.0, 'Gaussian smoothing of the log odds, at 320 px (0 = none).', unit='pixels',
        min=0.0, max=20.0)
    max_person_fraction: float = setting(
        0.6, 'A prior or mask covering more of the image is not believed (nothing is '
        'learned from that frame).', min=0.01, max=1.0)

    def __post_init__(self):
        check_settings(self)


def _disk(radius: float) -> np.ndarray:
    r = max(int(round(radius)), 0)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _dilate(mask: np.ndarray, radius: float) -> np.ndarray:
    if radius < 0.5:
        return mask.copy()
    return cv2.dilate(mask.astype(np.uint8), _disk(radius)).astype(bool)


def _erode(mask: np.ndarray, radius: float) -> np.ndarray:
    if radius < 0.5:
        return mask.copy()
    return cv2.erode(mask.astype(np.uint8), _disk(radius)).astype(bool)


class LearnedBackground:
    """A per-pixel colour background learned where the person is not (raw image).

    Per pixel a running mean and variance (Welford's, turning into an exponential average
    after ``adapt_frames``), and how often the pixel was learned; a pixel never learned is
    *unknown*.

    Parameters
    ----------
    shape : tuple of int
        ``(H, W, C)`` of the images.
    config : GuidedSilhouetteConfig
    """

    def __init__(self, shape: tuple, config: GuidedSilhouetteConfig):
        self.shape = tuple(shape)
        self.config = config
        self.mean = np.zeros(self.shape, np.float32)
        self.variance = np.zeros(self.shape, np.float32)
        self.count = np.zeros(self.shape[:2], np.int32)

    @property
    def known(self) -> np.ndarray:
        """Pixels learned at least once, shape (H, W), bool."""
        return self.count > 0

    def start_from(self, image: np.ndarray) -> None:
        """Take an image of the empty scene as the background everywhere."""
        self.mean[...] = image
        self.variance[...] = 0.0
        self.count[...] = 1

    def learn(self, image: np.ndarray, where: np.ndarray) -> None:
        """Add the pixels ``where`` (bool, (H, W)) of an image (H, W, C)."""
        if not where.any():
            return
        count = np.minimum(self.count[where] + 1, self.config.adapt_frames)
        rate = (1.0 / count)[:, None].astype(np.float32)
        value = image[where].astype(np.float32)
        delta = value - self.mean[where]
        mean = self.mean[where] + rate * delta
        self.variance[where] = (1.0 - rate) * (self.variance[where] + rate * delta * delta)
        self.mean[where] = mean
        self.count[where] = count

    def score(self, image: np.ndarray) -> np.ndarray:
        """RMS over channels of ``(I - mean) / spread``, shape (H, W); 0 where unknown."""
        spread = np.maximum(np.sqrt(self.variance), np.float32(self.config.min_spread))
        z = (image.astype(np.float32) - self.mean) / spread
        score = np.sqrt(np.mean(z * z, axis=2))
        score[~self.known] = 0.0
        return score


@dataclass(frozen=True)
class GuidedMasks:
    """What :meth:`GuidedSilhouettes.masks` gives for one stereo pair.

    Attributes
    ----------
    left, right : ndarray, shape (H, W), bool
        The silhouettes in the raw images.
    prior : str
        ``'model'`` (the model masks), ``'disparity'`` (the near region) or ``'none'``.
    notes : tuple of str
        Why a given model mask was not used, what was not learned (one line each).
    left_near, right_near : ndarray, shape (H, W), bool, or None
        The near region in the raw images (None without a disparity).
    known_fraction : float
        Share of the pixels whose background is known (mean over both cameras).
    left_doubtful, right_doubtful : ndarray, shape (H, W), bool, or None
        Person pixels that are the person only because the prior says so: their
        background is unknown and the colours (with the disparity's votes) were too weak
        to decide (the outline there is the prior's, not an observation).
    """

    left: np.ndarray
    right: np.ndarray
    prior: str
    notes: tuple = ()
    left_near: np.ndarray | None = None
    right_near: np.ndarray | None = None
    known_fraction: float = 0.0
    left_doubtful: np.ndarray | None = None
    right_doubtful: np.ndarray | None = None


class GuidedSilhouettes:
    """Both cameras' silhouettes from disparity and the model's projection (see module doc).

    Parameters
    ----------
    stereo : StereoCameraModel
    config : GuidedSilhouetteConfig, optional
    cleanup : CleanupConfig, optional
    backgrounds : (ndarray or None, ndarray or None), optional
        Images of the empty scene per camera (raw, the images' channel order).
    """

    def __init__(self, stereo: StereoCameraModel, config: GuidedSilhouetteConfig | None = None,
                 cleanup: CleanupConfig | None = None, backgrounds=(None, None)):
        self.stereo = stereo
        self.config = config or GuidedSilhouetteConfig()
        self.cleanup = cleanup or CleanupConfig()
        self._given = dict(zip(SIDES, backgrounds, strict=True))
        self._backgrounds: dict[str, LearnedBackground | None] = dict.fromkeys(SIDES)
        self.floor: Plane | None = None
        self._floor_tries = 0

    def reset(self) -> None:
        """Forget the learned backgrounds and the floor (given images stay)."""
        self._backgrounds = dict.fromkeys(SIDES)
        self.floor = None
        self._floor_tries = 0

    def background(self, side: str) -> LearnedBackground | None:
        """The learned background of one camera (None before the first image)."""
        return self._backgrounds[side]

    # -- the frame ---------------------------------------------------------------------
    def masks(self, left_raw, right_raw, disparity=None, model_masks=None) -> GuidedMasks:
        """The silhouettes of one stereo pair.

        Parameters
        ----------
        left_raw, right_raw : ndarray, shape (H, W) or (H, W, 3)
            Raw images.
        disparity : ndarray, shape (H, W), float32, pixels, optional
            Left rectified disparity (NaN invalid).
        model_masks : (ndarray, ndarray), optional
            The model's projection at the latest fit in each raw image (nonzero = body).
            A mask of the wrong size or covering most of the image is ignored (noted).

        Returns
        -------
        GuidedMasks
        """
        images = [self._image(side, im) for side, im in zip(SIDES, (left_raw, right_raw),
                                                             strict=True)]
        notes: list[str] = []
        near = (None, None)
        layers = (None, None)
        if disparity is not None:
            near_rectified, near = self._near_masks(disparity)
            layers = self._depth_layers(images, disparity, near_rectified)
        priors = self._model_priors(model_masks, images, notes)
        kind = PRIOR_MODEL
        if priors is None:
            kind = PRIOR_DISPARITY if near[0] is not None else PRIOR_NONE
            priors = near
        masks, doubtful = [], []
        for side, image, prior, near_mask, layer in zip(SIDES, images, priors, near, layers,
                                                        strict=True):
            mask, unsure = self._camera_mask(side, image, prior, near_mask, notes,
                                             kind == PRIOR_MODEL, layer)
            masks.append(mask)
            doubtful.append(unsure)
        known = float(np.mean([self._backgrounds[s].known.mean() for s in SIDES]))
        return GuidedMasks(masks[0], masks[1], kind, tuple(notes), near[0], near[1], known,
                           doubtful[0], doubtful[1])

    def near_masks(self, disparity) -> tuple[np.ndarray, np.ndarray]:
        """The near region in both raw images (see :func:`near_region`)."""
        return self._near_masks(disparity)[1]

    def _near_masks(self, disparity):
        """The near region, left rectified, and in both raw images."""
        d = np.asarray(disparity, dtype=np.float32)
        width, height = self.stereo.size
        if d.shape != (height, width):
            raise ImageError(f'disparity is {d.shape[1]}x{d.shape[0]}, the cameras '
                             f'{width}x{height}')
        points = self.stereo.points_from_disparity(d)
        c = self.config.near
        if self.floor is None and self._floor_tries < c.floor_tries:
            self._floor_tries += 1
            self.floor = _supporting_plane(fit_floor(points), points)
        cleanup = replace(self.cleanup, min_area_fraction=max(self.cleanup.min_area_fraction,
                                                              c.min_area_fraction))
        left = clean_mask(near_region(points, self.floor, c), cleanup)
        right = clean_mask(warp_left_to_right(left, d, self.stereo.delta_cx), cleanup)
        return left, (self.stereo.left.unrectify(left.astype(np.uint8)).astype(bool),
                      self.stereo.right.unrectify(right.astype(np.uint8)).astype(bool))

    def _depth_layers(self, images, disparity, near_rectified):
        """The depth layers' log odds per raw image (None when not used)."""
        c = self.config
        if c.depth_layer_log_odds <= 0 or not near_rectified.any():
            return None, None
        scale = images[0].shape[1] / REFERENCE_WIDTH_PX
        return depth_layer_log_odds(self.stereo, images[0], images[1], disparity,
                                    near_rectified, c.depth_layer_radius_px * scale,
                                    c.depth_layer_sigma, c.depth_layer_log_odds)

    # -- helpers -----------------------------------------------------------------------
    def _image(self, side: str, image) -> np.ndarray:
        array = np.asarray(image)
        if array.ndim == 2:
            array = array[..., None]
        width, height = self.stereo.size
        if array.ndim != 3 or array.shape[:2] != (height, width):
            raise ImageError(f'{side} image has shape {np.shape(image)}, the cameras '
                             f'{width}x{height}')
        model = self._backgrounds[side]
        if model is not None and model.shape != array.shape:
            model = None                                  # another encoding: start again
        if model is None:
            model = self._backgrounds[side] = LearnedBackground(array.shape, self.config)
            given = self._given[side]
            if given is not None:
                given = np.asarray(given)
                given = given[..., None] if given.ndim == 2 else given
                if given.shape != array.shape:
                    raise ImageError(f'{side} background image has shape {given.shape}, '
                                     f'the images {array.shape}')
                model.start_from(given)
        model.config = self.config
        return array

    def _model_priors(self, model_masks, images, notes: list):
        if model_masks is None:
            return None
        priors = []
        for side, mask, image in zip(SIDES, model_masks, images, strict=True):
            if mask is None:
                return None
            mask = np.asarray(mask)
            if mask.shape != image.shape[:2]:
                notes.append(f'{side} model mask ignored: size {_size(mask)} differs from '
                             f'the image size {image.shape[1]}x{image.shape[0]}')
                return None
            mask = mask > 0
            if mask.mean() > self.config.max_person_fraction:
                notes.append(f'{side} model mask ignored: it covers {mask.mean():.0%} of the '
                             'image')
                return None
            priors.append(mask)
        if not any(p.any() for p in priors):
            notes.append('model masks are empty; using the disparity')
            return None
        return priors

    def _camera_mask(self, side: str, image: np.ndarray, prior, near, notes: list,
                     model_prior: bool = False, layers=None):
        """One camera's silhouette and its doubtful person pixels; learns the background."""
        c = self.config
        scale = image.shape[1] / REFERENCE_WIDTH_PX
        background = self._backgrounds[side]
        doubtful = np.zeros(image.shape[:2], bool)
        if prior is None:
            mask = np.zeros(image.shape[:2], bool)
            if background.known.all():        # a given background image: the plain test
                mask = clean_mask(background.score(image) > c.threshold, self.cleanup)
        elif not prior.any():
            mask = np.zeros(image.shape[:2], bool)
        else:
            vote = c.prior_log_odds if model_prior else c.near_prior_log_odds
            mask, doubtful = self._refine(image, prior, near, background, scale, vote, layers)
        if prior is None and near is None:
            return mask, doubtful             # nothing tells where the person is
        # learn what is surely background: far from the prior and the mask, and not in
        # front of the scene in the disparity (a prior or mask shifted off the person
        # would otherwise teach the background the person's uncovered side)
        occupied = mask.copy()
        if prior is not None:
            occupied |= prior
        if not model_prior and near is not None:
            occupied |= near
        if occupied.mean() > c.max_person_fraction:
            notes.append(f'{side}: {occupied.mean():.0%} of the image looks like the person; '
                         'background not learned on this frame')
            return mask, doubtful
        # the near region alone is less sure of what is NOT the person: a wider margin
        margin = c.learn_margin_px if model_prior else c.near_learn_margin_px
        learn = ~_dilate(occupied, margin * scale)
        if model_prior and near is not None and c.near_blocks_learning_px >= 0:
            learn &= ~_dilate(near, c.near_blocks_learning_px * scale)
        background.learn(image, learn)
        return mask, doubtful

    def _refine(self, image: np.ndarray, prior: np.ndarray, near, background: LearnedBackground,
                scale: float, vote: float, layers=None) -> np.ndarray:
        c = self.config
        band = c.band_px * scale
        outer = _dilate(prior, band)
        inner = _erode(prior, band)
        known = background.known
        differs = known & (background.score(image) > c.threshold)
        same = known & ~differs
        # unknown background: the colours of person and background near the outline decide
        ring = _dilate(outer, 2.0 * band) & ~outer
        person_samples = (_erode(prior, 0.5 * band) & ~same) | (outer & differs)
        background_samples = ring | (outer & same)
        # the evidence: colours, and the disparity's votes
        evidence = np.clip(appearance_log_odds(image, person_samples, background_samples,
                                               c.histogram_bits),
                           -c.colour_log_odds_clip, c.colour_log_odds_clip)
        if near is not None and c.near_log_odds > 0:
            evidence += np.where(near, c.near_log_odds, -c.near_log_odds).astype(np.float32)
        if layers is not None:
            evidence += layers
        log_odds = evidence + np.where(prior, vote, -vote).astype(np.float32)
        if c.smooth_px > 0:
            log_odds = cv2.GaussianBlur(log_odds, (0, 0), c.smooth_px * scale)
            evidence = cv2.GaussianBlur(evidence, (0, 0), c.smooth_px * scale)
        by_colour = log_odds > 0
        # where the background is unknown and the evidence is weaker than the prior's vote,
        # the prior alone decided
        undecided = ~known & (np.abs(evidence) < vote)
        mask = outer & np.where(known, differs, by_colour)
        mask |= inner & ~same
        mask = clean_mask(mask, self.cleanup)
        # what differs from the known background and hangs on the mask: a limb that moved
        reach = c.reach_px * scale
        if reach > band and mask.any():
            near_mask = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2,
                                              cv2.DIST_MASK_5) <= reach
            if c.reach_close_px > 0:     # bridge the gaps where a limb matches the wall
                differs = cv2.morphologyEx(differs.astype(np.uint8), cv2.MORPH_CLOSE,
                                           _disk(c.reach_close_px * scale)).astype(bool)
            # unknown pixels of the band bridge to it (the limb left them, uncertain)
            bridges = ~known & outer
            moved = ((differs | bridges) & near_mask) | mask
            count, labels = cv2.connectedComponents(moved.astype(np.uint8), connectivity=8)
            keep = np.zeros(count, bool)
            keep[np.unique(labels[mask])] = True
            keep[0] = False
            # (connected to the mask through the bridges, so no single component)
            mask = clean_mask(mask | (keep[labels] & differs),
                              replace(self.cleanup, max_components=0))
        return mask, mask & undecided


def appearance_log_odds(image: np.ndarray, person: np.ndarray, background: np.ndarray,
                        bits: int = 4) -> np.ndarray:
    """Per pixel ``log p(colour | person) - log p(colour | background)``.

    The two colour distributions are histograms (``bits`` per channel, one count added to
    every bin) of the image's pixels in ``person`` and in ``background``.

    Parameters
    ----------
    image : ndarray, shape (H, W, C), uint8
    person, background : ndarray, shape (H, W), bool
        The sample pixels of each.
    bits : int

    Returns
    -------
    ndarray, shape (H, W), float32 (0 where either has no samples)
    """
    if not person.any() or not background.any():
        return np.zeros(image.shape[:2], np.float32)
    quantized = (image.astype(np.int32) >> (8 - bits))
    index = quantized[..., 0]
    for channel in range(1, image.shape[2]):
        index = (index << bits) | quantized[..., channel]
    bins = 1 << (bits * image.shape[2])
    fg = np.bincount(index[person], minlength=bins).astype(np.float64) + 1.0
    bg = np.bincount(index[background], minlength=bins).astype(np.float64) + 1.0
    table = (np.log(fg / fg.sum()) - np.log(bg / bg.sum())).astype(np.float32)
    return table[index]


def near_region(points: np.ndarray, floor: Plane | None,
                config: NearRegionConfig | None = None) -> np.ndarray:
    """What stands clearly in front of the scene's far layer (left rectified image).

    ``near(p) = Z(p) < Z_far - margin`` and ``Z(p) > Z_min`` for points more than
    ``floor_min_height_m`` above the floor (all points without a floor), where ``Z_far``
    is the ``far_percentile``-th percentile of those points' depths.

    Parameters
    ----------
    points : ndarray, shape (H, W, 3), metres
        The organized stereo points (NaN invalid).
    floor : Plane or None
    config : NearRegionConfig, optional

    Returns
    -------
    ndarray, shape (H, W), bool
        Raw (uncleaned) near pixels.
    """
    c = config or NearRegionConfig()
    z = points[..., 2]
    valid = np.isfinite(z)
    if floor is not None:
        with np.errstate(invalid='ignore'):
            height = (points.reshape(-1, 3) @ floor.normal - floor.offset).reshape(z.shape)
        valid &= height > c.floor_min_height_m
    if not valid.any():
        return np.zeros(z.shape, bool)
    far = float(np.percentile(z[valid], c.far_percentile))
    with np.errstate(invalid='ignore'):
        return valid & (z < far - c.depth_margin_m) & (z > c.min_depth_m)


#: A floor has (almost) nothing below it: largest share of the points more than
#: :data:`BELOW_FLOOR_M` under a candidate plane.
MAX_BELOW_FLOOR_FRACTION = 0.05
BELOW_FLOOR_M = 0.1


def _supporting_plane(plane: Plane | None, points: np.ndarray) -> Plane | None:
    """The plane if it can be the floor: almost no point lies clearly below it."""
    if plane is None:
        return None
    cloud = points.reshape(-1, 3)
    cloud = cloud[np.isfinite(cloud[:, 2])]
    below = np.count_nonzero(cloud @ plane.normal - plane.offset < -BELOW_FLOOR_M)
    return plane if below <= MAX_BELOW_FLOOR_FRACTION * max(len(cloud), 1) else None


def _size(mask: np.ndarray) -> str:
    if mask.ndim < 2:
        return f'{mask.shape}'
    return f'{mask.shape[1]}x{mask.shape[0]}'
