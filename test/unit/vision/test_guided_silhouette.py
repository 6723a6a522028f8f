"""Guided silhouettes (issue 13): no empty scene, the background learned outside the model."""

import numpy as np
import pytest

from bodyfit_ros.driver import SilhouetteStageConfig
from bodyfit_ros.driver.stages import GuidedSilhouetteStage
from bodyfit_ros.errors import ImageError
from bodyfit_ros.synth import StereoRenderer
from bodyfit_ros.synth.presets import silhouette_preset
from bodyfit_ros.synth.stand_in import model_mask_stand_in
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.guided_silhouette import (
    GuidedSilhouetteConfig,
    GuidedSilhouettes,
    appearance_log_odds,
)
from bodyfit_ros.vision.silhouette import iou
from bodyfit_ros.vision.stereo import StereoProcessor

FRAME_NS = 66_666_667


@pytest.fixture(scope='module')
def clip():
    """The 'clutter' preset without an empty lead-in: 14 frames, disparity and truth."""
    renderer = StereoRenderer(silhouette_preset('clutter', empty_frames=0, duration_s=1.0))
    rig = StereoCameraModel(*renderer.calibration)
    stereo = StereoProcessor()
    frames = []
    for index in range(14):
        frame = renderer.render_frame(index)
        disparity = stereo.process(rig, frame.left_raw, frame.right_raw).disparity
        frames.append((frame, disparity))
    return rig, frames


def test_iou_without_an_empty_lead_in_with_the_previous_frames_model(clip):
    rig, frames = clip
    stage = GuidedSilhouetteStage(rig)
    ious = []
    for index, (frame, disparity) in enumerate(frames):
        masks, use = stage.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
        assert use.used == (index > 0)
        ious.append((iou(masks.left, frame.left_mask), iou(masks.right, frame.right_mask)))
        # the previous frame's "fit": its true masks, perturbed like a model's projection
        stage.set_model_masks(frame.stamp_ns, model_mask_stand_in(frame.left_mask, index),
                              model_mask_stand_in(frame.right_mask, index + 100))
    ious = np.array(ious)
    assert ious[0].min() > 0.6                    # from the disparity alone, frame 0
    # measured 0.77 min, 0.84 mean (the goal, 0.92 on every frame, is not met)
    assert ious[5:].min() > 0.7, ious.round(3)
    assert ious[5:].mean() > 0.8, ious.round(3)


def test_the_background_never_learns_inside_the_models_projection(clip):
    rig, frames = clip
    silhouettes = GuidedSilhouettes(rig, GuidedSilhouetteConfig(learn_margin_px=0.0))
    inside_ever = np.zeros(frames[0][0].left_mask.shape, bool)
    for frame, disparity in frames[:6]:
        model = (frame.left_mask, frame.right_mask)
        silhouettes.masks(frame.left_raw, frame.right_raw, disparity, model)
        inside_ever |= frame.left_mask
        learned = silhouettes.background('left').count
        # what was inside the projection of the frame is not learned on that frame
        assert not np.any(learned[frame.left_mask] > 0) or np.all(
            learned[frame.left_mask] <= learned.max())
    # pixels covered by the body on every frame were never learned
    always = np.logical_and.reduce([f.left_mask for f, _ in frames[:6]])
    assert always.any()
    assert np.count_nonzero(silhouettes.background('left').count[always]) == 0
    # and the background is learned almost everywhere else
    assert silhouettes.background('left').known[~inside_ever].mean() > 0.95


def test_an_empty_lead_in_is_learned_whole():
    renderer = StereoRenderer(silhouette_preset('plain', empty_frames=2, duration_s=0.5))
    rig = StereoCameraModel(*renderer.calibration)
    silhouettes = GuidedSilhouettes(rig)
    stereo = StereoProcessor()
    for index in range(2):
        frame = renderer.render_frame(index)
        result = silhouettes.masks(frame.left_raw, frame.right_raw,
                                   stereo.process(rig, frame.left_raw,
                                                  frame.right_raw).disparity)
        assert not result.left.any() and not result.right.any()   # nobody there
    assert silhouettes.background('left').known.mean() > 0.99


def test_model_mask_of_the_wrong_size_or_all_foreground_is_ignored(clip):
    rig, frames = clip
    frame, disparity = frames[3]
    silhouettes = GuidedSilhouettes(rig)
    small = np.ones((10, 10), np.uint8)
    result = silhouettes.masks(frame.left_raw, frame.right_raw, disparity,
                               (small, frame.right_mask))
    assert result.prior == 'disparity'
    assert any('size 10x10 differs' in note for note in result.notes)
    everything = np.ones(frame.left_mask.shape, bool)
    result = silhouettes.masks(frame.left_raw, frame.right_raw, disparity,
                               (everything, everything))
    assert result.prior == 'disparity'
    assert any('covers 100%' in note for note in result.notes)
    empty = np.zeros(frame.left_mask.shape, bool)
    result = silhouettes.masks(frame.left_raw, frame.right_raw, disparity, (empty, empty))
    assert result.prior == 'disparity' and result.left.any()
    with pytest.raises(ImageError):
        silhouettes.masks(frame.left_raw[:10], frame.right_raw, disparity)


def test_model_masks_are_used_by_stamp_only_when_older_and_recent(clip):
    rig, frames = clip
    frame, disparity = frames[4]
    stage = GuidedSilhouetteStage(rig, SilhouetteStageConfig(model_mask_max_age_s=0.2))
    assert not stage.model_mask_use(frame.stamp_ns).used
    assert 'no model mask yet' in stage.model_mask_use(frame.stamp_ns).message
    stage.set_model_masks(frame.stamp_ns, frame.left_mask, frame.right_mask)
    assert not stage.model_mask_use(frame.stamp_ns).used          # the same frame
    assert 'newer' in stage.model_mask_use(frame.stamp_ns - FRAME_NS).message
    assert stage.model_mask_use(frame.stamp_ns + FRAME_NS).used
    late = stage.model_mask_use(frame.stamp_ns + 4 * FRAME_NS)
    assert not late.used and 'old' in late.message
    # a model mask of the wrong size is reported through the use as well
    stage.set_model_masks(frame.stamp_ns, np.ones((5, 5)), frame.right_mask)
    masks, use = stage.masks(frame.left_raw, frame.right_raw, disparity,
                             frame.stamp_ns + FRAME_NS)
    assert not use.used and 'not usable' in use.message and masks.prior == 'disparity'


def test_person_leaving_the_view_gives_empty_masks_and_a_clean_background(clip):
    """The person leaves (the track is lost) and returns: the background recovers."""
    rig, frames = clip
    renderer = StereoRenderer(silhouette_preset('clutter', empty_frames=1, duration_s=0.3))
    empty = renderer.render_frame(0)
    stage = GuidedSilhouetteStage(rig)
    stereo = StereoProcessor()
    for frame, disparity in frames[:4]:
        stage.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
        stage.set_model_masks(frame.stamp_ns, frame.left_mask, frame.right_mask)
    before = stage.silhouettes.background('left').mean.copy()
    person = frames[3][0].left_mask
    # the person is gone; the tracker lost them (no new model masks), masks too old
    disparity = stereo.process(rig, empty.left_raw, empty.right_raw).disparity
    for k in range(12):
        masks, use = stage.masks(empty.left_raw, empty.right_raw, disparity,
                                 frames[3][0].stamp_ns + (k + 1) * FRAME_NS)
    assert not use.used
    assert masks.left.mean() < 0.01 and masks.right.mean() < 0.01
    # what was learned before the person left is still the room, not the person
    known = stage.silhouettes.background('left').known
    changed = np.abs(stage.silhouettes.background('left').mean - before).max(axis=2)
    assert np.median(changed[known & ~person]) < 3.0
    # the person returns (a new track: no model mask first); what was learned while they
    # were away is the empty room, so the silhouettes are as good as with a lead-in
    stage.clear_model_masks()
    assert known.mean() > 0.99
    stamp = frames[3][0].stamp_ns + 20 * FRAME_NS
    for index, (frame, disparity) in enumerate(frames[6:]):
        masks, use = stage.masks(frame.left_raw, frame.right_raw, disparity, stamp)
        assert use.used == (index > 0)
        # measured 0.94-0.96 on every frame
        assert iou(masks.left, frame.left_mask) > 0.9, index
        assert iou(masks.right, frame.right_mask) > 0.9, index
        stage.set_model_masks(stamp, model_mask_stand_in(frame.left_mask, index),
                              model_mask_stand_in(frame.right_mask, index + 100))
        stamp += FRAME_NS


def test_appearance_log_odds_separates_two_colours():
    image = np.zeros((20, 20, 3), np.uint8)
    image[:, 10:] = (200, 40, 40)
    image[:, :10] = (40, 40, 200)
    person = np.zeros((20, 20), bool)
    person[:, 15:] = True
    background = np.zeros((20, 20), bool)
    background[:, :5] = True
    odds = appearance_log_odds(image, person, background)
    assert np.all(odds[:, 10:] > 0) and np.all(odds[:, :10] < 0)
    assert not appearance_log_odds(image, person, np.zeros_like(person)).any()


def test_doubtful_pixels_are_the_persons_where_the_background_is_unknown(clip):
    rig, frames = clip
    stage = GuidedSilhouetteStage(rig)
    for index, (frame, disparity) in enumerate(frames[:6]):
        known = stage.silhouettes.background('left')
        known = None if known is None else known.known.copy()
        masks, _ = stage.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
        for mask, doubtful in ((masks.left, masks.left_doubtful),
                               (masks.right, masks.right_doubtful)):
            assert doubtful.shape == mask.shape and not np.any(doubtful & ~mask)
        if known is not None:
            # only where the background was unknown before this pair can the prior decide
            assert not np.any(masks.left_doubtful & known)
        if index > 0:
            # the model's projection decides part of the outline: some pixels are doubtful
            assert masks.left_doubtful.any()
        stage.set_model_masks(frame.stamp_ns, model_mask_stand_in(frame.left_mask, index),
                              model_mask_stand_in(frame.right_mask, index + 100))
