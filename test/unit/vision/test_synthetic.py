"""Stereo and silhouettes on the project's rendered sequences (bodyfit_ros.synth) vs truth."""

import cv2
import numpy as np
import pytest

from bodyfit_ros.synth import SequenceConfig, render_sequence
from bodyfit_ros.vision import silhouette as sil
from bodyfit_ros.vision.camera import StereoCameraModel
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


def test_disparity_silhouettes_cover_the_person(sequence):
    """The disparity cue finds the person but its edges are blurred by the matching window."""
    rig = StereoCameraModel(*sequence.calibration)
    proc = StereoProcessor(StereoConfig())
    model = sil.DisparityForeground(rig.f_px * rig.baseline_m)
    for f in sequence.frames:
        if f.keypoints is None:
            model.learn(proc.process(rig, f.left_raw, f.right_raw).disparity)
    for f in person_frames(sequence, step=10):
        result = proc.process(rig, f.left_raw, f.right_raw)
        mask = sil.clean_mask(model.foreground(result.disparity))
        left = rig.left.unrectify(mask.astype(np.uint8)).astype(bool)
        right = rig.right.unrectify(sil.clean_mask(sil.warp_left_to_right(
            mask, result.disparity, rig.delta_cx)).astype(np.uint8)).astype(bool)
        assert sil.iou(left, f.left_mask) >= 0.6
        assert sil.iou(right, f.right_mask) >= 0.6
        # most person pixels are found (the excess is the fattened border)
        assert np.mean(left[f.left_mask]) >= 0.8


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
