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
FUZZ = fuzz_settings(80)   # per node set: 240 in all
STAMPS = itertools.count(10**9, 10**8)


@pytest.fixture(scope='module', params=['default', 'guided', 'disparity'])
def nodes(request):
    """The three nodes with their defaults, then silhouette_node alone per method.

    The disparity-based methods have other subscriptions: model masks, the disparity, the
    camera infos.
    """
    import rclpy

    from bodyfit_ros.nodes import silhouette_node, stereo_node, tracker_node

    method = request.param
    args = None if method == 'default' else [
        'fuzz', '--ros-args', '-p', f'silhouette_node:method:={method}']
    modules = (('stereo_node', stereo_node), ('silhouette_node', silhouette_node),
               ('tracker_node', tracker_node)) if method == 'default' else (
        ('silhouette_node', silhouette_node),)
    rclpy.init(args=args)
    made = {}
    try:
        for name, module in modules:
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


def _assert_no_internal_error(node):
    # the count is reset, so a later example is not blamed for an earlier one's error
    if node.diagnostics.problem_counts.pop('internal', 0):
        raise AssertionError(node.diagnostics.status().message)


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


@st.composite
def body_like_cloud(draw, frame_id):
    """A well-formed cloud of points 1.5-3 m in front of the camera, some NaN or inf."""
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    n = draw(st.sampled_from([0, 1, 50, 2000]))
    xyz = np.column_stack([rng.uniform(-0.4, 0.4, n), rng.uniform(-0.9, 0.9, n),
                           rng.uniform(1.5, 3.0, n)]).astype(np.float32)
    bad = rng.random(n) < draw(st.sampled_from([0.0, 0.1, 1.0]))
    xyz[bad, rng.integers(0, 3, int(bad.sum()))] = draw(st.sampled_from(
        [np.nan, np.inf, -np.inf, 1e30]))
    return conv.points_to_pointcloud2(xyz, None, 0, frame_id)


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
        msg = draw(st.one_of(st.builds(rclpy_cloud, cloud_fields(), st.just(frame_id)),
                             body_like_cloud(frame_id)))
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
@given(data=st.data(),
       frame_id=st.one_of(st.just('stereo_left_optical_frame'),  # the left camera's
                          st.sampled_from(['left', 'right', 'stereo_left_optical']),
                          FRAME_IDS))
def test_node_callbacks_survive_malformed_messages(nodes, data, frame_id):
    made, calibration = nodes
    node_name = data.draw(st.sampled_from(sorted(made)), label='node')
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
    if sub.topic_name.endswith('/disparity'):
        # the raw images of the disparity's stamp (guided, refine_edges)
        for side in ('left', 'right'):
            for s in node.subs:
                if s.topic_name.endswith(f'{side}/image_raw'):
                    s.callback(data.draw(message_for(s.msg_type, frame_id, stamp_ns),
                                         label=f'{side} image'))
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
    _assert_no_internal_error(node)


@fuzz_settings(30)
@given(data=st.data(), frame_id=st.one_of(st.just('stereo_left_optical_frame'), FRAME_IDS),
       silhouettes=st.sampled_from(['both', 'none', 'fuzzed']))
def test_tracker_survives_malformed_clouds_and_silhouettes(nodes, data, frame_id,
                                                           silhouettes):
    """A cloud and its silhouettes per example, so the fit itself gets the inputs."""
    from rclpy.serialization import serialize_message

    made, calibration = nodes
    if 'tracker_node' not in made:
        pytest.skip('the tracker runs in the default node set only')
    node = made['tracker_node']
    stamp_ns = next(STAMPS)
    _feed_calibration(node, calibration, stamp_ns)
    subs = {s.topic_name.rsplit('/', 2)[-2] + '/' + s.topic_name.rsplit('/', 1)[-1]
            if 'silhouette' in s.topic_name else s.topic_name.rsplit('/', 1)[-1]: s
            for s in node.subs}
    cloud = data.draw(message_for(subs['points2'].msg_type, frame_id, stamp_ns), label='cloud')
    record_case('tracker_clouds', silhouettes, serialize_message(cloud))
    subs['points2'].callback(cloud)
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    mask[15:65, 38:58] = 255
    for side in ('left', 'right'):
        if silhouettes == 'none':
            continue
        msg = (conv.numpy_to_image(mask, 'mono8', stamp_ns, frame_id) if silhouettes == 'both'
               else data.draw(message_for(subs[f'{side}/silhouette'].msg_type, frame_id,
                                          stamp_ns), label=f'{side} silhouette'))
        subs[f'{side}/silhouette'].callback(msg)
    assert node.worker.wait_idle(60.0), 'tracker worker did not finish'
    _assert_no_internal_error(node)
