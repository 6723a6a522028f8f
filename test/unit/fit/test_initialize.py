import numpy as np
import pytest
import yaml

from bodyfit_ros.errors import FitError, InputError
from bodyfit_ros.fit.initialize import (
    JOINT_DEPTH_BEHIND_SURFACE_M,
    Clicks,
    click_sigmas,
    click_targets,
    load_clicks,
)
from bodyfit_ros.vision.calibration import CameraCalibration
from bodyfit_ros.vision.camera import StereoCameraModel

K = [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]


def rig():
    left = CameraCalibration(320, 240, K, [0] * 5, P=[[300, 0, 160, 0], [0, 300, 120, 0],
                                                      [0, 0, 1, 0]])
    right = CameraCalibration(320, 240, K, [0] * 5, P=[[300, 0, 160, -36], [0, 300, 120, 0],
                                                       [0, 0, 1, 0]])
    return StereoCameraModel(left, right)


def clicks_at(points, stereo, noise_right_px=0.0):
    left = {n: tuple(stereo.left.project(p[None])[0]) for n, p in points.items()}
    right = {n: tuple(stereo.right.project(p[None])[0] + [noise_right_px, 0])
             for n, p in points.items()}
    return Clicks(3, 123, left, right)


REQUIRED = {'pelvis': [0.0, 0.1, 2.6], 'neck': [0.0, -0.45, 2.6], 'head': [0.0, -0.6, 2.6],
            'l_wrist': [0.25, 0.15, 2.6], 'r_wrist': [-0.25, 0.15, 2.6],
            'l_ankle': [0.1, 0.95, 2.6], 'r_ankle': [-0.1, 0.95, 2.6]}


def test_click_depth_comes_from_the_stereo_points_not_the_noisy_pair():
    stereo = rig()
    points = {n: np.array(p) for n, p in REQUIRED.items()}
    # A dense wall of stereo points at 2.6 m; the right clicks are 3 px off (~0.6 m).
    u, v = np.meshgrid(np.arange(320.0), np.arange(240.0))
    cloud = stereo.left.back_project(np.column_stack([u.ravel(), v.ravel()]), 2.6,
                                     rectified=True)
    targets = click_targets(clicks_at(points, stereo, 3.0), stereo, cloud)
    for name, p in points.items():
        expected = 2.6 + JOINT_DEPTH_BEHIND_SURFACE_M[name]
        assert targets[name][2] == pytest.approx(expected, abs=0.01)
        assert np.hypot(*(targets[name][:2] * 2.6 / targets[name][2] - p[:2])) < 0.01


def test_without_points_the_click_pair_is_triangulated():
    stereo = rig()
    points = {n: np.array(p) for n, p in REQUIRED.items()}
    targets = click_targets(clicks_at(points, stereo), stereo, None)
    for name in points:
        assert targets[name][2] == pytest.approx(2.6 + JOINT_DEPTH_BEHIND_SURFACE_M[name],
                                                 abs=0.02)


def test_clicks_outside_the_image_or_unknown_names_are_rejected():
    stereo = rig()
    points = {n: np.array(p) for n, p in REQUIRED.items()}
    clicks = clicks_at(points, stereo)
    bad = Clicks(3, 1, dict(clicks.left, l_wrist=(400.0, 10.0)), clicks.right)
    with pytest.raises(InputError, match='l_wrist at \\(400, 10\\) lies outside the 320x240'):
        click_targets(bad, stereo)
    with pytest.raises(InputError, match='unknown keypoint names in left: elbow'):
        click_targets(Clicks(3, 1, dict(clicks.left, elbow=(5.0, 5.0)), clicks.right), stereo)
    missing = {k: v for k, v in clicks.left.items() if k != 'head'}
    with pytest.raises(InputError, match='lacks head'):
        click_targets(Clicks(3, 1, missing, clicks.right), stereo)


def test_no_usable_depth_for_the_pelvis_is_a_fit_error():
    stereo = rig()
    points = {n: np.array(p) for n, p in REQUIRED.items()}
    clicks = clicks_at(points, stereo)
    no_right = Clicks(3, 1, clicks.left, {})
    with pytest.raises(FitError, match='no depth for the pelvis'):
        click_targets(no_right, stereo, None)


def test_load_clicks_round_trip_and_bad_files(tmp_path):
    path = tmp_path / 'clicks.yaml'
    path.write_text(yaml.safe_dump({'frame': 4, 'stamp_ns': 17, 'left': {'head': [1, 2]},
                                    'right': {'head': [3.5, 2]}}))
    clicks = load_clicks(path)
    assert (clicks.frame, clicks.stamp_ns, clicks.left['head'], clicks.right['head']) == \
        (4, 17, (1.0, 2.0), (3.5, 2.0))
    with pytest.raises(InputError, match='cannot read'):
        load_clicks(tmp_path / 'missing.yaml')
    path.write_text('frame: [unclosed')
    with pytest.raises(InputError, match='not valid YAML'):
        load_clicks(path)
    path.write_text(yaml.safe_dump({'frame': 'x', 'stamp_ns': 1}))
    with pytest.raises(InputError, match='malformed'):
        load_clicks(path)
    path.write_text('- just a list\n')
    with pytest.raises(InputError, match='mapping'):
        load_clicks(path)


def test_stereo_model_cache_rebuilds_only_when_a_calibration_changes():
    from bodyfit_ros.errors import CalibrationError
    from bodyfit_ros.vision.camera import StereoModelCache

    stereo = rig()
    left, right = stereo.left.calibration, stereo.right.calibration
    cache = StereoModelCache()
    first = cache.get(left, right)
    assert cache.get(left, right) is first
    assert first.baseline_m == pytest.approx(0.12)
    no_baseline = CameraCalibration(320, 240, K, [0] * 5, P=[[300, 0, 160, 0],
                                                             [0, 300, 120, 0], [0, 0, 1, 0]])
    for _ in range(2):
        with pytest.raises(CalibrationError):
            cache.get(left, no_baseline)
    assert cache.get(left, right) is not first


def test_click_sigmas_match_the_scatter_of_noisy_clicks_and_disparities():
    # Monte Carlo: clicks with 2 px noise and depths from disparities with 0.25 px noise,
    # back-projected; their spread across and along the ray is what click_sigmas predicts.
    stereo = rig()
    rng = np.random.default_rng(4)
    target = np.array([0.3, -0.2, 2.7])
    uv = stereo.left.project(target[None])[0]
    disparity = stereo.f_px * stereo.baseline_m / target[2]
    n = 20000
    noisy_uv = uv + rng.normal(0.0, 2.0, (n, 2))
    depth = stereo.f_px * stereo.baseline_m / (disparity + rng.normal(0.0, 0.25, n))
    points = np.array([stereo.left.back_project(noisy_uv[i:i + 1], depth[i],
                                                rectified=True)[0] for i in range(n)])
    view = target / np.linalg.norm(target)
    offsets = points - target
    along_spread = np.std(offsets @ view)
    across_spread = np.std(offsets - np.outer(offsets @ view, view), axis=0)
    across, along = click_sigmas({'neck': target}, stereo.f_px, stereo.baseline_m,
                                 2.0, 0.25, anatomy_sigma_m=0.0)
    # the depth noise also moves a point across the ray by its off-axis angle; the
    # across-ray scatter spans two axes
    assert along['neck'] == pytest.approx(along_spread, rel=0.1)
    assert across['neck'] == pytest.approx(np.sqrt(np.sum(across_spread ** 2) / 2), rel=0.1)
    _, with_anatomy = click_sigmas({'neck': target}, stereo.f_px, stereo.baseline_m, 2.0,
                                   0.25, anatomy_sigma_m=0.05)
    assert with_anatomy['neck'] == pytest.approx(np.hypot(along['neck'], 0.05))
    with pytest.raises(FitError, match='positive'):
        click_sigmas({'neck': target}, 0.0, 0.12, 2.0, 0.25, 0.02)
