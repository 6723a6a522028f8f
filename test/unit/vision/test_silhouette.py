"""Silhouettes on hand-made ray-cast scenes: background models, clean-up, outlines, rays."""

import numpy as np
import pytest

from bodyfit_ros.errors import ImageError, InputError
from bodyfit_ros.vision import silhouette as sil
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.scenes import Ellipsoid, default_person, make_rig, render_view
from bodyfit_ros.vision.stereo import StereoConfig, StereoProcessor


@pytest.fixture(scope='module')
def rig():
    return StereoCameraModel(*make_rig(320, 240, distortion=(-0.08, 0.01, 0, 0, 0),
                                       rotate_rad=0.02))


def person_at(x):
    return [Ellipsoid((x + e.center[0], e.center[1], e.center[2]), e.radii, e.seed)
            for e in default_person()]


def test_learned_background_gives_the_person(rig):
    empties = [render_view(rig.left, [], noise_sigma=2.0, seed=s)[0] for s in range(5)]
    model = sil.ColorBackground.from_frames(empties)
    image, truth, _ = render_view(rig.left, default_person(), noise_sigma=2.0, seed=9)
    mask = sil.clean_mask(model.foreground(image))
    assert sil.iou(mask, truth) >= 0.95


def test_given_background_image_gives_the_person(rig):
    background = render_view(rig.right, [])[0]
    model = sil.ColorBackground.from_image(background)
    image, truth, _ = render_view(rig.right, default_person(), noise_sigma=2.0, seed=3)
    assert sil.iou(sil.clean_mask(model.foreground(image)), truth) >= 0.95


def test_median_background_of_a_moving_person(rig):
    frames = [render_view(rig.left, person_at(x), noise_sigma=2.0, seed=i)[0]
              for i, x in enumerate(np.linspace(-1.2, 1.2, 9))]
    background = sil.median_background(frames)
    empty = render_view(rig.left, [])[0].astype(float)
    assert np.median(np.abs(background - empty)) < 4.0
    image, truth, _ = render_view(rig.left, person_at(0.3), noise_sigma=2.0, seed=20)
    model = sil.ColorBackground.from_image(background)
    assert sil.iou(sil.clean_mask(model.foreground(image)), truth) >= 0.95


def test_disparity_foreground_in_front_of_the_background(rig):
    proc = StereoProcessor(StereoConfig())
    fg = sil.DisparityForeground(rig.f_px * rig.baseline_m)
    for s in range(3):
        left = render_view(rig.left, [], noise_sigma=2.0, seed=s)[0]
        right = render_view(rig.right, [], noise_sigma=2.0, seed=s + 10)[0]
        fg.learn(proc.process(rig, left, right).disparity)
    person = [Ellipsoid((0.0, 0.0, 2.0), (0.35, 0.6, 0.3), seed=5)]
    left, left_truth, _ = render_view(rig.left, person, noise_sigma=2.0, seed=30)
    right, right_truth, _ = render_view(rig.right, person, noise_sigma=2.0, seed=31)
    result = proc.process(rig, left, right)
    mask_rect = sil.clean_mask(fg.foreground(result.disparity))
    left_raw = rig.left.unrectify(mask_rect.astype(np.uint8)).astype(bool)
    right_rect = sil.clean_mask(sil.warp_left_to_right(mask_rect, result.disparity,
                                                       rig.delta_cx))
    right_raw = rig.right.unrectify(right_rect.astype(np.uint8)).astype(bool)
    # disparity edges are blurred by the matching window: a looser bound than colour
    assert sil.iou(left_raw, left_truth) >= 0.85
    assert sil.iou(right_raw, right_truth) >= 0.85


def test_depth_band_without_background():
    fg = sil.DisparityForeground(30.0, sil.DisparityForegroundConfig(min_depth_m=1.0,
                                                                     max_depth_m=3.0))
    d = np.array([[np.nan, 5.0, 15.0, 40.0]], dtype=np.float32)  # depths -, 6, 2, 0.75 m
    np.testing.assert_array_equal(fg.foreground(d), [[False, False, True, False]])


def test_clean_mask_removes_speckles_keeps_the_largest_and_fills_small_holes():
    mask = np.zeros((100, 120), bool)
    mask[20:80, 30:70] = True
    mask[45:48, 45:48] = False         # small hole: filled
    mask[5, 5] = True                   # speckle: removed by the opening
    mask[85:95, 100:110] = True         # second component: dropped
    clean = sil.clean_mask(mask, sil.CleanupConfig(max_hole_area_fraction=0.01))
    expected = np.zeros_like(mask)
    expected[20:80, 30:70] = True
    assert sil.iou(clean, expected) > 0.99
    assert not clean[5, 5] and not clean[90, 105] and clean[46, 46]


def test_large_holes_stay_open():
    ring = np.zeros((100, 100), bool)
    ring[10:90, 10:90] = True
    ring[30:70, 30:70] = False  # a real gap (arm against the body)
    out = sil.fill_holes(ring, max_area_px=100)
    assert not out[50, 50]
    assert sil.fill_holes(ring)[50, 50]


def test_outline_pixels_are_boundary_pixels_of_the_mask():
    mask = np.zeros((60, 80), bool)
    mask[10:40, 20:50] = True
    uv = sil.outline_pixels(mask)
    assert len(uv) == 2 * (30 + 30) - 4
    u, v = uv[:, 0].astype(int), uv[:, 1].astype(int)
    assert mask[v, u].all()
    on_edge = (u == 20) | (u == 49) | (v == 10) | (v == 39)
    assert on_edge.all()
    assert len(sil.outline_pixels(mask, step=4)) == int(np.ceil(len(uv) / 4))
    assert sil.outline_pixels(np.zeros((5, 5), bool)).shape == (0, 2)


def test_outline_rays_graze_the_ellipsoid(rig):
    """Outline rays of a rendered ellipsoid pass just outside/at its surface."""
    e = Ellipsoid((0.1, 0.0, 2.5), (0.3, 0.5, 0.3), seed=4)
    for cam in (rig.left, rig.right):
        _, mask, _ = render_view(cam, [e])
        rays = sil.outline_rays(mask, cam, step=3)
        assert len(rays) > 50
        # minimum algebraic distance of each ray to the ellipsoid ~ 1 (tangent)
        r = np.asarray(e.radii)
        o = (rays.origins - e.center) / r
        d = rays.directions / r
        t = -np.sum(o * d, axis=1) / np.sum(d * d, axis=1)
        closest = np.linalg.norm(o + t[:, None] * d, axis=1)
        assert np.all(closest < 1.0 + 1e-9)      # outline pixels hit the object
        assert np.median(closest) > 0.97          # and only just: they are on its rim


def test_errors_name_what_is_wrong():
    model = sil.ColorBackground.from_image(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ImageError, match='shape'):
        model.foreground(np.zeros((12, 10, 3), np.uint8))
    with pytest.raises(InputError, match='learned nothing'):
        sil.ColorBackground().foreground(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(InputError, match='differ in shape'):
        sil.iou(np.zeros((3, 3)), np.zeros((3, 4)))
    with pytest.raises(InputError, match='no frames'):
        sil.median_background([])
    assert sil.to_mono8(np.array([[True, False]])).tolist() == [[255, 0]]


def test_changing_the_colour_config_takes_effect():
    background = np.full((8, 8, 3), 100, np.uint8)
    image = background.copy()
    image[2:4, 2:4] = 120  # 20 intensity units brighter
    model = sil.ColorBackground.from_image(background)  # spread = min_spread = 4
    assert model.foreground(image).sum() == 4
    model.config = sil.ColorBackgroundConfig(min_spread=10.0)  # 20 / 10 = 2 < threshold 3
    assert model.foreground(image).sum() == 0
