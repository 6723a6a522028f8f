"""Bag round trips: written with rosbags, read back with rosbags, mcap and rclpy."""

import hashlib
from binascii import crc32

import numpy as np
import pytest
import yaml
import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from bodyfit_ros.errors import BagFormatError, ImageError
from bodyfit_ros.synth import MotionSegment, SequenceConfig, StereoRenderer, StereoRigConfig
from bodyfit_ros.tools.bagio import (
    BagWriter,
    StereoTopics,
    open_bag,
    typestore,
    write_joint_states,
)
from bodyfit_ros.tools.make_demo_bag import write_sequence

SMALL = SequenceConfig(motion=(MotionSegment('arms', 0.4),), empty_frames=1, fps=10.0,
                       rig=StereoRigConfig(width_px=64, height_px=48), seed=5)


@pytest.fixture(scope='module')
def small_frames():
    renderer = StereoRenderer(SMALL)
    return renderer, [renderer.render_frame(i) for i in range(SMALL.frame_count)]


@pytest.fixture()
def stereo_bag(tmp_path, small_frames):
    renderer, frames = small_frames
    path = tmp_path / 'bag'
    with BagWriter(path) as bag:
        for frame in frames:
            bag.write_stereo_pair(frame.stamp_ns, frame.left_raw, frame.right_raw,
                                  renderer.calibration)
    return path


def _pairs(path, *args, **kwargs):
    with open_bag(path) as bag:
        return list(bag.stereo_pairs(*args, **kwargs))


def _mcap_messages(path):
    with open(path, 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        msgs = [(channel.topic, schema.name, message.log_time, decoded)
                for schema, channel, message, decoded in reader.iter_decoded_messages()]
    return summary, msgs


def test_stereo_round_trip_with_rosbags(stereo_bag, small_frames):
    renderer, frames = small_frames
    meta = yaml.safe_load((stereo_bag / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    assert info['version'] == 8 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['bag.mcap']
    with open_bag(stereo_bag) as bag:
        topics = bag.topics
    assert set(topics) == set(StereoTopics().as_tuple())
    assert all(t.count == len(frames) for t in topics.values())
    pairs = _pairs(stereo_bag)
    assert [p.index for p in pairs] == list(range(len(frames)))
    left_cal, right_cal = renderer.calibration
    for pair, frame in zip(pairs, frames, strict=True):
        assert pair.stamp_ns == pair.right_stamp_ns == frame.stamp_ns
        assert np.array_equal(pair.left, frame.left_raw)
        assert np.array_equal(pair.right, frame.right_raw)
        for got, want in ((pair.left_info, left_cal), (pair.right_info, right_cal)):
            for field in ('K', 'D', 'R', 'P'):
                assert np.array_equal(getattr(got, field), getattr(want, field)), field
            assert got.frame_id == want.frame_id and got.distortion_model == 'plumb_bob'
            assert got.size == want.size


def test_a_single_mcap_file_reads_the_same(stereo_bag):
    a = _pairs(stereo_bag)
    b = _pairs(stereo_bag / 'bag.mcap')
    assert [p.stamp_ns for p in a] == [p.stamp_ns for p in b]
    assert all(np.array_equal(x.left, y.left) for x, y in zip(a, b, strict=True))


def test_mcap_reader_decodes_every_message_independently(stereo_bag, small_frames):
    renderer, frames = small_frames
    summary, msgs = _mcap_messages(stereo_bag / 'bag.mcap')
    assert summary.statistics.message_count == 4 * len(frames)
    assert summary.chunk_indexes and all(c.compression == 'zstd'
                                         for c in summary.chunk_indexes)
    assert len(summary.chunk_indexes[0].message_index_offsets) > 0  # indexed
    by_stamp = {f.stamp_ns: f for f in frames}
    left_cal, right_cal = renderer.calibration
    for topic, schema, log_time, msg in msgs:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert stamp == log_time
        frame = by_stamp[stamp]
        if schema == 'sensor_msgs/msg/Image':
            want = frame.left_raw if 'left' in topic else frame.right_raw
            assert msg.encoding == 'rgb8' and msg.step == 3 * msg.width
            assert bytes(msg.data) == want.tobytes()
            assert msg.header.frame_id == ('stereo_left_optical_frame' if 'left' in topic
                                           else 'stereo_right_optical_frame')
        else:
            assert schema == 'sensor_msgs/msg/CameraInfo'
            cal = left_cal if 'left' in topic else right_cal
            assert msg.distortion_model == 'plumb_bob'
            assert np.allclose(msg.k, cal.K.ravel()) and np.allclose(msg.d, cal.D)
            assert np.allclose(msg.r, cal.R.ravel()) and np.allclose(msg.p, cal.P.ravel())


def test_rclpy_deserialises_the_stored_messages(stereo_bag, small_frames):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CameraInfo, Image

    _, frames = small_frames
    with open_bag(stereo_bag) as bag:
        raw = list(bag.raw_messages())
    assert len(raw) == 4 * len(frames)
    for topic, msgtype, log_time, data in raw:
        cls = Image if msgtype == 'sensor_msgs/msg/Image' else CameraInfo
        msg = deserialize_message(data, cls)
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == log_time
        if cls is Image:
            frame = next(f for f in frames if f.stamp_ns == log_time)
            want = frame.left_raw if 'left' in topic else frame.right_raw
            assert bytes(msg.data) == want.tobytes() and msg.encoding == 'rgb8'
        else:
            assert len(msg.d) == 5 and msg.p[0] > 0


def test_joint_state_bag_round_trip(tmp_path):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    names = ['waist', 'l_elbow', 'r_knee']
    states = [(1_000_000_000 + 100_000_000 * i, names, [0.1 * i, -0.2, 0.3 + i])
              for i in range(5)]
    path = write_joint_states(tmp_path / 'js', states)
    with open_bag(path) as bag:
        got = list(bag.messages())
        raw = list(bag.raw_messages())
    assert [t for t, _, _ in got] == ['/joint_states'] * 5
    for (_, stamp, msg), (want_stamp, _, pos) in zip(got, states, strict=True):
        assert stamp == want_stamp and list(msg.name) == names
        assert np.allclose(msg.position, pos)
    _, msgs = _mcap_messages(path / 'js.mcap')
    assert [list(m.position) for *_, m in msgs] == [pytest.approx(p) for *_, p in states]
    assert list(deserialize_message(raw[2][3], JointState).name) == names


def test_pairing_with_a_stamp_tolerance_and_a_lost_image(tmp_path, small_frames):
    renderer, frames = small_frames
    path = tmp_path / 'skewed'
    topics = StereoTopics()
    with BagWriter(path, compress=False) as bag:
        for i, frame in enumerate(frames):
            left_cal, right_cal = renderer.calibration
            bag.write_camera_info(topics.left_info, frame.stamp_ns, left_cal)
            bag.write_camera_info(topics.right_info, frame.stamp_ns, right_cal)
            bag.write_image(topics.left_image, frame.stamp_ns, frame.left_raw, 'l')
            if i != 2:  # the right image of pair 2 is lost
                bag.write_image(topics.right_image, frame.stamp_ns + 3_000_000,
                                frame.right_raw, 'r')
    assert _pairs(path) == []
    pairs = _pairs(path, tolerance_ns=5_000_000)
    assert [p.index for p in pairs] == [i for i in range(len(frames)) if i != 2]
    assert all(p.right_stamp_ns - p.stamp_ns == 3_000_000 for p in pairs)
    ranged = _pairs(path, tolerance_ns=5_000_000, start=1, stop=4)
    assert [p.index for p in ranged] == [1, 3]


def test_bad_bags_give_one_clear_error(tmp_path, stereo_bag):
    with pytest.raises(BagFormatError, match='not found'):
        open_bag(tmp_path / 'nothing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagFormatError, match='cannot open'):
        open_bag(tmp_path / 'empty')
    broken = tmp_path / 'broken.mcap'
    broken.write_bytes(b'\x89MCAP0\r\n' + b'\0' * 100)
    with pytest.raises(BagFormatError):
        _pairs(broken)
    with pytest.raises(BagFormatError, match='lacks topic.*/cam/left/image_raw'):
        _pairs(stereo_bag, StereoTopics.under('/cam'))
    with pytest.raises(BagFormatError, match='exists'):
        BagWriter(stereo_bag)


def test_unsupported_encoding_is_an_image_error(tmp_path, small_frames):
    renderer, frames = small_frames
    path = tmp_path / 'depth'
    topics = StereoTopics()
    store = typestore()
    types = store.types
    with BagWriter(path) as bag:
        for name, cal in zip(('left', 'right'), renderer.calibration, strict=True):
            bag.write_camera_info(getattr(topics, f'{name}_info'), 1, cal)
            msg = types['sensor_msgs/msg/Image'](
                header=types['std_msgs/msg/Header'](
                    stamp=types['builtin_interfaces/msg/Time'](sec=0, nanosec=1),
                    frame_id=cal.frame_id),
                height=2, width=2, encoding='yuv422', is_bigendian=0, step=4,
                data=np.zeros(8, np.uint8))
            bag.write_message(getattr(topics, f'{name}_image'), 'sensor_msgs/msg/Image', 1,
                              msg)
    with pytest.raises(ImageError, match="'yuv422'; supported: rgb8, bgr8"):
        _pairs(path)


def test_a_failed_write_leaves_nothing(tmp_path, small_frames):
    renderer, frames = small_frames
    path = tmp_path / 'partial'
    with pytest.raises(RuntimeError), BagWriter(path) as bag:
        bag.write_stereo_pair(frames[0].stamp_ns, frames[0].left_raw, frames[0].right_raw,
                              renderer.calibration)
        raise RuntimeError('stop')
    assert list(tmp_path.iterdir()) == []


def _digest(directory):
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob('*')) if p.is_file()}


def test_the_generator_is_byte_identical(tmp_path):
    cfg = SequenceConfig(motion=(MotionSegment('walk_turn', 0.5),), empty_frames=1,
                         fps=10.0, rig=StereoRigConfig(width_px=96, height_px=72))
    write_sequence(cfg, tmp_path / 'a')
    write_sequence(cfg, tmp_path / 'b')
    a, b = _digest(tmp_path / 'a'), _digest(tmp_path / 'b')
    assert set(a) == {'stereo/metadata.yaml', 'stereo/stereo.mcap', 'truth.csv',
                      'shape.yaml', 'clicks.yaml'}
    assert a == b


def test_other_colour_encodings_read_as_rgb(tmp_path, small_frames):
    renderer, frames = small_frames
    topics = StereoTopics()
    path = tmp_path / 'enc'
    frame = frames[1]
    with BagWriter(path) as bag:
        left_cal, right_cal = renderer.calibration
        bag.write_camera_info(topics.left_info, frame.stamp_ns, left_cal)
        bag.write_camera_info(topics.right_info, frame.stamp_ns, right_cal)
        bag.write_image(topics.left_image, frame.stamp_ns, frame.left_raw, 'l',
                        encoding='bgr8')  # arrays are RGB; the message stores BGR bytes
        bag.write_image(topics.right_image, frame.stamp_ns, frame.right_raw[:, :, 1], 'r')
    (pair,) = _pairs(path)
    with open_bag(path) as bag:
        stored = next(m for t, _, m in bag.messages([topics.left_image]))
    assert stored.encoding == 'bgr8'
    assert bytes(stored.data) == frame.left_raw[:, :, ::-1].tobytes()
    assert np.array_equal(pair.left, frame.left_raw)
    assert pair.right.shape == frame.right_raw.shape[:2]
    assert np.array_equal(pair.right, frame.right_raw[:, :, 1])


def test_pairs_before_the_first_camera_info_are_skipped(tmp_path, small_frames):
    renderer, frames = small_frames
    topics = StereoTopics()
    path = tmp_path / 'late_info'
    with BagWriter(path) as bag:
        for i, frame in enumerate(frames):
            bag.write_image(topics.left_image, frame.stamp_ns, frame.left_raw, 'l')
            bag.write_image(topics.right_image, frame.stamp_ns, frame.right_raw, 'r')
            if i == 1:
                bag.write_camera_info(topics.left_info, frame.stamp_ns, renderer.calibration[0])
                bag.write_camera_info(topics.right_info, frame.stamp_ns,
                                      renderer.calibration[1])
    assert [p.index for p in _pairs(path)] == list(range(2, len(frames)))
    only_left = tmp_path / 'no_right_info'
    with BagWriter(only_left) as bag:
        frame = frames[0]
        bag.write_camera_info(topics.left_info, frame.stamp_ns, renderer.calibration[0])
        bag.write_image(topics.left_image, frame.stamp_ns, frame.left_raw, 'l')
        bag.write_image(topics.right_image, frame.stamp_ns, frame.right_raw, 'r')
        bag.write_camera_info(topics.right_info, frame.stamp_ns + 1, renderer.calibration[1])
    with pytest.raises(BagFormatError, match='missing /stereo/right/camera_info'):
        _pairs(only_left)


def test_a_directory_holding_one_bag_opens_that_bag(tmp_path, stereo_bag):
    assert open_bag(stereo_bag.parent).path == stereo_bag  # like bags/demo → bags/demo/stereo
    (tmp_path / 'two').mkdir()
    for name in ('a', 'b'):
        (tmp_path / 'two' / name).mkdir()
        (tmp_path / 'two' / name / 'metadata.yaml').write_text('x')
    with pytest.raises(BagFormatError, match='several bags: a, b'):
        open_bag(tmp_path / 'two')


def test_camera_infos_get_the_nodes_checks(tmp_path, small_frames):
    """Binning/ROI are refused and an empty R is the identity, as in the nodes."""
    from bodyfit_ros.errors import CalibrationError
    from bodyfit_ros.ros import msgconv
    from bodyfit_ros.tools.bagio import message_types

    renderer, frames = small_frames
    topics = StereoTopics()
    frame = frames[0]

    def write(path, **change):
        with BagWriter(path) as bag:
            for side, cal in zip(('left', 'right'), renderer.calibration, strict=True):
                info = msgconv.camera_info_msg(message_types(), cal, frame.stamp_ns)
                if side == 'left':
                    for name, value in change.items():
                        setattr(info, name, value)
                bag.write_message(getattr(topics, f'{side}_info'), 'sensor_msgs/msg/CameraInfo',
                                  frame.stamp_ns, info)
            bag.write_image(topics.left_image, frame.stamp_ns, frame.left_raw, 'l')
            bag.write_image(topics.right_image, frame.stamp_ns, frame.right_raw, 'r')
        return path

    (pair,) = _pairs(write(tmp_path / 'no_r', r=np.zeros(9)))
    assert np.array_equal(pair.left_info.R, np.eye(3))
    with pytest.raises(CalibrationError, match='binning 2x0 is not supported'):
        _pairs(write(tmp_path / 'binned', binning_x=2))


def test_a_bag_holding_fewer_messages_than_its_index_is_refused(tmp_path, stereo_bag):
    """A damaged chunk's read ends silently in rosbags; the count against the index tells."""
    listed = yaml.safe_load((stereo_bag / 'metadata.yaml').read_text())
    info = listed['rosbag2_bagfile_information']
    info['topics_with_message_count'][0]['message_count'] += 1
    total = sum(t['message_count'] for t in info['topics_with_message_count'])
    (stereo_bag / 'metadata.yaml').write_text(yaml.safe_dump(listed))
    with open_bag(stereo_bag) as bag:
        assert next(bag.raw_messages()) is not None   # an early stop is no error
        with pytest.raises(BagFormatError, match=f'damaged or truncated: {total - 1} of '
                                                 f'the {total} messages'):
            list(bag.raw_messages())


def test_chunks_carry_checksums_that_catch_damaged_pixels(tmp_path, stereo_bag):
    """Every chunk's CRC-32 is written (rosbags leaves 0) and checked by both readers."""
    path = stereo_bag / 'bag.mcap'
    with open(path, 'rb') as handle:
        chunks = [r for r in StreamReader(handle, emit_chunks=True).records
                  if isinstance(r, Chunk)]
    assert chunks
    for chunk in chunks:
        raw = zstandard.ZstdDecompressor().decompress(chunk.data,
                                                      max_output_size=chunk.uncompressed_size)
        assert chunk.uncompressed_crc == crc32(raw) != 0
    with open(path, 'rb') as handle:                 # the mcap reader accepts them
        assert sum(1 for _ in make_reader(handle).iter_messages()) > 0
    # one image's pixels overwritten inside a chunk: zstd alone decodes the damage
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(255 - b for b in data[middle:middle + 64])
    damaged = tmp_path / 'damaged.mcap'
    damaged.write_bytes(bytes(data))
    with open_bag(damaged) as bag, pytest.raises(BagFormatError, match='damaged or truncated'):
        list(bag.raw_messages())
