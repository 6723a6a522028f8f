"""Stereo and silhouettes on the project's rendered sequences (bodyfit_ros.synth) vs truth."""

import cv2
import numpy as np
import pytest

from bodyfit_ros.synth import SequenceConfig, render_sequence
from bodyfit_ros.vision import silhouette as sil
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.disparity_silhouette import DisparitySilhouette
from bodyfit_ros.vision.stereo import StereoConfig, StereoProcessor

SIDES = ('left', 'right')


@pytest.fixture(scope='module')
def sequence():
    # the default motion (arms, walk with a turn, bend and squat), every 3rd frame
    seq = render_sequence(SequenceConfig(empty_frames=4, max_frames=70))
    return seq


def person_frames(seq, step=3):
    return [f for f in seq.frames if f.keypoints is not None][::step]


@pytest.mark.parametrize('strategy', ['learned', 'given'])
def test_colour_background_silhouettes_match_the_rendered_masks(sequence, strategy):
    empties = [f for f in sequence.frames if f.keypoints is None]
    for side in SIDES:
        if strategy == 'learned':
            model = sil.ColorBackground.from_frames([getattr(f, f'{side}_raw') for f in empties])
        else:
            model = sil.ColorBackground.from_image(getattr(sequence, f'{side}_background'))
        ious = [sil.iou(sil.clean_mask(model.foreground(getattr(f, f'{side}_raw'))),
                        getattr(f, f'{side}_mask')) for f in person_frames(sequence)]
        assert min(ious) >= 0.95, (side, np.round(ious, 3))


def test_stereo_depth_on_the_person(sequence):
    rig = StereoCameraModel(*sequence.calibration)
    proc = StereoProcessor(StereoConfig())
    errors = []
    for f in person_frames(sequence, step=8):
        result = proc.process(rig, f.left_raw, f.right_raw)
        truth = rig.left.rectify(f.left_depth.astype(np.float32), cv2.INTER_NEAREST)
        z = result.points[..., 2]
        on_person = np.isfinite(truth)
        ok = on_person & np.isfinite(z)
        assert ok.sum() > 0.9 * on_person.sum()
        errors.append(np.median(np.abs(z[ok] - truth[ok])))
    # f = 250 px, B = 0.12 m, Z = 2.7 m: one pixel of disparity is ~0.24 m of depth
    assert np.median(errors) < 0.08, errors


def test_disparity_silhouettes_match_the_rendered_masks(sequence):
    """Strategy (b): depth decides where the person is (floor by height), appearance the edge."""
    rig = StereoCameraModel(*sequence.calibration)
    proc = StereoProcessor(StereoConfig())
    model = DisparitySilhouette(rig)
    bare = sil.DisparityForeground(rig.f_px * rig.baseline_m)
    for f in sequence.frames:
        if f.keypoints is None:
            disparity = proc.process(rig, f.left_raw, f.right_raw).disparity
            model.learn(disparity, f.left_raw, f.right_raw)
            bare.learn(disparity)
    assert model.floor is not None
    ious, coarse = [], []
    for f in person_frames(sequence, step=4):
        disparity = proc.process(rig, f.left_raw, f.right_raw).disparity
        left, right = model.masks(disparity, f.left_raw, f.right_raw)
        ious += [sil.iou(left, f.left_mask), sil.iou(right, f.right_mask)]
        # without the images: the coarse depth masks, blurred by the matching window
        left = rig.left.unrectify(model.coarse(disparity).astype(np.uint8)).astype(bool)
        coarse.append(sil.iou(left, f.left_mask))
        # the floor test keeps the feet and shins the bare margin test loses
        assert np.mean(left[f.left_mask]) > np.mean(rig.left.unrectify(sil.clean_mask(
            bare.foreground(disparity)).astype(np.uint8)).astype(bool)[f.left_mask])
    assert min(ious) >= 0.95, np.round(ious, 3)
    assert max(coarse) < 0.9, np.round(coarse, 3)


def test_outline_rays_pass_through_the_rendered_outline(sequence):
    rig = StereoCameraModel(*sequence.calibration)
    f = person_frames(sequence)[5]
    for side, cam in zip(SIDES, (rig.left, rig.right), strict=True):
        mask = getattr(f, f'{side}_mask')
        rays = sil.outline_rays(mask, cam, step=5)
        uv = sil.outline_pixels(mask, step=5)
        # a point far along each ray projects back onto its outline pixel
        back = cam.project(rays.origins + 3.0 * rays.directions)
        np.testing.assert_allclose(back, uv, atol=1e-3)
