"""The next pair's stereo in the driver's worker thread changes no result."""

from dataclasses import replace

import numpy as np
import pytest

from bodyfit_ros.driver import DriverConfig, StereoFrameDriver
from bodyfit_ros.model.default_body import default_body
from bodyfit_ros.synth import MotionSegment, SequenceConfig, StereoRenderer
from bodyfit_ros.tools.synthetic_eval import simulated_clicks

SEQUENCE = SequenceConfig(motion=(MotionSegment('arms', 4 / 15.0),), fps=15, empty_frames=2)


def _driver(renderer, method: str) -> StereoFrameDriver:
    base = DriverConfig()
    silhouettes = replace(base.silhouettes, method=method,
                          background=replace(base.silhouettes.background, learn_frames=2))
    return StereoFrameDriver(default_body(), *renderer.calibration,
                             replace(base, silhouettes=silhouettes),
                             clicks=simulated_clicks(renderer, 2, 2.0, 0))


def _compare(one, other):
    assert one.state == other.state
    if one.estimate is None or one.estimate.pose is None:
        assert other.estimate is None or other.estimate.pose is None
    else:
        np.testing.assert_array_equal(one.estimate.pose, other.estimate.pose)
        np.testing.assert_array_equal(one.estimate.keypoints, other.estimate.keypoints)


@pytest.mark.parametrize('method', ['auto', 'background'])
def test_stereo_ahead_gives_the_same_track(method):
    renderer = StereoRenderer(SEQUENCE)
    frames = [renderer.render_frame(i) for i in range(SEQUENCE.frame_count)]
    alone, ahead = _driver(renderer, method), _driver(renderer, method)
    tracked = 0
    try:
        for k, frame in enumerate(frames):
            following = frames[k + 1] if k + 1 < len(frames) else None
            want = alone.process(frame.left_raw, frame.right_raw, frame.stamp_ns)
            got = ahead.process(frame.left_raw, frame.right_raw, frame.stamp_ns,
                                next_pair=None if following is None else (
                                    following.left_raw, following.right_raw,
                                    following.stamp_ns))
            _compare(want.frame, got.frame)
            if want.stereo is not None:
                np.testing.assert_array_equal(want.stereo.disparity, got.stereo.disparity)
            tracked += want.frame.has_pose
    finally:
        ahead.close()
    assert tracked >= 3


def test_a_pair_other_than_the_one_announced_is_matched_here():
    """The announced pair is skipped: the pair that comes is matched in this thread."""
    renderer = StereoRenderer(SEQUENCE)
    frames = [renderer.render_frame(i) for i in range(SEQUENCE.frame_count)]
    alone, ahead = _driver(renderer, 'auto'), _driver(renderer, 'auto')
    try:
        for k in (0, 1, 2):
            frame, announced = frames[k], frames[k + 1]
            alone.process(frame.left_raw, frame.right_raw, frame.stamp_ns)
            ahead.process(frame.left_raw, frame.right_raw, frame.stamp_ns,
                          next_pair=(announced.left_raw, announced.right_raw,
                                     announced.stamp_ns))
        # Frame 3 was announced; frame 4 comes instead (frame 3 dropped on both).
        frame = frames[4]
        want = alone.process(frame.left_raw, frame.right_raw, frame.stamp_ns)
        got = ahead.process(frame.left_raw, frame.right_raw, frame.stamp_ns)
        _compare(want.frame, got.frame)
        assert want.frame.has_pose and not ahead._ahead
    finally:
        ahead.close()
