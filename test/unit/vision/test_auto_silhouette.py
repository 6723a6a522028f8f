"""The default ``auto`` silhouettes: the empty scene's background if there is one, else guided."""

from dataclasses import replace

import numpy as np
import pytest

from bodyfit_ros.driver import SilhouetteStageConfig
from bodyfit_ros.driver.stages import (
    PRIOR_BACKGROUND,
    AutoSilhouetteStage,
    CameraSilhouette,
    GuidedSilhouetteStage,
)
from bodyfit_ros.synth import StereoRenderer
from bodyfit_ros.synth.presets import silhouette_preset
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.silhouette import iou
from bodyfit_ros.vision.stereo import StereoProcessor

LEARN_FRAMES = 3


def _config(learn_frames: int = LEARN_FRAMES) -> SilhouetteStageConfig:
    base = SilhouetteStageConfig()
    return replace(base, background=replace(base.background, learn_frames=learn_frames))


def _rendered(preset: str, empty_frames: int, frames: int):
    renderer = StereoRenderer(silhouette_preset(preset, empty_frames=empty_frames,
                                                duration_s=0.6))
    rig = StereoCameraModel(*renderer.calibration)
    stereo = StereoProcessor()
    out = []
    for index in range(frames):
        frame = renderer.render_frame(index)
        out.append((frame, stereo.process(rig, frame.left_raw, frame.right_raw).disparity))
    return rig, out


@pytest.fixture(scope='module')
def with_lead_in():
    return _rendered('clutter', empty_frames=LEARN_FRAMES, frames=LEARN_FRAMES + 3)


@pytest.fixture(scope='module')
def without_lead_in():
    return _rendered('clutter', empty_frames=0, frames=4)


def test_an_empty_lead_in_gives_the_colour_background_exactly(with_lead_in):
    rig, frames = with_lead_in
    auto = AutoSilhouetteStage(rig, _config())
    colour = {side: CameraSilhouette(_config()) for side in ('left', 'right')}
    for index, (frame, disparity) in enumerate(frames):
        out = auto.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
        expected = (colour['left'].mask(frame.left_raw), colour['right'].mask(frame.right_raw))
        if index < LEARN_FRAMES:
            assert out is None and expected[0] is None
            continue
        assert auto.method == 'background', auto.reason
        masks, use = out
        assert masks.prior == PRIOR_BACKGROUND and not use.used
        np.testing.assert_array_equal(masks.left, expected[0])
        np.testing.assert_array_equal(masks.right, expected[1])
        assert iou(masks.left, frame.left_mask) > 0.9


def test_a_person_in_view_from_the_first_pair_gives_the_guided_silhouettes(without_lead_in):
    rig, frames = without_lead_in
    auto = AutoSilhouetteStage(rig, _config())
    guided = GuidedSilhouetteStage(rig, _config())
    for frame, disparity in frames:
        masks, use = auto.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
        assert auto.method == 'guided', auto.reason
        expected, _ = guided.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
        np.testing.assert_array_equal(masks.left, expected.left)
        np.testing.assert_array_equal(masks.right, expected.right)
        # the colour background would have learned the person; these find them
        assert iou(masks.left, frame.left_mask) > 0.5
    assert 'after 0 empty pair' in auto.reason, auto.reason


def test_a_person_who_enters_during_the_lead_in_ends_it(with_lead_in):
    rig, empty = with_lead_in
    auto = AutoSilhouetteStage(rig, _config())
    frame, disparity = empty[0]
    assert auto.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns) is None
    assert auto.method is None
    # the person in front of the scene after one empty pair of three: that pair's colour
    # background, as for a clicked pair (a lead-in whose first pairs were lost, live)
    frame, disparity = empty[LEARN_FRAMES]           # the first pair with the person
    out = auto.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
    assert auto.method == 'background', auto.reason
    assert 'from 1 empty pair(s) before the person came into view' in auto.reason
    assert out is not None and iou(out[0].left, frame.left_mask) > 0.8


def test_the_clicked_pair_ends_the_lead_in_or_starts_guided(with_lead_in, without_lead_in):
    rig, empty = with_lead_in
    _, person = without_lead_in
    # clicked on the very first pair: nothing empty seen, guided
    auto = AutoSilhouetteStage(rig, _config())
    frame, disparity = person[0]
    out = auto.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns,
                     person_in_view=True)
    assert out is not None and auto.method == 'guided'
    # clicked after one empty pair of three: the colour background of that one pair
    auto = AutoSilhouetteStage(rig, _config())
    frame, disparity = empty[0]
    auto.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
    frame, disparity = empty[LEARN_FRAMES]           # the first pair with the person
    out = auto.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns,
                     person_in_view=True)
    assert auto.method == 'background' and 'before the clicked one' in auto.reason
    assert out is not None and iou(out[0].left, frame.left_mask) > 0.8   # one frame: 0.87


def test_given_background_images_settle_on_the_colour_background(with_lead_in):
    rig, frames = with_lead_in
    backgrounds = (frames[0][0].left_raw, frames[0][0].right_raw)
    auto = AutoSilhouetteStage(rig, _config(), backgrounds)
    assert auto.method == 'background'
    frame, disparity = frames[LEARN_FRAMES]
    masks, _ = auto.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
    expected = CameraSilhouette(_config(), backgrounds[0]).mask(frame.left_raw)
    np.testing.assert_array_equal(masks.left, expected)
    assert iou(masks.left, frame.left_mask) > 0.8          # one image of the scene: 0.87
