import cv2
import numpy as np
import pytest

from bodyfit_ros.errors import ImageError, InputError
from bodyfit_ros.vision.floor import fit_floor
from bodyfit_ros.vision.subpixel import SubpixelConfig, refine_disparity


def textured_pair(shift_px: float, size=(120, 160), seed=0):
    """A random texture and its copy shifted left by ``shift_px`` (left(x) = right(x − d))."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (size[0], size[1] + 40)).astype(np.float32),
                            (0, 0), 1.2)
    xs, ys = np.meshgrid(np.arange(size[1], dtype=np.float32) + 20,
                         np.arange(size[0], dtype=np.float32))
    left = cv2.remap(base, xs, ys, cv2.INTER_CUBIC)
    right = cv2.remap(base, xs + np.float32(shift_px), ys, cv2.INTER_CUBIC)
    return left, right


@pytest.mark.parametrize('true_disparity', [7.3, 7.5, 7.8])
def test_refinement_removes_the_integer_pull(true_disparity):
    left, right = textured_pair(true_disparity)
    # An integer-locked estimate, as a matcher's interpolation pulls toward.
    initial = np.full(left.shape, np.round(true_disparity), np.float32)
    initial[:, :12] = np.nan
    before = abs(np.nanmedian(initial[10:-10, 20:-10]) - true_disparity)
    one_step = refine_disparity(left, right, initial)
    converged = refine_disparity(left, right, initial, SubpixelConfig(iterations=3))
    assert np.isnan(one_step[:, :12]).all()
    # One Gauss–Newton step removes most of the offset; a few converge to within the
    # bias of bilinear resampling (a few hundredths of a pixel).
    assert abs(np.nanmedian(one_step[10:-10, 20:-10]) - true_disparity) < 0.35 * before
    assert abs(np.nanmedian(converged[10:-10, 20:-10]) - true_disparity) < 0.06


def test_refinement_checks_its_inputs():
    with pytest.raises(ImageError, match='equal'):
        refine_disparity(np.zeros((4, 4)), np.zeros((4, 5)), np.zeros((4, 4)))
    with pytest.raises(InputError, match='odd'):
        SubpixelConfig(window_px=4)
    zero = SubpixelConfig(iterations=0)
    d = np.ones((5, 5), np.float32)
    np.testing.assert_array_equal(refine_disparity(np.zeros((5, 5)), np.zeros((5, 5)), d, zero), d)


def test_floor_plane_is_found_among_clutter():
    rng = np.random.default_rng(2)
    # A floor 1.2 m below an upright camera, tilted by 3 degrees, plus a wall and clutter.
    tilt = np.radians(3)
    x, z = rng.uniform(-2, 2, 4000), rng.uniform(1, 5, 4000)
    floor = np.column_stack([x, 1.2 + np.tan(tilt) * z + rng.normal(0, 0.005, 4000), z])
    wall = np.column_stack([rng.uniform(-2, 2, 3000), rng.uniform(-1, 1.2, 3000),
                            np.full(3000, 5.0)])
    clutter = rng.uniform([-2, -1, 1], [2, 1.2, 5], (1000, 3))
    plane = fit_floor(np.vstack([floor, wall, clutter, np.full((10, 3), np.nan)]))
    assert plane is not None
    expected = np.array([0.0, -np.cos(tilt), np.sin(tilt)])
    assert np.degrees(np.arccos(plane.normal @ expected)) < 0.5
    assert np.abs(plane.height(floor)).max() < 0.03
    assert plane.height(np.array([[0.0, 0.0, 2.0]]))[0] == pytest.approx(1.2 + np.tan(tilt) * 2,
                                                                         abs=0.02)


def test_a_floor_that_is_a_small_share_of_the_points_is_found():
    # a person and a wall fill the view; the floor is 4 % of the points (the tall
    # person's clicked pair at 640x480: three points drawn from all of them were on the
    # floor too rarely, and a plane through the feet and the wall's foot won)
    rng = np.random.default_rng(4)
    x, z = rng.uniform(-2, 2, 400), rng.uniform(3, 4.5, 400)
    floor = np.column_stack([x, 1.17 + rng.normal(0, 0.005, 400), z])
    wall = np.column_stack([rng.uniform(-2, 2, 7000), rng.uniform(-1.5, 1.17, 7000),
                            np.full(7000, 4.6)])
    person = np.column_stack([rng.normal(0, 0.15, 2600), rng.uniform(-0.7, 1.17, 2600),
                              rng.normal(2.7, 0.1, 2600)])
    cloud = np.vstack([floor, wall, person])
    plane = fit_floor(cloud, min_inliers=300)
    assert plane is not None
    assert np.degrees(np.arccos(plane.normal @ [0.0, -1.0, 0.0])) < 1.0
    assert np.abs(plane.height(floor)).max() < 0.03
    # candidates drawn from all the points (the former sampling) miss it
    drawn_from_all = fit_floor(cloud, min_inliers=300, low_fraction=1.0)
    assert drawn_from_all is None or np.abs(drawn_from_all.height(floor)).mean() > 0.03
    with pytest.raises(InputError, match='low_fraction'):
        fit_floor(cloud, low_fraction=0.0)


def test_no_floor_in_a_scene_without_one():
    rng = np.random.default_rng(3)
    wall = np.column_stack([rng.uniform(-2, 2, 3000), rng.uniform(-1, 1, 3000),
                            np.full(3000, 4.0)])
    assert fit_floor(wall) is None
    with pytest.raises(InputError, match='up'):
        fit_floor(wall, up=(0, 0, 0))


def test_nearest_rectification_of_a_mask_round_trips_exactly():
    from bodyfit_ros.synth import MotionSegment, SequenceConfig, render_sequence
    from bodyfit_ros.vision.camera import StereoCameraModel
    from bodyfit_ros.vision.silhouette import iou

    seq = render_sequence(SequenceConfig(motion=(MotionSegment('arms', 0.2),), empty_frames=0))
    camera = StereoCameraModel(*seq.calibration).left
    mask = seq.frames[1].left_mask.astype(np.uint8)
    rectified = camera.rectify(mask, cv2.INTER_NEAREST)
    assert iou(camera.unrectify(rectified) > 0, mask > 0) > 0.995
