"""Property-based malformed messages into every conversion of msgconv and conversions.

Each reader gets messages whose fields are valid for their ROS types but inconsistent with
each other (wrong sizes, steps, encodings, huge dimensions, empty fields, NaN and inf),
as rclpy messages (what nodes receive) and as rosbags messages (what the bag tools read).
A reader either returns arrays that agree with the header fields or raises one of the
project's errors with a one-line message; anything else (an IndexError, a MemoryError, a
numpy ValueError) is a crash. Builders get arbitrary arrays and values and must build a
message that reads back, or raise the project's error.

Hypothesis runs derandomized (the same examples on every run, CI included) with bounded
example counts (test/fuzz_messages.py); the run ends with the number of distinct cases
tried (test/conftest.py), ``--hypothesis-show-statistics`` gives them per test.
"""

import tracemalloc

import numpy as np
import pytest
from fuzz_messages import (
    ENCODINGS,
    FLOATS,
    FRAME_IDS,
    UINT32,
    camera_info_fields,
    cloud_fields,
    counted,
    fuzz_settings,
    image_fields,
    rclpy_camera_info,
    rclpy_cloud,
    rclpy_image,
    record_case,
    rosbags_cloud,
    rosbags_image,
)
from hypothesis import given
from hypothesis import strategies as st
from stereo_msgs.msg import DisparityImage

from bodyfit_ros.errors import BodyfitError
from bodyfit_ros.ros import conversions as conv
from bodyfit_ros.ros import msgconv
from bodyfit_ros.tools.bagio import message_types

FUZZ = fuzz_settings(100)


def _rosbags(name: str, **fields):
    return getattr(message_types(), name)(**fields)


def _header(types, frame_id=''):
    return types.Header(stamp=types.Time(sec=1, nanosec=2), frame_id=frame_id)


def _check_image_array(fields, pixels):
    """A returned image must be what the header says."""
    enc = msgconv.IMAGE_ENCODINGS[fields['encoding']]
    shape = (fields['height'], fields['width'])
    assert pixels.shape[:2] == shape and pixels.dtype == enc.dtype
    assert pixels.ndim == (3 if enc.array_channels > 1 else 2)
    assert len(fields['data']) >= fields['height'] * fields['step']


@FUZZ
@given(image_fields(), st.sampled_from(['rclpy', 'rosbags']))
@counted
def test_image_to_array_returns_the_header_size_or_refuses(fields, kind):
    msg = (rclpy_image if kind == 'rclpy' else rosbags_image)(fields)
    try:
        pixels = msgconv.image_to_array(msg)
    except BodyfitError as err:
        assert '\n' not in str(err) and str(err)
        return
    _check_image_array(fields, pixels)
    # the node-side wrappers agree
    assert np.array_equal(conv.image_to_numpy(msg), pixels, equal_nan=pixels.dtype.kind == 'f')
    if fields['encoding'] in ('mono8', '8UC1'):
        assert np.array_equal(conv.mask_to_numpy(msg), pixels)


@FUZZ
@given(image_fields())
@counted
def test_mask_to_numpy_accepts_only_mono8(fields):
    msg = rclpy_image(fields)
    try:
        mask = conv.mask_to_numpy(msg, 'silhouette')
    except BodyfitError as err:
        assert '\n' not in str(err)
        return
    assert fields['encoding'] in ('mono8', '8UC1') and mask.dtype == np.uint8


ARRAY_DTYPES = st.sampled_from([np.uint8, np.uint16, np.int8, np.int32, np.float16,
                                np.float32, np.float64, np.bool_])


@st.composite
def arrays(draw, max_dims=4, max_side=6):
    shape = tuple(draw(st.lists(st.integers(0, max_side), max_size=max_dims)))
    dtype = np.dtype(draw(ARRAY_DTYPES))
    n = int(np.prod(shape))
    if dtype.kind == 'f':
        values = draw(st.lists(FLOATS, min_size=n, max_size=n))
        with np.errstate(over='ignore'):
            return np.asarray(values, dtype=np.float64).astype(dtype).reshape(shape)
    raw = draw(st.binary(min_size=n * dtype.itemsize, max_size=n * dtype.itemsize))
    return np.frombuffer(raw, dtype=np.uint8).view(dtype).reshape(shape).copy() \
        if dtype != np.bool_ else (np.frombuffer(raw, np.uint8) % 2).astype(bool).reshape(shape)


STAMPS = st.one_of(st.integers(-10, 10), st.integers(0, 2**63 - 1),
                   st.sampled_from([2**31 * 10**9 - 1, 2**31 * 10**9, -1]))


@FUZZ
@given(arrays(), ENCODINGS, STAMPS, FRAME_IDS, st.sampled_from(['rclpy', 'rosbags']))
@counted
def test_image_msg_builds_a_readable_message_or_refuses(pixels, encoding, stamp, frame_id,
                                                        kind):
    types = conv.RCLPY_TYPES if kind == 'rclpy' else message_types()
    try:
        msg = msgconv.image_msg(types, pixels, encoding, stamp, frame_id)
    except BodyfitError as err:
        assert '\n' not in str(err)
        return
    back = msgconv.image_to_array(msg)
    enc = msgconv.IMAGE_ENCODINGS[encoding]
    if enc.order is None:  # one-channel and generic: the values as given
        assert np.array_equal(back.reshape(pixels.shape), pixels, equal_nan=True)
    assert msgconv.stamp_to_ns(msg) == stamp and msg.header.frame_id == frame_id


@FUZZ
@given(STAMPS)
@counted
def test_stamps_convert_or_refuse(stamp):
    for make in (conv.ns_to_stamp, lambda ns: conv.make_header(ns, 'f')):
        try:
            msg = make(stamp)
        except BodyfitError:
            assert not 0 <= stamp < 2**31 * 10**9
            continue
        assert msgconv.stamp_to_ns(msg) == stamp


# -- point clouds -------------------------------------------------------------------------


@FUZZ
@given(cloud_fields(), st.sampled_from(['rclpy', 'rosbags']), st.booleans(), st.booleans())
@counted
def test_pointcloud2_to_arrays_returns_the_header_size_or_refuses(spec, kind, organized,
                                                                  remove_invalid):
    msg = (rclpy_cloud if kind == 'rclpy' else rosbags_cloud)(spec)
    try:
        xyz, rgb = msgconv.pointcloud2_to_arrays(msg, organized, remove_invalid)
    except BodyfitError as err:
        assert '\n' not in str(err) and str(err)
        return
    n = spec['height'] * spec['width']
    assert xyz.dtype == np.float32 and xyz.shape[-1] == 3
    if remove_invalid:
        assert len(xyz) <= n and np.isfinite(xyz).all()
    else:
        assert xyz.shape == ((spec['height'], spec['width'], 3) if organized else (n, 3))
    assert rgb is None or (rgb.shape == xyz.shape and rgb.dtype == np.uint8)
    assert len(spec['data']) >= spec['height'] * (spec['row_step'] or
                                                  spec['point_step'] * spec['width'])
    xyz2, _ = conv.pointcloud2_to_numpy(msg, organized, remove_invalid)
    assert np.array_equal(xyz, xyz2, equal_nan=True)


@FUZZ
@given(arrays(max_dims=3, max_side=5), st.one_of(st.none(), arrays(max_dims=3, max_side=5)),
       st.one_of(st.none(), arrays(max_dims=2, max_side=5)), STAMPS, FRAME_IDS)
@counted
def test_points_to_pointcloud2_builds_a_readable_cloud_or_refuses(xyz, rgb, valid, stamp,
                                                                  frame_id):
    try:
        msg = conv.points_to_pointcloud2(xyz, rgb, stamp, frame_id, valid)
    except BodyfitError as err:
        assert '\n' not in str(err)
        return
    back, back_rgb = conv.pointcloud2_to_numpy(msg)
    expected = xyz.reshape(-1, 3).astype(np.float32)
    if valid is not None:
        expected = expected[np.asarray(valid, bool).reshape(-1)]
    assert np.array_equal(back, expected, equal_nan=True)
    if rgb is not None:
        assert back_rgb.shape == back.shape


# -- disparity ----------------------------------------------------------------------------
@FUZZ
@given(image_fields(), FLOATS, st.sampled_from(['rclpy', 'rosbags']))
@counted
def test_disparity_msg_to_array_refuses_or_marks_invalid_as_nan(fields, min_disparity, kind):
    image = (rclpy_image if kind == 'rclpy' else rosbags_image)(fields)
    if kind == 'rclpy':
        msg = DisparityImage(image=image, min_disparity=min_disparity)
    else:
        types = message_types()
        roi = types.RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0,
                                     do_rectify=False)
        msg = _rosbags('DisparityImage', header=_header(types), image=image, f=1.0, t=0.1,
                       valid_window=roi, min_disparity=min_disparity, max_disparity=64.0,
                       delta_d=0.0625)
    try:
        d = msgconv.disparity_msg_to_array(msg)
    except BodyfitError as err:
        assert '\n' not in str(err)
        return
    assert d.dtype == np.float32 and d.shape == (fields['height'], fields['width'])
    assert not np.isinf(d).any()
    with np.errstate(invalid='ignore'):
        assert not (d < np.float32(min_disparity)).any()
    assert np.array_equal(conv.msg_to_disparity(msg), d, equal_nan=True)


@FUZZ
@given(arrays(max_dims=3, max_side=6), FLOATS, FLOATS, FLOATS, FLOATS, FLOATS,
       st.tuples(*[st.integers(-5, 2**33)] * 4), STAMPS)
@counted
def test_disparity_to_msg_builds_or_refuses(disparity, f_px, baseline_m, low, high, delta,
                                            window, stamp):
    try:
        msg = conv.disparity_to_msg(disparity, f_px, baseline_m, low, high, delta, window,
                                    stamp, 'left')
    except BodyfitError as err:
        assert '\n' not in str(err)
        return
    back = conv.msg_to_disparity(msg)
    assert back.shape == disparity.shape


# -- camera info --------------------------------------------------------------------------


@FUZZ
@given(camera_info_fields(), FRAME_IDS)
@counted
def test_camera_info_to_calibration_accepts_only_a_usable_camera(spec, frame_id):
    msg = rclpy_camera_info(spec, frame_id)
    cache = conv.CameraInfoCache()
    try:
        cal = conv.camera_info_to_calibration(msg)
    except BodyfitError as err:
        assert '\n' not in str(err)
        assert cache.update(msg) is None and cache.error == str(err)
        return
    assert 0 < cal.width <= msgconv.MAX_IMAGE_SIDE and 0 < cal.height <= msgconv.MAX_IMAGE_SIDE
    assert np.isfinite(cal.K).all() and np.isfinite(cal.P).all() and np.isfinite(cal.D).all()
    assert cal.frame_id == frame_id
    again = conv.calibration_to_camera_info(cal)
    assert conv.camera_info_to_calibration(again).size == cal.size
    assert cache.update(msg) is not None and cache.update(msg) is cache.calibration


@FUZZ
@given(st.lists(st.text(max_size=6), max_size=5), st.lists(FLOATS, max_size=6),
       st.lists(FLOATS, max_size=6), st.lists(FLOATS, max_size=6), STAMPS,
       st.sampled_from(['rclpy', 'rosbags']))
@counted
def test_joint_state_msg_builds_or_refuses(names, positions, velocities, efforts, stamp,
                                           kind):
    types = conv.RCLPY_TYPES if kind == 'rclpy' else message_types()
    try:
        msg = msgconv.joint_state_msg(types, stamp, names, positions, velocities, efforts)
    except BodyfitError as err:
        assert '\n' not in str(err)
        return
    assert list(msg.name) == names and len(msg.position) == len(names)
    assert np.array_equal(np.asarray(msg.position), positions, equal_nan=True)


# -- no allocation before the size check --------------------------------------------------
#: Claims of gigabytes with a few bytes behind them: ``(kind, header fields)``.
HUGE_CLAIMS = [
    ('image', dict(height=100_000, width=100_000, encoding='rgb8', step=300_000)),
    ('image', dict(height=30_000, width=30_000, encoding='mono8', step=30_000)),
    ('image', dict(height=32_768, width=32_768, encoding='32FC1', step=131_072)),
    ('image', dict(height=2, width=2, encoding='mono8', step=UINT32)),
    ('image', dict(height=UINT32, width=1, encoding='mono16', step=2)),
    ('cloud', dict(height=UINT32, width=UINT32, point_step=16, row_step=0)),
    ('cloud', dict(height=1, width=2**28, point_step=16, row_step=2**32 - 16)),
    ('cloud', dict(height=60_000, width=1, point_step=16, row_step=16_000)),
    ('disparity', dict(height=30_000, width=30_000, encoding='32FC1', step=120_000)),
]


@pytest.mark.parametrize('kind, claim', HUGE_CLAIMS)
@pytest.mark.parametrize('backend', ['rclpy', 'rosbags'])
def test_huge_claims_are_refused_before_anything_is_allocated(kind, claim, backend):
    record_case('huge_claims', kind, claim, backend)
    payload = bytes(10)
    if kind == 'cloud':
        spec = dict(fields=[('x', 0, 7, 1), ('y', 4, 7, 1), ('z', 8, 7, 1)],
                    is_bigendian=False, is_dense=True, data=payload, **claim)
        msg = (rclpy_cloud if backend == 'rclpy' else rosbags_cloud)(spec)
        convert = msgconv.pointcloud2_to_arrays
    else:
        fields = dict(is_bigendian=0, data=payload, **claim)
        image = (rclpy_image if backend == 'rclpy' else rosbags_image)(fields)
        msg = DisparityImage(image=image) if kind == 'disparity' and backend == 'rclpy' \
            else image
        convert = (msgconv.disparity_msg_to_array if kind == 'disparity' and
                   backend == 'rclpy' else msgconv.image_to_array)
    tracemalloc.start()
    try:
        with pytest.raises(BodyfitError):
            convert(msg)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 256 * 1024, f'{peak} bytes allocated before refusing {claim}'
