"""play_bag over loopback: a separate player process, a subscriber in the test process.

Bags are written in the test: by :class:`BagWriter`, then copied into every layout other
tools write (:mod:`bag_variants`: rosbags' sqlite3 and MCAP directories, uncompressed and
zstd per file, per message and per chunk; single ``.mcap`` files of the ``mcap`` writer
with lz4, zstd and no chunk compression).
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from bag_variants import VARIANTS, write_variant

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
    """A node in the test process gathering what arrives on ``topics``.

    Types by name: ``*camera_info`` CameraInfo, ``/clock`` Clock, ``*joint_states``
    JointState, else Image. With ``sim_time_node`` a second node with ``use_sim_time``
    runs in the same executor (:attr:`sim_node`).
    """

    def __init__(self, topics, sim_time_node=False):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import CameraInfo, Image, JointState

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('play_bag_test', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.sim_node = None
        if sim_time_node:
            self.sim_node = rclpy.create_node(
                'sim_time_user', context=self.context,
                parameter_overrides=[Parameter('use_sim_time', Parameter.Type.BOOL, True)])
            self.executor.add_node(self.sim_node)
        self.received = {t: [] for t in topics}
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        for topic in topics:
            cls = (CameraInfo if topic.endswith('camera_info') else Clock if topic == '/clock'
                   else JointState if topic.endswith('joint_states') else Image)
            self.node.create_subscription(
                cls, topic, lambda m, t=topic: self.received[t].append(m), qos)

    def spin_until(self, done, timeout_s=40.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not done():
            self.executor.spin_once(timeout_sec=0.05)
        return done()

    def close(self):
        self.executor.shutdown()
        if self.sim_node is not None:
            self.sim_node.destroy_node()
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


LEFT = '/stereo/left/image_raw'
RIGHT = '/stereo/right/image_raw'


def _play_and_collect(args, topics, until, sim_time_node=False, timeout_s=40.0):
    """Run play_bag with ``args`` while a subscriber gathers ``topics``.

    Returns ``(subscriber.received, player output, sim-time node's last now() in ns)``.
    """
    sub = Subscriber(topics, sim_time_node=sim_time_node)
    player = _player(*args)
    sim_now = None
    try:
        sub.spin_until(lambda: until(sub.received), timeout_s)
        out, _ = player.communicate(timeout=30)
        sub.spin_until(lambda: False, timeout_s=0.3)
        if sub.sim_node is not None:
            sim_now = sub.sim_node.get_clock().now().nanoseconds
    finally:
        if player.poll() is None:
            player.send_signal(signal.SIGINT)
            player.wait(15)
        sub.close()
    assert player.returncode == 0, out.decode(errors='replace')
    return sub.received, out.decode(errors='replace'), sim_now


@pytest.mark.parametrize('variant', VARIANTS)
def test_plays_bags_other_tools_wrote(bag, tmp_path, variant):
    path, frames = bag
    copy = write_variant(path, variant, tmp_path)
    received, out, _ = _play_and_collect(
        [copy, '--rate', '10', '--wait-subscribers', '30', '--delay', '0.3',
         '--topics', LEFT, RIGHT], [LEFT, RIGHT],
        lambda r: len(r[LEFT]) == len(r[RIGHT]) == len(frames))
    assert [_stamp(m) for m in received[LEFT]] == [f.stamp_ns for f in frames]
    for msg, frame in zip(received[RIGHT], frames, strict=True):
        assert np.array_equal(np.frombuffer(bytes(msg.data), np.uint8),
                              frame.right_raw.ravel())
    assert f'published {2 * len(frames)} messages' in out


def test_clock_carries_the_bag_time_from_the_start_offset(bag):
    """``--clock 20 --rate 2 --start-offset``: the bag's time from the offset on.

    Ticks every 0.1 s of bag time from the offset to the last message; a use_sim_time
    node's clock ends at the last message.
    """
    path, frames = bag
    stamps = [f.stamp_ns for f in frames]
    offset_s = (stamps[2] - stamps[0]) / 1e9          # start at the third frame
    begin = stamps[0] + round(offset_s * 1e9)
    step = round(1e9 * 2 / 20)
    expected_ticks = [begin + k * step for k in range((stamps[-1] - begin) // step + 1)]
    expected_ticks.append(stamps[-1])
    received, out, sim_now = _play_and_collect(
        [path, '--clock', '20', '--rate', '2', '--start-offset', offset_s,
         '--wait-subscribers', '30', '--delay', '0.3', '--topics', LEFT],
        [LEFT, '/clock'], lambda r: len(r[LEFT]) == len(frames) - 2, sim_time_node=True)
    assert [_stamp(m) for m in received[LEFT]] == stamps[2:]   # none before the offset
    ticks = [m.clock.sec * 1_000_000_000 + m.clock.nanosec for m in received['/clock']]
    assert f'and {len(expected_ticks)} clock ticks' in out
    assert ticks[0] == begin and ticks[-1] == stamps[-1]
    assert set(ticks) <= set(expected_ticks) and ticks == sorted(ticks)
    assert len(ticks) >= len(expected_ticks) - 2    # reliable over loopback: all, or nearly
    assert sim_now == stamps[-1]


def test_remap_option_renames_topics_alongside_ros_remaps(bag):
    path, frames = bag
    n = len(frames)
    received, out, _ = _play_and_collect(
        [path, '--rate', '10', '--wait-subscribers', '30', '--delay', '0.3',
         '--topics', LEFT, RIGHT, '--remap', 'stereo/left/image_raw:=/cam/left',
         '--ros-args', '-r', f'{RIGHT}:=/cam/right'],
        ['/cam/left', '/cam/right', LEFT, RIGHT],
        lambda r: len(r['/cam/left']) == len(r['/cam/right']) == n)
    assert [_stamp(m) for m in received['/cam/left']] == [f.stamp_ns for f in frames]
    assert len(received['/cam/right']) == n
    assert received[LEFT] == received[RIGHT] == []
    assert f'{LEFT} as /cam/left' in out


def test_bad_play_options_exit_2_with_one_line(bag, tmp_path):
    path, _ = bag
    for args, message in (([path, '--remap', 'nothing'], 'expected FROM:=TO'),
                          ([path, '--remap', '/nope:=/x'], '/nope is not a played topic'),
                          ([path, '--remap', f'{LEFT}:=/bad name'], 'Invalid topic name'),
                          ([path, '--clock', '0'], '--clock must be a positive'),
                          ([path, '--clock', 'inf'], '--clock must be a positive'),
                          ([path, '--start-offset', '-1'], '--start-offset must be >= 0'),
                          ([path, '--start-offset', '1000'], 'no messages on'),
                          ([path, '--rate', 'nan'], '--rate must be positive')):
        result = subprocess.run([sys.executable, '-m', 'bodyfit_ros.tools.play_bag',
                                 *map(str, args)], capture_output=True, text=True,
                                env={**os.environ, 'PYTHONPATH': str(REPO)}, cwd=REPO,
                                timeout=60)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2, (args, result.stderr)
        assert len(lines) == 1 and message in lines[0], (args, result.stderr)
