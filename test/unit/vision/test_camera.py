"""Camera model: projection ⇄ rays round trips, rectification maps, stereo geometry."""

import cv2
import numpy as np
import pytest

from bodyfit_ros.errors import CalibrationError, ImageError, InputError
from bodyfit_ros.vision.calibration import CameraCalibration
from bodyfit_ros.vision.camera import CameraModel, StereoCameraModel, camera_model
from bodyfit_ros.vision.scenes import make_rig

DISTORTIONS = {
    'none': ('plumb_bob', ()),
    'plumb_bob': ('plumb_bob', (-0.12, 0.03, 1e-3, -5e-4, 0.0)),
    'rational_polynomial': ('rational_polynomial',
                            (-0.1, 0.02, 5e-4, 2e-4, 0.001, 0.01, -0.005, 0.002)),
    'equidistant': ('equidistant', (0.05, -0.01, 0.002, 0.0)),
}


def rig_for(kind, rotate=0.03):
    model, d = DISTORTIONS[kind]
    return StereoCameraModel(*make_rig(320, 240, distortion=d, rotate_rad=rotate, model=model))


def random_points(rng, n=200):
    return np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-0.7, 0.7, n),
                            rng.uniform(1.5, 5.0, n)])


@pytest.mark.parametrize('kind', list(DISTORTIONS))
def test_project_then_ray_recovers_the_point(kind):
    rng = np.random.default_rng(1)
    rig = rig_for(kind)
    points = random_points(rng)
    for cam in (rig.left, rig.right):
        for rectified in (False, True):
            uv = cam.project(points, rectified=rectified)
            rays = cam.rays(uv, rectified=rectified)
            # the point lies on its ray: distance from the line is ~0
            rel = points - rays.origins
            along = np.sum(rel * rays.directions, axis=1)
            off = np.linalg.norm(rel - along[:, None] * rays.directions, axis=1)
            assert np.max(off) < 1e-5, (kind, rectified)
            np.testing.assert_allclose(np.linalg.norm(rays.directions, axis=1), 1.0)


def test_right_camera_centre_is_at_the_baseline():
    rig = rig_for('plumb_bob')
    np.testing.assert_allclose(rig.left.center, 0.0, atol=1e-12)
    np.testing.assert_allclose(rig.right.center, [0.12, 0.0, 0.0], atol=1e-12)
    assert rig.baseline_m == pytest.approx(0.12)


def test_rectified_disparity_is_fB_over_Z():
    rng = np.random.default_rng(2)
    rig = rig_for('plumb_bob')
    points = random_points(rng)
    ul = rig.left.project(points, rectified=True)
    ur = rig.right.project(points, rectified=True)
    np.testing.assert_allclose(ul[:, 1], ur[:, 1], atol=1e-9)  # rows agree after rectification
    np.testing.assert_allclose(ul[:, 0] - ur[:, 0], rig.f_px * rig.baseline_m / points[:, 2])


@pytest.mark.parametrize('kind', ['plumb_bob', 'rational_polynomial', 'equidistant'])
def test_raw_rectified_pixel_round_trip(kind):
    cam = rig_for(kind).left
    u, v = np.meshgrid(np.linspace(20, 300, 8), np.linspace(20, 220, 6))
    uv = np.column_stack([u.ravel(), v.ravel()])
    back = cam.rectified_to_raw_pixels(cam.raw_to_rectified_pixels(uv))
    np.testing.assert_allclose(back, uv, atol=1e-3)


def test_rectify_moves_a_dot_to_its_rectified_pixel():
    cam = rig_for('plumb_bob', rotate=0.04).left
    raw = np.zeros((240, 320), np.float32)
    p = np.array([250.0, 60.0])
    cv2.circle(raw, (int(p[0]), int(p[1])), 3, 255.0, -1)
    rect = cam.rectify(raw)
    vs, us = np.nonzero(rect > 0)
    weights = rect[vs, us]
    centre = np.array([np.average(us, weights=weights), np.average(vs, weights=weights)])
    expected = cam.raw_to_rectified_pixels(np.round(p))[0]
    np.testing.assert_allclose(centre, expected, atol=0.5)
    # and the unrectify map brings the dot back
    back = cam.unrectify(rect)
    vs, us = np.nonzero(back > 128)
    np.testing.assert_allclose([us.mean(), vs.mean()], np.round(p), atol=0.7)


def test_maps_are_cached_per_calibration():
    left, _ = make_rig(160, 120, distortion=(-0.1, 0.01, 0, 0, 0))
    model = camera_model(left)
    assert camera_model(left) is model
    assert model.rectify_maps()[0] is model.rectify_maps()[0]
    assert model.unrectify_maps()[0] is model.unrectify_maps()[0]


def test_back_project_at_depth():
    rig = rig_for('plumb_bob')
    rng = np.random.default_rng(3)
    points = random_points(rng, 20)
    uv = rig.left.project(points)
    rect_depth = points[:, 2]  # left rectified z is the stereo-frame z
    np.testing.assert_allclose(rig.left.back_project(uv, rect_depth), points, atol=1e-6)


def test_points_from_disparity_matches_opencv_reprojection():
    rig = rig_for('none', rotate=0.0)
    rng = np.random.default_rng(4)
    d = rng.uniform(5, 40, (240, 320)).astype(np.float32)
    d[10:20, 30:40] = np.nan
    ours = rig.points_from_disparity(d)
    c = rig.left
    Q = np.array([[1, 0, 0, -c.cx], [0, 1, 0, -c.cy], [0, 0, 0, c.fx],
                  [0, 0, 1 / rig.baseline_m, 0]])
    ref = cv2.reprojectImageTo3D(np.nan_to_num(d, nan=1.0), Q)
    ok = np.isfinite(d)
    np.testing.assert_allclose(ours[ok], ref[ok], rtol=1e-5, atol=1e-6)
    assert np.isnan(ours[~ok]).all()


def test_projection_behind_camera_is_nan():
    cam = rig_for('plumb_bob').left
    uv = cam.project(np.array([[0.0, 0.0, -1.0], [0.1, 0.0, 2.0]]))
    assert np.isnan(uv[0]).all() and np.isfinite(uv[1]).all()


def test_bad_calibrations_raise_clear_errors():
    left, right = make_rig(320, 240)
    with pytest.raises(CalibrationError, match='baseline must be positive'):
        StereoCameraModel(left, CameraCalibration(320, 240, right.K, right.D,
                                                  P=np.hstack([right.K, [[5.0], [0], [0]]])))
    with pytest.raises(CalibrationError, match='differ in size'):
        StereoCameraModel(left, make_rig(640, 480)[1])
    with pytest.raises(CalibrationError, match='all zero'):
        CameraCalibration(320, 240, np.zeros((3, 3)), np.zeros(5))
    with pytest.raises(CalibrationError, match='NaN'):
        CameraCalibration(320, 240, np.full((3, 3), np.nan), np.zeros(5))
    with pytest.raises(CalibrationError, match='coefficients'):
        CameraModel(CameraCalibration(320, 240, left.K, np.ones(3) * 0.1))


def test_shape_errors_name_the_shape():
    cam = rig_for('plumb_bob').left
    with pytest.raises(InputError, match=r'\(N, 2\)'):
        cam.rays(np.zeros((4, 3)))
    with pytest.raises(ImageError, match='320x240'):
        cam.rectify(np.zeros((10, 10), np.uint8))
