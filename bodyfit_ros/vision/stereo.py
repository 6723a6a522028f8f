"""Dense stereo: rectification, OpenCV block matching / semi-global matching, 3-D points.

The paper's 2.5-D scene description (Plänkers & Fua §2.2) is a dense disparity map turned
into 3-D points; here OpenCV's ``StereoSGBM`` (Hirschmüller's semi-global matching) or
``StereoBM`` with the parameters ``stereo_image_proc`` exposes.

Conventions
-----------
- Disparity is in pixels, float32, of the LEFT rectified image:
  ``d = u_left - u_right - (cx_left - cx_right)`` (the offset term is 0 for a parallel
  rig), the convention of ``stereo_msgs/DisparityImage``. Invalid pixels are NaN here (the
  ROS layer writes ``min_disparity - 1`` into the message, below the valid range).
- Points are in the stereo frame, i.e. the LEFT rectified optical frame (see
  :mod:`bodyfit_ros.vision.camera`), metres: ``Z = f B / d``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from bodyfit_ros.errors import ImageError, InputError
from bodyfit_ros.settings import check_settings, setting
from bodyfit_ros.vision.camera import StereoCameraModel

#: Values of :attr:`StereoConfig.algorithm`.
ALGORITHMS = ('sgbm', 'bm')
#: Values of :attr:`StereoConfig.sgbm_mode` and the OpenCV constants they select.
SGBM_MODES = {
    'sgbm': cv2.STEREO_SGBM_MODE_SGBM,
    'hh': cv2.STEREO_SGBM_MODE_HH,
    'sgbm_3way': cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    'hh4': cv2.STEREO_SGBM_MODE_HH4,
}
#: Sub-pixel step of OpenCV's fixed-point disparities (4 fractional bits), pixels.
DISPARITY_STEP_PX = 1.0 / 16.0


@dataclass(frozen=True)
class StereoConfig:
    """Matcher parameters.

    Each field is a :func:`~bodyfit_ros.settings.setting` (description, unit, range),
    checked on construction together with what the matchers need of the combination
    (:class:`~bodyfit_ros.errors.InputError`). stereo_node exposes them under the names
    of ``stereo_image_proc``'s ``disparity_node``
    (:func:`bodyfit_ros.nodes.stereo_node.stereo_config_from`): the same names except
    ``algorithm`` [``stereo_algorithm``: 1 = sgbm, 0 = bm], ``block_size``
    [``correlation_window_size``], ``p1``, ``p2`` [``P1``, ``P2``] and ``sgbm_mode``
    [``sgbm_mode`` 0-3 in the order sgbm, hh, sgbm_3way, hh4; ``full_dp`` forces hh].

    Notes
    -----
    The default ``sgbm_mode='sgbm_3way'`` is OpenCV's parallel variant: on Middlebury's
    motorcycle its bad-2.0 is 5.95 % vs 6.17 % for ``'sgbm'``, the rendered person's depth
    error is the same, and it runs ~1.5× faster on two cores.
    """

    algorithm: str = setting('sgbm', 'Semi-global matching or block matching.',
                             choices=ALGORITHMS)
    min_disparity: int = setting(0, 'Smallest disparity searched.',
                                 unit='pixels', min=-1024, max=1024)
    disparity_range: int = setting(
        64, 'Number of disparities searched, a positive multiple of 16.',
        unit='pixels', min=16, max=1024)
    block_size: int = setting(
        5, 'Odd matching window side; BM needs 5..255.',
        unit='pixels', min=1, max=255)
    uniqueness_ratio: int = setting(
        10, 'Margin by which the best cost must beat the second best.',
        unit='percent', min=0, max=100)
    texture_threshold: int = setting(
        10, 'BM only: minimum texture in the window.', min=0,
        max=10000)
    speckle_size: int = setting(
        100, 'Largest connected region treated as speckle noise; 0 disables the filter.',
        unit='pixels', min=0, max=100000)
    speckle_range: int = setting(
        4, 'Largest disparity variation inside one connected region.',
        unit='pixels', min=0, max=1024)
    disp12_max_diff: int = setting(
        1, 'Left-right consistency tolerance; -1 disables the check.',
        unit='pixels', min=-1, max=1024)
    prefilter_cap: int = setting(31, 'Clip of the pre-filtered image.',
                                 min=1, max=63)
    prefilter_size: int = setting(
        9, 'BM only: odd pre-filter window side.', unit='pixels', min=5,
        max=255)
    p1: int = setting(
        0, 'SGBM smoothness penalty for a disparity change of 1 between neighbours; '
        '0 selects 8 * block_size^2.', min=0, max=100000000)
    p2: int = setting(
        0, 'SGBM smoothness penalty for a disparity change of more than 1 between '
        'neighbours (above the penalty for 1); 0 selects 32 * block_size^2.', min=0,
        max=100000000)
    sgbm_mode: str = setting(
        'sgbm_3way', "SGBM variant; 'hh' is the full 8-direction dynamic programme.",
        choices=tuple(SGBM_MODES))

    def __post_init__(self):
        check_settings(self)
        if self.disparity_range % 16:
            raise InputError(f'disparity_range must be a positive multiple of 16, '
                             f'got {self.disparity_range}')
        low = 5 if self.algorithm == 'bm' else 1
        if self.block_size % 2 == 0 or not low <= self.block_size <= 255:
            raise InputError(f'block_size must be odd in [{low}, 255] for {self.algorithm}, '
                             f'got {self.block_size}')
        if self.algorithm == 'bm' and self.prefilter_size % 2 == 0:
            raise InputError(f'prefilter_size must be odd in [5, 255], '
                             f'got {self.prefilter_size}')
        if self.p1 and self.p2 and self.p2 <= self.p1:
            raise InputError(f'p2 must be greater than p1, got p1={self.p1}, p2={self.p2}')

    @property
    def max_disparity(self) -> int:
        """Largest disparity searched, pixels (``min_disparity + disparity_range - 1``)."""
        return self.min_disparity + self.disparity_range - 1

    @property
    def min_image_size(self) -> tuple[int, int]:
        """Smallest ``(width, height)`` the matcher takes, pixels.

        OpenCV's SGBM fails, or crashes the process (a segmentation fault), on images no
        wider than ``max(min_disparity, 0) + disparity_range``, and BM on images no wider
        than that plus about ``block_size`` or no higher than ``block_size``. One bound for
        both, with a margin: width ``disparity_range + max(min_disparity, 0) + block_size
        + 2``, height ``block_size + 1`` (probed on 1080 sizes of 120 random settings,
        both algorithms: nothing at or above it failed).
        """
        return (self.disparity_range + max(self.min_disparity, 0) + self.block_size + 2,
                self.block_size + 1)

    @property
    def penalties(self) -> tuple[int, int]:
        """``(P1, P2)`` actually used by SGBM (for single-channel input)."""
        area = self.block_size * self.block_size
        p1 = self.p1 or 8 * area
        p2 = self.p2 or max(32 * area, p1 + 1)
        return p1, p2

    def with_(self, **changes) -> StereoConfig:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


def create_matcher(config: StereoConfig):
    """The OpenCV matcher object for a configuration.

    Parameters
    ----------
    config : StereoConfig

    Returns
    -------
    cv2.StereoSGBM or cv2.StereoBM
        Its ``compute(left_gray, right_gray)`` returns int16 disparities times 16.
    """
    c = config
    if c.algorithm == 'bm':
        m = cv2.StereoBM_create(numDisparities=c.disparity_range, blockSize=c.block_size)
        m.setMinDisparity(c.min_disparity)
        m.setPreFilterType(cv2.STEREO_BM_PREFILTER_XSOBEL)
        m.setPreFilterSize(c.prefilter_size)
        m.setPreFilterCap(c.prefilter_cap)
        m.setTextureThreshold(c.texture_threshold)
        m.setUniquenessRatio(c.uniqueness_ratio)
        m.setSpeckleWindowSize(c.speckle_size)
        m.setSpeckleRange(c.speckle_range)
        m.setDisp12MaxDiff(c.disp12_max_diff)
        return m
    p1, p2 = c.penalties
    return cv2.StereoSGBM_create(
        minDisparity=c.min_disparity, numDisparities=c.disparity_range,
        blockSize=c.block_size, P1=p1, P2=p2, disp12MaxDiff=c.disp12_max_diff,
        preFilterCap=c.prefilter_cap, uniquenessRatio=c.uniqueness_ratio,
        speckleWindowSize=c.speckle_size, speckleRange=c.speckle_range,
        mode=SGBM_MODES[c.sgbm_mode])


def valid_window(config: StereoConfig, width: int, height: int) -> tuple[int, int, int, int]:
    """The image region where the matcher can return a valid disparity.

    Outside it every disparity is invalid, so the window is the ``valid_window`` of
    ``stereo_msgs/DisparityImage``. For BM it is ``cv2.getValidDisparityROI``: the full
    search range and the whole matching window fit in both images (values OpenCV's BM
    returns outside it, for ``min_disparity > 0``, are discarded by
    :meth:`StereoProcessor.match`). SGBM pads the image
    borders and searches partial ranges, so it also returns values in the top and bottom
    rows; its window starts at ``x = min_disparity + disparity_range`` and ends where
    ``x - min_disparity`` leaves the right image (measured on random texture and verified by
    the tests).

    Parameters
    ----------
    config : StereoConfig
    width, height : int
        Image size in pixels.

    Returns
    -------
    tuple of int
        ``(x_offset, y_offset, width, height)`` in pixels (possibly of zero size).
    """
    c = config
    if c.algorithm == 'bm':
        x, y, w, h = cv2.getValidDisparityROI((0, 0, width, height), (0, 0, width, height),
                                              c.min_disparity, c.disparity_range,
                                              c.block_size)
        return int(x), int(y), max(0, int(w)), max(0, int(h))
    x0 = min(width, max(0, c.min_disparity + c.disparity_range))
    x1 = max(x0, width + min(0, c.min_disparity))
    return x0, 0, x1 - x0, height


def matching_crop(config: StereoConfig, width: int, height: int,
                  region: tuple[int, int, int, int]) -> tuple[slice, slice, int]:
    """Rows and columns of a rectified pair that match a region of the left image.

    The left pixels ``region`` need the right image from ``x0 - d_max`` on (a match
    ``u_r = u_l - d`` can lie up to the largest disparity to the left), so the crop of both
    images starts that far left of the region (or at the image border) and the matcher's
    own invalid margin (:func:`valid_window`) falls into those extra columns. Inside the
    region the disparities equal the whole image's up to the semi-global paths cut at
    the crop's borders (a margin around the person keeps them away from it).

    Parameters
    ----------
    config : StereoConfig
    width, height : int
        Image size, pixels.
    region : (x0, y0, x1, y1)
        Left rectified pixels to match, ``x0 <= u < x1``, ``y0 <= v < y1`` (clipped to the
        image).

    Returns
    -------
    rows, cols : slice
        The crop of both images.
    offset : int
        Columns of the crop left of ``x0`` (they only serve the search).
    """
    x0, y0, x1, y1 = (int(v) for v in region)
    x0, x1 = min(max(x0, 0), width), min(max(x1, 0), width)
    y0, y1 = min(max(y0, 0), height), min(max(y1, 0), height)
    reach = valid_window(config, width, height)[0]       # SGBM/BM's left invalid margin
    if config.algorithm == 'bm':
        reach += config.block_size // 2
    start = max(0, x0 - reach)
    return slice(y0, max(y0, y1)), slice(start, max(x0, x1)), x0 - start


def to_gray(image: np.ndarray, color_order: str = 'rgb') -> np.ndarray:
    """An 8-bit single-channel version of an image for matching.

    Parameters
    ----------
    image : ndarray, shape (H, W) uint8/uint16 or (H, W, 3) uint8
        mono8, mono16 (scaled by 1/257) or a colour image.
    color_order : {'rgb', 'bgr'}
        Channel order of a colour image.

    Returns
    -------
    ndarray, shape (H, W), uint8
    """
    image = np.asarray(image)
    if image.ndim == 2 and image.dtype == np.uint8:
        return image
    if image.ndim == 2 and image.dtype == np.uint16:
        return (image // 257).astype(np.uint8)
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        code = cv2.COLOR_RGB2GRAY if color_order == 'rgb' else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(image, code)
    raise ImageError(f'stereo needs an (H, W) uint8/uint16 or (H, W, 3) uint8 image, got '
                     f'shape {image.shape} dtype {image.dtype}')


def disparity_to_float(raw: np.ndarray, min_disparity: int) -> np.ndarray:
    """OpenCV's int16 fixed-point disparities (×16) as float32 pixels, NaN invalid.

    Parameters
    ----------
    raw : ndarray, shape (H, W), int16
        Output of ``matcher.compute``.
    min_disparity : int
        The matcher's minimum disparity; values below it are invalid.

    Returns
    -------
    ndarray, shape (H, W), float32, pixels
    """
    out = raw.astype(np.float32)
    out *= np.float32(DISPARITY_STEP_PX)
    out[raw < min_disparity * 16] = np.nan
    return out


@dataclass(frozen=True)
class StereoResult:
    """What one stereo pair gives.

    Attributes
    ----------
    disparity : ndarray, shape (H, W), float32, pixels
        Left rectified disparity ``u_l - u_r - (cx_l - cx_r)``, NaN where invalid.
    points : ndarray, shape (H, W, 3), float32, metres
        Organized 3-D points in the stereo frame (left rectified optical), NaN where
        invalid.
    left_rect : ndarray, shape (H, W) or (H, W, 3), uint8
        The rectified left image (the points' colours, in the input's channel order).
    right_rect : ndarray
        The rectified right image.
    valid : ndarray, shape (H, W), bool
        Pixels with a valid disparity (and finite point).
    valid_window : tuple of int
        ``(x_offset, y_offset, width, height)`` of :func:`valid_window`.
    min_disparity, max_disparity : float, pixels
        The searched range in the convention of ``disparity`` (the message's fields).
    delta_d : float, pixels
        Smallest disparity increment.
    region : tuple of int or None
        ``(x0, y0, x1, y1)``: the left rectified pixels that were matched (every other
        disparity is NaN; :func:`matching_crop`), or None for the whole image.
    """

    disparity: np.ndarray
    points: np.ndarray
    left_rect: np.ndarray
    right_rect: np.ndarray
    valid: np.ndarray
    valid_window: tuple[int, int, int, int]
    min_disparity: float
    max_disparity: float
    delta_d: float = DISPARITY_STEP_PX
    region: tuple[int, int, int, int] | None = None

    @property
    def density(self) -> float:
        """Fraction of pixels with a valid disparity."""
        return float(self.valid.mean())

    def valid_points(self) -> np.ndarray:
        """The valid points only, shape (N, 3), float32, stereo frame (row-major order)."""
        return self.points[self.valid]

    def valid_colors(self) -> np.ndarray | None:
        """Colours of :meth:`valid_points`, shape (N, 3) uint8, or None for mono input."""
        if self.left_rect.ndim != 3:
            return None
        return self.left_rect[self.valid]


class StereoProcessor:
    """Rectify a raw pair, match, and turn the disparity into 3-D points.

    Parameters
    ----------
    config : StereoConfig
        Matcher parameters.
    """

    def __init__(self, config: StereoConfig | None = None):
        self.config = config or StereoConfig()
        self._matcher = create_matcher(self.config)

    def match(self, left_gray: np.ndarray, right_gray: np.ndarray) -> np.ndarray:
        """Disparity of a rectified grey pair (the bare matcher, no offset adjustment).

        Parameters
        ----------
        left_gray, right_gray : ndarray, shape (H, W), uint8
            Rectified images of the same size.

        Returns
        -------
        ndarray, shape (H, W), float32, pixels
            ``u_l - u_r``, NaN where invalid.

        Raises
        ------
        ImageError
            Images of different sizes, not (H, W) uint8, or smaller than
            :attr:`StereoConfig.min_image_size` (checked before OpenCV sees them).
        """
        left_gray = np.asarray(left_gray)
        right_gray = np.asarray(right_gray)
        if left_gray.shape != right_gray.shape:
            raise ImageError(f'left and right images differ in size: {left_gray.shape} vs '
                             f'{right_gray.shape}')
        if left_gray.ndim != 2 or left_gray.dtype != np.uint8:
            raise ImageError(f'matching needs (H, W) uint8 images, got {left_gray.shape} '
                             f'{left_gray.dtype}')
        min_w, min_h = self.config.min_image_size
        if left_gray.shape[1] < min_w or left_gray.shape[0] < min_h:
            c = self.config
            raise ImageError(f'image {left_gray.shape[1]}x{left_gray.shape[0]} is too small '
                             f'for the stereo matcher: it needs at least {min_w}x{min_h} '
                             f'pixels with disparity_range {c.disparity_range}, min_disparity '
                             f'{c.min_disparity} and block_size {c.block_size}')
        raw = self._matcher.compute(left_gray, right_gray)
        d = disparity_to_float(raw, self.config.min_disparity)
        # OpenCV's BM with min_disparity > 0 returns values left of the window, where the
        # match would lie outside the right image; everything outside is made invalid
        # (a no-op for SGBM and for BM with min_disparity <= 0, as the tests check).
        x, y, w, h = valid_window(self.config, d.shape[1], d.shape[0])
        d[:y] = np.nan
        d[y + h:] = np.nan
        d[:, :x] = np.nan
        d[:, x + w:] = np.nan
        return d

    def match_region(self, left_gray: np.ndarray, right_gray: np.ndarray,
                     region: tuple[int, int, int, int] | None) -> np.ndarray:
        """:meth:`match` of the left pixels ``region`` only (None: the whole image).

        Returns
        -------
        ndarray, shape (H, W), float32, pixels
            ``u_l - u_r`` inside ``region`` (:func:`matching_crop`), NaN elsewhere.
        """
        if region is None:
            return self.match(left_gray, right_gray)
        height, width = np.shape(left_gray)[:2]
        rows, cols, offset = matching_crop(self.config, width, height, region)
        disparity = np.full((height, width), np.nan, np.float32)
        min_width, min_height = self.config.min_image_size
        if (rows.stop > rows.start and cols.stop > cols.start + offset
                and (rows.stop - rows.start < min_height
                     or cols.stop - cols.start < min_width)):
            # a crop the matcher cannot take (a small region at the image's left border):
            # the whole image, kept inside the region only
            whole = self.match(left_gray, right_gray)
            disparity[rows, cols.start + offset:cols.stop] = whole[rows,
                                                                    cols.start + offset:cols.stop]
        elif rows.stop > rows.start and cols.stop - cols.start > offset:
            crop = self.match(np.ascontiguousarray(left_gray[rows, cols]),
                              np.ascontiguousarray(right_gray[rows, cols]))
            disparity[rows, cols.start + offset:cols.stop] = crop[:, offset:]
        return disparity

    def process(self, model: StereoCameraModel, left: np.ndarray, right: np.ndarray,
                rectified: bool = False, color_order: str = 'rgb',
                region: tuple[int, int, int, int] | None = None) -> StereoResult:
        """Disparity and points of one stereo pair.

        Parameters
        ----------
        model : StereoCameraModel
            The pair's calibration.
        left, right : ndarray, shape (H, W) or (H, W, 3)
            Raw images (``rectified=False``) or already rectified ones.
        rectified : bool
            Skip rectification.
        color_order : {'rgb', 'bgr'}
            Channel order of colour images.
        region : (x0, y0, x1, y1), optional
            Match only these left rectified pixels (:meth:`match_region`); the images are
            still rectified whole.

        Returns
        -------
        StereoResult
        """
        width, height = model.size
        for name, image in (('left', left), ('right', right)):
            shape = np.shape(image)
            if len(shape) < 2 or shape[:2] != (height, width):
                raise ImageError(f'{name} image is {shape[1] if len(shape) > 1 else "?"}x'
                                 f'{shape[0]} but its calibration is {width}x{height}')
        if rectified:
            left_rect, right_rect = np.asarray(left), np.asarray(right)
        else:
            left_rect = model.left.rectify(left)
            right_rect = model.right.rectify(right)
        raw_d = self.match_region(to_gray(left_rect, color_order),
                                  to_gray(right_rect, color_order), region)
        c = self.config
        disparity = raw_d
        if model.delta_cx:
            disparity = raw_d - np.float32(model.delta_cx)
        points = model.points_from_disparity(disparity)
        valid = np.isfinite(points[..., 2])
        return StereoResult(
            disparity=disparity, points=points, left_rect=left_rect, right_rect=right_rect,
            valid=valid, valid_window=valid_window(c, width, height),
            min_disparity=float(c.min_disparity - model.delta_cx),
            max_disparity=float(c.max_disparity - model.delta_cx),
            region=None if region is None else tuple(int(v) for v in region))


def bad_pixel_rate(disparity: np.ndarray, truth: np.ndarray,
                   threshold_px: float = 2.0) -> tuple[float, float]:
    """Middlebury's bad-pixel score and the density of a disparity map.

    Parameters
    ----------
    disparity : ndarray, shape (H, W), pixels
        Estimated disparity, NaN where invalid.
    truth : ndarray, shape (H, W), pixels
        True disparity; non-finite (``inf`` in the Middlebury files) where unknown.
    threshold_px : float
        Error above which a pixel is bad (2.0 for "bad-2.0").

    Returns
    -------
    bad_rate : float
        Fraction of pixels with known truth and a valid estimate whose error exceeds the
        threshold.
    density : float
        Fraction of pixels with known truth that have a valid estimate.
    """
    disparity = np.asarray(disparity, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if disparity.shape != truth.shape:
        raise InputError(f'disparity {disparity.shape} and truth {truth.shape} differ in shape')
    known = np.isfinite(truth)
    scored = known & np.isfinite(disparity)
    if not np.any(scored):
        return float('nan'), 0.0
    bad = np.abs(disparity[scored] - truth[scored]) > threshold_px
    return float(bad.mean()), float(scored.sum() / known.sum())
