"""Strategy (b) of the silhouettes: the person from disparity, with floor and edge handling.

The bare disparity test (:class:`~bodyfit_ros.vision.silhouette.DisparityForeground`,
foreground = nearer than the learned background by a margin) finds the person but its
outline is poor: semi-global matching widens it by the matching window and fills the
left-occluded band beside the person and the gaps under the arms with the person's
disparity, and the feet and shins stand in front of floor points only a few centimetres
behind them, so they fall below any useful margin. :class:`DisparitySilhouette` fixes both
with what the same empty frames that give the background disparity also give:

1. **Floor.** The floor plane (:func:`~bodyfit_ros.vision.floor.fit_floor`) of the points
   of the background disparity. Where the background is floor (``|height| <
   floor_tolerance_m``), a pixel is the person when its point stands more than
   ``floor_min_height_m`` above the plane (and its disparity exceeds the floor's by
   ``floor_margin_px``) instead of the margin test: ::

       fg(p) = h(X(p)) > h_min  and  d(p) > d_bg(p) + m_floor     (background = floor)
       fg(p) = d(p) > d_bg(p) + m                                  (elsewhere)

   where ``X(p)`` is the pixel's 3-D point (``Z = f B / d``) and ``h`` its height above
   the floor. The result, cleaned (:func:`~bodyfit_ros.vision.silhouette.clean_mask`), is
   the *coarse* mask: the right depth decision, a blurred outline.
2. **Edges** (``refine_edges``, when the raw images are given). The empty frames' RAW
   images give a per-pixel appearance of the empty scene per camera
   (:class:`~bodyfit_ros.vision.silhouette.ColorBackground`; its score ``s(p)`` = RMS over
   channels of ``(I - mean) / spread``). The coarse masks are resampled onto the raw images
   and only within ``search_radius_px`` of them does the appearance locate the outline;
   changed regions connected to that band are followed up to ``reach_px`` (a hand the
   matcher lost): ::

       fg'(p) = s(p) > t  and  (dist(p) <= r  or  p connected, through changed pixels
                                 with dist <= R, to such a pixel)

   with ``dist`` the distance to the coarse mask, ``r`` = ``search_radius_px``, ``R`` =
   ``reach_px``.
   The depth decides *where* the person may be, the appearance *where exactly* the edge
   is: colour changes away from anything standing in front of the background (shadows on
   the wall, a light switched on, an object moved at background depth) never become the
   person. Working on the raw images avoids resampling the images and the masks twice.
   The price: the outline is only as good as the appearance test, and it needs the empty
   scene's images. Inside the coarse mask the appearance still decides (SGBM's fattening
   reaches deeper than the search band, e.g. the gap between the legs), so a person
   pixel exactly the background's colour is lost here as in the colour model.
   The right camera's coarse mask is the left one carried through the disparity
   (:func:`~bodyfit_ros.vision.silhouette.warp_left_to_right`); its edges are refined on
   the right raw image the same way. Without images (or without learned ones) the masks
   are the coarse ones.

:meth:`DisparitySilhouette.coarse` works in the left RECTIFIED image (the disparity's);
:meth:`DisparitySilhouette.masks` returns both masks in the RAW images, the geometry of the
silhouette topics (``CameraModel.unrectify`` resamples).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from bodyfit_ros.errors import ImageError
from bodyfit_ros.settings import check_settings, setting
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.floor import Plane, fit_floor
from bodyfit_ros.vision.silhouette import (
    CleanupConfig,
    ColorBackground,
    ColorBackgroundConfig,
    DisparityForeground,
    DisparityForegroundConfig,
    clean_mask,
    warp_left_to_right,
)

SIDES = ('left', 'right')


@dataclass(frozen=True)
class DisparitySilhouetteConfig:
    """Settings of :class:`DisparitySilhouette` (see the module doc for the equations).

    Each field is a :func:`~bodyfit_ros.settings.setting`, except ``disparity``, a nested
    :class:`DisparityForegroundConfig` (the margin test, ``margin_px`` = ``m``, and the
    depth band).
    """

    disparity: DisparityForegroundConfig = field(default_factory=DisparityForegroundConfig)
    floor: bool = setting(True, 'Find the floor in the empty scene; pixels whose background '
                          'is floor are the person when they stand above it.')
    floor_min_height_m: float = setting(
        0.03, 'h_min: height above the floor from which a point is not floor.',
        unit='metres', min=0.0, max=1.0)
    floor_margin_px: float = setting(
        0.3, "m_floor: the disparity margin over the floor's disparity (small: the height "
        'test does the work).', unit='pixels', min=0.0, max=1000.0)
    floor_tolerance_m: float = setting(
        0.05, 'Background points within this of the plane are floor.', unit='metres',
        min=0.0, max=10.0)
    refine_edges: bool = setting(
        True, 'Locate the outline by the appearance change near the disparity mask, '
        'against the empty scene (needs the raw images too).', runtime=False)
    search_radius_px: int = setting(
        6, 'How far outside the disparity mask the outline may move.', unit='pixels',
        min=0, max=100)
    reach_px: int = setting(
        24, 'Changed regions connected to the search band are followed this far from the '
        'disparity mask (thin parts the matcher lost, such as a hand over a poster; <= '
        'search_radius_px disables this).', unit='pixels', min=0, max=500)
    color_threshold: float = setting(
        3.0, 't: appearance score above which a pixel near the disparity mask is the person '
        '(in per-pixel spreads).', min=0.1, max=100.0)
    color_min_spread: float = setting(
        4.0, 'Floor of the per-pixel spread of the empty-scene appearance.',
        unit='intensity units (0-255)', min=0.1, max=255.0)

    def __post_init__(self):
        check_settings(self)


def _score(mean: np.ndarray, spread: np.ndarray, image, box) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[..., None]
    if img.shape != mean.shape:
        raise ImageError(f'image has shape {img.shape}, the empty-scene model {mean.shape}')
    z = (img[box].astype(np.float32) - mean[box]) / spread[box]
    return np.sqrt(np.mean(z * z, axis=2))


class DisparitySilhouette:
    """Person masks of a rectified stereo pair from disparity (strategy b), see module doc.

    Parameters
    ----------
    stereo : StereoCameraModel
        The pair (rectified focal length, principal point, baseline).
    config : DisparitySilhouetteConfig, optional
    cleanup : CleanupConfig, optional
        Clean-up of the coarse and of the refined masks.
    """

    def __init__(self, stereo: StereoCameraModel, config: DisparitySilhouetteConfig | None = None,
                 cleanup: CleanupConfig | None = None):
        self.stereo = stereo
        self.config = config or DisparitySilhouetteConfig()
        self.cleanup = cleanup or CleanupConfig()
        self._disparity = DisparityForeground(stereo.f_px * stereo.baseline_m,
                                              self.config.disparity)
        self._appearance: dict[str, ColorBackground | None] = dict.fromkeys(SIDES)
        self._scene: dict[str, tuple | None] = dict.fromkeys(SIDES)  # float32 mean, spread
        self._floor_key = None
        self._floor: tuple = (None, None, None)

    @property
    def frames_learned(self) -> int:
        """Empty-scene disparity maps learned."""
        return self._disparity.frames_learned

    @property
    def floor(self) -> Plane | None:
        """The floor plane of the learned background (None: none found or disabled)."""
        return self._floor_state()[0]

    def learn(self, disparity, left_raw=None, right_raw=None) -> None:
        """Add one empty-scene frame: its disparity and, optionally, the rectified images.

        Parameters
        ----------
        disparity : ndarray, shape (H, W), float32, pixels; NaN invalid
        left_raw, right_raw : ndarray, shape (H, W) or (H, W, 3), optional
            The RAW images of the same pair (for ``refine_edges``).
        """
        d = np.asarray(disparity, dtype=np.float32)
        self._check_size(d, 'disparity')
        self._disparity.learn(d)
        for side, image in zip(SIDES, (left_raw, right_raw), strict=True):
            if image is None:
                continue
            self._check_size(np.asarray(image), f'{side} image')
            model = self._appearance[side]
            if model is None:
                model = self._appearance[side] = ColorBackground(
                    ColorBackgroundConfig(min_spread=self.config.color_min_spread))
            model.learn(image)
            self._scene[side] = None

    def coarse(self, disparity) -> np.ndarray:
        """The coarse left mask: margin test, floor pixels by height, cleaned (step 1).

        Parameters
        ----------
        disparity : ndarray, shape (H, W), float32, pixels; NaN invalid

        Returns
        -------
        ndarray, shape (H, W), bool
            In the left rectified image.
        """
        d = np.asarray(disparity, dtype=np.float32)
        self._check_size(d, 'disparity')
        c = self.config
        self._disparity.config = c.disparity
        raw = self._disparity.foreground(d)
        plane, floor_px, slope = self._floor_state()
        if plane is not None:
            # h = n . X - offset with X = Z r(p), Z = f B / d:  h = f B (n . r(p)) / d - offset
            bg = self._disparity.background()
            with np.errstate(invalid='ignore', divide='ignore'):
                height = slope / d - np.float32(plane.offset)
                above = (height > c.floor_min_height_m) & (d > bg + c.floor_margin_px)
            raw = np.where(floor_px, above, raw)
        return clean_mask(raw, self.cleanup)

    def masks(self, disparity, left_raw=None, right_raw=None) -> tuple[np.ndarray, np.ndarray]:
        """Left and right person masks in the RAW images.

        Parameters
        ----------
        disparity : ndarray, shape (H, W), float32, pixels; NaN invalid
            Left rectified disparity ``u_l - u_r - (cx_l - cx_r)``.
        left_raw, right_raw : ndarray, shape (H, W) or (H, W, 3), optional
            The pair's raw images; a side's edges are refined (step 2) when its image is
            given, ``refine_edges`` is on and empty-scene images were learned.

        Returns
        -------
        left, right : ndarray, shape (H, W), bool
        """
        d = np.asarray(disparity, dtype=np.float32)
        left = self.coarse(d)
        right = warp_left_to_right(left, d, self.stereo.delta_cx)
        out = []
        for side, mask, image, camera in zip(SIDES, (left, right), (left_raw, right_raw),
                                             (self.stereo.left, self.stereo.right), strict=True):
            model = self._appearance[side]
            refine = image is not None and model is not None and self.config.refine_edges
            if side == 'right' and not refine:
                mask = clean_mask(mask, self.cleanup)   # refine() cleans its own result
            mask = camera.unrectify(mask.astype(np.uint8)).astype(bool)
            if refine:
                mask = self.refine(mask, self._scene_of(side), image)
            out.append(mask)
        return out[0], out[1]

    def refine(self, coarse, scene, image) -> np.ndarray:
        """Step 2: the outline from the appearance near a coarse mask (raw image).

        Parameters
        ----------
        coarse : ndarray, shape (H, W), bool
            Coarse mask in the image's geometry.
        scene : ColorBackground or tuple of ndarray
            The empty scene's appearance in that image: a model, or its ``(mean,
            spread)``, each shape (H, W, C), float32.
        image : ndarray, shape (H, W) or (H, W, C)

        Returns
        -------
        ndarray, shape (H, W), bool
        """
        coarse = np.asarray(coarse, dtype=bool)
        image = np.asarray(image)
        if image.shape[:2] != coarse.shape:
            raise ImageError(f'image {image.shape[:2]} and mask {coarse.shape} differ in size')
        c = self.config
        fg = np.zeros_like(coarse)
        rows, cols = np.nonzero(coarse.any(axis=1))[0], np.nonzero(coarse.any(axis=0))[0]
        if not len(rows):
            return fg
        # all work in the coarse mask's bounding box grown by the reach (nothing beyond it
        # can be the person), the clean-up's area fractions rescaled to the full image
        grow = max(c.search_radius_px, c.reach_px) + 1
        h, w = coarse.shape
        box = np.s_[max(rows[0] - grow, 0):min(rows[-1] + grow + 1, h),
                    max(cols[0] - grow, 0):min(cols[-1] + grow + 1, w)]
        # distance of every pixel to the coarse mask (0 inside)
        distance = cv2.distanceTransform((~coarse[box]).astype(np.uint8), cv2.DIST_L2,
                                         cv2.DIST_MASK_5)
        near = distance <= c.search_radius_px
        if isinstance(scene, ColorBackground):
            scene = (scene.mean, scene.spread())
        changed = _score(*scene, image, box) > c.color_threshold
        if c.reach_px > c.search_radius_px:
            # keep the changed regions that reach into the search band (a hand the matcher
            # missed), drop those that merely lie within reach of the mask
            changed &= distance <= c.reach_px
            n, labels = cv2.connectedComponents(changed.astype(np.uint8), connectivity=8)
            seeded = np.zeros(n, dtype=bool)
            seeded[np.unique(labels[changed & near])] = True
            seeded[0] = False
            changed = seeded[labels]
        else:
            changed &= near
        scale = coarse.size / changed.size
        cleanup = replace(self.cleanup, **{
            name: min(getattr(self.cleanup, name) * scale, 0.999)
            for name in ('min_area_fraction', 'max_hole_area_fraction')})
        fg[box] = clean_mask(changed, cleanup)
        return fg

    def _scene_of(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        model = self._appearance[side]
        model.config = ColorBackgroundConfig(min_spread=self.config.color_min_spread)
        cached = self._scene[side]
        if cached is None or cached[2] != model.config.min_spread:
            cached = self._scene[side] = (model.mean, model.spread(), model.config.min_spread)
        return cached[0], cached[1]

    def _check_size(self, array: np.ndarray, what: str) -> None:
        width, height = self.stereo.size
        if array.shape[:2] != (height, width):
            raise ImageError(f'{what} is {array.shape[1] if array.ndim > 1 else "?"}x'
                             f'{array.shape[0]}, the cameras {width}x{height}')

    def _floor_state(self):
        c = self.config
        key = (self.frames_learned, c.floor, c.floor_tolerance_m)
        if key != self._floor_key:
            self._floor_key = key
            self._floor = (None, None, None)
            bg = self._disparity.background()
            if c.floor and bg is not None:
                points = self.stereo.points_from_disparity(bg)
                plane = fit_floor(points, tolerance_m=min(c.floor_tolerance_m, 0.02))
                if plane is not None:
                    with np.errstate(invalid='ignore'):
                        floor_px = np.abs(plane.height(points.reshape(-1, 3))).reshape(
                            bg.shape) < c.floor_tolerance_m
                    # f B (n . r(p)) per pixel, r(p) = ((u - cx) / fx, (v - cy) / fy, 1)
                    rays = self.stereo.points_from_disparity(
                        np.full(bg.shape, self.stereo.f_px * self.stereo.baseline_m, np.float32))
                    slope = (rays @ plane.normal.astype(np.float32)) * np.float32(
                        self.stereo.f_px * self.stereo.baseline_m)
                    self._floor = (plane, floor_px, slope.astype(np.float32))
        return self._floor
