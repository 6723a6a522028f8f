"""Silhouette streams gone bad reach the tracking stage (issue 13): a status, no crash."""

from dataclasses import replace

import numpy as np
import pytest

from bodyfit_ros.driver import DriverConfig, StereoFrameDriver, cloud_as_published
from bodyfit_ros.fit.tracker import TrackState
from bodyfit_ros.model.default_body import default_body
from bodyfit_ros.synth import MotionSegment, SequenceConfig, StereoRenderer
from bodyfit_ros.tools.synthetic_eval import simulated_clicks

#: Frames whose silhouettes are replaced: all foreground, then empty.
ALL_FOREGROUND, EMPTY = (4, 5), (6,)


def _error_m(frame_result, truth) -> float:
    """Mean distance of the tracked to the true key points, metres."""
    return float(np.mean(np.linalg.norm(frame_result.keypoints - np.asarray(truth), axis=1)))


@pytest.fixture(scope='module')
def run():
    """The person stands in view from frame 0 (guided silhouettes); frames 4-6 get bad masks."""
    sequence = SequenceConfig(motion=(MotionSegment('stand', 0.6),), fps=15, empty_frames=0)
    renderer = StereoRenderer(sequence)
    base = DriverConfig()
    config = replace(base, silhouettes=replace(base.silhouettes, method='guided'))
    driver = StereoFrameDriver(default_body(), *renderer.calibration, config,
                               clicks=simulated_clicks(renderer, 0, 2.0, 0))
    results = []
    for index in range(sequence.frame_count):
        frame = renderer.render_frame(index)
        if index in ALL_FOREGROUND + EMPTY:
            stereo = driver.stereo.process(driver.stereo_model, frame.left_raw, frame.right_raw)
            value = 255 if index in ALL_FOREGROUND else 0
            mask = np.full(frame.left_mask.shape, value, np.uint8)
            result = driver.tracking.track(driver.stereo_model,
                                           cloud_as_published(stereo, organized=True),
                                           mask, mask, frame.stamp_ns)
        else:
            result = driver.process(frame.left_raw, frame.right_raw, frame.stamp_ns).frame
        results.append((result, frame.keypoints))
    return results


def test_an_all_foreground_silhouette_is_ignored_and_said_so(run):
    for index in ALL_FOREGROUND:
        result, truth = run[index]
        messages = [p.message for p in result.problems]
        assert any('left silhouette ignored: it covers 100%' in m for m in messages), messages
        assert any('right silhouette ignored: it covers 100%' in m for m in messages)
        # fitted to the points near the predicted body instead: still on the person
        assert result.state is TrackState.TRACKING
        assert _error_m(result, truth) < 0.12


def test_an_empty_silhouette_says_nobody_and_the_track_resumes(run):
    result, _ = run[EMPTY[0]]
    assert result.state is TrackState.LOST and result.has_pose
    assert any('silhouettes are empty' in p.message for p in result.problems)
    after = [r for r, _ in run[EMPTY[0] + 1:]]
    assert after and all(r.state is TrackState.TRACKING for r in after)
    assert _error_m(*run[-1]) < 0.12
