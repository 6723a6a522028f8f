"""Shared pieces of the fuzz tests: hypothesis settings, message strategies, a case count.

Strategies draw the header fields and payload of ``sensor_msgs`` messages that are valid
for their ROS types but may be inconsistent with each other (wrong sizes, steps,
encodings, huge dimensions, empty fields, NaN and inf); builders turn a draw into an rclpy
message (what nodes receive) or a rosbags one (what the bag tools read).

Every fuzz test is bounded and reproducible: :func:`fuzz_settings` runs a fixed number
of derandomized examples (the same on every run, CI included) with no deadline and no
example database. :func:`counted` records each distinct case a test tried (the repr of
its arguments, hashed); ``test/conftest.py`` prints the totals at the end of a run.
"""

from __future__ import annotations

import functools
import hashlib

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField, RegionOfInterest

from bodyfit_ros.ros import msgconv
from bodyfit_ros.tools.bagio import message_types

#: Distinct cases tried per test (node id or function name → set of digests).
CASES: dict[str, set[bytes]] = {}


def fuzz_settings(max_examples: int) -> settings:
    """Bounded, derandomized hypothesis settings (no deadline, no example database)."""
    return settings(max_examples=max_examples, deadline=None, derandomize=True,
                    database=None, print_blob=False,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


def _digest(value) -> bytes:
    if isinstance(value, bytes | bytearray | memoryview):
        return hashlib.blake2b(bytes(value), digest_size=16).digest()
    if isinstance(value, np.ndarray):
        return hashlib.blake2b(repr((value.dtype, value.shape)).encode()
                               + value.tobytes(), digest_size=16).digest()
    if isinstance(value, dict):
        return _digest(b''.join(_digest(k) + _digest(v) for k, v in sorted(
            value.items(), key=lambda kv: repr(kv[0]))))
    if isinstance(value, list | tuple):
        return _digest(type(value).__name__.encode() + b''.join(_digest(v) for v in value))
    return hashlib.blake2b(repr(value).encode(), digest_size=16).digest()


def record_case(name: str, *values) -> None:
    """Count one case of test ``name`` (duplicates are counted once)."""
    CASES.setdefault(name, set()).add(_digest(values))


def counted(test):
    """Record every call of a hypothesis test's body as a case (see :data:`CASES`).

    Apply below ``@given`` so hypothesis still sees the test's signature.
    """

    @functools.wraps(test)
    def wrapper(*args, **kwargs):
        record_case(test.__name__, args, sorted(
            (k, v) for k, v in kwargs.items() if not k.startswith('_')))
        return test(*args, **kwargs)

    return wrapper


def _rosbags(name: str, **fields):
    """A rosbags message of ``name`` (its ``uint8[]`` fields as numpy arrays, as read)."""
    return getattr(message_types(), name)(**fields)


def _header(types, frame_id='', stamp_ns=1_000_000_002):
    return types.Header(stamp=types.Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                        frame_id=frame_id)


UINT32 = 2**32 - 1
#: Sizes a header may claim: small, at the limits, and absurd.
SIDES = st.one_of(st.integers(0, 40), st.sampled_from(
    [2**15, 2**15 + 1, 46341, 100_000, 2**31 - 1, UINT32]))
ENCODINGS = st.one_of(st.sampled_from([*msgconv.IMAGE_ENCODINGS, '', 'MONO8', 'mono8 ',
                                       'yuv422', 'bayer_rggb8', '16UC3', '32FC3', '64FC1',
                                       '8SC1', 'rgb16']),
                      st.text(max_size=12))
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
FRAME_IDS = st.one_of(st.just(''), st.text(max_size=20))


@st.composite
def image_fields(draw):
    """Header fields and payload of an Image, consistent or not."""
    encoding = draw(ENCODINGS)
    height, width = draw(SIDES), draw(SIDES)
    enc = msgconv.IMAGE_ENCODINGS.get(encoding)
    bpp = enc.channels * enc.dtype.itemsize if enc else draw(st.integers(1, 8))
    natural = min(width * bpp, UINT32)
    step = draw(st.one_of(st.just(natural), st.integers(0, 300),
                          st.just(min(natural + draw(st.integers(1, 9)), UINT32)),
                          st.sampled_from([UINT32, 2**31])))
    exact = height * step if height * step <= 4000 else None
    size = draw(st.one_of(st.integers(0, 600), *([st.just(exact)] if exact else []),
                          *([st.just(max(exact - 1, 0))] if exact else [])))
    data = draw(st.binary(min_size=size, max_size=size)) if size < 64 else bytes(
        np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8))
    return dict(height=height, width=width, encoding=encoding,
                is_bigendian=draw(st.integers(0, 1)), step=step, data=data)


def rclpy_image(fields, frame_id=''):
    msg = Image(height=fields['height'], width=fields['width'], encoding=fields['encoding'],
                is_bigendian=fields['is_bigendian'], step=fields['step'])
    msg.header.frame_id = frame_id
    msg.data = fields['data']
    return msg


def rosbags_image(fields, frame_id='', stamp_ns=1_000_000_002):
    types = message_types()
    return _rosbags('Image', header=_header(types, frame_id, stamp_ns),
                    **{**fields, 'data': np.frombuffer(fields['data'], np.uint8)})


FIELD_NAMES = st.sampled_from(['x', 'y', 'z', 'rgb', 'rgba', 'intensity', '', 'X'])


@st.composite
def cloud_fields(draw):
    fields = draw(st.lists(st.tuples(FIELD_NAMES, st.integers(0, 40),
                                     st.one_of(st.integers(0, 9), st.just(255)),
                                     st.integers(0, 3)), max_size=6))
    if draw(st.booleans()):  # mostly the usual x y z float32 first
        fields = [('x', 0, 7, 1), ('y', 4, 7, 1), ('z', 8, 7, 1)] + fields
    height, width = draw(SIDES), draw(SIDES)
    point_step = draw(st.one_of(st.integers(0, 48), st.sampled_from([UINT32, 2**31])))
    row_step = draw(st.one_of(st.just(min(point_step * width, UINT32)), st.just(0),
                              st.integers(0, 400), st.just(UINT32)))
    size = draw(st.one_of(st.integers(0, 700), st.just(min(height * row_step, 5000))))
    data = bytes(np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8))
    if draw(st.booleans()):  # some NaN and inf coordinates in a plausible payload
        floats = np.frombuffer(data[:size - size % 4], np.float32).copy()
        floats[::3] = draw(st.sampled_from([np.nan, np.inf, -np.inf, 0.0]))
        data = floats.tobytes() + data[size - size % 4:]
    return dict(fields=fields, height=height, width=width, point_step=point_step,
                row_step=row_step, data=data, is_bigendian=draw(st.booleans()),
                is_dense=draw(st.booleans()))


def rclpy_cloud(spec, frame_id=''):
    msg = PointCloud2(height=spec['height'], width=spec['width'],
                      is_bigendian=spec['is_bigendian'], point_step=spec['point_step'],
                      row_step=spec['row_step'], is_dense=spec['is_dense'])
    msg.header.frame_id = frame_id
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=c)
                  for n, o, d, c in spec['fields']]
    msg.data = spec['data']
    return msg


def rosbags_cloud(spec, frame_id=''):
    types = message_types()
    return _rosbags(
        'PointCloud2', header=_header(types, frame_id), height=spec['height'],
        width=spec['width'],
        fields=[types.PointField(name=n, offset=o, datatype=d, count=c)
                for n, o, d, c in spec['fields']],
        is_bigendian=spec['is_bigendian'], point_step=spec['point_step'],
        row_step=spec['row_step'], data=np.frombuffer(spec['data'], np.uint8),
        is_dense=spec['is_dense'])


MATRIX_VALUES = st.one_of(FLOATS, st.sampled_from([0.0, 1.0, 500.0, -500.0, 320.0]))


@st.composite
def camera_info_fields(draw):
    k = draw(st.one_of(st.just([500.0, 0, 32, 0, 500.0, 24, 0, 0, 1]),
                       st.lists(MATRIX_VALUES, min_size=9, max_size=9)))
    p = draw(st.one_of(st.just([500.0, 0, 32, 0, 0, 500.0, 24, 0, 0, 0, 1, 0]),
                       st.lists(MATRIX_VALUES, min_size=12, max_size=12)))
    r = draw(st.one_of(st.just([1.0, 0, 0, 0, 1, 0, 0, 0, 1]), st.just([0.0] * 9),
                       st.lists(MATRIX_VALUES, min_size=9, max_size=9)))
    d = draw(st.lists(MATRIX_VALUES, max_size=16))
    return dict(width=draw(SIDES), height=draw(SIDES),
                distortion_model=draw(st.one_of(st.sampled_from(
                    ['plumb_bob', 'rational_polynomial', 'equidistant', '', 'fisheye']),
                    st.text(max_size=8))),
                d=d, k=k, r=r, p=p, binning_x=draw(st.sampled_from([0, 1, 2, UINT32])),
                binning_y=draw(st.sampled_from([0, 1, 4])),
                roi=draw(st.one_of(st.just((0, 0, 0, 0)),
                                   st.tuples(*[st.sampled_from([0, 1, 24, 64, UINT32])] * 4))))


def rclpy_camera_info(spec, frame_id=''):
    msg = CameraInfo(width=spec['width'], height=spec['height'],
                     distortion_model=spec['distortion_model'], d=spec['d'], k=spec['k'],
                     r=spec['r'], p=spec['p'], binning_x=spec['binning_x'],
                     binning_y=spec['binning_y'])
    x, y, w, h = spec['roi']
    msg.roi = RegionOfInterest(x_offset=x, y_offset=y, width=w, height=h)
    msg.header.frame_id = frame_id
    return msg


def rosbags_camera_info(spec, frame_id='', stamp_ns=1_000_000_002):
    types = message_types()
    x, y, w, h = spec['roi']
    return _rosbags(
        'CameraInfo', header=_header(types, frame_id, stamp_ns), height=spec['height'],
        width=spec['width'], distortion_model=spec['distortion_model'],
        d=np.asarray(spec['d'], float), k=np.asarray(spec['k'], float),
        r=np.asarray(spec['r'], float), p=np.asarray(spec['p'], float),
        binning_x=spec['binning_x'], binning_y=spec['binning_y'],
        roi=types.RegionOfInterest(x_offset=x, y_offset=y, height=h, width=w,
                                   do_rectify=False))
