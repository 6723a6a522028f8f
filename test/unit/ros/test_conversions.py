"""Message ⇄ numpy conversions: round trips, padding, endianness, clear errors."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField
from stereo_msgs.msg import DisparityImage

from bodyfit_ros.errors import CalibrationError, ImageError, InputError
from bodyfit_ros.ros import conversions as conv
from bodyfit_ros.vision.scenes import make_rig


@pytest.mark.parametrize('encoding', list(conv.IMAGE_ENCODINGS))
def test_image_round_trip_through_the_wire(encoding):
    rng = np.random.default_rng(0)
    enc = conv.IMAGE_ENCODINGS[encoding]
    dtype = enc.dtype
    shape = (7, 11) + ((enc.array_channels,) if enc.array_channels > 1 else ())
    if dtype.kind == 'f':
        pixels = rng.normal(size=shape).astype(dtype)
    else:
        pixels = rng.integers(0, np.iinfo(dtype).max, size=shape, endpoint=True).astype(dtype)
    msg = conv.numpy_to_image(pixels, encoding, stamp=123_456_789_012, frame_id='cam')
    wire = deserialize_message(serialize_message(msg), Image)
    back = conv.image_to_numpy(wire)
    np.testing.assert_array_equal(back, pixels)
    assert wire.header.frame_id == 'cam' and conv.stamp_to_ns(wire) == 123_456_789_012


def test_image_with_row_padding_and_big_endian():
    pixels = np.arange(12, dtype=np.uint16).reshape(3, 4) * 1000
    msg = Image(height=3, width=4, encoding='mono16', is_bigendian=1, step=10)
    rows = [pixels[r].astype('>u2').tobytes() + b'\0\0' for r in range(3)]
    msg.data = b''.join(rows)
    np.testing.assert_array_equal(conv.image_to_numpy(msg), pixels)


def test_unsupported_encoding_names_the_supported_ones():
    msg = Image(height=2, width=2, encoding='yuv422', step=4)
    msg.data = bytes(8)
    with pytest.raises(ImageError, match="'yuv422'; supported: rgb8, bgr8, rgba8, bgra8, mono8"):
        conv.image_to_numpy(msg)
    with pytest.raises(ImageError, match='unsupported'):
        conv.numpy_to_image(np.zeros((2, 2), np.uint8), 'bayer_rggb8')


def test_truncated_image_data_is_an_error():
    msg = conv.numpy_to_image(np.zeros((4, 5, 3), np.uint8), 'rgb8')
    msg.data = msg.data[:-3]
    with pytest.raises(ImageError, match='expected step\\*height'):
        conv.image_to_numpy(msg)
    with pytest.raises(ImageError, match='rgb8 needs'):
        conv.numpy_to_image(np.zeros((4, 5), np.uint8), 'rgb8')


@settings(max_examples=25, deadline=None)
@given(n=st.integers(0, 50), organized=st.booleans(), color=st.booleans(),
       seed=st.integers(0, 2**31))
def test_pointcloud_round_trip(n, organized, color, seed):
    rng = np.random.default_rng(seed)
    shape = (max(1, n // 5), 5, 3) if organized else (n, 3)
    xyz = rng.normal(size=shape).astype(np.float32)
    if xyz.size:
        xyz.reshape(-1, 3)[::3] = np.nan
    rgb = rng.integers(0, 256, size=shape).astype(np.uint8) if color else None
    msg = conv.points_to_pointcloud2(xyz, rgb, stamp=5, frame_id='f')
    wire = deserialize_message(serialize_message(msg), PointCloud2)
    assert wire.point_step == (16 if color else 12)
    assert (wire.height, wire.width) == ((shape[0], shape[1]) if organized else (1, n))
    assert wire.is_dense == (not np.isnan(xyz).any())
    back, back_rgb = conv.pointcloud2_to_numpy(wire, organized=organized)
    np.testing.assert_array_equal(back, xyz.reshape(back.shape))
    if color:
        np.testing.assert_array_equal(back_rgb, rgb.reshape(back_rgb.shape))
    else:
        assert back_rgb is None
    valid, _ = conv.pointcloud2_to_numpy(wire, remove_invalid=True)
    assert np.isfinite(valid).all() and len(valid) == np.isfinite(xyz).all(axis=-1).sum()


def test_foreign_pointcloud_layout_is_read():
    """x, y, z at other offsets, float64, with padding and an intensity field."""
    n = 4
    rec = np.zeros(n, dtype=[('i', '<f4'), ('x', '<f8'), ('y', '<f8'), ('z', '<f8'),
                             ('pad', 'u1', 4)])
    rec['x'], rec['y'], rec['z'] = np.arange(n), -np.arange(n), 2.0
    msg = PointCloud2(height=1, width=n, point_step=rec.itemsize, row_step=rec.itemsize * n)
    msg.fields = [PointField(name='intensity', offset=0, datatype=PointField.FLOAT32, count=1),
                  PointField(name='x', offset=4, datatype=PointField.FLOAT64, count=1),
                  PointField(name='y', offset=12, datatype=PointField.FLOAT64, count=1),
                  PointField(name='z', offset=20, datatype=PointField.FLOAT64, count=1)]
    msg.data = rec.tobytes()
    xyz, rgb = conv.pointcloud2_to_numpy(msg)
    np.testing.assert_array_equal(xyz[:, 0], np.arange(n))
    assert rgb is None
    msg.fields = msg.fields[:2]
    with pytest.raises(InputError, match="lacks field"):
        conv.pointcloud2_to_numpy(msg)


def test_disparity_message_fields_and_invalid_pixels():
    d = np.full((4, 6), 7.5, np.float32)
    d[0, 0] = np.nan
    msg = conv.disparity_to_msg(d, 250.0, 0.12, 0.0, 63.0, 1 / 16, (2, 1, 3, 2), stamp=9,
                                frame_id='left')
    wire = deserialize_message(serialize_message(msg), DisparityImage)
    assert wire.image.encoding == '32FC1' and wire.f == 250.0
    assert wire.t == pytest.approx(0.12) and wire.delta_d == 1 / 16
    assert (wire.valid_window.x_offset, wire.valid_window.width) == (2, 3)
    raw = conv.image_to_numpy(wire.image)
    assert raw[0, 0] < wire.min_disparity  # invalid by the message's convention
    back = conv.msg_to_disparity(wire)
    assert np.isnan(back[0, 0]) and np.all(back.ravel()[1:] == 7.5)
    assert wire.image.header.frame_id == 'left'


def test_camera_info_round_trip():
    for cal in make_rig(320, 240, distortion=(-0.1, 0.01, 0.001, 0, 0), rotate_rad=0.02):
        msg = conv.calibration_to_camera_info(cal, stamp=1)
        wire = deserialize_message(serialize_message(msg), CameraInfo)
        back = conv.camera_info_to_calibration(wire)
        for name in ('K', 'D', 'R', 'P'):
            np.testing.assert_array_equal(getattr(back, name), getattr(cal, name))
        assert back.size == cal.size and back.frame_id == cal.frame_id


def test_bad_camera_infos():
    good = conv.calibration_to_camera_info(make_rig(64, 48)[0])
    zero_p = conv.calibration_to_camera_info(make_rig(64, 48)[0])
    zero_p.p = np.zeros(12)
    with pytest.raises(CalibrationError, match='P is all zero'):
        conv.camera_info_to_calibration(zero_p)
    nan_k = conv.calibration_to_camera_info(make_rig(64, 48)[0])
    nan_k.k = np.full(9, np.nan)
    with pytest.raises(CalibrationError, match='K contains NaN'):
        conv.camera_info_to_calibration(nan_k)
    cache = conv.CameraInfoCache()
    first = cache.update(good)
    assert cache.update(good) is first           # unchanged → the same object (maps cached)
    assert cache.update(zero_p) is None and 'all zero' in cache.error
    assert cache.update(good) is not None and cache.error is None
    # A rejection is reported once per new fault, not for every repeat.
    assert cache.update_reporting(zero_p) and 'all zero' in cache.error
    assert cache.update_reporting(zero_p) is None
    assert cache.update_reporting(nan_k) and 'NaN' in cache.error
    assert cache.update_reporting(good) is None and cache.error is None


def test_stamps():
    t = conv.ns_to_stamp(1_700_000_000_123_456_789)
    assert (t.sec, t.nanosec) == (1_700_000_000, 123_456_789)
    assert conv.stamp_to_ns(t) == 1_700_000_000_123_456_789
    with pytest.raises(InputError):
        conv.ns_to_stamp(-1)


def test_pointcloud_valid_selection_equals_boolean_indexing():
    rng = np.random.default_rng(3)
    xyz = rng.normal(size=(6, 7, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, size=(6, 7, 3)).astype(np.uint8)
    valid = rng.random((6, 7)) > 0.4
    msg = conv.points_to_pointcloud2(xyz, rgb, valid=valid)
    assert (msg.height, msg.width) == (1, valid.sum())
    back, back_rgb = conv.pointcloud2_to_numpy(msg)
    np.testing.assert_array_equal(back, xyz[valid])
    np.testing.assert_array_equal(back_rgb, rgb[valid])
    with pytest.raises(InputError, match='valid must have shape'):
        conv.points_to_pointcloud2(xyz, valid=valid[:, :3])


@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'bgra8'])
def test_a_background_file_loads_as_rgb_like_the_images(tmp_path, encoding):
    """silhouette_node's background file matches image_to_numpy's RGB for every encoding."""
    import cv2

    from bodyfit_ros.driver.stages import read_background_image

    rgb = np.random.default_rng(4).integers(0, 256, (6, 8, 3)).astype(np.uint8)
    cv2.imwrite(str(tmp_path / 'bg.png'), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    msg = conv.numpy_to_image(rgb, encoding)
    np.testing.assert_array_equal(read_background_image(str(tmp_path / 'bg.png')),
                                  conv.image_to_numpy(msg))
