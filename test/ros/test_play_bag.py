"""play_bag over loopback: a separate player process, a subscriber in the test process."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bodyfit_ros.synth import MotionSegment, SequenceConfig, StereoRenderer, StereoRigConfig
from bodyfit_ros.tools.bagio import BagWriter

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
CONFIG = SequenceConfig(motion=(MotionSegment('arms', 0.5),), empty_frames=1, fps=10.0,
                        rig=StereoRigConfig(width_px=64, height_px=48))


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    renderer = StereoRenderer(CONFIG)
    frames = [renderer.render_frame(i) for i in range(CONFIG.frame_count)]
    path = tmp_path_factory.mktemp('play') / 'bag'
    with BagWriter(path) as writer:
        for frame in frames:
            writer.write_stereo_pair(frame.stamp_ns, frame.left_raw, frame.right_raw,
                                     renderer.calibration)
    return path, frames


def _player(*args):
    env = dict(os.environ)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    env['PYTHONPATH'] = str(REPO)
    env['PYTHONUNBUFFERED'] = '1'
    return subprocess.Popen([sys.executable, '-m', 'bodyfit_ros.tools.play_bag', *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, cwd=REPO)


class Subscriber:
    def __init__(self, topics):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, Image

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('play_bag_test', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received = {t: [] for t in topics}
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        for topic in topics:
            cls = CameraInfo if topic.endswith('camera_info') else Image
            self.node.create_subscription(
                cls, topic, lambda m, t=topic: self.received[t].append(m), qos)

    def spin_until(self, done, timeout_s=40.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not done():
            self.executor.spin_once(timeout_sec=0.05)
        return done()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def _stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_play_publishes_the_chosen_topics_in_order(bag):
    path, frames = bag
    left, right, info, other = ('/stereo/left/image_raw', '/stereo/right/image_raw',
                                '/stereo/left/camera_info', '/stereo/right/camera_info')
    sub = Subscriber([left, right, info, other])
    player = _player(path, '--rate', '4', '--wait-subscribers', '30', '--delay', '0.3',
                     '--topics', left, right, info)
    try:
        n = len(frames)
        assert sub.spin_until(lambda: len(sub.received[left]) == n
                              and len(sub.received[right]) == n
                              and len(sub.received[info]) == n), {
                                  t: len(v) for t, v in sub.received.items()}
        out, _ = player.communicate(timeout=30)
        assert player.returncode == 0, out.decode(errors='replace')
        sub.spin_until(lambda: False, timeout_s=0.3)
    finally:
        if player.poll() is None:
            player.send_signal(signal.SIGINT)
            player.wait(15)
        sub.close()
    assert [_stamp(m) for m in sub.received[left]] == [f.stamp_ns for f in frames]
    for msg, frame in zip(sub.received[left], frames, strict=True):
        assert msg.encoding == 'rgb8' and msg.header.frame_id == 'stereo_left_optical_frame'
        assert np.array_equal(np.frombuffer(bytes(msg.data), np.uint8), frame.left_raw.ravel())
    assert np.allclose(sub.received[info][0].p, StereoRenderer(CONFIG).calibration[0].P.ravel())
    assert sub.received[other] == []  # not chosen: never published
    assert f'published {3 * len(frames)} messages' in out.decode()


def test_loop_repeats_until_sigint(bag):
    path, frames = bag
    left = '/stereo/left/image_raw'
    sub = Subscriber([left])
    player = _player(path, '--rate', '10', '--loop', '--wait-subscribers', '30',
                     '--delay', '0.3', '--topics', left)
    try:
        assert sub.spin_until(lambda: len(sub.received[left]) >= 2 * len(frames) + 1)
    finally:
        player.send_signal(signal.SIGINT)
        out, _ = player.communicate(timeout=20)
        sub.close()
    assert player.returncode == 0, out.decode(errors='replace')
    stamps = [_stamp(m) for m in sub.received[left]]
    n = len(frames)
    assert stamps[:n] == stamps[n:2 * n] == [f.stamp_ns for f in frames]


def test_ros_remapping_applies(bag):
    path, frames = bag
    sub = Subscriber(['/cam/left/image_raw'])
    player = _player(path, '--rate', '10', '--wait-subscribers', '30', '--delay', '0.3',
                     '--topics', '/stereo/left/image_raw', '--ros-args', '-r',
                     '/stereo/left/image_raw:=/cam/left/image_raw')
    try:
        assert sub.spin_until(lambda: len(sub.received['/cam/left/image_raw']) == len(frames))
        out, _ = player.communicate(timeout=30)
    finally:
        if player.poll() is None:
            player.send_signal(signal.SIGINT)
            player.wait(15)
        sub.close()
    assert player.returncode == 0, out.decode(errors='replace')


def test_bad_arguments_exit_2_with_one_line(bag, tmp_path):
    path, _ = bag
    for args, message in (([tmp_path / 'none'], 'bag not found'),
                          ([path, '--topics', '/nope'], 'lacks topic(s) /nope'),
                          ([path, '--rate', '0'], '--rate must be positive')):
        result = subprocess.run([sys.executable, '-m', 'bodyfit_ros.tools.play_bag',
                                 *map(str, args)], capture_output=True, text=True,
                                env={**os.environ, 'PYTHONPATH': str(REPO)}, cwd=REPO,
                                timeout=60)
        assert result.returncode == 2
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], result.stderr
