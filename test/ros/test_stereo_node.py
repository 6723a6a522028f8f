"""stereo_node over loopback in its own process: outputs, synchronizer, bad inputs, QoS."""

import time

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from nodes_util import NodeProcess, TestNode, wait_until
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from stereo_msgs.msg import DisparityImage

from bodyfit_ros.ros import conversions as conv
from bodyfit_ros.ros.qos import make_qos
from bodyfit_ros.vision.calibration import CameraCalibration
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.scenes import make_rig, render_pair
from bodyfit_ros.vision.stereo import StereoConfig, valid_window

pytestmark = pytest.mark.ros

W, H = 320, 240
TOPICS = ('left/image_raw', 'right/image_raw', 'left/camera_info', 'right/camera_info')


class Stamps:
    """Strictly increasing stamps for the whole module (30 Hz)."""

    def __init__(self):
        self.k = 0

    def next(self):
        self.k += 1
        return 1_700_000_000_000_000_000 + self.k * 33_333_333


@pytest.fixture(scope='module')
def scene():
    left, right = make_rig(W, H, distortion=(-0.05, 0.01, 0, 0, 0), rotate_rad=0.01)
    rig = StereoCameraModel(left, right)
    depth = rig.f_px * rig.baseline_m / 12.0
    images = render_pair(rig, objects=[], background_depth_m=depth)
    return {'left_cal': left, 'right_cal': right, 'depth': depth, **images}


@pytest.fixture(scope='module')
def ros():
    with NodeProcess('stereo_node', ['-r', '__ns:=/stereo', '-p', 'log.throttle_s:=0.1']) \
            as proc, TestNode() as test:
        pubs = {t: test.publisher(Image if 'image' in t else CameraInfo, f'/stereo/{t}')
                for t in TOPICS}
        boxes = {
            'disparity': test.collect(DisparityImage, '/stereo/disparity'),
            'points2': test.collect(PointCloud2, '/stereo/points2'),
            'diagnostics': test.collect(DiagnosticArray, '/diagnostics'),
        }
        assert test.wait_for_subscribers(pubs.values()), proc.output()
        assert wait_until(lambda: all(
            test.node.count_publishers(f'/stereo/{t}') for t in ('disparity', 'points2')), 20)
        yield {'proc': proc, 'test': test, 'pubs': pubs, 'stamps': Stamps(), **boxes}


def send(ros, scene, stamp, left=None, right=None, encoding='rgb8', infos=True,
         left_cal=None, right_cal=None, right_stamp=None):
    pubs = ros['pubs']
    if infos:
        pubs['left/camera_info'].publish(conv.calibration_to_camera_info(
            left_cal or scene['left_cal'], stamp))
        pubs['right/camera_info'].publish(conv.calibration_to_camera_info(
            right_cal or scene['right_cal'], stamp))
        time.sleep(0.05)
    left = scene['left'] if left is None else left
    right = scene['right'] if right is None else right
    for side, image, s in (('left', left, stamp), ('right', right, right_stamp or stamp)):
        msg = conv.numpy_to_image(image, 'rgb8', stamp=s, frame_id=f'{side}_optical')
        msg.encoding = encoding
        pubs[f'{side}/image_raw'].publish(msg)


def served(ros, stamp, timeout_s=15.0) -> bool:
    return wait_until(lambda: any(conv.stamp_to_ns(m) == stamp for m in ros['points2'])
                      and any(conv.stamp_to_ns(m) == stamp for m in ros['disparity']),
                      timeout_s)


def diagnosed(ros, text: str, timeout_s=10.0) -> bool:
    def found():
        return any(s.level[0] >= 1 and text in s.message
                   for array in list(ros['diagnostics']) for s in array.status)
    return wait_until(found, timeout_s)


def serve_good_frame(ros, scene):
    stamp = ros['stamps'].next()
    send(ros, scene, stamp)
    assert served(ros, stamp), ros['proc'].output()[-3000:]


def test_image_before_any_camera_info_is_reported(ros, scene):
    text = 'image arrived before any /stereo/left/camera_info'
    for _ in range(20):  # the very first messages may go out before discovery settles
        send(ros, scene, ros['stamps'].next(), infos=False)
        if ros['proc'].wait_output(text, 0.5):
            break
    assert text in ros['proc'].output()
    assert diagnosed(ros, 'image arrived before any')
    serve_good_frame(ros, scene)


def test_pair_gives_disparity_and_points(ros, scene):
    stamp = ros['stamps'].next()
    send(ros, scene, stamp)
    assert served(ros, stamp)
    disparity = next(m for m in ros['disparity'] if conv.stamp_to_ns(m) == stamp)
    cloud = next(m for m in ros['points2'] if conv.stamp_to_ns(m) == stamp)
    assert disparity.header.frame_id == cloud.header.frame_id == 'left_optical'
    rig = StereoCameraModel(scene['left_cal'], scene['right_cal'])
    assert disparity.f == pytest.approx(rig.f_px)
    assert disparity.t == pytest.approx(rig.baseline_m)
    assert (disparity.min_disparity, disparity.max_disparity) == (0.0, 63.0)
    assert disparity.delta_d == pytest.approx(1 / 16)
    window = disparity.valid_window
    assert (window.x_offset, window.y_offset, window.width, window.height) == \
        valid_window(StereoConfig(), W, H)
    d = conv.msg_to_disparity(disparity)
    assert np.nanmedian(d) == pytest.approx(12.0, abs=0.1)
    xyz, rgb = conv.pointcloud2_to_numpy(cloud)
    assert cloud.height == 1 and np.isfinite(xyz).all() and rgb is not None
    assert len(xyz) == np.isfinite(d).sum()
    assert np.median(xyz[:, 2]) == pytest.approx(scene['depth'], rel=0.005)


@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'rgba8', 'mono8'])
def test_cloud_equals_the_core_for_each_encoding(ros, scene, encoding):
    """points2 holds exactly the core's valid points and their RGB colours.

    Arrays are RGB whatever the colour encoding (bgr8/rgba8 only change the bytes on the
    wire), so every colour encoding gives the rgb8 result.
    """
    import cv2

    from bodyfit_ros.driver import StereoStage

    if encoding == 'mono8':
        left, right = (cv2.cvtColor(scene[k], cv2.COLOR_RGB2GRAY) for k in ('left', 'right'))
    else:
        left, right = scene['left'], scene['right']
    stamp = ros['stamps'].next()
    pubs = ros['pubs']
    for side in ('left', 'right'):
        pubs[f'{side}/camera_info'].publish(conv.calibration_to_camera_info(
            scene[f'{side}_cal'], stamp))
    time.sleep(0.05)
    for side, image in (('left', left), ('right', right)):
        pubs[f'{side}/image_raw'].publish(conv.numpy_to_image(
            image, encoding, stamp=stamp, frame_id=f'{side}_optical'))
    assert served(ros, stamp)
    cloud = next(m for m in ros['points2'] if conv.stamp_to_ns(m) == stamp)
    xyz, rgb = conv.pointcloud2_to_numpy(cloud)
    rig = StereoCameraModel(scene['left_cal'], scene['right_cal'])
    core = StereoStage().process(rig, left, right)          # what the node runs
    np.testing.assert_array_equal(xyz, core.valid_points())
    disparity = next(m for m in ros['disparity'] if conv.stamp_to_ns(m) == stamp)
    np.testing.assert_array_equal(conv.msg_to_disparity(disparity), core.disparity)
    colors = core.left_rect[core.valid]
    if encoding == 'mono8':
        colors = np.repeat(colors[:, None], 3, axis=1)
    np.testing.assert_array_equal(rgb, colors)


def test_approximate_sync_pairs_stamps_within_the_tolerance(ros, scene):
    """Cameras without hardware sync: 3 ms apart is a pair under the 5 ms default."""
    stamp = ros['stamps'].next()
    send(ros, scene, stamp, right_stamp=stamp + 3_000_000)
    assert served(ros, stamp)  # outputs carry the left image's stamp


def right_with_baseline(scene, sign):
    right = scene['right_cal']
    P = right.P.copy()
    P[0, 3] = -sign * abs(P[0, 3])  # Tx = -fx * B: B > 0 is a valid right camera
    return CameraCalibration(W, H, right.K, right.D, right.R, P, frame_id='right_optical')


BAD_CASES = {
    'unsupported encoding': 'unsupported image encoding',
    'image size differs from camera_info': 'differs from camera_info size',
    'left and right sizes differ': 'left and right images differ in size',
    'P all zero': 'P is all zero',
    'K NaN': 'K contains NaN',
    'negative baseline': 'baseline must be positive',
    'zero baseline': 'must be < 0), got B = 0 m',
    'stamps never within tolerance': 'no partner within the 5 ms tolerance',
    'duplicate stamps': 'duplicate stamp',
    'out-of-order stamps': 'out of order',
}


@pytest.mark.parametrize('case', list(BAD_CASES))
def test_bad_input_is_reported_and_the_next_good_frame_served(ros, scene, case):
    stamps, pubs = ros['stamps'], ros['pubs']
    stamp = stamps.next()
    if case == 'unsupported encoding':
        send(ros, scene, stamp, encoding='yuv422')
    elif case == 'image size differs from camera_info':
        small = scene['left'][::2, ::2].copy()
        send(ros, scene, stamp, left=small, right=scene['right'][::2, ::2].copy())
    elif case == 'left and right sizes differ':
        send(ros, scene, stamp, right=scene['right'][::2, ::2].copy())
    elif case in ('P all zero', 'K NaN'):
        msg = conv.calibration_to_camera_info(scene['right_cal'], stamp)
        if case == 'P all zero':
            msg.p = np.zeros(12)
        else:
            msg.k = np.full(9, np.nan)
        pubs['left/camera_info'].publish(conv.calibration_to_camera_info(scene['left_cal']))
        pubs['right/camera_info'].publish(msg)
        time.sleep(0.1)
        send(ros, scene, stamp, infos=False)
    elif case in ('negative baseline', 'zero baseline'):
        send(ros, scene, stamp,
             right_cal=right_with_baseline(scene, -1 if case == 'negative baseline' else 0))
    elif case == 'stamps never within tolerance':
        send(ros, scene, stamp, right_stamp=stamp + 20_000_000)
        stamps.next()
    elif case == 'duplicate stamps':
        send(ros, scene, stamp)
        assert served(ros, stamp)
        send(ros, scene, stamp, infos=False)
    elif case == 'out-of-order stamps':
        send(ros, scene, stamp)
        assert served(ros, stamp)
        send(ros, scene, stamp - 10_000_000, infos=False)
    text = BAD_CASES[case]
    if case == 'stamps never within tolerance':
        serve_good_frame(ros, scene)  # the unmatched image is dropped when this set matches
    assert ros['proc'].wait_output(text), ros['proc'].output()[-3000:]
    assert diagnosed(ros, text)
    serve_good_frame(ros, scene)
    assert ros['proc'].process.poll() is None


def test_parameters_are_validated_at_runtime(ros, scene):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(ros['test'].node, '/stereo/stereo_node')
    assert client.wait_for_services(timeout_sec=10.0)

    def set_one(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        assert wait_until(future.done, 10)
        return future.result().results[0]

    result = set_one('disparity_range', 50)
    assert not result.successful and 'multiple of 16' in result.reason
    result = set_one('stereo_algorithm', 5)
    assert not result.successful and 'not one of' in result.reason
    assert set_one('disparity_range', 48).successful
    stamp = ros['stamps'].next()
    send(ros, scene, stamp)
    assert served(ros, stamp)
    msg = next(m for m in ros['disparity'] if conv.stamp_to_ns(m) == stamp)
    assert msg.max_disparity == 47.0
    assert set_one('disparity_range', 64).successful


def test_diagnostics_return_to_ok_once_good_frames_flow(ros, scene):
    for _ in range(3):
        serve_good_frame(ros, scene)
    start = len(ros['diagnostics'])

    def ok_status():
        for array in list(ros['diagnostics'])[start:]:
            for status in array.status:
                if status.name == '/stereo/stereo_node' and status.level[0] == 0 \
                        and status.message.startswith('serving'):
                    return status
        return None
    # problems are held for 2 s after their last occurrence, then the status is OK again
    assert wait_until(ok_status, 10)
    values = {kv.key: kv.value for kv in ok_status().values}
    assert int(values['frames']) > 0 and 'sync_dropped' in values
    assert float(values['stereo_ms']) > 0 and values['region'] == 'whole'
    assert 'rate_hz' in values and 'frames_dropped' in values


def test_incompatible_qos_is_logged(ros):
    qos = make_qos('reliable', 1, 'transient_local')  # the node offers volatile
    ros['test'].node.create_subscription(DisparityImage, '/stereo/disparity', lambda m: None,
                                         qos)
    assert ros['proc'].wait_output('incompatible QoS on publisher /stereo/disparity')
    assert 'DURABILITY' in ros['proc'].output()


def test_slow_consumer_gets_the_latest_frames(ros, scene):
    """A burst faster than the matcher: frames are skipped, the newest is served."""
    before = len(ros['points2'])
    sent = [ros['stamps'].next() for _ in range(15)]
    send(ros, scene, sent[0])
    for stamp in sent[1:]:
        send(ros, scene, stamp, infos=False)
    assert served(ros, sent[-1])
    got = [conv.stamp_to_ns(m) for m in ros['points2'][before:]]
    assert got == sorted(got) and len(set(got)) == len(got)
    assert got[-1] == sent[-1] and set(got) <= set(sent)


def test_rectified_input_organized_cloud_from_a_params_file(tmp_path, repo_root, scene):
    config = yaml.safe_load((repo_root / 'config' / 'bodyfit.yaml').read_text())
    params = config['/**/stereo_node']['ros__parameters']
    params.update({'use_rectified_input': True, 'points.organized': True,
                   'points.color': False, 'sync.tolerance_ms': 0.0,
                   'qos.subscriber.reliability': 'reliable'})
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump({'/**/stereo_node': {'ros__parameters': params}}))
    rig = StereoCameraModel(scene['left_cal'], scene['right_cal'])
    left_rect, right_rect = rig.left.rectify(scene['left']), rig.right.rectify(scene['right'])
    with NodeProcess('stereo_node', ['-r', '__ns:=/rect', '--params-file', str(path)]) \
            as proc, TestNode('rect_test') as test:
        pubs = {t: test.publisher(Image if 'image' in t else CameraInfo, f'/rect/{t}')
                for t in ('left/image_rect', 'right/image_rect', 'left/camera_info',
                          'right/camera_info')}
        clouds = test.collect(PointCloud2, '/rect/points2')
        assert test.wait_for_subscribers(pubs.values()), proc.output()
        assert wait_until(lambda: test.node.count_publishers('/rect/points2'), 20)
        stamp = 1_700_000_000_500_000_000
        for _ in range(50):
            pubs['left/camera_info'].publish(conv.calibration_to_camera_info(scene['left_cal']))
            pubs['right/camera_info'].publish(conv.calibration_to_camera_info(
                scene['right_cal']))
            for side, image in (('left', left_rect), ('right', right_rect)):
                pubs[f'{side}/image_rect'].publish(conv.numpy_to_image(
                    image, 'rgb8', stamp=stamp, frame_id=f'{side}_optical'))
            if wait_until(lambda: clouds, 0.5):
                break
            stamp += 33_000_000
        assert clouds, proc.output()
        assert 'sync tolerance 0.0 ms' in proc.output()
        # the QoS override took effect: a best-effort publisher cannot serve the now
        # reliable subscription, and the node says so
        test.publisher(CameraInfo, '/rect/left/camera_info', make_qos('best_effort', 1))
        assert proc.wait_output('incompatible QoS on subscription /rect/left/camera_info'), \
            proc.output()
    cloud = clouds[0]
    assert (cloud.height, cloud.width, cloud.point_step) == (H, W, 12)
    xyz, rgb = conv.pointcloud2_to_numpy(cloud, organized=True)
    assert xyz.shape == (H, W, 3) and rgb is None
    assert np.isnan(xyz[:, :10]).all()          # left of the valid window
    assert np.nanmedian(xyz[..., 2]) == pytest.approx(scene['depth'], rel=0.005)


def test_bad_start_up_parameter_is_one_line_and_exit_2():
    proc = NodeProcess('stereo_node', ['-p', 'disparity_range:=50'])
    try:
        proc.process.wait(30)
    finally:
        code = proc.stop()
    assert code == 2
    assert 'stereo_node: error: disparity_range must be a positive multiple of 16' in \
        proc.output()
    assert 'Traceback' not in proc.output()


def test_region_matches_only_around_the_trackers_model_mask(scene):
    """With region.enabled the pair after a left/model_mask is matched around it only."""
    with NodeProcess('stereo_node', ['-r', '__ns:=/roi', '-p', 'region.enabled:=true',
                                     '-p', 'region.margin_px:=0']) as proc, \
            TestNode('roi_test') as test:
        pubs = {t: test.publisher(CameraInfo if 'info' in t else Image, f'/roi/{t}')
                for t in (*TOPICS, 'left/model_mask')}
        disparities = test.collect(DisparityImage, '/roi/disparity')
        assert test.wait_for_subscribers(pubs.values(), 60), proc.output()
        assert wait_until(lambda: test.node.count_publishers('/roi/disparity'), 20)
        roi = {'pubs': pubs, 'disparity': disparities, 'points2': [], 'stamps': Stamps()}

        def match(stamp):
            for _ in range(20):               # the first pairs may precede discovery
                send(roi, scene, stamp)
                if wait_until(lambda s=stamp: any(conv.stamp_to_ns(m) == s
                                                  for m in disparities), 2.0):
                    break
                stamp += 1_000_000
            found = [m for m in disparities if conv.stamp_to_ns(m) == stamp]
            assert found, proc.output()[-3000:]
            return np.isfinite(conv.msg_to_disparity(found[0]))

        stamp = roi['stamps'].next()
        whole = match(stamp)
        mask = np.zeros((H, W), np.uint8)
        mask[80:160, 120:200] = 255
        pubs['left/model_mask'].publish(conv.numpy_to_image(mask, 'mono8', stamp=stamp,
                                                            frame_id='left_optical'))
        time.sleep(0.5)
        part = match(stamp + 33_333_333)
        rows, cols = np.nonzero(part)
        # The box of the mask, rectified (distortion and a 0.01 rad rotation: a few px).
        assert rows.min() >= 70 and rows.max() < 170 and cols.min() >= 110 \
            and cols.max() < 210, (rows.min(), rows.max(), cols.min(), cols.max())
        assert part.sum() > 0.8 * whole[85:155, 125:195].sum()
        assert whole.sum() > 2 * part.sum()
