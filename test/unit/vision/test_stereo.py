"""Stereo core: equals a bare OpenCV call on Middlebury, valid window, exact-geometry scenes."""

import cv2
import numpy as np
import pytest
from skimage import data

from bodyfit_ros.errors import ImageError, InputError
from bodyfit_ros.vision.calibration import CameraCalibration
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.scenes import make_rig, render_pair
from bodyfit_ros.vision.stereo import (
    StereoConfig,
    StereoProcessor,
    bad_pixel_rate,
    create_matcher,
    valid_window,
)


@pytest.fixture(scope='module')
def motorcycle():
    left, right, truth = data.stereo_motorcycle()
    return left, right, truth


def identity_rig(width, height, f=3979.911, baseline_m=0.193):
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    P_left = np.hstack([K, np.zeros((3, 1))])
    P_right = P_left.copy()
    P_right[0, 3] = -f * baseline_m
    return StereoCameraModel(CameraCalibration(width, height, K, np.zeros(5), P=P_left),
                             CameraCalibration(width, height, K, np.zeros(5), P=P_right))


def bare_opencv(config, left, right):
    """What a user would write with OpenCV alone (same parameters)."""
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    raw = create_matcher(config).compute(gl, gr)
    d = raw.astype(np.float32) / 16.0
    d[raw < config.min_disparity * 16] = np.nan
    return d


@pytest.mark.parametrize('config', [
    StereoConfig(algorithm='sgbm', disparity_range=64, block_size=5),
    StereoConfig(algorithm='sgbm', disparity_range=64, block_size=5, sgbm_mode='sgbm'),
    StereoConfig(algorithm='sgbm', disparity_range=64, block_size=7, sgbm_mode='hh'),
    StereoConfig(algorithm='bm', disparity_range=64, block_size=15),
], ids=['sgbm5-3way', 'sgbm5', 'sgbm7hh', 'bm15'])
def test_middlebury_scores_equal_a_bare_opencv_call(motorcycle, config):
    left, right, truth = motorcycle
    rig = identity_rig(left.shape[1], left.shape[0])
    result = StereoProcessor(config).process(rig, left, right)
    ours = bad_pixel_rate(result.disparity, truth)
    bare = bad_pixel_rate(bare_opencv(config, left, right), truth)
    assert ours == bare
    # and the matcher is doing real work on this real pair
    assert ours[0] < 0.15 and ours[1] > 0.7


def test_middlebury_points_follow_the_disparity(motorcycle):
    left, right, _ = motorcycle
    rig = identity_rig(left.shape[1], left.shape[0])
    result = StereoProcessor(StereoConfig()).process(rig, left, right)
    z = result.points[..., 2][result.valid]
    d = result.disparity[result.valid]
    np.testing.assert_allclose(z, rig.f_px * rig.baseline_m / d, rtol=1e-5)
    assert result.valid_points().shape == (result.valid.sum(), 3)
    colors = result.valid_colors()
    np.testing.assert_array_equal(colors, left[result.valid])


WINDOW_CASES = [('sgbm', mode, *case) for mode in ('sgbm', 'sgbm_3way', 'hh')
                for case in ((0, 64, 5), (8, 32, 7), (-8, 32, 5))] + [
    ('bm', 'sgbm', 0, 64, 9), ('bm', 'sgbm', 4, 32, 15)]


@pytest.mark.parametrize('algorithm,mode,min_d,num,block', WINDOW_CASES)
def test_valid_pixels_lie_inside_the_valid_window(algorithm, mode, min_d, num, block):
    rng = np.random.default_rng(5)
    h, w = 120, 200
    base = cv2.GaussianBlur((rng.random((h, w + 80)) * 255).astype(np.uint8), (3, 3), 0)
    shift = min_d + 6
    left = base[:, 40:40 + w].copy()
    right = base[:, 40 + shift:40 + shift + w].copy() if shift >= 0 else \
        base[:, 40 + shift:40 + shift + w].copy()
    config = StereoConfig(algorithm=algorithm, min_disparity=min_d, disparity_range=num,
                          block_size=block, uniqueness_ratio=0, speckle_size=0,
                          sgbm_mode=mode)
    d = StereoProcessor(config).match(left, right)
    x, y, ww, hh = valid_window(config, w, h)
    inside = np.zeros((h, w), bool)
    inside[y:y + hh, x:x + ww] = True
    valid = np.isfinite(d)
    assert valid.any()
    assert not (valid & ~inside).any()
    # the window is tight: valid values reach its first and last columns
    cols = np.nonzero(valid.any(axis=0))[0]
    assert cols.min() == x and cols.max() == x + ww - 1
    np.testing.assert_allclose(np.nanmedian(d), shift, atol=0.1)


@pytest.mark.parametrize('distortion,rotate', [((), 0.0), ((-0.1, 0.02, 0, 0, 0), 0.03)],
                         ids=['pinhole', 'distorted-rotated'])
def test_plane_at_integer_disparity_gives_its_depth(distortion, rotate):
    rig = StereoCameraModel(*make_rig(320, 240, distortion=distortion, rotate_rad=rotate))
    depth = rig.f_px * rig.baseline_m / 12.0
    scene = render_pair(rig, objects=[], background_depth_m=depth)
    result = StereoProcessor(StereoConfig()).process(rig, scene['left'], scene['right'])
    assert result.density > 0.6
    z = result.points[..., 2][result.valid]
    assert abs(np.median(z) - depth) < 0.005 * depth
    # x and y follow the rays: the points lie on the plane Z = depth everywhere
    assert np.mean(np.abs(z - depth) < 0.02 * depth) > 0.95


def test_person_depth_on_the_ray_cast_scene():
    rig = StereoCameraModel(*make_rig(320, 240, distortion=(-0.08, 0.01, 0, 0, 0),
                                      rotate_rad=0.02))
    scene = render_pair(rig, noise_sigma=2.0)
    result = StereoProcessor(StereoConfig()).process(rig, scene['left'], scene['right'])
    truth = rig.left.rectify(scene['left_depth'].astype(np.float32), cv2.INTER_NEAREST)
    person = rig.left.rectify(scene['left_mask'].astype(np.uint8), cv2.INTER_NEAREST) > 0
    z = result.points[..., 2]
    ok = person & np.isfinite(z) & (truth > 0)
    assert ok.sum() > 0.9 * person.sum()
    assert np.median(np.abs(z[ok] - truth[ok])) < 0.05  # metres at 2.5 m, d ≈ 14 px


def test_bad_pixel_rate_known_answer():
    truth = np.array([[1.0, 2.0, np.inf, 4.0]])
    est = np.array([[1.5, 5.0, 3.0, np.nan]])
    bad, density = bad_pixel_rate(est, truth)
    assert bad == 0.5 and density == pytest.approx(2 / 3)


def test_config_and_image_errors():
    with pytest.raises(InputError, match='multiple of 16'):
        StereoConfig(disparity_range=50)
    with pytest.raises(InputError, match='odd'):
        StereoConfig(block_size=4)
    with pytest.raises(InputError, match='algorithm'):
        StereoConfig(algorithm='gpu')
    rig = StereoCameraModel(*make_rig(64, 48))
    proc = StereoProcessor()
    with pytest.raises(ImageError, match='calibration is 64x48'):
        proc.process(rig, np.zeros((40, 64), np.uint8), np.zeros((48, 64), np.uint8))
    with pytest.raises(ImageError, match='differ in size'):
        proc.match(np.zeros((48, 64), np.uint8), np.zeros((48, 60), np.uint8))


@pytest.mark.parametrize('algorithm, block, low, search', [('sgbm', 5, 0, 64), ('sgbm', 3, 16, 32),
                                                           ('bm', 9, 0, 64), ('bm', 15, -8, 16)])
def test_images_too_small_for_the_matcher_are_refused_before_opencv(algorithm, block, low,
                                                                     search):
    """OpenCV's SGBM segfaults on images no wider than its search; the bound is checked."""
    config = StereoConfig(algorithm=algorithm, block_size=block, min_disparity=low,
                          disparity_range=search)
    width, height = config.min_image_size
    assert width == search + max(low, 0) + block + 2 and height == block + 1
    processor = StereoProcessor(config)
    ok = np.zeros((height, width), np.uint8)
    assert processor.match(ok, ok).shape == (height, width)
    for w, h in ((width - 1, height), (width, height - 1), (search, 48), (1, 1)):
        small = np.zeros((h, w), np.uint8)
        with pytest.raises(ImageError, match='too small for the stereo matcher'):
            processor.match(small, small)


def test_a_region_is_matched_as_in_the_whole_image(motorcycle):
    """Matching a region of the left image: NaN outside, the whole image's values inside.

    The crop starts the largest disparity left of the region (the right image's matches
    lie there), so inside the region only the semi-global paths cut at the crop's top,
    bottom and right borders can differ.
    """
    left, right, truth = motorcycle
    config = StereoConfig(algorithm='sgbm', disparity_range=64, block_size=5)
    processor = StereoProcessor(config)
    gl, gr = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    whole = processor.match(gl, gr)
    height, width = gl.shape
    region = (width // 3, height // 4, 2 * width // 3, 3 * height // 4)
    part = processor.match_region(gl, gr, region)
    x0, y0, x1, y1 = region
    inside = np.zeros((height, width), bool)
    inside[y0:y1, x0:x1] = True
    assert np.all(np.isnan(part[~inside]))
    both = inside & np.isfinite(whole) & np.isfinite(part)
    assert both.sum() > 0.8 * np.isfinite(whole[inside]).sum()
    close = np.abs(part[both] - whole[both]) <= 1.0
    assert close.mean() > 0.95, close.mean()
    # The same quality as the whole image's on the region's pixels.
    masked_truth = np.where(inside, truth, np.inf)
    bad_part = bad_pixel_rate(part, masked_truth)[0]
    bad_whole = bad_pixel_rate(np.where(inside, whole, np.nan), masked_truth)[0]
    assert abs(bad_part - bad_whole) < 0.02, (bad_part, bad_whole)
    # None is the whole image; an empty region matches nothing.
    np.testing.assert_array_equal(processor.match_region(gl, gr, None), whole)
    assert np.all(np.isnan(processor.match_region(gl, gr, (10, 10, 10, 50))))


def test_the_stereo_stage_matches_around_the_latest_model_mask():
    from dataclasses import replace

    from bodyfit_ros.driver.config import StereoRegionConfig, StereoStageConfig
    from bodyfit_ros.driver.stages import StereoStage

    width, height = 320, 240
    rig = identity_rig(width, height)
    mask = np.zeros((height, width), np.uint8)
    mask[100:150, 140:180] = 255
    region = StereoRegionConfig(enabled=True, margin_px=20, full_frame_every=3,
                                max_age_s=0.5)
    stage = StereoStage(StereoStageConfig(region=region))
    assert stage.region_for(rig, 10**9) is None                  # no mask yet
    stage.set_model_mask(10**9, mask)
    margin = 10                                                  # 20 px at 640 px width
    box = (140 - margin, 100 - margin, 180 + margin, 150 + margin)
    assert stage.region_for(rig, 10**9 + 10**8) == box
    assert stage.region_for(rig, 10**9 + 2 * 10**8) == box
    assert stage.region_for(rig, 10**9 + 3 * 10**8) is None       # every 3rd pair whole
    assert stage.region_for(rig, 10**9 + 4 * 10**8) == box
    assert stage.region_for(rig, 10**9 + 6 * 10**8) is None       # the mask is too old
    assert stage.region_for(rig, None) is None                    # no stamp: whole
    stage.set_model_mask(2 * 10**9, np.zeros_like(mask))
    assert stage.region_for(rig, 2 * 10**9) is None               # an empty projection
    stage.set_model_mask(3 * 10**9, mask[:100])
    assert stage.region_for(rig, 3 * 10**9) is None               # another image size
    stage.set_model_mask(4 * 10**9, mask)
    stage.clear_model_mask()
    assert stage.region_for(rig, 4 * 10**9) is None
    off = StereoStage(StereoStageConfig(region=replace(region, enabled=False)))
    off.set_model_mask(10**9, mask)
    assert off.region_for(rig, 10**9) is None
    # The processed pair: disparity and points only in the box (sub-pixel refined there).
    scene = render_pair(StereoCameraModel(*make_rig(width, height)), noise_sigma=2.0)
    stage.set_model_mask(5 * 10**9, mask)
    model = StereoCameraModel(*make_rig(width, height))
    result = stage.process(model, scene['left'], scene['right'], stamp_ns=5 * 10**9)
    assert result.region is not None
    x0, y0, x1, y1 = result.region
    outside = np.ones((height, width), bool)
    outside[y0:y1, x0:x1] = False
    assert np.all(~result.valid[outside]) and result.valid[~outside].any()
    whole = StereoStage().process(model, scene['left'], scene['right'])
    both = result.valid & whole.valid
    assert both.sum() > 0.8 * whole.valid[~outside].sum()
    assert np.median(np.abs(result.disparity[both] - whole.disparity[both])) < 0.05


def test_a_region_too_small_for_the_matcher_is_cut_from_the_whole_image():
    """A small region at the left border gives a crop narrower than the matcher takes."""
    config = StereoConfig(algorithm='sgbm', disparity_range=64, block_size=5)
    processor = StereoProcessor(config)
    rng = np.random.default_rng(3)
    left = rng.integers(0, 255, (120, 160), dtype=np.uint8)
    right = np.roll(left, -8, axis=1)
    region = (2, 40, 20, 44)          # 18 x 4 pixels, crop narrower than min_image_size
    part = processor.match_region(left, right, region)
    whole = processor.match(left, right)
    np.testing.assert_array_equal(part[40:44, 2:20], whole[40:44, 2:20])
    outside = np.ones(part.shape, bool)
    outside[40:44, 2:20] = False
    assert np.all(np.isnan(part[outside]))
