"""tracker_node over loopback: rendered frames in, joint states/markers out, bad inputs.

The node runs as its own process (``.venv/bin/tracker_node``, stopped with SIGINT); what it
publishes is read by ``topic_echo.py`` in yet another process, as ``ros2 topic echo``
would. The frames are rendered by :mod:`bodyfit_ros.synth` (a body that is not the
metaball model), turned into stereo points by the same StereoProcessor stereo_node uses;
silhouettes are the renderer's true masks.
"""

import math
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PointStamped
from nodes_util import Echo, NodeProcess, TestNode, wait_until
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from bodyfit_ros.driver import organize_cloud
from bodyfit_ros.keypoints import KEYPOINT_NAMES, REQUIRED_CLICKS
from bodyfit_ros.model import default_body
from bodyfit_ros.model.rotations import quaternion_to_matrix
from bodyfit_ros.nodes import tracker_node
from bodyfit_ros.ros import conversions as conv
from bodyfit_ros.ros import markers
from bodyfit_ros.ros.params import parameters_help
from bodyfit_ros.synth import MotionSegment, SequenceConfig, render_sequence
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.stereo import StereoProcessor

pytestmark = pytest.mark.ros

NS = '/stereo'
#: Generous: the tracker takes up to seconds per frame (automatic initialisation more).
FRAME_TIMEOUT_S = 90.0
N_FRAMES = 4


# -- data ---------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def data(tmp_path_factory):
    seq = render_sequence(SequenceConfig(motion=(MotionSegment('arms', 1.0),),
                                         empty_frames=1))
    left_cal, right_cal = seq.calibration
    rig = StereoCameraModel(left_cal, right_cal)
    stereo = StereoProcessor()
    frames = []
    for frame in seq.frames[:N_FRAMES]:
        points = stereo.process(rig, frame.left_raw, frame.right_raw).points
        frames.append({'stamp': frame.stamp_ns, 'organized': points,
                       'points': points[np.all(np.isfinite(points), axis=2)],
                       'left_mask': frame.left_mask, 'right_mask': frame.right_mask,
                       'keypoints': frame.keypoints})
    assert frames[0]['keypoints'] is None and frames[1]['keypoints'] is not None
    directory = tmp_path_factory.mktemp('clicks')

    def clicks_file(name: str, index: int = 1, edit=None) -> Path:
        """clicks.yaml of frame ``index``: exact raw pixels of the truth keypoints."""
        kp = frames[index]['keypoints']
        doc = {'frame': index, 'stamp_ns': frames[index]['stamp']}
        for side, camera in (('left', rig.left), ('right', rig.right)):
            uv = camera.project(kp)
            doc[side] = {n: [float(u), float(v)] for n, (u, v) in
                         zip(KEYPOINT_NAMES, uv, strict=True)}
        if edit is not None:
            edit(doc)
        path = directory / name
        path.write_text(yaml.safe_dump(doc))
        return path

    return {'seq': seq, 'rig': rig, 'left_cal': left_cal, 'right_cal': right_cal,
            'frames': frames, 'clicks_file': clicks_file, 'body': default_body(),
            'frame_id': left_cal.frame_id}


# -- processes ----------------------------------------------------------------------------
def outputs(ns: str) -> tuple[str, ...]:
    """The echo specs of a node's outputs in namespace ``ns``."""
    return (f'JointState:{ns}/joint_states', f'MarkerArray:{ns}/keypoints',
            f'MarkerArray:{ns}/markers', 'DiagnosticArray:/diagnostics',
            f'Image:{ns}/left/model_mask', f'Image:{ns}/right/model_mask')


class Rig:
    """The node, the echo process and the test's publishers (one namespace per run)."""

    def __init__(self, data, ros_args, name, ns=NS):
        self.data, self.ns = data, ns
        self.proc = NodeProcess('tracker_node', ['-r', f'__ns:={ns}', *ros_args])
        self.test = TestNode(name)
        self.echo = None
        try:
            t = self.test
            self.pubs = {
                'points2': t.publisher(PointCloud2, f'{ns}/points2'),
                'left/silhouette': t.publisher(Image, f'{ns}/left/silhouette'),
                'right/silhouette': t.publisher(Image, f'{ns}/right/silhouette'),
                'left/camera_info': t.publisher(CameraInfo, f'{ns}/left/camera_info'),
                'right/camera_info': t.publisher(CameraInfo, f'{ns}/right/camera_info'),
                'clicked': t.publisher(PointStamped, '/clicked_point'),
            }
            assert t.wait_for_subscribers(self.pubs.values(), 30), self.proc.output()
            self.echo = Echo(*outputs(ns))
            assert wait_until(lambda: t.node.count_subscribers(f'{ns}/joint_states') > 0
                              and t.node.count_publishers(f'{ns}/joint_states') > 0, 30)
            time.sleep(0.5)  # let the echo process match the node's publishers
            self._warm_up()
            # The echo has heard the node (its periodic /diagnostics): the two processes
            # have discovered each other, so the first joint_states are not lost under load.
            assert wait_until(self.statuses, 60, 0.1), self.proc.output()
        except BaseException:
            self.close()
            raise

    def _warm_up(self) -> None:
        """Send empty frames with tiny stamps until the node reports one.

        A publisher may see its subscription match before the subscriber has discovered
        the publisher, and a best-effort subscriber then misses the first messages; an
        empty cloud is cheap and answered by a log line.
        """
        empty = np.zeros(self.data['frames'][0]['left_mask'].shape, bool)
        for stamp in range(1, 40):
            self.send(0, stamp, cloud=np.zeros((0, 3), np.float32), left=empty, right=empty)
            if self.proc.wait_output(f'frame at {stamp / 1e9:.6f} s: cloud is empty', 1.0):
                return
        raise AssertionError(self.proc.output())

    def send(self, index: int, stamp: int | None = None, cloud=None, left='mask',
             right='mask', frame_id=None, infos=True, organized=False) -> int:
        """Publish frame ``index`` (infos, silhouettes, then the cloud); returns its stamp."""
        d, f = self.data, self.data['frames'][index]
        stamp = f['stamp'] if stamp is None else stamp
        if infos:
            for side in ('left', 'right'):
                self.pubs[f'{side}/camera_info'].publish(
                    conv.calibration_to_camera_info(d[f'{side}_cal'], stamp))
        for side, mask in (('left', left), ('right', right)):
            if mask is None:
                continue
            if isinstance(mask, str):
                mask = f[f'{side}_mask']
            image = np.where(mask, 255, 0).astype(np.uint8)
            self.pubs[f'{side}/silhouette'].publish(conv.numpy_to_image(
                image, 'mono8', stamp=stamp, frame_id=d[f'{side}_cal'].frame_id))
        time.sleep(0.05)
        if cloud is None:
            cloud = f['organized'] if organized else f['points']
        self.pubs['points2'].publish(conv.points_to_pointcloud2(
            cloud, stamp=stamp, frame_id=d['frame_id'] if frame_id is None else frame_id))
        return stamp

    def joint_states(self) -> list[dict]:
        return self.echo.messages(f'{self.ns}/joint_states')

    def served(self, stamp: int, timeout_s: float = FRAME_TIMEOUT_S) -> bool:
        return wait_until(lambda: any(m['stamp_ns'] == stamp for m in self.joint_states()),
                          timeout_s, 0.1)

    def statuses(self) -> list[dict]:
        return [s for m in self.echo.messages('/diagnostics') for s in m['status']
                if s['name'] == f'{self.ns}/tracker_node']

    def diagnosed(self, text: str, timeout_s: float = 30.0, min_level: int = 1) -> bool:
        return wait_until(lambda: any(s['level'] >= min_level and text in s['message']
                                      for s in self.statuses()), timeout_s, 0.1)

    def close(self) -> None:
        if self.echo is not None:
            self.echo.stop()
        self.test.close()
        self.proc.stop()


# -- no-node checks -------------------------------------------------------------------------
def test_yaml_section_equals_the_declared_defaults(repo_root):
    config = yaml.safe_load((repo_root / 'config' / 'bodyfit.yaml').read_text())
    assert {'/**/stereo_node', '/**/silhouette_node'} <= set(config)
    section = config['/**/tracker_node']['ros__parameters']
    declared = {p.name: p.default for p in tracker_node.PARAMS}
    stale = {k: (section.get(k), v) for k, v in declared.items() if section.get(k) != v}
    assert not stale and set(section) == set(declared), (
        f'config/bodyfit.yaml tracker_node section out of date (yaml, declared): {stale}; '
        'regenerate: python -m bodyfit_ros.settings --write config/bodyfit.yaml')
    assert all(type(section[k]) is type(v) for k, v in declared.items())
    assert all(p.name in parameters_help(tracker_node.PARAMS) for p in tracker_node.PARAMS)


def test_help_prints_usage_without_starting_ros():
    result = subprocess.run([str(Path(sys.executable).parent / 'tracker_node'), '--help'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and 'usage' in result.stdout
    assert 'init.clicks_file' in result.stdout and 'tracker.max_iterations' in result.stdout


def test_bad_parameter_at_start_up_exits_with_a_clear_error():
    proc = NodeProcess('tracker_node', ['-r', '__ns:=/badparam', '-p',
                                        'tracker.point_kind:=euclid'])
    try:
        proc.process.wait(60)
    finally:
        code = proc.stop()
    assert code == 2, proc.output()
    assert "tracker.point_kind = 'euclid' is not one of ['metric', 'algebraic']" in \
        proc.output()
    assert 'Traceback' not in proc.output()


def test_click_collector_names_clicks_in_order():
    c = tracker_node.ClickCollector(REQUIRED_CLICKS)
    assert 'click the pelvis next (1 of 7' in c.prompt()
    points = np.arange(21, dtype=float).reshape(7, 3)
    for k, p in enumerate(points[:-1]):
        assert c.add(p, 'cam') is None
        assert c.next_name == REQUIRED_CLICKS[k + 1]
    with pytest.raises(Exception, match='previous ones in'):
        c.add(points[-1], 'other_frame')
    targets = c.add(points[-1], 'cam')
    assert list(targets) == list(REQUIRED_CLICKS)
    assert np.array_equal(targets['r_ankle'], points[-1])
    assert c.next_name == 'pelvis'            # a new set starts
    for bad in (['pelvis', 'nose'], ['neck', 'head'], ['pelvis', 'pelvis']):
        with pytest.raises(Exception, match='init.click_order'):
            tracker_node.ClickCollector(bad)


def test_organize_cloud_restores_the_stereo_grid(data):
    organized = data['frames'][1]['organized']
    rebuilt = organize_cloud(data['frames'][1]['points'], data['rig'])
    assert rebuilt.shape == organized.shape
    np.testing.assert_array_equal(np.isnan(rebuilt[..., 2]), np.isnan(organized[..., 2]))
    valid = np.isfinite(organized[..., 2])
    np.testing.assert_allclose(rebuilt[valid], organized[valid], atol=1e-6)


def test_marker_builders_match_the_body(data):
    body = data['body']
    rng = np.random.default_rng(3)
    pose = np.clip(body.rest_pose() + rng.normal(0, 0.2, body.n_dof), body.lower, body.upper)
    pose[:3] = (0.1, 0.2, 3.0)
    shape = body.default_shape() * 1.05
    e = body.metaball_ellipsoids(pose, shape)
    array = markers.ellipsoid_markers(e.centres, e.rotations, e.radii, 123, 'cam', part=e.part,
                                      part_names=body.part_names)
    assert len(array.markers) == body.n_metaballs
    for i, m in enumerate(array.markers):
        assert (m.id, m.type, m.header.frame_id) == (i, m.SPHERE, 'cam')
        assert m.ns == body.part_names[e.part[i]]
        np.testing.assert_allclose([m.scale.x, m.scale.y, m.scale.z], 2 * e.radii[i])
        q = [m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
             m.pose.orientation.w]
        np.testing.assert_allclose(quaternion_to_matrix(np.array(q)), e.rotations[i],
                                   atol=1e-9)
    kp = body.keypoints(pose, shape).positions
    array = markers.keypoint_markers(kp, KEYPOINT_NAMES, 123, 'cam')
    assert [m.ns for m in array.markers] == list(KEYPOINT_NAMES)
    np.testing.assert_allclose([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                                for m in array.markers], kp)
    js = markers.joint_state_msg(body.dof_names, pose, 123)
    assert list(js.name) == list(body.dof_names) and conv.stamp_to_ns(js) == 123


# -- the main run: clicks file, four rendered frames ---------------------------------------
@pytest.fixture(scope='module')
def clicked_run(data, repo_root):
    clicks = data['clicks_file']('clicks.yaml', 1)
    rig = Rig(data, ['--params-file', str(repo_root / 'config' / 'bodyfit.yaml'), '-p',
                     f'init.clicks_file:={clicks}', '-p', 'log.throttle_s:=0.1'], 'clicked')
    try:
        # frame 0 precedes the clicked pair: skipped while waiting for it
        rig.send(0)
        assert wait_until(lambda: any('waiting for the clicked pair' in s['message']
                                      for s in rig.statuses()), 30), rig.proc.output()
        sent = []
        for index in range(1, N_FRAMES):
            sent.append(rig.send(index))
            assert rig.served(sent[-1]), rig.proc.output()[-4000:]
        assert wait_until(lambda: sum('state' in s['values'] for s in rig.statuses()) >= 2,
                          10)
        late = Echo(f'String:{NS}/robot_description', transient_local=True)
        try:
            assert wait_until(lambda: late.messages(), 30), late.text()
            description = late.messages()
        finally:
            late.stop()
        run = {'sent': sent, 'description': description, 'output': rig.proc.output(),
               'joint_states': rig.joint_states(), 'statuses': rig.statuses(),
               'keypoints': rig.echo.messages(f'{NS}/keypoints'),
               'markers': rig.echo.messages(f'{NS}/markers'),
               'model_masks': {s: rig.echo.messages(f'{NS}/{s}/model_mask')
                               for s in ('left', 'right')}}
    finally:
        rig.close()          # at once: the later runs get the CPU
    return run


def test_joint_states_for_every_frame_fed(clicked_run, data):
    sent, got = clicked_run['sent'], clicked_run['joint_states']
    assert [m['stamp_ns'] for m in got] == sent       # frame 0 (before the clicks) skipped
    for m in got:
        assert m['names'] == list(data['body'].dof_names)
        assert len(m['position']) == data['body'].n_dof
        assert m['frame_id'] == data['frame_id']
        assert all(math.isfinite(p) for p in m['position'])
    assert 'track started from the clicks file' in clicked_run['output']


def test_model_masks_for_every_frame_fed(clicked_run, data):
    sent = clicked_run['sent']
    for side in ('left', 'right'):
        got = clicked_run['model_masks'][side]
        assert [m['stamp_ns'] for m in got] == sent
        cal = data[f'{side}_cal']
        for m, index in zip(got, range(1, N_FRAMES), strict=True):
            assert m['frame_id'] == cal.frame_id and m['encoding'] == 'mono8'
            assert (m['width'], m['height']) == (cal.width, cal.height)
            assert m['values'] == [0, 255]
            # the body's projection covers about the person's silhouette (raw pixels)
            truth = data['frames'][index][f'{side}_mask']
            assert 0.5 < m['nonzero'] / np.count_nonzero(truth) < 2.0
            rows, cols = np.nonzero(truth)
            u0, v0, u1, v1 = m['box']
            assert abs(u0 - cols.min()) < 15 and abs(u1 - cols.max()) < 15
            assert abs(v0 - rows.min()) < 15 and abs(v1 - rows.max()) < 15


def test_keypoints_and_markers_in_the_cloud_frame(clicked_run, data):
    sent, keypoints, balls = (clicked_run[k] for k in ('sent', 'keypoints', 'markers'))
    assert [m['stamps_ns'] for m in keypoints] == [[s] for s in sent]
    assert [m['stamps_ns'] for m in balls] == [[s] for s in sent]
    for m in keypoints:
        assert m['ns'] == list(KEYPOINT_NAMES) and m['types'] == [2]   # SPHERE
        assert m['frame_ids'] == [data['frame_id']]
    for m in balls:
        assert m['count'] == data['body'].n_metaballs
        assert m['frame_ids'] == [data['frame_id']] and m['types'] == [2]
        assert set(m['ns']) == set(data['body'].part_names)
        scales = np.array(m['scales'])
        assert np.all(scales > 0) and np.ptp(scales, axis=1).max() > 0.01   # ellipsoids
        np.testing.assert_allclose(np.linalg.norm(m['orientations'], axis=1), 1.0, atol=1e-6)
    # The person is where the clicks and the stereo points put them. Loose on purpose: the
    # tracker's accuracy is the core's tests' business; this catches a wrong frame, unit
    # or keypoint order (the person stands 2.7 m away), not a few centimetres of drift.
    for m, index in zip(keypoints, range(1, N_FRAMES), strict=True):
        truth = data['frames'][index]['keypoints']
        got = np.array(m['positions'])
        assert np.linalg.norm(got[0] - truth[0]) < 0.5, (got[0], truth[0])   # pelvis
        assert np.median(np.linalg.norm(got - truth, axis=1)) < 0.5


def test_robot_description_reaches_a_late_subscriber(clicked_run, data):
    description = clicked_run['description']
    root = ET.fromstring(description[-1]['data'])
    joints = {j.get('name') for j in root.iter('joint')}
    assert set(data['body'].dof_names) <= joints
    links = {link.get('name') for link in root.iter('link')}
    assert data['frame_id'] in links          # the body hangs from the cloud's frame


def test_diagnostics_report_the_fit(clicked_run):
    served = [s for s in clicked_run['statuses'] if 'state' in s['values']]
    assert served, clicked_run['statuses'][-3:]
    values = served[-1]['values']
    for key in ('state', 'cost', 'iterations', 'inlier_ratio', 'outside_px', 'latency_ms',
                'fit_ms', 'dropped_worker', 'dropped_sync', 'frames_published'):
        assert key in values, values
    assert values['state'] in ('tracking', 'initialized', 'reinitialized', 'lost')
    assert int(values['frames_published']) >= len(clicked_run['sent']) - 1
    latencies = [float(s['values']['latency_ms']) for s in served]
    print(f'tracker_node latency per frame (ms): {sorted(set(latencies))}')


# -- /clicked_point initialisation; a clicks file naming an unknown keypoint ----------------
def test_clicked_point_initialises_and_a_bad_clicks_file_is_reported(data):
    def unknown_name(doc):
        doc['left']['nose'] = [160.0, 60.0]
    clicks = data['clicks_file']('unknown.yaml', 1, unknown_name)
    rig = Rig(data, ['-p', f'init.clicks_file:={clicks}', '-p', 'log.throttle_s:=0.1'],
              'clicked_point', '/clicking')
    try:
        out = rig.proc
        assert out.wait_output('unknown keypoint names in left: nose; initialising '
                               'automatically instead'), out.output()
        assert out.wait_output('/clicked_point: click the pelvis next (1 of 7'), out.output()
        index = 2
        truth = data['frames'][index]['keypoints']
        for k, name in enumerate(REQUIRED_CLICKS):
            x, y, z = (float(c) for c in truth[KEYPOINT_NAMES.index(name)])
            msg = PointStamped()
            msg.header.frame_id = data['frame_id']
            msg.point.x, msg.point.y, msg.point.z = x, y, z
            rig.pubs['clicked'].publish(msg)
            if k + 1 < len(REQUIRED_CLICKS):
                assert out.wait_output(f'click the {REQUIRED_CLICKS[k + 1]} next ({k + 2} of'
                                       ), out.output()
        assert out.wait_output('all 7 keypoints clicked'), out.output()
        stamp = rig.send(index)
        assert rig.served(stamp), out.output()[-4000:]
        assert 'track started from the /clicked_point' in out.output()
        def keypoints():
            return [m for m in rig.echo.messages('/clicking/keypoints')
                    if m['stamps_ns'] == [stamp]]
        assert wait_until(keypoints, 10)
        kp = keypoints()[0]
        assert np.linalg.norm(np.array(kp['positions'][0]) - truth[0]) < 0.5   # see above
        # the clicks file failed before the echo subscribed: its count stays in the status
        assert wait_until(lambda: any(s['values'].get('problems.clicks') == '1'
                                      for s in rig.statuses()), 5), rig.statuses()[-1:]
    finally:
        rig.close()


def test_clicks_are_not_applied_long_after_the_clicked_pair(data):
    clicks = data['clicks_file']('late.yaml', 1)
    rig = Rig(data, ['-p', f'init.clicks_file:={clicks}', '-p', 'init.clicks_max_delay_s:=0.1'],
              'late_clicks', '/late')
    try:
        stamp = rig.send(3)                 # the clicked pair (frame 1) never came
        assert rig.proc.wait_output('was not received; the first frame after it is 0.13 s '
                                    'later', 30), rig.proc.output()
        assert rig.served(stamp), rig.proc.output()[-4000:]
        assert 'initialised from' not in rig.proc.output()      # automatic instead
    finally:
        rig.close()


# -- bad inputs: the node reports, keeps running and serves the next good frame ------------
class Clock:
    """Strictly increasing stamps after the rendered frames (15 Hz)."""

    def __init__(self, start: int):
        self.stamp = start

    def next(self) -> int:
        self.stamp += 66_666_667
        return self.stamp


@pytest.fixture(scope='module')
def bad_run(data):
    def outside(doc):
        doc['left']['l_wrist'] = [400.0, 143.0]          # the image is 320 x 240
    clicks = data['clicks_file']('outside.yaml', 1, outside)
    # Fewer LM iterations per fit: (re-)initialisations, frequent here, cost less.
    rig = Rig(data, ['-p', f'init.clicks_file:={clicks}', '-p', 'log.throttle_s:=0.1',
                     '-p', 'silhouettes.timeout_s:=1.0', '-p', 'tracker.max_iterations:=4'],
              'bad_inputs', '/bad')
    try:
        yield {'rig': rig, 'clock': Clock(data['frames'][-1]['stamp'])}
    finally:
        rig.close()


GOOD = 1          # the rendered frame fed as "the next good frame", with new stamps


def serve_good_frame(bad_run):
    rig = bad_run['rig']
    stamp = rig.send(GOOD, bad_run['clock'].next())
    assert rig.served(stamp), rig.proc.output()[-4000:]
    assert rig.proc.process.poll() is None


def test_clicks_outside_the_image_fall_back_to_automatic_init(bad_run):
    rig = bad_run['rig']
    stamp = rig.send(GOOD)
    text = 'lies outside the 320x240 image; initialising automatically instead'
    assert rig.proc.wait_output(text, 30), rig.proc.output()
    assert rig.diagnosed('lies outside the 320x240 image')
    assert rig.served(stamp), rig.proc.output()[-4000:]
    assert wait_until(lambda: any('state' in s['values'] for s in rig.statuses()), 10)
    first = next(s for s in rig.statuses() if 'state' in s['values'])
    assert first['values']['state'] == 'initialized', first
    # (the status shows the clicks problem for a while, then the tracker's message)
    assert wait_until(lambda: any('initialised automatically' in s['message']
                                  for s in rig.statuses()), 10), rig.statuses()[-2:]


BAD_CASES = {
    'empty cloud': 'cloud is empty; frame skipped, track kept',
    'all-NaN cloud': 'cloud has no valid point (500 NaN); frame skipped, track kept',
    'cloud in another frame': "its frame 'map' is not the left camera_info frame "
                              "'stereo_left_optical_frame'",
    'silhouette size differs': 'right silhouette ignored',
    'missing silhouettes': 'tracking with points only',
    'diverging fit': 'lost',
}


@pytest.mark.parametrize('case', list(BAD_CASES))
def test_bad_input_is_reported_and_the_next_good_frame_served(bad_run, data, case):
    rig, clock = bad_run['rig'], bad_run['clock']
    stamp = clock.next()
    served_itself = False
    if case == 'empty cloud':
        rig.send(GOOD, stamp, cloud=np.zeros((0, 3), np.float32))
    elif case == 'all-NaN cloud':
        rig.send(GOOD, stamp, cloud=np.full((500, 3), np.nan, np.float32))
    elif case == 'cloud in another frame':
        rig.send(GOOD, stamp, frame_id='map')
    elif case == 'silhouette size differs':
        rig.send(GOOD, stamp, right=data['frames'][GOOD]['right_mask'][::2, ::2])
        served_itself = True        # tracked with the left silhouette only
    elif case == 'missing silhouettes':
        # after the timeout (or at once when no silhouette came for that long, as here
        # when the previous frames took long): tracked with its points only
        rig.send(GOOD, stamp, left=None, right=None)
        served_itself = True
    elif case == 'diverging fit':
        # every point 1.5 times farther along its ray: the silhouettes still fit the last
        # pose, the points lie 1.3 m behind it; no pose explains both
        rig.send(GOOD, stamp, cloud=data['frames'][GOOD]['points'] * 1.5)
        served_itself = True        # published with its lost/re-initialised state
    text = BAD_CASES[case]
    if case == 'diverging fit':
        text = f'frame at {stamp / 1e9:.6f} s '
    assert rig.proc.wait_output(text, FRAME_TIMEOUT_S), rig.proc.output()[-4000:]
    assert rig.diagnosed(text), rig.statuses()[-3:]
    if case == 'silhouette size differs':
        assert 'size 160x120 differs from camera_info size 320x240' in rig.proc.output()
    if served_itself:
        assert rig.served(stamp), rig.proc.output()[-4000:]
    else:
        time.sleep(0.5)
        assert not any(m['stamp_ns'] == stamp for m in rig.joint_states())
    if case == 'diverging fit':
        line = next(x for x in rig.proc.output().splitlines() if text in x)
        assert 'track lost' in line, line
        state = next(s['values']['state'] for s in reversed(rig.statuses())
                     if 'state' in s['values'])
        assert state in ('lost', 'reinitialized')
    serve_good_frame(bad_run)


def test_time_jumping_back_restarts_the_track(bad_run, data):
    """A bag played again: its stamps restart; the node must not drop them for ever."""
    rig = bad_run['rig']
    stamp = rig.send(GOOD, data['frames'][GOOD]['stamp'] - 5_000_000_000)
    assert rig.proc.wait_output('time jumped back from'), rig.proc.output()[-3000:]
    assert rig.diagnosed('synchronizer and track reset')
    assert rig.served(stamp), rig.proc.output()[-4000:]
    assert wait_until(lambda: any(s['values'].get('state') == 'initialized'
                                  for s in rig.statuses()[-5:]), 10)
    bad_run['clock'].stamp = stamp               # carry on from the new time line
    serve_good_frame(bad_run)


def test_silhouettes_far_ahead_of_their_cloud_are_no_time_jump(bad_run, data):
    """On a loaded machine the silhouettes run seconds ahead of the slower stereo cloud.

    Silhouettes of four frames up to 1.5 s later (more than ``sync.time_jump_s``) come
    before the first frame's cloud: each input's stamps still go forward, so no reset;
    the cloud is matched with its own silhouettes and served.
    """
    rig, clock = bad_run['rig'], bad_run['clock']
    jumps = rig.proc.output().count('time jumped back from')
    first = clock.next()
    f = data['frames'][GOOD]
    for k in range(4):
        for side in ('left', 'right'):
            rig.pubs[f'{side}/silhouette'].publish(conv.numpy_to_image(
                np.where(f[f'{side}_mask'], 255, 0).astype(np.uint8), 'mono8',
                stamp=first + k * 500_000_000, frame_id=data[f'{side}_cal'].frame_id))
    clock.stamp = first + 3 * 500_000_000
    time.sleep(0.3)
    rig.send(GOOD, first, left=None, right=None)
    assert rig.served(first), rig.proc.output()[-4000:]
    assert rig.proc.output().count('time jumped back from') == jumps, rig.proc.output()[-3000:]
    assert f'cloud at {first / 1e9:.6f} s: its silhouettes did not come' not in \
        rig.proc.output()
    serve_good_frame(bad_run)


def set_parameter(rig, name, value):
    """Set one parameter of the running node through its service; (successful, reason)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    client = rig.test.node.create_client(SetParameters, f'{rig.ns}/tracker_node/set_parameters')
    assert client.wait_for_service(timeout_sec=20)
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    future = client.call_async(request)
    assert wait_until(future.done, 20)
    result = future.result().results[0]
    return result.successful, result.reason


def test_parameters_are_validated_at_run_time(bad_run):
    rig = bad_run['rig']
    ok, reason = set_parameter(rig, 'tracker.max_iterations', 0)
    assert not ok and 'tracker.max_iterations' in reason and 'Min: 1' in reason
    ok, reason = set_parameter(rig, 'tracker.point_loss', 'l7')
    assert not ok and 'not one of' in reason          # and not applied (frames still work)
    assert set_parameter(rig, 'tracker.max_iterations', 3) == (True, '')
    serve_good_frame(bad_run)


def test_frames_faster_than_the_tracker_are_dropped_not_queued(bad_run):
    """A burst: the worker skips what it cannot process; the newest frame is served."""
    rig, clock = bad_run['rig'], bad_run['clock']
    before = len(rig.joint_states())
    sent = [rig.send(GOOD, clock.next()) for _ in range(4)]
    assert rig.served(sent[-1]), rig.proc.output()[-4000:]
    got = [m['stamp_ns'] for m in rig.joint_states()[before:]]
    assert got == sorted(got) and set(got) <= set(sent) and got[-1] == sent[-1]
    assert len(got) < len(sent), got          # some were dropped, none queued up
    assert wait_until(lambda: any(int(s['values'].get('dropped_worker', '0')) > 0
                                  for s in rig.statuses()), 10)
