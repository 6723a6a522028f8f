"""tracker_node: point clouds + silhouettes → body pose per frame (incremental LM tracking).

Topics (relative; ``--ros-args -r __ns:=/stereo`` places them beside stereo_node's):

- subscribes ``points2`` (sensor_msgs/PointCloud2 in the left rectified optical frame, as
  stereo_node publishes it, organized or not), ``left/silhouette`` and
  ``right/silhouette`` (mono8, nonzero = person, raw image pixels), ``left/camera_info``,
  ``right/camera_info`` (the latest of each is used) and ``/clicked_point``
  (geometry_msgs/PointStamped, RViz's Publish Point tool);
- publishes, for every processed frame with a pose, ``joint_states``
  (sensor_msgs/JointState, the cloud's stamp, names = the body's DoF = the URDF's joint
  names), ``markers`` (visualization_msgs/MarkerArray: one ellipsoid per metaball, ``ns``
  = its body part) and ``keypoints`` (MarkerArray: one SPHERE per keypoint, ``ns`` = its
  name), both in the cloud's frame; ``robot_description`` (std_msgs/String,
  transient-local: the URDF of the current fitted body hanging from the cloud's frame,
  republished when the shape changes); ``left/model_mask`` and ``right/model_mask``
  (mono8, 255 = the body's projection at this frame's fit into each RAW image, stamp =
  the cloud's, frame = the camera_info's; for every frame with a pose, before the other
  outputs; silhouette_node's ``guided`` method uses them for the next images);
  ``/diagnostics`` (tracking state, cost, iterations, inlier ratio, outside px, latency,
  dropped frames).

Synchronization: ``points2`` is matched with both silhouettes (approximate, tolerance
``sync.tolerance_ms``; latest wins). With ``silhouettes.enabled:=false`` only ``points2``
is used. When a cloud's silhouettes have not come after ``silhouettes.timeout_s``, the
cloud is tracked with its points only and a warning is logged; the following clouds do not
wait for theirs until a silhouette arrives again, then they are used. (Silhouettes may
follow their cloud: the default ``guided`` method waits for the disparity.) Before the very first
silhouette, clouds wait up to ``silhouettes.startup_timeout_s`` (silhouette_node learns
the background first). All work runs in one
drop-stale worker thread, so callbacks return at once and slow frames are skipped, never
queued.

Initialisation (first that applies): ``init.clicks_file`` (clicks.yaml, DESIGN.md §5: the
track starts at the first synchronized frame with stamp >= ``stamp_ns``; earlier frames
are skipped); ``/clicked_point``: 3-D points clicked in the order ``init.click_order``
(the node logs which keypoint to click next; a complete set (re-)initialises the track at
the next frame); otherwise automatically on the first frame with a person. Bad clicks
(unknown names, outside the image, no depth) are reported and automatic initialisation
takes over.
"""

from __future__ import annotations

from bodyfit_ros.threads import use_one_blas_thread

use_one_blas_thread()   # before numpy is imported (see bodyfit_ros.threads)

import dataclasses  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections import deque  # noqa: E402

import numpy as np  # noqa: E402

from bodyfit_ros.driver.config import FloorConfig, InitConfig  # noqa: E402
from bodyfit_ros.driver.tracking_config import TrackingConfig  # noqa: E402
from bodyfit_ros.errors import BodyfitError, CalibrationError, ImageError, InputError  # noqa: E402
from bodyfit_ros.fit.frame import FrameConfig  # noqa: E402
from bodyfit_ros.fit.initialize import ClickCollector, check_click_order  # noqa: E402
from bodyfit_ros.fit.tracker import TrackerConfig  # noqa: E402
from bodyfit_ros.keypoints import KEYPOINT_NAMES  # noqa: E402
from bodyfit_ros.ros.params import Param  # noqa: E402
from bodyfit_ros.ros.qos import QOS_PARAMS  # noqa: E402
from bodyfit_ros.ros.sync import WORKER_PARAMS  # noqa: E402
from bodyfit_ros.settings import config_from, params_of  # noqa: E402

NODE_NAME = 'tracker_node'

# -- parameters -----------------------------------------------------------------------------
PARAMS = (
    Param('sync.tolerance_ms', 5.0,
          'Largest stamp difference between points2 and the silhouettes, milliseconds; '
          '0 = exact stamps.', min=0.0, max=1000.0),
    Param('sync.queue_size', 15,
          'Messages buffered per input while waiting for partners (silhouettes wait for '
          'the slower stereo cloud: cover its latency at the camera rate).',
          min=1, max=100, read_only=True),
    Param('sync.time_jump_s', 1.0,
          'An input older than the newest by more than this means time jumped back (a bag '
          'looped): synchronizer and track restart (0 = never), seconds.',
          min=0.0, max=1e6),
    Param('silhouettes.enabled', True,
          'Synchronize points2 with left/right silhouettes (false: points only).',
          read_only=True),
    Param('silhouettes.timeout_s', 1.0,
          'A cloud whose silhouettes have not come after this long is tracked with its '
          'points only (0 = wait for them forever), seconds.', min=0.0, max=3600.0),
    Param('silhouettes.startup_timeout_s', 10.0,
          'Before the first silhouette arrives, clouds wait this long (from the first '
          'cloud) before being tracked with points only, seconds.', min=0.0, max=3600.0),
    Param('publish.model_masks', True,
          'Publish left/model_mask and right/model_mask (the body\'s projection at each '
          'fit, for silhouette_node\'s guided method).', read_only=True),
    Param('publish.lost_frames', True,
          'Also publish joint_states/markers for frames whose state is lost.'),
    Param('markers.alpha', 0.6, 'Opacity of the metaball ellipsoids.', min=0.0, max=1.0),
    Param('keypoints.diameter_m', 0.05, 'Diameter of the keypoint spheres, metres.',
          min=0.001, max=1.0),
    Param('description.shape_tolerance', 0.002,
          'robot_description is republished when a shape coefficient changes by more.',
          min=0.0, max=10.0),
    Param('diagnostics.period_s', 1.0, 'Period of the /diagnostics status, seconds.',
          min=0.0, max=60.0, read_only=True),
    Param('log.throttle_s', 5.0, 'Repeated problems are logged once per this period, s.',
          min=0.0, max=3600.0, read_only=True),
) + (params_of(TrackerConfig, 'tracker') + params_of(FrameConfig, 'frame')
     + params_of(FloorConfig, 'floor') + params_of(InitConfig, 'init') + QOS_PARAMS
     + WORKER_PARAMS)
SPECS = {p.name: p for p in PARAMS}


def tracking_config_from(values: dict) -> TrackingConfig:
    """The tracking stage's settings from the node's parameter values."""
    init = config_from(InitConfig, values, 'init')
    return TrackingConfig(
        frame=config_from(FrameConfig, values, 'frame'),
        tracker=config_from(TrackerConfig, values, 'tracker'),
        floor=config_from(FloorConfig, values, 'floor'),
        init=dataclasses.replace(init, click_order=check_click_order(init.click_order)))


def make_node():
    """Create the node (imports rclpy lazily so ``--help`` never needs it)."""
    from geometry_msgs.msg import PointStamped
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.node import Node
    from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray

    from bodyfit_ros.driver import Severity, TrackingDriver
    from bodyfit_ros.driver.stages import model_masks
    from bodyfit_ros.fit.initialize import load_clicks
    from bodyfit_ros.fit.tracker import TrackState
    from bodyfit_ros.model import default_body, to_urdf
    from bodyfit_ros.ros import conversions as conv
    from bodyfit_ros.ros import markers
    from bodyfit_ros.ros.calibration import StereoCalibration
    from bodyfit_ros.ros.diagnostics import ERROR, WARN, Diagnostics
    from bodyfit_ros.ros.pace import Pace
    from bodyfit_ros.ros.params import declare_parameters
    from bodyfit_ros.ros.qos import (
        create_publisher,
        create_subscription,
        make_qos,
        qos_from_parameters,
    )
    from bodyfit_ros.ros.sync import LatestWorker, Synchronizer, TimeJump, describe_jump

    state_level = {TrackState.LOST: WARN, TrackState.REINITIALIZED: WARN}
    severity_level = {Severity.WARN: WARN, Severity.ERROR: ERROR}

    class TrackerNode(Node):
        """Body pose per frame from points2 and silhouettes."""

        def __init__(self):
            super().__init__(NODE_NAME)
            self.values = declare_parameters(self, PARAMS)
            v = self.values
            self.body = default_body()
            self.click_collector = ClickCollector(v['init.click_order'])
            self.diagnostics = Diagnostics(self, period_s=v['diagnostics.period_s'],
                                           log_period_s=v['log.throttle_s'])
            self.calibration = StereoCalibration(
                lambda side: self.resolve_topic_name(f'{side}/camera_info'))
            self.time_jump = TimeJump(v['sync.time_jump_s'])
            self._lock = threading.Lock()
            self._pending_config = None           # TrackingConfig to apply
            self._click_targets = None            # (targets, frame_id) from /clicked_point
            self._pending_cloud = None            # (msg, monotonic arrival) awaiting sils
            self._last_sil_time = None
            self._sil_missed = False              # a cloud's silhouettes timed out since
            self._first_cloud_time = None
            self._last_stamp = None               # newest frame stamp processed
            self._reset_pending = False
            self._published_shape = None
            self._published_frame = None
            self.frames = 0
            self.stale = 0
            self.points_only = 0
            self.latencies_ms = deque(maxlen=100)
            self.pace = Pace(self.diagnostics.log, 'clouds')
            self.clicks = self._load_clicks(v['init.clicks_file'])
            self.driver = TrackingDriver(self.body, tracking_config_from(v), self.clicks)

            sub_qos = qos_from_parameters(v, 'subscriber')
            pub_qos = qos_from_parameters(v, 'publisher')
            self.pub_joints = create_publisher(self, JointState, 'joint_states', pub_qos)
            self.pub_markers = create_publisher(self, MarkerArray, 'markers', pub_qos)
            self.pub_keypoints = create_publisher(self, MarkerArray, 'keypoints', pub_qos)
            self.pub_model_masks = {}
            if v['publish.model_masks']:
                self.pub_model_masks = {s: create_publisher(self, Image, f'{s}/model_mask',
                                                            pub_qos) for s in ('left', 'right')}
            self.pub_description = create_publisher(
                self, String, 'robot_description', make_qos('reliable', 1, 'transient_local'))
            self.worker = LatestWorker(self._process, on_error=self._on_worker_error,
                                       name='tracker-worker', depth=v['worker.queue_depth'])
            self.use_silhouettes = v['silhouettes.enabled']
            self.subs = [
                create_subscription(self, CameraInfo, f'{s}/camera_info',
                                    lambda m, s=s: self._on_info(s, m), sub_qos)
                for s in ('left', 'right')]
            self.subs.append(create_subscription(self, PointStamped, '/clicked_point',
                                                 self._on_clicked_point, sub_qos))
            if self.use_silhouettes:
                self.sync = Synchronizer(
                    3, self._on_set, tolerance_ns=int(round(v['sync.tolerance_ms'] * 1e6)),
                    queue_size=v['sync.queue_size'], on_drop=self._on_sync_drop)
                self._feed_cloud = self.sync.input(0, conv.stamp_to_ns)
                for i, s in ((1, 'left'), (2, 'right')):
                    self.subs.append(create_subscription(
                        self, Image, f'{s}/silhouette',
                        self._silhouette_callback(s, self.sync.input(i, conv.stamp_to_ns)),
                        sub_qos))
                timeout = v['silhouettes.timeout_s']
                period = min(0.1, max(timeout / 4, 0.01)) if timeout > 0 else 0.1
                self._timer = self.create_timer(period, self._check_silhouette_timeout)
            else:
                self.sync = None
            self.subs.append(create_subscription(self, PointCloud2, 'points2',
                                                 self._on_cloud, sub_qos))
            self.add_on_set_parameters_callback(self._on_params)
            self.get_logger().info(
                f'tracker_node: {self.resolve_topic_name("points2")}'
                + (f' + {self.resolve_topic_name("left/silhouette")}, '
                   f'{self.resolve_topic_name("right/silhouette")} (sync tolerance '
                   f'{v["sync.tolerance_ms"]} ms, points only after '
                   f'{v["silhouettes.timeout_s"]} s without them)'
                   if self.use_silhouettes else ' (points only)')
                + f' → {self.resolve_topic_name("joint_states")}; body with '
                f'{self.body.n_dof} DoF, {self.body.n_metaballs} metaballs')
            if self.clicks is not None:
                self.get_logger().info(
                    f'initialisation: from {v["init.clicks_file"]} at the first frame with '
                    f'stamp >= {self.clicks.stamp_ns} ns ({self.clicks.stamp_ns / 1e9:.6f} s)')
            else:
                self.get_logger().info('initialisation: automatic, or ' +
                                       self.click_collector.prompt())

        # -- parameters -----------------------------------------------------------------
        def _on_params(self, params):
            # rclpy runs the newest on-set callback first: check the specs here as well, so
            # nothing is applied that the validator of declare_parameters then rejects.
            for p in params:
                spec = SPECS.get(p.name)
                reason = spec.check(p.value) if spec is not None else None
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
            merged = dict(self.values)
            merged.update({p.name: p.value for p in params})
            try:
                config = tracking_config_from(merged)
            except BodyfitError as err:
                return SetParametersResult(successful=False, reason=str(err))
            self.values = merged
            with self._lock:
                self._pending_config = config
            if self.sync is not None:
                self.sync.tolerance_ns = int(round(merged['sync.tolerance_ms'] * 1e6))
            return SetParametersResult(successful=True)

        # -- initialisation inputs --------------------------------------------------------
        def _load_clicks(self, path: str):
            if not path:
                return None
            try:
                clicks = load_clicks(path)
                clicks.validate(math.inf, math.inf)   # names now; pixels with the camera
            except BodyfitError as err:
                self.diagnostics.problem('clicks', f'{err}; initialising automatically '
                                         'instead', ERROR)
                return None
            return clicks

        def _on_clicked_point(self, msg) -> None:
            p = msg.point
            try:
                targets = self.click_collector.add((p.x, p.y, p.z), msg.header.frame_id)
            except InputError as err:
                self.diagnostics.problem('clicks', f'{err}; click ignored', WARN)
                return
            if targets is None:
                self.get_logger().info(self.click_collector.prompt())
                return
            with self._lock:
                self._click_targets = (targets, self.click_collector.frame_id)
            self.get_logger().info(
                f'/clicked_point: all {len(targets)} keypoints clicked; initialising at the '
                f'next frame (click again to restart: {self.click_collector.prompt()})')

        # -- inputs -----------------------------------------------------------------------
        def _on_info(self, side: str, msg) -> None:
            update = self.calibration.update(side, msg)
            if update.rejected is not None:
                self.diagnostics.problem('calibration', f'{side}/camera_info rejected: '
                                         f'{update.rejected}', ERROR)
            if update.changed is not None:
                self.diagnostics.problem(f'camera_info.{side}', update.changed, WARN)

        def _silhouette_callback(self, side: str, feed):
            def on_silhouette(msg):
                self._check_time_jump(conv.stamp_to_ns(msg), side)
                with self._lock:
                    self._last_sil_time = time.monotonic()
                    self._sil_missed = False
                feed(msg)
            return on_silhouette

        def _on_cloud(self, msg) -> None:
            now = time.monotonic()
            self._check_time_jump(conv.stamp_to_ns(msg), 'points2')
            if self.sync is None:
                self.worker.submit((msg, None, None, now))
                return
            with self._lock:
                if self._first_cloud_time is None:
                    self._first_cloud_time = now
                # Starved: no silhouette for a timeout; then do not wait for each cloud.
                starved, silent_s = self._starved(now)
                self._pending_cloud = None if starved else (msg, now)
            if starved:
                self._points_only(msg, now, f'no silhouette for {silent_s:.1f} s')
            else:
                self._feed_cloud(msg)

        def _check_time_jump(self, stamp: int, source: str) -> None:
            """An input much older than its own newest: time jumped back (a bag looped).

            Everything keyed on stamps starts over: the synchronizer, the track (at the
            next frame, in the worker) and the stale-frame guard. Each input (``source``:
            the cloud, each silhouette) is compared with its own newest stamp only: the
            silhouettes routinely run ahead of the slower stereo cloud, by more than
            ``sync.time_jump_s`` on a loaded machine, and that lead is no jump. After a
            jump the other inputs' history is forgotten (they follow on the new time line).
            """
            self.time_jump.threshold_s = self.values['sync.time_jump_s']
            newest = self.time_jump.check(stamp, source)
            if newest is None:
                return
            with self._lock:
                self._reset_pending = True
                self._pending_cloud = None
            if self.sync is not None:
                self.sync.reset()
            self.diagnostics.problem('time', describe_jump(newest, stamp,
                                                           'synchronizer and track'), WARN)

        def _starved(self, now: float) -> tuple[bool, float]:
            """Whether silhouettes are missing for good (call with the lock held).

            After the last silhouette: once a cloud's silhouettes did not come within
            ``silhouettes.timeout_s`` (and none came since), so a slow input rate alone
            (frames seconds apart) does not count, and silhouettes that follow their cloud
            (the ``guided`` method waits for the disparity) are waited for; before the
            first one, ``silhouettes.startup_timeout_s`` after the first cloud
            (silhouette_node publishes nothing while it learns the background, and
            tracking those frames on points only would start the track on the room).
            """
            v = self.values
            if v['silhouettes.timeout_s'] <= 0:
                return False, 0.0
            if self._last_sil_time is None:
                silent = now - (self._first_cloud_time if self._first_cloud_time is not None
                                else now)
                return silent > v['silhouettes.startup_timeout_s'], silent
            silent = now - self._last_sil_time
            return self._sil_missed and silent > v['silhouettes.timeout_s'], silent

        def _on_set(self, messages) -> None:
            cloud = messages[0]
            with self._lock:
                pending = self._pending_cloud
                if pending is not None and \
                        conv.stamp_to_ns(pending[0]) <= conv.stamp_to_ns(cloud):
                    self._pending_cloud = None
            self.worker.submit((cloud, messages[1], messages[2], time.monotonic()))

        def _check_silhouette_timeout(self) -> None:
            timeout = self.values['silhouettes.timeout_s']
            if timeout <= 0:
                return
            now = time.monotonic()
            with self._lock:
                pending = self._pending_cloud
                waiting_first = self._last_sil_time is None and not self._starved(now)[0]
                due = pending is not None and now - pending[1] >= timeout \
                    and not waiting_first
                if due:
                    self._pending_cloud = None
                    self._sil_missed = True
            if pending is not None and waiting_first and now - pending[1] >= timeout:
                self.diagnostics.log.warning(
                    'first_silhouettes', 'waiting for the first silhouettes on '
                    f'{self.resolve_topic_name("left/silhouette")} and '
                    f'{self.resolve_topic_name("right/silhouette")}; points only after '
                    f'{self.values["silhouettes.startup_timeout_s"]:g} s without any')
            if due:
                self._points_only(pending[0], pending[1],
                                  f'its silhouettes did not come within {timeout:g} s')

        def _points_only(self, msg, arrival: float, why: str) -> None:
            stamp = conv.stamp_to_ns(msg)
            self.points_only += 1
            self.diagnostics.problem(
                'silhouettes', f'cloud at {stamp / 1e9:.6f} s: {why} '
                f'({self.resolve_topic_name("left/silhouette")}, '
                f'{self.resolve_topic_name("right/silhouette")}); tracking with points only',
                WARN)
            self.worker.submit((msg, None, None, arrival))

        def _on_sync_drop(self, event) -> None:
            if event.reason == 'stale' and event.input_index == 0:
                return  # a cloud tracked points-only meanwhile: not a problem
            self.diagnostics.problem('sync', event.describe(
                ['points2', 'left/silhouette', 'right/silhouette']), WARN)

        def _on_worker_error(self, err: BaseException) -> None:
            self.diagnostics.problem('internal', f'frame failed: {type(err).__name__}: {err}',
                                     ERROR)

        # -- work (worker thread) ---------------------------------------------------------
        def _mask(self, side: str, msg, stamp_s: float):
            """A silhouette message as an array, or None (reported) when unusable."""
            if msg is None:
                return None
            try:
                return conv.mask_to_numpy(msg, 'silhouette')
            except ImageError as err:
                self.diagnostics.problem('silhouette', f'{side} silhouette at {stamp_s:.6f} s'
                                         f' ignored: {err}', ERROR)
                return None

        def _apply_pending(self) -> None:
            """Settings changed and points clicked since the last frame (worker thread)."""
            with self._lock:
                config, self._pending_config = self._pending_config, None
                clicked, self._click_targets = self._click_targets, None
            if config is not None:
                self.driver.reconfigure(config)
            if clicked is not None:
                self.driver.use_clicked_points(*clicked)

        def _process(self, item) -> None:
            cloud_msg, left_msg, right_msg, arrival = item
            stamp = conv.stamp_to_ns(cloud_msg)
            stamp_s = stamp / 1e9
            with self._lock:
                reset, self._reset_pending = self._reset_pending, False
            if reset:
                self.driver.reset()
                self._last_stamp = None
            if self._last_stamp is not None and stamp <= self._last_stamp:
                self.stale += 1
                return
            self._apply_pending()
            try:
                stereo = self.calibration.stereo('cloud')
            except CalibrationError as err:
                self.diagnostics.problem('calibration', f'cloud at {stamp_s:.6f} s skipped: '
                                         f'{err}', ERROR)
                return
            frame_id = cloud_msg.header.frame_id
            expected = stereo.left.calibration.frame_id
            if expected and frame_id != expected:     # (an info without a frame: no check)
                self.diagnostics.problem(
                    'frame', f'cloud at {stamp_s:.6f} s skipped: its frame {frame_id!r} is not '
                    f'the left camera_info frame {expected!r} (no tf here; publish points2 in '
                    'the left optical frame)', ERROR)
                return
            try:
                points, _ = conv.pointcloud2_to_numpy(cloud_msg,
                                                      organized=cloud_msg.height > 1)
            except InputError as err:
                self.diagnostics.problem('cloud', f'cloud at {stamp_s:.6f} s skipped: {err}',
                                         ERROR)
                return
            result = self.driver.track(stereo, points, self._mask('left', left_msg, stamp_s),
                                       self._mask('right', right_msg, stamp_s), stamp,
                                       frame_id)
            for problem in result.problems:
                self.diagnostics.problem(problem.key, f'frame at {stamp_s:.6f} s: '
                                         f'{problem.message}',
                                         severity_level.get(problem.severity, WARN))
            if result.state == TrackState.SKIPPED:
                return
            self._last_stamp = stamp
            if result.state == TrackState.WAITING:
                self.diagnostics.ok(f'{result.message} (frame at {stamp_s:.6f} s skipped)')
                return
            if result.started_from is not None:     # one line per (re)start of the track
                source = ('automatically' if result.started_from == 'automatic'
                          else f'from the {result.started_from}')
                self.get_logger().info(f'track started {source} at {stamp_s:.6f} s '
                                       f'({result.estimate.message})')
            self._publish_model_masks(result, stereo, cloud_msg.header.stamp)
            self._publish(result, cloud_msg)
            latency_ms = (time.monotonic() - arrival) * 1e3
            self.latencies_ms.append(latency_ms)
            self._report(result, latency_ms)

        def _publish_model_masks(self, result, stereo, stamp) -> None:
            """The body's projection at this fit into both raw images (mono8, 255 = body)."""
            if not self.pub_model_masks or not result.has_pose:
                return
            estimate = result.estimate
            masks = model_masks(self.body, estimate.pose, estimate.shape, stereo)
            for pub, mask, camera in zip(self.pub_model_masks.values(), masks,
                                         (stereo.left, stereo.right), strict=True):
                pub.publish(conv.numpy_to_image(np.where(mask, np.uint8(255), np.uint8(0)),
                                                'mono8', stamp=stamp,
                                                frame_id=camera.calibration.frame_id))

        def _publish(self, result, cloud_msg) -> None:
            estimate = result.estimate
            if not result.has_pose:
                return
            if estimate.state == TrackState.LOST and not self.values['publish.lost_frames']:
                return
            v = self.values
            stamp = cloud_msg.header.stamp
            frame_id = cloud_msg.header.frame_id
            self.pub_joints.publish(markers.joint_state_msg(self.body.dof_names,
                                                            estimate.pose, stamp, frame_id))
            e = self.body.metaball_ellipsoids(estimate.pose, estimate.shape)
            self.pub_markers.publish(markers.ellipsoid_markers(
                e.centres, e.rotations, e.radii, stamp, frame_id, part=e.part,
                part_names=self.body.part_names, alpha=v['markers.alpha']))
            if estimate.keypoints is not None:
                self.pub_keypoints.publish(markers.keypoint_markers(
                    estimate.keypoints, KEYPOINT_NAMES, stamp, frame_id,
                    diameter_m=v['keypoints.diameter_m']))
            shape = np.asarray(estimate.shape, dtype=float)
            changed = (self._published_shape is None or frame_id != self._published_frame
                       or np.max(np.abs(shape - self._published_shape))
                       > v['description.shape_tolerance'])
            if changed:
                self.pub_description.publish(String(data=to_urdf(self.body, shape,
                                                                 root_link=frame_id)))
                self._published_shape, self._published_frame = shape.copy(), frame_id
            self.frames += 1

        def _report(self, result, latency_ms) -> None:
            estimate, observations = result.estimate, result.observations
            state = result.state
            message = f'{state.value}: {result.message}'
            p50 = float(np.median(self.latencies_ms))
            self.pace.frame_done()
            sync_dropped = sum(self.sync.dropped.values()) if self.sync else 0
            dropped = self.worker.dropped + self.stale + sync_dropped
            self.pace.check_dropped(dropped, f'last fit {result.fit_s * 1e3:.0f} ms')
            values = dict(state=state.value, fit_ms=f'{result.fit_s * 1e3:.1f}',
                          latency_ms=f'{latency_ms:.1f}', latency_p50_ms=f'{p50:.1f}',
                          frames_published=self.frames, frames_points_only=self.points_only,
                          dropped_worker=self.worker.dropped, dropped_stale=self.stale,
                          dropped_sync=sync_dropped, **self.pace.values(dropped))
            if estimate is not None:
                values.update(
                    cost=f'{estimate.cost:.6g}', iterations=estimate.iterations,
                    inlier_ratio=f'{estimate.inlier_ratio:.3f}',
                    outside_px=f'{estimate.outside_px:.2f}',
                    stamp_age_ms=f'{(time.time_ns() - estimate.stamp_ns) / 1e6:.1f}')
            if observations is not None:
                values.update(points=len(observations.points),
                              rays=sum(len(r) for r in observations.rays),
                              silhouettes=len(observations.views))
            self.diagnostics.set_values(**values)
            # After the values, so the status published at once carries this frame's state.
            level = state_level.get(state)
            if level is not None:
                self.diagnostics.problem('track', f'frame at {result.stamp_ns / 1e9:.6f} s '
                                         f'{message}', level)
            else:
                self.diagnostics.ok(message)

        def close(self) -> None:
            self.worker.stop()

    return TrackerNode()


def main(argv=None) -> int:
    """Console entry point ``tracker_node``."""
    from bodyfit_ros.ros.node_main import run_node

    return run_node(NODE_NAME, __doc__.split('\n\n')[0], PARAMS, make_node, argv)


if __name__ == '__main__':
    sys.exit(main())
