"""The per-camera stages before tracking: stereo points and silhouettes.

``stereo_node`` runs :class:`StereoStage`, ``silhouette_node`` one
:class:`CameraSilhouette` per camera (colour methods) or one
:class:`GuidedSilhouetteStage` (``method:=guided``: disparity and the tracker's model
masks), and the one-process driver
(:class:`bodyfit_ros.driver.stereo_driver.StereoFrameDriver`) runs exactly the same
objects, so a cloud and a mask mean the same live and offline. The cloud crosses from the
stereo stage to the tracking stage as ``points2`` carries it: float32 points, valid ones
only (:func:`cloud_as_published`), laid back on the pixel grid by :func:`organize_cloud`
(the one-process driver hands over that grid directly: the same array).
"""

from dataclasses import dataclass, replace

import cv2
import numpy as np

from bodyfit_ros.compiled import kernel
from bodyfit_ros.driver.config import SilhouetteStageConfig, StereoStageConfig
from bodyfit_ros.errors import ImageError
from bodyfit_ros.fit.inside import model_silhouette
from bodyfit_ros.fit.kernel_types import F8, I8, IN_F2, OUT_F2, VOID
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.guided_silhouette import GuidedMasks, GuidedSilhouettes
from bodyfit_ros.vision.silhouette import ColorBackground, clean_mask, median_background
from bodyfit_ros.vision.stereo import StereoProcessor, StereoResult, matching_crop, to_gray
from bodyfit_ros.vision.subpixel import refine_disparity

#: Projections of a point this close to the camera plane are not laid on the grid, metres.
MIN_GRID_DEPTH_M = 1e-9

#: The ``prior`` of :class:`AutoSilhouetteStage`'s masks settled on the colour background.
PRIOR_BACKGROUND = 'background'


class StereoStage:
    """Rectify, match and (optionally) refine to sub-pixel; points in the left rectified frame.

    With ``config.region.enabled`` a pair is matched only around the body's latest
    projection (:meth:`set_model_mask`: tracker_node's ``left/model_mask`` live, the
    previous fit's offline), see :meth:`region_for`.

    Parameters
    ----------
    config : StereoStageConfig
    """

    def __init__(self, config: StereoStageConfig = StereoStageConfig()):
        self.config = config
        self.processor = StereoProcessor(config.matcher)
        self._model_mask = None            # (stamp_ns, raw left mask)
        self._model_box = None             # (stamp_ns, box in left rectified pixels)
        self._pairs_since_full = 0

    def set_model_mask(self, stamp_ns: int, left_mask: np.ndarray) -> None:
        """The body's projection into the RAW left image at the fit of frame ``stamp_ns``.

        The latest one (by arrival) is kept; a node may call this from another thread
        than :meth:`process` (the pair is replaced as a whole).
        """
        self._model_mask = (int(stamp_ns), np.asarray(left_mask))

    def clear_model_mask(self) -> None:
        """Forget the model mask (the next pairs are matched whole)."""
        self._model_mask = None

    def region_for(self, stereo: StereoCameraModel, stamp_ns: int | None):
        """The left rectified pixels to match in the pair ``stamp_ns``, or None (all).

        The bounding box of the latest model mask, rectified, grown by ``margin_px``
        (scaled by the image width / 640), when the region is enabled and the mask is
        at most ``max_age_s`` older than the pair and not empty; None on every
        ``full_frame_every``-th pair that would have had a region. Counts the pair.
        """
        c = self.config.region
        latest = self._model_mask
        if not c.enabled or stamp_ns is None or latest is None:
            return None
        mask_stamp, mask = latest
        age_s = (int(stamp_ns) - mask_stamp) * 1e-9
        if not 0.0 <= age_s <= c.max_age_s:
            return None
        if c.full_frame_every and self._pairs_since_full + 1 >= c.full_frame_every:
            self._pairs_since_full = 0
            return None
        box = self._box_of(stereo, mask_stamp, mask)
        if box is None:
            return None
        self._pairs_since_full += 1
        return box

    def _box_of(self, stereo: StereoCameraModel, mask_stamp: int, mask: np.ndarray):
        """The grown bounding box of a raw left mask in the rectified image (cached)."""
        cached = self._model_box
        if cached is not None and cached[0] == mask_stamp and cached[1] is mask:
            return cached[2]
        camera = stereo.left
        box = None
        if mask.shape[:2] == (camera.height, camera.width):
            rectified = camera.rectify(mask.astype(np.uint8), cv2.INTER_NEAREST)
            rows, cols = np.nonzero(rectified)
            if len(rows):
                margin = int(round(self.config.region.margin_px * camera.width / 640.0))
                box = (max(int(cols.min()) - margin, 0), max(int(rows.min()) - margin, 0),
                       min(int(cols.max()) + 1 + margin, camera.width),
                       min(int(rows.max()) + 1 + margin, camera.height))
        self._model_box = (mask_stamp, mask, box)
        return box

    def process(self, stereo: StereoCameraModel, left: np.ndarray, right: np.ndarray,
                rectified: bool = False, color_order: str = 'rgb',
                stamp_ns: int | None = None) -> StereoResult:
        """Disparity and points of one pair (see :meth:`StereoProcessor.process`).

        ``stamp_ns`` (the pair's stamp) lets the region option match only around the
        person (:meth:`region_for`); without it the whole pair is matched.
        """
        region = self.region_for(stereo, stamp_ns)
        result = self.processor.process(stereo, left, right, rectified=rectified,
                                        color_order=color_order, region=region)
        if not self.config.refine_subpixel:
            return result
        offset = np.float32(stereo.delta_cx)
        matcher_disparity = result.disparity + offset
        left_gray = to_gray(result.left_rect, color_order)
        right_gray = to_gray(result.right_rect, color_order)
        if region is None:
            refined = refine_disparity(left_gray, right_gray, matcher_disparity,
                                       self.config.subpixel) - offset
        else:
            # The registration of the matched crop only (the same columns of both images:
            # a right pixel it samples lies at most the largest disparity to the left).
            width, height = stereo.size
            rows, cols, _ = matching_crop(self.config.matcher, width, height, region)
            refined = np.full_like(matcher_disparity, np.nan)
            refined[rows, cols] = refine_disparity(
                left_gray[rows, cols], right_gray[rows, cols], matcher_disparity[rows, cols],
                self.config.subpixel) - offset
        points = stereo.points_from_disparity(refined)
        return replace(result, disparity=refined, points=points,
                       valid=np.isfinite(points[..., 2]))


def cloud_as_published(result: StereoResult, organized: bool = False) -> np.ndarray:
    """The points ``points2`` carries: float32, valid points only (or the NaN grid).

    Parameters
    ----------
    result : StereoResult
    organized : bool
        The whole (H, W, 3) grid, NaN where invalid, instead of the valid points.

    Returns
    -------
    ndarray, shape (N, 3) or (H, W, 3), float32, metres, left rectified optical frame
    """
    if organized:
        grid = result.points.astype(np.float32)
        grid[~result.valid] = np.nan
        return grid
    return result.points[result.valid].astype(np.float32)


def organize_cloud(points: np.ndarray, stereo: StereoCameraModel) -> np.ndarray:
    """A stereo cloud laid out on the left rectified image grid.

    A point of the stereo frame projects through the left ``P`` onto the pixel it was
    triangulated from, so an unorganized cloud's grid is rebuilt exactly (points off the
    image are dropped; of two points on one pixel the later wins). An organized cloud of
    the camera's size is returned as it is (as float64).

    Parameters
    ----------
    points : ndarray, shape (N, 3) or (H, W, 3), metres, left rectified optical frame
        NaN = invalid.
    stereo : StereoCameraModel

    Returns
    -------
    ndarray, shape (H, W, 3), float64, NaN where no point
    """
    width, height = stereo.size
    points = np.asarray(points)
    if points.ndim == 3 and points.shape[:2] == (height, width):
        return points.astype(float)
    grid = np.full((height, width, 3), np.nan, dtype=float)
    pts = np.ascontiguousarray(points.astype(float).reshape(-1, 3))
    P = np.ascontiguousarray(stereo.left.calibration.P, dtype=np.float64)
    _grid_kernel(pts, P, MIN_GRID_DEPTH_M, grid.reshape(-1, 3), int(width))
    return grid


@kernel(VOID(IN_F2, IN_F2, F8, OUT_F2, I8))
def _grid_kernel(points, P, min_depth, grid, width):  # pragma: no cover  (compiled)
    """Lay finite points in front of the camera on the pixel ``[u v 1] ~ P [x 1]`` rounds to.

    ``grid`` is the (H·W, 3) view of the image grid; of two points on one pixel the later
    wins; points off the image are dropped.
    """
    columns = width
    rows = grid.shape[0] // columns
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if not np.isfinite(x + y + z):
            continue
        w = P[2, 0] * x + P[2, 1] * y + P[2, 2] * z + P[2, 3]
        if not w > min_depth:
            continue
        u = np.rint((P[0, 0] * x + P[0, 1] * y + P[0, 2] * z + P[0, 3]) / w)
        v = np.rint((P[1, 0] * x + P[1, 1] * y + P[1, 2] * z + P[1, 3]) / w)
        if u >= 0 and u < columns and v >= 0 and v < rows:
            k = int(v) * columns + int(u)
            grid[k, 0] = x
            grid[k, 1] = y
            grid[k, 2] = z


def read_background_image(path: str) -> np.ndarray:
    """An empty-scene image file as the images' arrays are: RGB (or grey), uint8/uint16.

    Raises
    ------
    ImageError
        The file cannot be read as an image.
    """
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageError(f'cannot read background image {str(path)!r}')
    if image.ndim == 3 and image.shape[2] == 4:
        image = image[..., :3]
    if image.ndim == 3:  # cv2 reads BGR; image_to_numpy gives RGB for every colour encoding
        image = np.ascontiguousarray(image[..., ::-1])
    return image


class CameraSilhouette:
    """The person's silhouette in one camera's raw images (255 = person when published).

    ``'background'``: a colour model of the empty scene, learned from the first
    ``background.learn_frames`` images (nobody may be in view then) or from a given
    background image; ``'median'``: a running temporal median of every ``median.every_n``-th
    image. The raw mask is cleaned by :func:`bodyfit_ros.vision.silhouette.clean_mask`.

    Parameters
    ----------
    config : SilhouetteStageConfig
    background : ndarray, shape (H, W) or (H, W, 3), optional
        An image of the empty scene in the images' channel order (replaces learning).
    """

    def __init__(self, config: SilhouetteStageConfig = SilhouetteStageConfig(),
                 background: np.ndarray | None = None):
        self.config = config
        self._given = None if background is None else np.asarray(background)
        self._model: ColorBackground | None = None
        self._window: list[np.ndarray] = []
        self._seen = 0
        self._learning_ended = False
        self.reset()

    def reset(self) -> None:
        """Forget what was learned (the given background image stays)."""
        self._model = None
        if self._given is not None:
            self._model = ColorBackground(self.config.color)
            self._model.learn(self._given)
        self._window = []
        self._seen = 0
        self._learning_ended = False

    def end_learning(self) -> bool:
        """Stop learning the background with the frames seen so far (at least one).

        For a frame known to show the person before ``background.learn_frames`` were
        learned (the clicked pair). Returns whether the model can give masks now.
        """
        if self._model is not None and self._model.ready:
            self._learning_ended = True
        return self._model is not None and self._model.ready

    @property
    def learning(self) -> bool:
        """Whether the next image is learned as the empty scene (``background`` only)."""
        if self.config.method == 'median' or self._given is not None or self._learning_ended:
            return False
        learned = 0 if self._model is None else self._model.frames_learned
        return learned < self.config.background.learn_frames

    @property
    def image_shape(self) -> tuple | None:
        """Shape of the images learned so far (None: nothing learned yet)."""
        if self._model is not None and self._model.ready:
            return self._model.mean.shape[:2]
        return self._window[0].shape[:2] if self._window else None

    def mask(self, image: np.ndarray) -> np.ndarray | None:
        """The silhouette of one raw image, or None while the background is learned.

        An image of another size than the learned background restarts the learning
        (a given background image of another size is an error).

        Parameters
        ----------
        image : ndarray, shape (H, W) or (H, W, 3)

        Returns
        -------
        ndarray, shape (H, W), bool, or None
        """
        image = np.asarray(image)
        c = self.config
        if self._model is not None and self._model.ready \
                and self._model.mean.shape[:2] != image.shape[:2]:
            if self._given is not None:
                raise ImageError(f'image is {image.shape[1]}x{image.shape[0]}, the '
                                 f'background image {self._given.shape[1]}x'
                                 f'{self._given.shape[0]}')
            self.reset()
        if self._window and self._window[0].shape != image.shape:
            self.reset()
        self._seen += 1
        if c.method == 'median':
            if (self._seen - 1) % c.median.every_n == 0:
                self._window = (self._window + [image.copy()])[-c.median.window:]
            if len(self._window) < 3:
                return None
            model = ColorBackground.from_image(median_background(self._window), c.color)
        else:
            if self._model is None:
                self._model = ColorBackground(c.color)
            if self._given is None and not self._learning_ended \
                    and self._model.frames_learned < c.background.learn_frames:
                self._model.learn(image)
                return None
            model = self._model
            model.config = c.color
        return clean_mask(model.foreground(image), c.cleanup)


def model_masks(body, pose: np.ndarray, shape: np.ndarray,
                stereo: StereoCameraModel) -> tuple[np.ndarray, np.ndarray]:
    """The body's projection into both RAW images (what ``*/model_mask`` carries).

    Parameters
    ----------
    body : BodyModel
    pose : ndarray, shape (n_dof,)
    shape : ndarray, shape (n_shape,)
    stereo : StereoCameraModel
        The pose's frame is its stereo frame (left rectified optical).

    Returns
    -------
    left, right : ndarray, shape (H, W), bool
    """
    out = []
    for camera in (stereo.left, stereo.right):
        rectified = model_silhouette(body, pose, shape, camera.calibration.P,
                                     (camera.height, camera.width))
        out.append(camera.unrectify(rectified.astype(np.uint8)).astype(bool))
    return out[0], out[1]


@dataclass(frozen=True)
class ModelMaskUse:
    """Whether a frame's silhouettes used the model masks, and why (not).

    Attributes
    ----------
    used : bool
    stamp_ns : int or None
        Stamp of the model masks used (or of the latest ones, when not used).
    message : str
        One line for the diagnostics (``'model mask of 0.067 s before'``, ``'no model mask
        yet: from the disparity'``, ...).
    """

    used: bool
    stamp_ns: int | None
    message: str


class GuidedSilhouetteStage:
    """The ``guided`` silhouettes of a stereo pair with the latest model masks.

    :meth:`set_model_masks` hands over the body's projection at a fit (from the tracker:
    ``*/model_mask`` live, the previous frame's estimate offline); :meth:`masks` uses the
    latest one that is older than the images by at most ``model_mask_max_age_s`` (a model
    mask of the same or a later stamp is not used), else works without it.

    Parameters
    ----------
    stereo : StereoCameraModel
    config : SilhouetteStageConfig
    backgrounds : (ndarray or None, ndarray or None), optional
        Empty-scene images (raw) per camera.
    """

    def __init__(self, stereo: StereoCameraModel,
                 config: SilhouetteStageConfig = SilhouetteStageConfig(),
                 backgrounds=(None, None)):
        self.config = config
        self.silhouettes = GuidedSilhouettes(stereo, config.guided, config.cleanup, backgrounds)
        self._model: tuple | None = None   # (stamp_ns, left, right)

    @property
    def stereo(self) -> StereoCameraModel:
        """The stereo pair."""
        return self.silhouettes.stereo

    def reconfigure(self, config: SilhouetteStageConfig) -> None:
        """Use new settings from the next pair on (what was learned is kept)."""
        self.config = config
        self.silhouettes.config = config.guided
        self.silhouettes.cleanup = config.cleanup

    def set_model_masks(self, stamp_ns: int, left: np.ndarray, right: np.ndarray) -> None:
        """The body's projection at the fit of the frame ``stamp_ns`` (raw images)."""
        self._model = (int(stamp_ns), np.asarray(left), np.asarray(right))

    def clear_model_masks(self) -> None:
        """Forget the model masks (the track was lost)."""
        self._model = None

    def model_mask_use(self, stamp_ns: int) -> ModelMaskUse:
        """Whether the pair ``stamp_ns`` would use the latest model masks."""
        if self._model is None:
            return ModelMaskUse(False, None, 'no model mask yet: silhouettes from the '
                                'disparity')
        model_stamp = self._model[0]
        age_s = (int(stamp_ns) - model_stamp) / 1e9
        if age_s <= 0:
            return ModelMaskUse(False, model_stamp, f'model mask is {-age_s:.3f} s newer than '
                                'the images: not used, silhouettes from the disparity')
        if age_s > self.config.model_mask_max_age_s:
            return ModelMaskUse(False, model_stamp, f'model mask is {age_s:.3f} s old (> '
                                f'{self.config.model_mask_max_age_s:g} s): silhouettes from '
                                'the disparity')
        return ModelMaskUse(True, model_stamp, f'model mask of {age_s:.3f} s before')

    def masks(self, left_raw: np.ndarray, right_raw: np.ndarray, disparity: np.ndarray,
              stamp_ns: int) -> tuple[GuidedMasks, ModelMaskUse]:
        """The silhouettes of one raw pair (see :meth:`GuidedSilhouettes.masks`).

        Parameters
        ----------
        left_raw, right_raw : ndarray, shape (H, W) or (H, W, 3)
        disparity : ndarray, shape (H, W), float32, pixels, or None
            The pair's left rectified disparity.
        stamp_ns : int

        Returns
        -------
        GuidedMasks, ModelMaskUse
        """
        use = self.model_mask_use(stamp_ns)
        model = self._model[1:] if use.used else None
        result = self.silhouettes.masks(left_raw, right_raw, disparity, model)
        if use.used and result.prior != 'model':
            use = replace(use, used=False, message=f'{use.message}, not usable: '
                          + '; '.join(result.notes))
        return result, use


#: What :class:`AutoSilhouetteStage` resolved to (its ``method``; None while undecided).
AUTO_BACKGROUND, AUTO_GUIDED = 'background', 'guided'


class AutoSilhouetteStage:
    """``method:=auto``: the empty scene's colour background when there is one, else guided.

    Most recordings start with the person already in view, and a background learned from
    those frames learns the person (issue 13). This stage looks at every pair while the
    background is being learned: a pair whose disparity has a near region (something
    person-sized clearly in front of the scene, :func:`~bodyfit_ros.vision.
    guided_silhouette.near_region`, cleaned of blobs under ``guided.near.
    min_area_fraction``), or a pair known to show the person (the clicked one) before
    ``background.learn_frames`` pairs were learned ends the lead-in: on the first pair it
    settles the stage on the ``guided`` method (:class:`GuidedSilhouetteStage`), after at
    least one empty pair on the colour background learned from those (a short lead-in, or
    one whose first pairs were lost on the way, still beats no empty scene: 42 against
    62 mm on the demo bag's motions). ``background.learn_frames`` empty pairs settle it on
    the colour background (:class:`CameraSilhouette`, as ``method:=background``). Given
    background images settle it on ``background`` at once. Once settled, the choice holds
    for the stage's life (silhouette_node builds a new one after a time jump or a new
    calibration).

    Parameters
    ----------
    stereo : StereoCameraModel
    config : SilhouetteStageConfig
    backgrounds : (ndarray or None, ndarray or None), optional
        Empty-scene images (raw) per camera.
    """

    def __init__(self, stereo: StereoCameraModel,
                 config: SilhouetteStageConfig = SilhouetteStageConfig(),
                 backgrounds=(None, None)):
        self.config = config
        self.guided = GuidedSilhouetteStage(stereo, config, backgrounds)
        self.colour = {side: CameraSilhouette(config, image)
                       for side, image in zip(('left', 'right'), backgrounds, strict=True)}
        self.method: str | None = None
        self.reason = 'undecided: learning the background'
        self._empty_pairs = 0
        if all(image is not None for image in backgrounds):
            self._settle(AUTO_BACKGROUND, 'background images given')

    @property
    def stereo(self) -> StereoCameraModel:
        """The stereo pair."""
        return self.guided.stereo

    def reconfigure(self, config: SilhouetteStageConfig) -> None:
        """Use new settings from the next pair on (what was learned is kept)."""
        self.config = config
        self.guided.reconfigure(config)
        for extractor in self.colour.values():
            extractor.config = config

    def set_model_masks(self, stamp_ns: int, left: np.ndarray, right: np.ndarray) -> None:
        """The body's projection at a fit (used once settled on ``guided``)."""
        self.guided.set_model_masks(stamp_ns, left, right)

    def clear_model_masks(self) -> None:
        """Forget the model masks (the track was lost)."""
        self.guided.clear_model_masks()

    def _settle(self, method: str, reason: str) -> None:
        self.method, self.reason = method, reason

    def masks(self, left_raw: np.ndarray, right_raw: np.ndarray, disparity: np.ndarray,
              stamp_ns: int, person_in_view: bool = False):
        """The silhouettes of one raw pair, or None while the background is learned.

        Parameters
        ----------
        left_raw, right_raw : ndarray, shape (H, W) or (H, W, 3)
        disparity : ndarray, shape (H, W), float32, pixels
            The pair's left rectified disparity.
        stamp_ns : int
        person_in_view : bool
            The pair is known to show the person (the clicked pair or a later one).

        Returns
        -------
        (GuidedMasks, ModelMaskUse) or None
            None while the empty scene is learned (the colour background's lead-in).
            Settled on ``background``, the masks' ``prior`` is ``'background'``.
        """
        if self.method is None:
            # the guided stage learns every undecided pair (outside its near region), so
            # that it knows the empty pairs seen so far if it is chosen
            masks, use = self.guided.masks(left_raw, right_raw, disparity, stamp_ns)
            seen = masks.left_near is not None and masks.left_near.any()
            if person_in_view or seen:
                which = 'the clicked one' if person_in_view else 'the person came into view'
                if self._empty_pairs == 0 or not all(
                        extractor.end_learning() for extractor in self.colour.values()):
                    self._settle(AUTO_GUIDED, f'person in view after {self._empty_pairs} '
                                 'empty pair(s): guided silhouettes')
                    return masks, use
                # a shorter lead-in than learn_frames (or pairs lost on the way) still
                # beats no empty scene at all
                self._settle(AUTO_BACKGROUND, f'background learned from {self._empty_pairs} '
                             f'empty pair(s) before {which}')
            else:
                self._empty_pairs += 1
        if self.method == AUTO_GUIDED:
            return self.guided.masks(left_raw, right_raw, disparity, stamp_ns)
        left = self.colour['left'].mask(left_raw)
        right = self.colour['right'].mask(right_raw)
        if self.method is None and not any(e.learning for e in self.colour.values()):
            self._settle(AUTO_BACKGROUND, f'background learned from {self._empty_pairs} '
                         'empty pair(s)')
        if left is None or right is None:
            return None
        use = ModelMaskUse(False, None, 'background of the empty scene: no model mask needed')
        return GuidedMasks(left, right, PRIOR_BACKGROUND, known_fraction=1.0), use
