"""Strategy (b): DisparitySilhouette on hand-made disparity maps and ray-cast scenes."""

import numpy as np
import pytest

from bodyfit_ros.errors import ImageError, InputError
from bodyfit_ros.vision import silhouette as sil
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.disparity_silhouette import (
    DisparitySilhouette,
    DisparitySilhouetteConfig,
)
from bodyfit_ros.vision.scenes import default_person, make_rig, render_view
from bodyfit_ros.vision.stereo import StereoConfig, StereoProcessor

CAMERA_HEIGHT_M = 1.15
WALL_M = 4.6


@pytest.fixture(scope='module')
def plain_rig():
    return StereoCameraModel(*make_rig(320, 240))


def floor_scene(rig, person=None, noise_px=0.05, seed=0):
    """Disparity of a floor (``y = CAMERA_HEIGHT_M``) meeting a wall; optionally a slab.

    The slab stands on the floor at 3 m (x in ±0.2 m, from y = -0.6 m down to the floor):
    near the floor its disparity exceeds the floor's behind it by less than 2 px.
    """
    w, h = rig.size
    c = rig.left
    fb = rig.f_px * rig.baseline_m
    v = np.arange(h, dtype=float)[:, None] - c.cy
    with np.errstate(divide='ignore'):
        d_floor = np.where(v > 0, fb * v / (c.fy * CAMERA_HEIGHT_M), 0.0)
    d = np.maximum(np.broadcast_to(d_floor, (h, w)), fb / WALL_M)
    truth = np.zeros((h, w), bool)
    if person is not None:
        z = person
        u = np.arange(w, dtype=float)[None, :] - c.cx
        x, y = u * z / c.fx, np.broadcast_to(v * z / c.fy, (h, w))
        truth = (np.abs(x) <= 0.2) & (y >= -0.6) & (y <= CAMERA_HEIGHT_M)
        d = np.where(truth, fb / z, d)
    rng = np.random.default_rng(seed)
    return (d + rng.normal(0.0, noise_px, d.shape)).astype(np.float32), truth


def test_floor_is_found_and_the_parts_near_it_are_kept(plain_rig):
    model = DisparitySilhouette(plain_rig)
    bare = sil.DisparityForeground(plain_rig.f_px * plain_rig.baseline_m)
    for s in range(3):
        empty, _ = floor_scene(plain_rig, noise_px=0.02, seed=s)
        model.learn(empty)
        bare.learn(empty)
    plane = model.floor
    assert plane is not None
    np.testing.assert_allclose(plane.normal, [0.0, -1.0, 0.0], atol=0.02)
    assert plane.offset == pytest.approx(-CAMERA_HEIGHT_M, abs=0.02)

    disparity, truth = floor_scene(plain_rig, person=3.0, seed=9)
    points = plain_rig.points_from_disparity(floor_scene(plain_rig, 3.0, noise_px=0)[0])
    high = truth & (CAMERA_HEIGHT_M - points[..., 1] > 0.06)  # 6 cm and more above the floor
    low_part = high & (points[..., 1] > CAMERA_HEIGHT_M - 0.2)  # the lowest 20 cm of it
    ours = model.coarse(disparity)
    theirs = sil.clean_mask(bare.foreground(disparity))
    # the margin test loses the shins; the height test keeps them and no floor pixel
    assert np.mean(theirs[low_part]) < 0.3
    assert np.mean(ours[low_part]) > 0.97
    assert np.mean(ours[high]) > 0.99
    assert not ours[~truth].any()
    assert sil.iou(ours, truth) > 0.97


def test_without_floor_handling_the_margin_test_is_unchanged(plain_rig):
    model = DisparitySilhouette(plain_rig, DisparitySilhouetteConfig(floor=False))
    bare = sil.DisparityForeground(plain_rig.f_px * plain_rig.baseline_m)
    for s in range(2):
        empty, _ = floor_scene(plain_rig, seed=s)
        model.learn(empty)
        bare.learn(empty)
    disparity, _ = floor_scene(plain_rig, person=3.0, seed=4)
    assert model.floor is None
    np.testing.assert_array_equal(model.coarse(disparity),
                                  sil.clean_mask(bare.foreground(disparity)))


@pytest.fixture(scope='module')
def scene():
    rig = StereoCameraModel(*make_rig(320, 240, distortion=(-0.08, 0.01, 0, 0, 0),
                                      rotate_rad=0.02))
    proc = StereoProcessor(StereoConfig())
    empties = []
    for s in range(3):
        left = render_view(rig.left, [], noise_sigma=2.0, seed=s)[0]
        right = render_view(rig.right, [], noise_sigma=2.0, seed=s + 10)[0]
        empties.append((proc.process(rig, left, right).disparity, left, right))
    left, left_truth, _ = render_view(rig.left, default_person(), noise_sigma=2.0, seed=30)
    right, right_truth, _ = render_view(rig.right, default_person(), noise_sigma=2.0,
                                        seed=31)
    return {'rig': rig, 'proc': proc, 'empties': empties, 'images': (left, right),
            'truth': (left_truth, right_truth),
            'disparity': proc.process(rig, left, right).disparity}


def learned(scene, config=None):
    model = DisparitySilhouette(scene['rig'], config)
    for d, left, right in scene['empties']:
        model.learn(d, left, right)
    return model


def test_edges_from_the_empty_scene_reach_the_rendered_outline(scene):
    model = learned(scene)
    coarse = model.masks(scene['disparity'])  # no images: the coarse masks
    refined = model.masks(scene['disparity'], *scene['images'])
    for side in range(2):
        assert sil.iou(coarse[side], scene['truth'][side]) < 0.93  # the blurred outline
        assert sil.iou(refined[side], scene['truth'][side]) >= 0.95
    # refine_edges off: the coarse masks even with images
    off = learned(scene, DisparitySilhouetteConfig(refine_edges=False))
    for a, b in zip(off.masks(scene['disparity'], *scene['images']), coarse, strict=True):
        np.testing.assert_array_equal(a, b)


def test_appearance_changes_away_from_the_person_are_ignored(scene):
    """A lit patch on the wall: the colour model alone takes it, the depth gate does not."""
    left, right = (img.copy() for img in scene['images'])
    for img in (left, right):
        img[:, :90] = np.clip(img[:, :90].astype(int) + 60, 0, 255).astype(np.uint8)
    colour = sil.ColorBackground.from_frames([e[1] for e in scene['empties']])
    alone = sil.clean_mask(colour.foreground(left))
    assert sil.iou(alone, scene['truth'][0]) < 0.5
    model = learned(scene)
    for mask, truth in zip(model.masks(scene['disparity'], left, right), scene['truth'],
                           strict=True):
        assert sil.iou(mask, truth) >= 0.95


def test_bad_input_names_what_is_wrong(scene):
    model = learned(scene)
    with pytest.raises(ImageError, match='disparity is 10x5'):
        model.learn(np.zeros((5, 10), np.float32))
    with pytest.raises(ImageError, match='left image'):
        model.learn(scene['disparity'], np.zeros((5, 10, 3), np.uint8))
    with pytest.raises(ImageError, match='empty-scene model'):
        model.masks(scene['disparity'], scene['images'][0][..., 0])
    with pytest.raises(InputError, match='search_radius_px'):
        DisparitySilhouetteConfig(search_radius_px=-1)
    with pytest.raises(InputError, match='reach_px'):
        DisparitySilhouetteConfig(reach_px=-1)
    with pytest.raises(InputError, match='color_threshold'):
        DisparitySilhouetteConfig(color_threshold=0.0)
    with pytest.raises(InputError, match='floor_min_height_m'):
        DisparitySilhouetteConfig(floor_min_height_m=-0.1)
