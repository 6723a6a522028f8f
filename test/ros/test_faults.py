"""Faults a deployment throws at the nodes, over real rclpy loopback (issue 15, item 5).

stereo_node (one process for the module): one camera stops and comes back; time jumps
back (a bag looped); a camera_info that changes mid-stream; a subscriber that is slow, and
one that goes away. tracker_node (one process, restarted once; its outputs read by
``topic_echo.py`` in another process, as ``ros2 topic echo`` would): 30 % of the frames
dropped at random; the person leaves the view and comes back; the bag loops; the tracker
restarted mid-stream.

The tracker's frames are rendered by :mod:`bodyfit_ros.synth` (a body that is not the
metaball model) with the renderer's true silhouettes, as in ``test_tracker_node.py``.
No assertion is on a duration: waits have generous timeouts, and what is asserted is
what arrived (stamps, states, counts, log lines).
"""

import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nodes_util import NodeProcess, TestNode, wait_until
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from stereo_msgs.msg import DisparityImage
from test_tracker_node import FRAME_TIMEOUT_S, Rig

from bodyfit_ros.ros import conversions as conv
from bodyfit_ros.ros.qos import make_qos
from bodyfit_ros.synth import MotionSegment, SequenceConfig, render_sequence
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.scenes import make_rig, render_pair
from bodyfit_ros.vision.stereo import StereoProcessor

pytestmark = pytest.mark.ros

W, H = 320, 240
SNS = '/faults_stereo'
TOPICS = ('left/image_raw', 'right/image_raw', 'left/camera_info', 'right/camera_info')
CAMERA_TIMEOUT_S = 1.0


class Stamps:
    """Strictly increasing stamps (``period_ns`` apart) from ``start``."""

    def __init__(self, start: int = 1_700_000_000_000_000_000, period_ns: int = 33_333_333):
        self.stamp, self.period_ns = start, period_ns

    def next(self) -> int:
        self.stamp += self.period_ns
        return self.stamp


# -- stereo_node ----------------------------------------------------------------------------
def _scene(width, height):
    left, right = make_rig(width, height, distortion=(-0.05, 0.01, 0, 0, 0), rotate_rad=0.01)
    rig = StereoCameraModel(left, right)
    depth = rig.f_px * rig.baseline_m / 12.0
    return {'left_cal': left, 'right_cal': right,
            **render_pair(rig, objects=[], background_depth_m=depth)}


@pytest.fixture(scope='module')
def scenes():
    return {'full': _scene(W, H), 'half': _scene(W // 2, H // 2)}


@pytest.fixture(scope='module')
def stereo(scenes):
    args = ['-r', f'__ns:={SNS}', '-p', 'log.throttle_s:=0.1',
            '-p', f'sync.camera_timeout_s:={CAMERA_TIMEOUT_S}']
    with NodeProcess('stereo_node', args) as proc, TestNode('faults_stereo') as test:
        pubs = {t: test.publisher(Image if 'image' in t else CameraInfo, f'{SNS}/{t}')
                for t in TOPICS}
        boxes = {'disparity': test.collect(DisparityImage, f'{SNS}/disparity'),
                 'points2': test.collect(PointCloud2, f'{SNS}/points2'),
                 'diagnostics': test.collect(DiagnosticArray, '/diagnostics')}
        assert test.wait_for_subscribers(pubs.values(), 30), proc.output()
        assert wait_until(lambda: all(test.node.count_publishers(f'{SNS}/{t}')
                                      for t in ('disparity', 'points2')), 30)
        s = {'proc': proc, 'test': test, 'pubs': pubs, 'stamps': Stamps(), **boxes}
        # the first pairs may go out before discovery settles: until one is served
        assert any(served_pair(s, stereo_pair(s, scenes['full']), 2.0) for _ in range(20)), \
            proc.output()[-3000:]
        yield s


def stereo_pair(s, scene, stamp=None, sides=('left', 'right')) -> int:
    """Publish the camera infos and images of ``sides`` at ``stamp``; returns the stamp."""
    stamp = s['stamps'].next() if stamp is None else stamp
    for side in sides:
        s['pubs'][f'{side}/camera_info'].publish(conv.calibration_to_camera_info(
            scene[f'{side}_cal'], stamp))
    time.sleep(0.03)
    for side in sides:
        s['pubs'][f'{side}/image_raw'].publish(conv.numpy_to_image(
            scene[side], 'rgb8', stamp=stamp, frame_id=scene[f'{side}_cal'].frame_id))
    return stamp


def served_pair(s, stamp, timeout_s=30.0) -> bool:
    return wait_until(lambda: any(conv.stamp_to_ns(m) == stamp for m in s['disparity'])
                      and any(conv.stamp_to_ns(m) == stamp for m in s['points2']),
                      timeout_s)


def stereo_diagnosed(s, text, timeout_s=20.0, level=1) -> bool:
    def found():
        return any(st.level[0] >= level and text in st.message
                   for array in list(s['diagnostics']) for st in array.status
                   if st.name.endswith('stereo_node'))
    return wait_until(found, timeout_s)


def test_one_camera_stopping_is_a_warning_and_pairs_resume_when_it_is_back(stereo, scenes):
    scene, proc = scenes['full'], stereo['proc']
    assert served_pair(stereo, stereo_pair(stereo, scene))
    # the right camera stops; the left goes on at 10 Hz for three timeouts
    left_only = []
    end = time.monotonic() + 3 * CAMERA_TIMEOUT_S
    while time.monotonic() < end:
        left_only.append(stereo_pair(stereo, scene, sides=('left',)))
        time.sleep(0.1)
    text = f'no image on {SNS}/right/image_raw for'
    assert stereo_diagnosed(stereo, text), proc.output()[-3000:]
    assert f'while {SNS}/left/image_raw keeps coming (camera stopped?)' in proc.output()
    assert proc.process.poll() is None
    assert not any(conv.stamp_to_ns(m) in left_only for m in stereo['disparity'])
    # the camera is back: the very next pair is served (nothing queued ahead of it)
    assert served_pair(stereo, stereo_pair(stereo, scene)), proc.output()[-3000:]
    assert proc.wait_output(f'{SNS}/right/image_raw is back', 10), proc.output()[-3000:]
    assert 'Traceback' not in proc.output()


def test_time_jumping_back_resets_the_synchronizer(stereo, scenes):
    scene, proc, stamps = scenes['full'], stereo['proc'], stereo['stamps']
    assert served_pair(stereo, stereo_pair(stereo, scene))
    # the bag starts again: 10 s earlier, then on from there
    stamps.stamp -= 10 * 10**9
    again = [stereo_pair(stereo, scene) for _ in range(2)]
    for stamp in again:
        assert served_pair(stereo, stamp), proc.output()[-3000:]
    assert proc.wait_output('time jumped back from', 5), proc.output()[-3000:]
    assert proc.output().count('time jumped back from') == 1      # a clean reset, once
    assert stereo_diagnosed(stereo, 'synchronizer reset')


def test_camera_info_changing_mid_stream_is_used_from_the_next_pair(stereo, scenes):
    proc = stereo['proc']
    for name, (w, h) in (('half', (W // 2, H // 2)), ('full', (W, H))):
        stamp = stereo_pair(stereo, scenes[name])
        assert served_pair(stereo, stamp), proc.output()[-3000:]
        disparity = next(m for m in stereo['disparity'] if conv.stamp_to_ns(m) == stamp)
        assert (disparity.image.width, disparity.image.height) == (w, h)
        d = conv.msg_to_disparity(disparity)
        assert np.nanmedian(d) == pytest.approx(12.0, abs=0.2)    # the new rig's geometry
    out = proc.output()
    assert (f'{SNS}/left/camera_info changed mid-stream (size {W}x{H} -> {W // 2}x{H // 2}'
            in out), out[-3000:]
    # the change back comes within the log's throttle period: /diagnostics says it at once
    assert stereo_diagnosed(
        stereo, f'{SNS}/right/camera_info changed mid-stream (size {W // 2}x{H // 2} -> {W}x{H}'
    ), out[-3000:]
    assert stereo_diagnosed(stereo, 'changed mid-stream')


def test_a_slow_subscriber_does_not_hold_the_others_back(stereo, scenes):
    scene, proc = scenes['full'], stereo['proc']
    handled, release = [], threading.Event()

    def slow(msg):
        handled.append(conv.stamp_to_ns(msg))
        release.wait(20.0)                # e.g. a viewer that cannot keep up

    with TestNode('faults_slow') as slow_node:
        slow_node.node.create_subscription(PointCloud2, f'{SNS}/points2', slow,
                                           make_qos('reliable', 10))
        try:
            # until the slow reader has its first message (then it is stuck in it)
            for _ in range(20):
                assert served_pair(stereo, stereo_pair(stereo, scene))
                if wait_until(lambda: handled, 2.0):
                    break
            assert handled, proc.output()[-3000:]
            sent = []
            for _ in range(6):
                sent.append(stereo_pair(stereo, scene))
                time.sleep(0.2)
            # the fast subscriber has the newest pair while the slow one is still in its
            # first message: the node did not wait for the slow reader
            assert served_pair(stereo, sent[-1]), proc.output()[-3000:]
            assert len(handled) == 1, handled
            got = {conv.stamp_to_ns(m) for m in stereo['points2']} & set(sent)
            assert len(got) >= 3, (len(got), proc.output()[-2000:])
        finally:
            release.set()                 # let its callback return: a clean shutdown
    assert proc.process.poll() is None


def test_a_subscriber_that_goes_away_mid_stream_changes_nothing(stereo, scenes):
    scene, proc = scenes['full'], stereo['proc']
    gone = TestNode('faults_gone')
    box = gone.collect(DisparityImage, f'{SNS}/disparity')
    assert wait_until(lambda: stereo['test'].node.count_subscribers(f'{SNS}/disparity')
                      >= 2, 20)
    # until it has one (the graph shows a subscription before the node's writer matched it)
    for _ in range(20):
        first = stereo_pair(stereo, scene)
        assert served_pair(stereo, first)
        if wait_until(lambda s=first: any(conv.stamp_to_ns(m) == s for m in box), 2.0):
            break
    assert box, proc.output()[-3000:]
    gone.close()                          # mid-stream, without unsubscribing first
    for _ in range(3):
        assert served_pair(stereo, stereo_pair(stereo, scene)), proc.output()[-3000:]
    assert proc.process.poll() is None and 'Traceback' not in proc.output()


# -- silhouette_node ------------------------------------------------------------------------
def test_silhouette_node_restarts_cleanly_when_time_jumps_back():
    """Disparity method with edge refinement: disparity and both images synchronized.

    After the jump the synchronizer would drop every set as stale for as long as the first
    pass lasted; the node resets it and learns the background disparity again.
    """
    from bodyfit_ros.vision import silhouette as sil
    from bodyfit_ros.vision.scenes import default_person, render_view
    from bodyfit_ros.vision.stereo import StereoConfig

    rig = StereoCameraModel(*make_rig(W, H, distortion=(-0.05, 0.01, 0, 0, 0)))
    empty = [(render_view(rig.left, [], noise_sigma=2.0, seed=k)[0],
              render_view(rig.right, [], noise_sigma=2.0, seed=k + 50)[0]) for k in range(2)]
    left, left_mask, _ = render_view(rig.left, default_person(), noise_sigma=2.0, seed=7)
    right, right_mask, _ = render_view(rig.right, default_person(), noise_sigma=2.0, seed=8)
    core = StereoProcessor(StereoConfig())
    ns = '/faults_sil'
    args = ['-r', f'__ns:={ns}', '-p', 'method:=disparity', '-p', 'background.learn_frames:=2',
            '-p', 'disparity.refine_edges:=true', '-p', 'log.throttle_s:=0.1']
    with NodeProcess('silhouette_node', args) as proc, TestNode('faults_sil') as test:
        pub = test.publisher(DisparityImage, f'{ns}/disparity', make_qos('reliable', 20))
        images = {s: test.publisher(Image, f'{ns}/{s}/image_raw', make_qos('reliable', 20))
                  for s in ('left', 'right')}
        infos = {s: test.publisher(CameraInfo, f'{ns}/{s}/camera_info') for s in
                 ('left', 'right')}
        got = {s: test.collect(Image, f'{ns}/{s}/silhouette') for s in ('left', 'right')}
        assert test.wait_for_subscribers([pub, *infos.values(), *images.values()]), \
            proc.output()
        assert wait_until(lambda: test.node.count_publishers(f'{ns}/right/silhouette'), 20)

        def publish(pair, stamp):
            for side, image in zip(('left', 'right'), pair, strict=True):
                images[side].publish(conv.numpy_to_image(image, 'rgb8', stamp=stamp,
                                                         frame_id=f'{side}_optical'))
            result = core.process(rig, *pair)
            pub.publish(conv.disparity_to_msg(
                result.disparity, rig.f_px, rig.baseline_m, result.min_disparity,
                result.max_disparity, result.delta_d, result.valid_window, stamp=stamp,
                frame_id='left_optical'))

        def person_served(stamp):
            return wait_until(lambda: all(any(conv.stamp_to_ns(m) == stamp for m in got[s])
                                          for s in ('left', 'right')), 20)

        def one_pass(start):
            for side, cal in (('left', rig.left.calibration), ('right', rig.right.calibration)):
                infos[side].publish(conv.calibration_to_camera_info(cal))
            time.sleep(0.3)
            stamp = start
            for pair in empty:
                publish(pair, stamp)
                stamp += 33_333_333
                time.sleep(0.3)           # one at a time: each is learned
            publish((left, right), stamp)
            assert person_served(stamp), proc.output()[-3000:]
            for side, truth in zip(('left', 'right'), (left_mask, right_mask), strict=True):
                msg = next(m for m in got[side] if conv.stamp_to_ns(m) == stamp)
                assert sil.iou(conv.image_to_numpy(msg) == 255, truth) >= 0.95
            return stamp

        start = 1_700_000_100_000_000_000
        for _ in range(10):               # discovery: until the first pass is served
            try:
                last = one_pass(start)
                break
            except AssertionError:
                start += 10**9
        else:
            raise AssertionError(proc.output()[-3000:])
        one_pass(last - 10 * 10**9)       # the bag again, 10 s earlier
        assert proc.output().count('time jumped back from') == 1, proc.output()[-3000:]
        assert 'synchronizer, backgrounds and model masks reset' in proc.output()
        assert proc.process.poll() is None


# -- tracker_node ---------------------------------------------------------------------------
N_PERSON = 16            # rendered frames with the person (after one empty frame)


@pytest.fixture(scope='module')
def tdata():
    seq = render_sequence(SequenceConfig(motion=(MotionSegment('arms', 2.0),),
                                         empty_frames=1, max_frames=1 + N_PERSON))
    left_cal, right_cal = seq.calibration
    rig = StereoCameraModel(left_cal, right_cal)
    processor = StereoProcessor()
    frames = []
    for frame in seq.frames:
        points = processor.process(rig, frame.left_raw, frame.right_raw).points
        frames.append({'stamp': frame.stamp_ns, 'organized': points,
                       'points': points[np.all(np.isfinite(points), axis=2)],
                       'left_mask': frame.left_mask, 'right_mask': frame.right_mask,
                       'keypoints': frame.keypoints})
    assert frames[0]['keypoints'] is None and frames[1]['keypoints'] is not None
    return {'rig': rig, 'left_cal': left_cal, 'right_cal': right_cal, 'frames': frames,
            'frame_id': left_cal.frame_id}


TRACKER_ARGS = ['-p', 'log.throttle_s:=0.05', '-p', 'tracker.max_iterations:=6']


@pytest.fixture(scope='module')
def tracker(tdata):
    rig = Rig(tdata, TRACKER_ARGS, 'faults_tracker', '/faults_tracker')
    try:
        yield {'rig': rig, 'clock': Stamps(tdata['frames'][-1]['stamp'], 66_666_667)}
    finally:
        rig.close()


def states(rig) -> list[str]:
    """The tracking states the node's statuses reported, in order."""
    return [s['values']['state'] for s in rig.statuses() if 'state' in s['values']]


def keypoints_at(rig, stamp):
    for m in rig.echo.messages(f'{rig.ns}/keypoints'):
        if m['stamps_ns'] == [stamp]:
            return np.array(m['positions'])
    return None


def feed(tracker, tdata, indices, wait=True) -> list[int]:
    """Frames ``indices`` with new stamps from the clock; each waited for when ``wait``."""
    rig, sent = tracker['rig'], []
    for index in indices:
        sent.append(rig.send(index, tracker['clock'].next()))
        if wait:
            assert rig.served(sent[-1]), rig.proc.output()[-4000:]
    return sent


def test_thirty_percent_of_frames_dropped_at_random_are_tracked_through(tracker, tdata):
    rig = tracker['rig']
    rng = np.random.default_rng(15)
    kept = [i for i in range(1, 1 + N_PERSON) if i == 1 or rng.random() >= 0.3]
    assert 0.5 * N_PERSON <= len(kept) <= 0.85 * N_PERSON
    sent = feed(tracker, tdata, kept)
    got = [m['stamp_ns'] for m in rig.joint_states() if m['stamp_ns'] in sent]
    assert got == sent                      # every frame fed is answered, in order
    errors = []
    for index, stamp in zip(kept, sent, strict=True):
        assert wait_until(lambda s=stamp: keypoints_at(rig, s) is not None, 10)
        truth = tdata['frames'][index]['keypoints']
        errors.append(np.median(np.linalg.norm(keypoints_at(rig, stamp) - truth, axis=1)))
    print(f'median keypoint error per frame with 30 % dropped (m): {np.round(errors, 3)}')
    # the person is followed across the gaps: no frame far off (a lost track is metres)
    assert max(errors) < 0.25, errors
    assert 'lost' not in states(rig)[1:], states(rig)


def test_person_leaving_the_view_and_coming_back_is_reacquired(tracker, tdata):
    rig = tracker['rig']
    empty = np.zeros(tdata['frames'][0]['left_mask'].shape, bool)
    background = tdata['frames'][0]['points']       # the scene without the person
    clock = tracker['clock']
    # gone for longer than init.forget_after_frames (15): coasts (lost), then forgotten
    before = len(states(rig))
    for _ in range(30):                   # 5 Hz; cheap frames (nothing to fit)
        rig.send(0, clock.next(), cloud=background, left=empty, right=empty)
        time.sleep(0.2)
    assert wait_until(lambda: 'no_person' in states(rig)[before:], 30), states(rig)[-5:]
    seen = states(rig)
    gap = seen[before:]
    last_no_person = len(gap) - 1 - gap[::-1].index('no_person')
    assert 'lost' in gap[:last_no_person], gap       # coasting (lost) first, then no person
    # the status's message: once the coasting frames' (held) lost warning expires
    assert wait_until(lambda: any('track forgotten' in s['message']
                                  for s in rig.statuses()), 30), \
        [s['message'] for s in rig.statuses()[-5:]]
    # back in view: a new track within 15 frames, started automatically
    back = []
    for index in range(1, 16):
        back.append(rig.send(index, clock.next()))
        if rig.served(back[-1], FRAME_TIMEOUT_S) and keypoints_at(rig, back[-1]) is not None:
            break
    assert wait_until(lambda: keypoints_at(rig, back[-1]) is not None, 10), \
        rig.proc.output()[-4000:]
    truth = tdata['frames'][len(back)]['keypoints']
    assert np.median(np.linalg.norm(keypoints_at(rig, back[-1]) - truth, axis=1)) < 0.25
    assert wait_until(lambda: 'initialized' in states(rig)[len(seen):], 10), states(rig)
    print(f'person re-acquired on the {len(back)}. frame back in view')


def test_the_bag_looping_back_is_a_clean_reset(tracker, tdata):
    rig = tracker['rig']
    before = len(rig.statuses())
    first = rig.send(1)                         # the bag's first person frame, again
    assert rig.proc.wait_output('time jumped back from', 30), rig.proc.output()[-3000:]
    assert rig.served(first), rig.proc.output()[-4000:]
    assert wait_until(lambda: 'initialized' in [
        s['values'].get('state') for s in rig.statuses()[before:]], 10)
    tracker['clock'].stamp = first
    sent = feed(tracker, tdata, [2, 3])
    truth = tdata['frames'][3]['keypoints']
    assert wait_until(lambda: keypoints_at(rig, sent[-1]) is not None, 10)
    assert np.median(np.linalg.norm(keypoints_at(rig, sent[-1]) - truth, axis=1)) < 0.25
    assert rig.proc.output().count('time jumped back from') == 1


def test_a_tracker_restarted_mid_stream_reinitialises_by_itself(tracker, tdata):
    rig = tracker['rig']
    assert rig.proc.stop() == 0, rig.proc.output()[-3000:]
    rig.proc = NodeProcess('tracker_node', ['-r', f'__ns:={rig.ns}', *TRACKER_ARGS])
    assert rig.test.wait_for_subscribers(rig.pubs.values(), 30), rig.proc.output()
    rig._warm_up()
    before = len(rig.statuses())
    sent = feed(tracker, tdata, [4, 5, 6])        # the stream goes on where it was
    assert rig.proc.wait_output('initialised automatically', 10) or any(
        'initialised automatically' in s['message'] for s in rig.statuses()[before:]), (
        '\n'.join(s['message'] for s in rig.statuses()[before:]) + rig.proc.output()[-3000:])
    truth = tdata['frames'][6]['keypoints']
    assert wait_until(lambda: keypoints_at(rig, sent[-1]) is not None, 10)
    assert np.median(np.linalg.norm(keypoints_at(rig, sent[-1]) - truth, axis=1)) < 0.25
