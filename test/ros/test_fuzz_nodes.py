"""Property-based malformed messages into every subscription callback of the three nodes.

The nodes are constructed in this process (rclpy initialised, nothing spun) and fed first
a valid camera_info per camera (96x72, so images of the right size reach the matcher, the
silhouettes and the fit), then messages hypothesis draws for the type of a subscription
it picks: images with inconsistent header fields or of the camera's size with random
pixels, camera infos with absurd or non-finite matrices, clouds with wrong steps and NaN
or inf points, clicked points with NaN coordinates, empty and unknown frame ids. Each
callback is called directly, then the node's workers are waited for.

A node survives: the callback returns, every worker becomes idle again (no hang), and no
problem reached the ``internal`` key of its diagnostics (what an unexpected exception in
a callback or a worker becomes): each bad input is one of the named problems
(``image``, ``encoding``, ``calibration``, ``cloud``, ``frame``, ...).
"""

import itertools

import numpy as np
import pytest
from fuzz_messages import (
    FLOATS,
    FRAME_IDS,
    camera_info_fields,
    cloud_fields,
    fuzz_settings,
    image_fields,
    rclpy_camera_info,
    rclpy_cloud,
    rclpy_image,
    record_case,
)
from hypothesis import given
from hypothesis import strategies as st

from bodyfit_ros.ros import conversions as conv
from bodyfit_ros.ros import msgconv
from bodyfit_ros.synth import SequenceConfig, StereoRenderer, StereoRigConfig

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]

WIDTH, HEIGHT = 96, 72
FUZZ = fuzz_settings(150)
STAMPS = itertools.count(10**9, 10**8)


@pytest.fixture(scope='module')
def nodes():
    import rclpy

    from bodyfit_ros.nodes import silhouette_node, stereo_node, tracker_node

    rclpy.init()
    made = {}
    try:
        for name, module in (('stereo_node', stereo_node),
                             ('silhouette_node', silhouette_node),
                             ('tracker_node', tracker_node)):
            made[name] = module.make_node()
        calibration = StereoRenderer(SequenceConfig(
            rig=StereoRigConfig(width_px=WIDTH, height_px=HEIGHT))).calibration
        yield made, calibration
    finally:
        for node in made.values():
            node.close()
            node.destroy_node()
        rclpy.shutdown()


def _workers(node):
    found = [getattr(node, 'worker', None), getattr(node, 'publisher', None),
             *getattr(node, 'workers', {}).values()]
    return [w for w in found if w is not None and hasattr(w, 'wait_idle')]


def _feed_calibration(node, calibration, stamp_ns):
    for sub in node.subs:
        if sub.topic_name.endswith('camera_info'):
            side = 0 if '/left/' in sub.topic_name else 1
            sub.callback(conv.calibration_to_camera_info(calibration[side], stamp_ns))


@st.composite
def camera_sized_image(draw):
    """An image of the cameras' size: any encoding, random pixels (fits its header)."""
    encoding = draw(st.sampled_from(msgconv.RAW_IMAGE_ENCODINGS + ('32FC1',)))
    enc = msgconv.IMAGE_ENCODINGS[encoding]
    step = WIDTH * enc.channels * enc.dtype.itemsize
    seed = draw(st.integers(0, 2**16))
    data = np.random.default_rng(seed).integers(0, 256, HEIGHT * step, dtype=np.uint8)
    return dict(height=HEIGHT, width=WIDTH, encoding=encoding, is_bigendian=0, step=step,
                data=data.tobytes())


IMAGES = st.one_of(image_fields(), camera_sized_image(), camera_sized_image())


@st.composite
def message_for(draw, msg_type, frame_id, stamp_ns):
    """A message of ``msg_type`` (an rclpy class) with fuzzed fields."""
    name = msg_type.__name__
    if name == 'Image':
        msg = rclpy_image(draw(IMAGES), frame_id)
    elif name == 'CameraInfo':
        spec = draw(camera_info_fields())
        if draw(st.booleans()):
            spec.update(width=WIDTH, height=HEIGHT)
        msg = rclpy_camera_info(spec, frame_id)
    elif name == 'PointCloud2':
        msg = rclpy_cloud(draw(cloud_fields()), frame_id)
    elif name == 'DisparityImage':
        msg = msg_type(image=rclpy_image(draw(IMAGES), frame_id),
                       min_disparity=draw(FLOATS), max_disparity=draw(FLOATS),
                       f=draw(FLOATS), t=draw(FLOATS))
    elif name == 'PointStamped':
        msg = msg_type()
        msg.point.x, msg.point.y, msg.point.z = (draw(FLOATS) for _ in range(3))
    else:
        raise AssertionError(f'no strategy for {name}')
    msg.header.frame_id = frame_id
    msg.header.stamp = conv.ns_to_stamp(stamp_ns)
    if name == 'DisparityImage':
        msg.image.header = msg.header
    return msg


@FUZZ
@given(data=st.data(), node_name=st.sampled_from(['stereo_node', 'silhouette_node',
                                                  'tracker_node']),
       frame_id=st.one_of(st.just('stereo_left_optical_frame'),  # the left camera's
                          st.sampled_from(['left', 'right', 'stereo_left_optical']),
                          FRAME_IDS))
def test_node_callbacks_survive_malformed_messages(nodes, data, node_name, frame_id):
    made, calibration = nodes
    node = made[node_name]
    stamp_ns = next(STAMPS)  # increasing: every example is a new frame for the synchronizers
    _feed_calibration(node, calibration, stamp_ns)
    sub = data.draw(st.sampled_from(node.subs), label='subscription')
    msg = data.draw(message_for(sub.msg_type, frame_id, stamp_ns), label='message')
    from rclpy.serialization import serialize_message

    record_case('node_callbacks', node_name, sub.topic_name, serialize_message(msg))
    sub.callback(msg)
    if sub.msg_type.__name__ == 'Image' and '/left/' in sub.topic_name:
        # the partner, so a stereo pair is complete and processed: the same image, or
        # another drawn one
        partner = next((s for s in node.subs if s.topic_name ==
                        sub.topic_name.replace('/left/', '/right/')), None)
        if partner is not None:
            partner.callback(data.draw(st.one_of(st.just(msg), message_for(
                partner.msg_type, frame_id, stamp_ns)), label='partner'))
    if sub.topic_name.endswith('points2'):
        # silhouettes of the cloud's stamp, so the tracker's set is complete
        mask = np.zeros((HEIGHT, WIDTH), np.uint8)
        mask[20:60, 40:60] = 255
        for side in ('left', 'right'):
            for s in node.subs:
                if s.topic_name.endswith(f'{side}/silhouette'):
                    s.callback(conv.numpy_to_image(mask, 'mono8', stamp_ns, frame_id))
    for worker in _workers(node):
        assert worker.wait_idle(60.0), f'{node_name} worker did not finish'
    internal = node.diagnostics.problem_counts.get('internal', 0)
    assert internal == 0, node.diagnostics.status().message
