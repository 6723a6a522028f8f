"""silhouette_node over loopback; the Fast DDS profile: 640x480 rgb8 at 30 Hz, no loss."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from nodes_util import NodeProcess, TestNode, wait_until
from sensor_msgs.msg import CameraInfo, Image

from bodyfit_ros.ros import conversions as conv
from bodyfit_ros.ros.qos import make_qos
from bodyfit_ros.vision import silhouette as sil
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.scenes import default_person, make_rig, render_view
from bodyfit_ros.vision.stereo import StereoConfig, StereoProcessor

pytestmark = pytest.mark.ros

W, H = 320, 240
START = 1_700_000_000_000_000_000


@pytest.fixture(scope='module')
def rig():
    return StereoCameraModel(*make_rig(W, H, distortion=(-0.05, 0.01, 0, 0, 0)))


@pytest.fixture(scope='module')
def frames(rig):
    empty = [(render_view(rig.left, [], noise_sigma=2.0, seed=s)[0],
              render_view(rig.right, [], noise_sigma=2.0, seed=s + 50)[0]) for s in range(3)]
    left, left_mask, _ = render_view(rig.left, default_person(), noise_sigma=2.0, seed=7)
    right, right_mask, _ = render_view(rig.right, default_person(), noise_sigma=2.0, seed=8)
    return {'empty': empty, 'person': (left, right), 'masks': (left_mask, right_mask)}


def publish_pair(pubs, left, right, stamp, encoding='rgb8'):
    for side, image in (('left', left), ('right', right)):
        msg = conv.numpy_to_image(image, 'rgb8', stamp=stamp, frame_id=f'{side}_optical')
        msg.encoding = encoding
        pubs[side].publish(msg)


def test_learned_background_silhouettes(frames):
    with NodeProcess('silhouette_node', ['-r', '__ns:=/stereo', '-p', 'method:=background',
                                         '-p', 'background.learn_frames:=3', '-p',
                                         'log.throttle_s:=0.1']) as proc, \
            TestNode('sil_test') as test:
        pubs = {s: test.publisher(Image, f'/stereo/{s}/image_raw', make_qos('reliable', 20))
                for s in ('left', 'right')}
        got = {s: test.collect(Image, f'/stereo/{s}/silhouette') for s in ('left', 'right')}
        assert test.wait_for_subscribers(pubs.values()), proc.output()
        assert wait_until(lambda: test.node.count_publishers('/stereo/left/silhouette'), 20)
        stamp = START
        # twice the frames to learn: the first ones may go out before discovery settles
        for left, right in frames['empty'] * 2:
            publish_pair(pubs, left, right, stamp)
            stamp += 33_333_333
            time.sleep(0.15)  # one at a time: every empty frame that arrives is learned
        person_stamp = stamp
        publish_pair(pubs, *frames['person'], person_stamp)

        def person_masks():
            return [next((m for m in got[s] if conv.stamp_to_ns(m) == person_stamp), None)
                    for s in ('left', 'right')]
        assert wait_until(lambda: all(person_masks()), 15), proc.output()
        for side, truth, msg in zip(('left', 'right'), frames['masks'], person_masks(),
                                    strict=True):
            assert conv.stamp_to_ns(msg) == person_stamp
            assert msg.header.frame_id == f'{side}_optical' and msg.encoding == 'mono8'
            mask = conv.image_to_numpy(msg)
            assert set(np.unique(mask)) <= {0, 255}
            assert sil.iou(mask == 255, truth) >= 0.95
        # bad input: unsupported encoding, reported, then the next good frame is served
        publish_pair(pubs, *frames['person'], person_stamp + 33_333_333, encoding='yuv422')
        assert proc.wait_output('unsupported image encoding'), proc.output()
        good = person_stamp + 66_666_666
        publish_pair(pubs, *frames['person'], good)
        assert wait_until(lambda: any(conv.stamp_to_ns(m) == good for m in got['left']), 15)
        assert proc.process.poll() is None


def test_given_background_image_files(tmp_path, rig, frames):
    import cv2

    paths = {}
    for side, cam in (('left', rig.left), ('right', rig.right)):
        paths[side] = tmp_path / f'{side}.png'
        cv2.imwrite(str(paths[side]), render_view(cam, [])[0][..., ::-1])  # PNG is BGR
    with NodeProcess('silhouette_node', ['-r', '__ns:=/files', '-p', 'method:=background',
                                         '-p', f'background.left_image:={paths["left"]}',
                                         '-p', f'background.right_image:={paths["right"]}']) \
            as proc, TestNode('sil_files_test') as test:
        pubs = {s: test.publisher(Image, f'/files/{s}/image_raw', make_qos('reliable', 20))
                for s in ('left', 'right')}
        got = {s: test.collect(Image, f'/files/{s}/silhouette') for s in ('left', 'right')}
        assert test.wait_for_subscribers(pubs.values()), proc.output()
        assert wait_until(lambda: test.node.count_publishers('/files/left/silhouette'), 20)
        stamp = START
        for _ in range(20):  # no learning: the first frame that arrives is served
            publish_pair(pubs, *frames['person'], stamp)
            if wait_until(lambda: got['left'] and got['right'], 0.5):
                break
            stamp += 33_333_333
        assert got['left'] and got['right'], proc.output()
        for side, truth in zip(('left', 'right'), frames['masks'], strict=True):
            assert sil.iou(conv.image_to_numpy(got[side][0]) == 255, truth) >= 0.95


def test_median_method_with_a_moving_person(rig):
    from bodyfit_ros.vision.scenes import Ellipsoid

    def person_at(x):
        return [Ellipsoid((x + e.center[0], e.center[1], e.center[2]), e.radii, e.seed)
                for e in default_person()]

    views = [render_view(rig.left, person_at(x), noise_sigma=2.0, seed=i)
             for i, x in enumerate(np.linspace(-1.2, 1.2, 9))]
    with NodeProcess('silhouette_node', ['-r', '__ns:=/med', '-p', 'method:=median',
                                         '-p', 'median.window:=9', '-p',
                                         'median.every_n:=1']) as proc, \
            TestNode('sil_median_test') as test:
        pub = test.publisher(Image, '/med/left/image_raw', make_qos('reliable', 20))
        got = test.collect(Image, '/med/left/silhouette')
        assert test.wait_for_subscribers([pub]), proc.output()
        assert wait_until(lambda: test.node.count_publishers('/med/left/silhouette'), 20)
        stamp = START
        for image, _, _ in views + views[:1]:  # the first again, once the window is full
            pub.publish(conv.numpy_to_image(image, 'rgb8', stamp=stamp,
                                            frame_id='left_optical'))
            stamp += 33_333_333
            time.sleep(0.15)
        last = stamp - 33_333_333
        assert wait_until(lambda: any(conv.stamp_to_ns(m) == last for m in got), 15), \
            proc.output()
        msg = next(m for m in got if conv.stamp_to_ns(m) == last)
        assert sil.iou(conv.image_to_numpy(msg) == 255, views[0][1]) >= 0.95


@pytest.mark.parametrize('refine', [True, False])
def test_disparity_method(rig, frames, refine):
    proc_core = StereoProcessor(StereoConfig())
    config = StereoConfig()

    def disparity_msg(left, right, stamp):
        result = proc_core.process(rig, left, right)
        return conv.disparity_to_msg(result.disparity, rig.f_px, rig.baseline_m,
                                     result.min_disparity, result.max_disparity,
                                     result.delta_d, result.valid_window, stamp=stamp,
                                     frame_id='left_optical')

    ns = f'/disp{int(refine)}'
    with NodeProcess('silhouette_node', ['-r', f'__ns:={ns}', '-p', 'method:=disparity',
                                         '-p', 'background.learn_frames:=2', '-p',
                                         f'disparity.refine_edges:={str(refine).lower()}']) \
            as proc, TestNode(f'sil_disp_test{int(refine)}') as test:
        from stereo_msgs.msg import DisparityImage

        pub = test.publisher(DisparityImage, f'{ns}/disparity', make_qos('reliable', 20))
        images = {s: test.publisher(Image, f'{ns}/{s}/image_raw', make_qos('reliable', 20))
                  for s in ('left', 'right')}
        infos = {s: test.publisher(CameraInfo, f'{ns}/{s}/camera_info') for s in
                 ('left', 'right')}
        got = {s: test.collect(Image, f'{ns}/{s}/silhouette') for s in ('left', 'right')}
        waited = [pub, *infos.values()] + (list(images.values()) if refine else [])
        assert test.wait_for_subscribers(waited), proc.output()
        assert test.node.count_subscribers(f'{ns}/left/image_raw') == int(refine)
        assert wait_until(lambda: test.node.count_publishers(f'{ns}/right/silhouette'), 20)

        def publish(left, right, stamp):
            if refine:  # the images come first, the disparity after matching
                publish_pair(images, left, right, stamp)
            pub.publish(disparity_msg(left, right, stamp))

        # a disparity before any camera_info is reported
        stamp = START
        for _ in range(20):
            publish(*frames['empty'][0], stamp)
            stamp += 1000
            if proc.wait_output(f'disparity arrived before any {ns}/left/camera_info', 0.5):
                break
        assert f'disparity arrived before any {ns}/left/camera_info' in proc.output()
        for side, cal in (('left', rig.left.calibration), ('right', rig.right.calibration)):
            infos[side].publish(conv.calibration_to_camera_info(cal))
        time.sleep(0.3)
        for left, right in frames['empty'][:2]:
            stamp += 33_333_333
            publish(left, right, stamp)
            time.sleep(0.2)
        stamp += 33_333_333
        publish(*frames['person'], stamp)
        assert wait_until(lambda: got['left'] and got['right'], 15), proc.output()
        for side, truth in zip(('left', 'right'), frames['masks'], strict=True):
            msg = got[side][-1]
            assert conv.stamp_to_ns(msg) == stamp
            assert msg.header.frame_id == f'{side}_optical'
            # the outline from the appearance near the disparity mask, or the disparity's
            assert sil.iou(conv.image_to_numpy(msg) == 255, truth) >= (0.95 if refine else 0.8)
    assert config.max_disparity == 63


class DisparityFeed:
    """What stereo_node and tracker_node send a guided or auto silhouette_node, by hand."""

    def __init__(self, test, ns: str, rig):
        from stereo_msgs.msg import DisparityImage

        self.ns, self.rig = ns, rig
        self.matcher = StereoProcessor(StereoConfig())
        self.disparity = test.publisher(DisparityImage, f'{ns}/disparity',
                                        make_qos('reliable', 20))
        self.images = {s: test.publisher(Image, f'{ns}/{s}/image_raw', make_qos('reliable', 20))
                       for s in ('left', 'right')}
        self.model = {s: test.publisher(Image, f'{ns}/{s}/model_mask', make_qos('reliable', 20))
                      for s in ('left', 'right')}
        self.infos = {s: test.publisher(CameraInfo, f'{ns}/{s}/camera_info') for s in
                      ('left', 'right')}
        self.got = {s: test.collect(Image, f'{ns}/{s}/silhouette') for s in ('left', 'right')}
        self.publishers = [self.disparity, *self.images.values(), *self.model.values(),
                           *self.infos.values()]

    def publish(self, stamp, pair):
        """Camera infos, then the raw pair and its disparity, all with ``stamp``."""
        rig = self.rig
        for side, cal in (('left', rig.left.calibration), ('right', rig.right.calibration)):
            self.infos[side].publish(conv.calibration_to_camera_info(cal))
        time.sleep(0.05)
        result = self.matcher.process(rig, *pair)
        publish_pair(self.images, *pair, stamp)
        self.disparity.publish(conv.disparity_to_msg(
            result.disparity, rig.f_px, rig.baseline_m, result.min_disparity,
            result.max_disparity, result.delta_d, result.valid_window, stamp=stamp,
            frame_id='left_optical'))

    def publish_model(self, stamp, masks):
        for side, mask in zip(('left', 'right'), masks, strict=True):
            self.model[side].publish(conv.numpy_to_image(
                np.where(mask, 255, 0).astype(np.uint8), 'mono8', stamp=stamp,
                frame_id=f'{side}_optical'))

    def served(self, stamp, timeout_s=15.0):
        return wait_until(lambda: all(any(conv.stamp_to_ns(m) == stamp for m in self.got[s])
                                      for s in ('left', 'right')), timeout_s)

    def silhouette(self, side, stamp):
        msg = next(m for m in self.got[side] if conv.stamp_to_ns(m) == stamp)
        assert msg.header.frame_id == f'{side}_optical' and msg.encoding == 'mono8'
        return conv.image_to_numpy(msg) > 0

    def silhouette_values(self, side, stamp):
        msg = next(m for m in self.got[side] if conv.stamp_to_ns(m) == stamp)
        return set(np.unique(conv.image_to_numpy(msg)).tolist())

    def first_served(self, pair, stamp):
        """Publish ``pair`` until discovery has settled (infos may be lost first)."""
        for _ in range(10):
            stamp += 1000
            self.publish(stamp, pair)
            if self.served(stamp, 3.0):
                break
        return stamp


def test_guided_method_uses_the_model_masks_and_reports_bad_ones(rig, frames):
    """The guided method: no empty scene, model masks by stamp, bad ones reported."""
    person = frames['person']
    ns = '/guided'
    with NodeProcess('silhouette_node', ['-r', f'__ns:={ns}', '-p', 'method:=guided', '-p',
                                         'log.throttle_s:=0.1']) \
            as proc, TestNode('sil_guided_test') as test:
        feed = DisparityFeed(test, ns, rig)
        assert test.wait_for_subscribers(feed.publishers), proc.output()
        assert wait_until(lambda: test.node.count_publishers(f'{ns}/right/silhouette'), 20)
        stamp = feed.first_served(person, START)   # the person in view at once: disparity
        assert feed.served(stamp), proc.output()
        feed.publish_model(stamp, frames['masks'])        # the tracker's fit of that frame
        time.sleep(0.3)
        for _ in range(3):
            stamp += 66_666_667
            feed.publish(stamp, person)
            assert feed.served(stamp), proc.output()
        for side, truth in zip(('left', 'right'), frames['masks'], strict=True):
            assert sil.iou(feed.silhouette(side, stamp), truth) >= 0.85
            # the person never left this spot, so the background behind them is unknown:
            # where only the model mask decides, the pixels say so (128)
            values = feed.silhouette_values(side, stamp)
            assert sil.PERSON_DOUBTFUL in values and values <= {0, sil.PERSON_DOUBTFUL, 255}
        # a model mask of the wrong size: reported, ignored, the silhouettes still come
        feed.publish_model(stamp, [np.ones((10, 12), bool)] * 2)
        time.sleep(0.3)
        stamp += 66_666_667
        feed.publish(stamp, person)
        assert feed.served(stamp), proc.output()
        assert proc.wait_output('model mask ignored: size 12x10 differs'), proc.output()
        # model masks that stop coming: too old after model_mask_max_age_s, reported
        stamp += 2_000_000_000
        feed.publish(stamp, person)
        assert feed.served(stamp), proc.output()
        assert proc.wait_output('s old (> 0.5 s): silhouettes from the disparity'), \
            proc.output()


@pytest.mark.parametrize('lead_in', [0, 3])
def test_the_default_method_learns_an_empty_scene_or_goes_guided(rig, frames, lead_in):
    """``auto``: three empty pairs learned as the background; the person first: guided."""
    ns = f'/auto{lead_in}'
    person = frames['person']
    with NodeProcess('silhouette_node', ['-r', f'__ns:={ns}', '-p',
                                         'background.learn_frames:=3']) \
            as proc, TestNode(f'sil_auto{lead_in}_test') as test:
        feed = DisparityFeed(test, ns, rig)
        assert test.wait_for_subscribers(feed.publishers), proc.output()
        assert wait_until(lambda: test.node.count_publishers(f'{ns}/right/silhouette'), 20)
        stamp = START
        if lead_in:
            # nothing comes while the empty scene is learned (each pair waited for: the
            # node's worker keeps only the latest; the first may come before the camera
            # infos and be skipped, so empty pairs go on until three were learned)
            learned = 'method auto → background (background learned from 3 empty pair(s))'
            for k in range(8):
                stamp += 66_666_667
                feed.publish(stamp, frames['empty'][k % len(frames['empty'])])
                assert not feed.served(stamp, 1.5)
                if learned in proc.output():
                    break
            assert proc.wait_output(learned), proc.output()
            stamp += 66_666_667
            feed.publish(stamp, person)
        else:
            stamp = feed.first_served(person, stamp)
            assert proc.wait_output('method auto → guided (person in view after 0 empty '
                                    'pair(s)'), proc.output()
        assert feed.served(stamp), proc.output()
        for side, truth in zip(('left', 'right'), frames['masks'], strict=True):
            assert sil.iou(feed.silhouette(side, stamp), truth) >= (0.9 if lead_in else 0.75)


def test_large_images_at_30_hz_arrive_without_loss():
    """The shipped Fast DDS profile in effect: 60 rgb8 640x480 images, best effort, 30 Hz.

    Both ends are fresh processes: Fast DDS reads the profile once per process, when its
    first participant is created, and this test process may have created one before.
    """
    script = str(Path(__file__).with_name('image_counter.py'))
    env = NodeProcess.child_env()
    counter = subprocess.Popen([sys.executable, script, 'count', '/big', '2.0'],
                               stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert counter.stdout.readline().strip() == 'ready'
        sender = subprocess.run([sys.executable, script, 'publish', '/big', '60', '30'],
                                capture_output=True, text=True, env=env, timeout=60)
        assert sender.stdout.split() == ['sent', '60'], sender.stderr
        out = counter.communicate(timeout=30)[0]
    finally:
        if counter.poll() is None:
            counter.send_signal(signal.SIGINT)
            counter.wait(10)
    assert out.split()[:2] == ['received', '60'], out
