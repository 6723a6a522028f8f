"""The one conversion layer on both message kinds: rclpy's (nodes) and rosbags' (bag tools).

Every conversion runs on an rclpy message and on a rosbags message of the same content and
must give the same arrays; every strict check raises the project's error, in one line, on
both kinds.
"""

import subprocess
import sys

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from stereo_msgs.msg import DisparityImage

from bodyfit_ros.errors import CalibrationError, ImageError, InputError
from bodyfit_ros.ros import msgconv
from bodyfit_ros.ros.conversions import RCLPY_TYPES
from bodyfit_ros.tools.bagio import message_types, typestore
from bodyfit_ros.vision.scenes import make_rig

KINDS = ['rclpy', 'rosbags']
RCLPY_CLASSES = {'sensor_msgs/msg/Image': Image, 'sensor_msgs/msg/CameraInfo': CameraInfo,
                 'sensor_msgs/msg/PointCloud2': PointCloud2,
                 'sensor_msgs/msg/JointState': JointState,
                 'stereo_msgs/msg/DisparityImage': DisparityImage}


def _types(kind):
    return RCLPY_TYPES if kind == 'rclpy' else message_types()


def _wire(kind, msg, msgtype):
    """``msg`` after serialization: what a subscriber or a bag reader gets."""
    if kind == 'rclpy':
        return deserialize_message(serialize_message(msg), RCLPY_CLASSES[msgtype])
    store = typestore()
    return store.deserialize_cdr(store.serialize_cdr(msg, msgtype), msgtype)


def _both(build, msgtype):
    """``build(types)`` for both kinds, through the wire: ``{kind: message}``."""
    return {kind: _wire(kind, build(_types(kind)), msgtype) for kind in KINDS}


def _same_on_the_wire(build, msgtype):
    """The CDR bytes of rosbags' message, read by rclpy, equal rclpy's own message."""
    store = typestore()
    ours = store.serialize_cdr(build(message_types()), msgtype)
    theirs = _wire('rclpy', build(RCLPY_TYPES), msgtype)  # float32 fields rounded alike
    assert deserialize_message(bytes(ours), RCLPY_CLASSES[msgtype]) == theirs


def _pixels(encoding, shape=(5, 7), seed=0):
    rng = np.random.default_rng(seed)
    enc = msgconv.IMAGE_ENCODINGS[encoding]
    shape = shape + ((enc.array_channels,) if enc.array_channels > 1 else ())
    if enc.dtype.kind == 'f':
        return rng.normal(size=shape).astype(enc.dtype)
    return rng.integers(0, np.iinfo(enc.dtype).max, size=shape, endpoint=True
                        ).astype(enc.dtype)


def _one_line_error(error_type, match, fn, *args):
    with pytest.raises(error_type, match=match) as info:
        fn(*args)
    assert '\n' not in str(info.value)


# -- Image --------------------------------------------------------------------------------
@pytest.mark.parametrize('encoding', list(msgconv.IMAGE_ENCODINGS))
def test_image_round_trip_is_the_same_on_both_kinds(encoding):
    pixels = _pixels(encoding)
    msgs = _both(lambda t: msgconv.image_msg(t, pixels, encoding, 1_500_000_007, 'cam'),
                 'sensor_msgs/msg/Image')
    for msg in msgs.values():
        back = msgconv.image_to_array(msg)
        np.testing.assert_array_equal(back, pixels)
        assert back.dtype == pixels.dtype and back.flags.c_contiguous
        assert msgconv.stamp_to_ns(msg) == 1_500_000_007 and msg.header.frame_id == 'cam'
    _same_on_the_wire(lambda t: msgconv.image_msg(t, pixels, encoding, 3, 'cam'),
                      'sensor_msgs/msg/Image')


@pytest.mark.parametrize('kind', KINDS)
def test_colour_encodings_read_as_rgb_and_store_their_byte_order(kind):
    rgb = _pixels('rgb8')
    types = _types(kind)
    stored = {'rgb8': rgb, 'bgr8': rgb[..., ::-1],
              'rgba8': np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]),
              'bgra8': np.dstack([rgb[..., ::-1], np.full(rgb.shape[:2], 255, np.uint8)]),
              '8UC3': rgb}
    for encoding, want_bytes in stored.items():
        msg = msgconv.image_msg(types, rgb, encoding)
        assert bytes(msg.data) == np.ascontiguousarray(want_bytes).tobytes(), encoding
        np.testing.assert_array_equal(msgconv.image_to_array(msg), rgb)
    for encoding, want in (('mono8', np.uint8), ('8UC1', np.uint8), ('mono16', np.uint16),
                           ('16UC1', np.uint16), ('32FC1', np.float32)):
        gray = _pixels(encoding)
        back = msgconv.image_to_array(msgconv.image_msg(types, gray, encoding))
        assert back.dtype == want and back.shape == gray.shape


def _raw_image(kind, encoding, height, width, step, data, bigendian=0):
    """An Image message set field by field (as a foreign driver would send it)."""
    msg = msgconv.image_msg(_types(kind), np.zeros((1, 1), np.uint8), 'mono8')
    msg.encoding, msg.height, msg.width, msg.step = encoding, height, width, step
    msg.is_bigendian = bigendian
    msg.data = (RCLPY_TYPES if kind == 'rclpy' else message_types()).bytes_field(
        np.frombuffer(data, np.uint8))
    return msg


@pytest.mark.parametrize('kind', KINDS)
def test_row_padding_and_big_endian_on_both_kinds(kind):
    pixels = np.arange(12, dtype=np.uint16).reshape(3, 4) * 1000
    data = b''.join(pixels[r].astype('>u2').tobytes() + b'\0\0' for r in range(3))
    msg = _raw_image(kind, 'mono16', 3, 4, 10, data, bigendian=1)
    np.testing.assert_array_equal(msgconv.image_to_array(msg), pixels)
    bgr = _pixels('rgb8', (3, 4))[..., ::-1]
    data = b''.join(bgr[r].tobytes() + b'\7' * 3 for r in range(3))
    msg = _raw_image(kind, 'bgr8', 3, 4, 15, data)
    np.testing.assert_array_equal(msgconv.image_to_array(msg), bgr[..., ::-1])


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('fields, match', [
    (('yuv422', 2, 2, 4, 8), r"unsupported image encoding 'yuv422'; supported: rgb8, bgr8"),
    (('rgb8', 2, 2, 5, 12), 'step 5 is smaller than width\\*channels\\*bytes = 6'),
    (('rgb8', 2, 2, 6, 11), 'data has 11 bytes, expected step\\*height = 12'),
    (('mono8', 0, 2, 2, 0), 'no pixels'),
    (('mono8', 2, 1 << 20, 1 << 20, 8), 'larger than 32768 pixels per side'),
    (('rgb8', 30_000, 30_000, 90_000, 8), 'needs 2700000000 bytes, more than'),
])
def test_bad_images_raise_one_line_image_errors(kind, fields, match):
    encoding, height, width, step, size = fields
    msg = _raw_image(kind, encoding, height, width, step, bytes(size))
    _one_line_error(ImageError, match, msgconv.image_to_array, msg)


@pytest.mark.parametrize('kind', KINDS)
def test_image_building_and_encoding_subsets(kind):
    types = _types(kind)
    _one_line_error(ImageError, 'rgb8 needs shape \\(H, W, 3\\) uint8', msgconv.image_msg,
                    types, np.zeros((4, 5), np.uint8), 'rgb8')
    _one_line_error(ImageError, 'unsupported image encoding', msgconv.image_msg, types,
                    np.zeros((4, 5), np.uint8), 'bayer_rggb8')
    depth = msgconv.image_msg(types, np.zeros((2, 2), np.float32), '32FC1')
    _one_line_error(ImageError, "'32FC1'; supported: rgb8", msgconv.image_to_array, depth,
                    msgconv.RAW_IMAGE_ENCODINGS)


# -- CameraInfo ---------------------------------------------------------------------------
def test_camera_info_round_trip_is_the_same_on_both_kinds():
    for cal in make_rig(320, 240, distortion=(-0.1, 0.01, 0.001, 0, 0), rotate_rad=0.02):
        msgs = _both(lambda t, cal=cal: msgconv.camera_info_msg(t, cal, 17),
                     'sensor_msgs/msg/CameraInfo')
        for msg in msgs.values():
            back = msgconv.camera_info_to_calibration(msg)
            for name in ('K', 'D', 'R', 'P'):
                np.testing.assert_array_equal(getattr(back, name), getattr(cal, name))
            assert back.size == cal.size and back.frame_id == cal.frame_id
            assert back.distortion_model == cal.distortion_model
            assert msgconv.stamp_to_ns(msg.header) == 17
        _same_on_the_wire(lambda t, cal=cal: msgconv.camera_info_msg(t, cal, 17),
                          'sensor_msgs/msg/CameraInfo')


def _info(kind, **fields):
    msg = msgconv.camera_info_msg(_types(kind), make_rig(64, 48)[0])
    for name, value in fields.items():
        if name.startswith('roi_'):
            setattr(msg.roi, name[4:], value)
        else:
            setattr(msg, name, value)
    return msg


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('fields, match', [
    ({'binning_x': 2}, 'binning 2x0 is not supported'),
    ({'binning_y': 4}, 'binning 0x4 is not supported'),
    ({'roi_x_offset': 8, 'roi_width': 32, 'roi_height': 24}, 'region of interest'),
    ({'roi_width': 32, 'roi_height': 48}, 'region of interest'),
    ({'distortion_model': 'fisheye_magic'}, "unsupported distortion_model 'fisheye_magic'"),
    ({'p': np.zeros(12)}, 'P is all zero'),
    ({'k': np.full(9, np.nan)}, 'K contains NaN'),
])
def test_bad_camera_infos_raise_one_line_calibration_errors(kind, fields, match):
    _one_line_error(CalibrationError, match, msgconv.camera_info_to_calibration,
                    _info(kind, **fields))


@pytest.mark.parametrize('kind', KINDS)
def test_empty_r_is_the_identity_and_a_full_roi_or_binning_1_is_accepted(kind):
    cal = msgconv.camera_info_to_calibration(_info(kind, r=np.zeros(9)))
    np.testing.assert_array_equal(cal.R, np.eye(3))
    full = _info(kind, roi_width=64, roi_height=48, binning_x=1, binning_y=1)
    assert msgconv.camera_info_to_calibration(full).size == (64, 48)


@pytest.mark.parametrize('kind', KINDS)
def test_camera_info_cache_on_both_kinds(kind):
    cache = msgconv.CameraInfoCache()
    good = _info(kind)
    first = cache.update(good)
    assert first is not None and cache.update(good) is first
    assert cache.update_reporting(_info(kind, binning_x=2)) and 'binning' in cache.error
    assert cache.update_reporting(_info(kind, binning_x=2)) is None
    assert cache.update(good) is not None and cache.error is None


# -- PointCloud2 --------------------------------------------------------------------------
@pytest.mark.parametrize('organized', [False, True])
@pytest.mark.parametrize('color', [False, True])
def test_pointcloud_round_trip_is_the_same_on_both_kinds(organized, color):
    rng = np.random.default_rng(1)
    shape = (4, 5, 3) if organized else (20, 3)
    xyz = rng.normal(size=shape).astype(np.float32)
    xyz.reshape(-1, 3)[::4] = np.nan
    rgb = rng.integers(0, 256, size=shape).astype(np.uint8) if color else None
    msgs = _both(lambda t: msgconv.pointcloud2_msg(t, xyz, rgb, 5, 'f'),
                 'sensor_msgs/msg/PointCloud2')
    results = []
    for msg in msgs.values():
        assert not msg.is_dense and msg.point_step == (16 if color else 12)
        back, back_rgb = msgconv.pointcloud2_to_arrays(msg, organized=organized)
        np.testing.assert_array_equal(back, xyz.reshape(back.shape))
        if color:
            np.testing.assert_array_equal(back_rgb, rgb.reshape(back_rgb.shape))
        valid, _ = msgconv.pointcloud2_to_arrays(msg, remove_invalid=True)
        results.append(valid)
    np.testing.assert_array_equal(*results)
    _same_on_the_wire(lambda t: msgconv.pointcloud2_msg(t, xyz, rgb, 5, 'f'),
                      'sensor_msgs/msg/PointCloud2')


@pytest.mark.parametrize('kind', KINDS)
def test_bad_pointclouds_raise_one_line_input_errors(kind):
    types = _types(kind)

    def cloud(**fields):
        msg = msgconv.pointcloud2_msg(types, np.zeros((4, 3), np.float32))
        for name, value in fields.items():
            setattr(msg, name, value)
        return msg

    _one_line_error(InputError, 'data has 36 bytes, expected row_step\\*height = 48',
                    msgconv.pointcloud2_to_arrays,
                    cloud(data=types.bytes_field(np.zeros(36, np.uint8))))
    _one_line_error(InputError, 'row_step 40 is smaller', msgconv.pointcloud2_to_arrays,
                    cloud(row_step=40))
    _one_line_error(InputError, 'point_step 8 does not hold', msgconv.pointcloud2_to_arrays,
                    cloud(point_step=8))
    _one_line_error(InputError, 'more than the', msgconv.pointcloud2_to_arrays,
                    cloud(height=1 << 20, width=1 << 20, row_step=12 << 20))
    _one_line_error(InputError, 'lacks field', msgconv.pointcloud2_to_arrays,
                    cloud(fields=cloud().fields[:2]))


# -- DisparityImage, JointState, stamps ------------------------------------------------------
def test_disparity_round_trip_is_the_same_on_both_kinds():
    d = np.full((4, 6), 7.5, np.float32)
    d[0, 0] = np.nan

    def build(t):
        return msgconv.disparity_msg(t, d, 250.0, 0.12, 0.0, 63.0, 1 / 16, (2, 1, 3, 2),
                                     stamp=9, frame_id='left')

    for msg in _both(build, 'stereo_msgs/msg/DisparityImage').values():
        back = msgconv.disparity_msg_to_array(msg)
        np.testing.assert_array_equal(back, d)
        assert (msg.valid_window.x_offset, msg.valid_window.width) == (2, 3)
        assert msg.image.header.frame_id == 'left' and msgconv.stamp_to_ns(msg.image) == 9
        assert msgconv.image_to_array(msg.image)[0, 0] < msg.min_disparity
        msg.image.encoding = 'mono8'
        _one_line_error(ImageError, "must be 32FC1, got 'mono8'",
                        msgconv.disparity_msg_to_array, msg)
    _same_on_the_wire(build, 'stereo_msgs/msg/DisparityImage')


def test_joint_state_is_the_same_on_both_kinds():
    def build(t):
        return msgconv.joint_state_msg(t, 1_000_000_001, ['waist', 'l_elbow'], [0.5, -1.0],
                                       frame_id='body')

    for msg in _both(build, 'sensor_msgs/msg/JointState').values():
        assert list(msg.name) == ['waist', 'l_elbow'] and list(msg.position) == [0.5, -1.0]
        assert len(msg.velocity) == 0 and msgconv.stamp_to_ns(msg) == 1_000_000_001
    _same_on_the_wire(build, 'sensor_msgs/msg/JointState')
    for kind in KINDS:
        _one_line_error(InputError, 'one position per name', msgconv.joint_state_msg,
                        _types(kind), 0, ['a', 'b'], [1.0])
        _one_line_error(InputError, 'one velocity per name', msgconv.joint_state_msg,
                        _types(kind), 0, ['a'], [1.0], [1.0, 2.0])


@pytest.mark.parametrize('kind', KINDS)
def test_stamps_on_both_kinds(kind):
    types = _types(kind)
    t = msgconv.time_msg(types, 1_700_000_000_123_456_789)
    assert (t.sec, t.nanosec) == (1_700_000_000, 123_456_789)
    header = msgconv.header_msg(types, t, 'x')
    assert msgconv.stamp_to_ns(header) == msgconv.stamp_to_ns(t) == 1_700_000_000_123_456_789
    other = msgconv.time_msg(_types('rosbags' if kind == 'rclpy' else 'rclpy'), t)
    assert msgconv.stamp_to_ns(other) == 1_700_000_000_123_456_789  # Time-like across kinds
    _one_line_error(InputError, 'stamp must be >= 0', msgconv.time_msg, types, -1)


# -- what each side imports ---------------------------------------------------------------
PROBE = r'''
import importlib, sys
importlib.import_module(sys.argv[1])
tops = {m.split('.')[0] for m in sys.modules}
print(' '.join(sorted(t for t in tops if t in ('rclpy', 'rosbags') or t.endswith('_msgs'))))
'''


@pytest.mark.parametrize('module, allowed', [
    ('bodyfit_ros.ros.msgconv', set()),
    ('bodyfit_ros.tools.bagio', {'rosbags'}),
])
def test_the_reading_side_needs_no_ros_and_bags_need_no_rclpy(module, allowed):
    result = subprocess.run([sys.executable, '-c', PROBE, module], capture_output=True,
                            text=True, check=True)
    assert set(result.stdout.split()) <= allowed, result.stdout


def test_the_nodes_conversions_need_no_rosbags():
    result = subprocess.run([sys.executable, '-c', PROBE, 'bodyfit_ros.ros.conversions'],
                            capture_output=True, text=True, check=True)
    assert 'rosbags' not in result.stdout.split() and 'sensor_msgs' in result.stdout.split()
