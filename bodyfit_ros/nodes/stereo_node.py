"""stereo_node: synchronized left/right images + camera infos → disparity and points2.

Topics (relative; start with ``--ros-args -r __ns:=/stereo`` to match ``/stereo/...``):

- subscribes ``left/image_raw``, ``right/image_raw`` (or ``left/image_rect``,
  ``right/image_rect`` with ``use_rectified_input:=true``), ``left/camera_info``,
  ``right/camera_info`` (the latest info of each camera is used; infos need not share the
  images' stamps; a pair that comes before a camera's first info waits for it up to
  ``FIRST_INFO_WAIT_S``, 1 s, rather than being dropped);
- publishes ``disparity`` (stereo_msgs/DisparityImage, 32FC1, invalid = min_disparity - 1)
  and ``points2`` (sensor_msgs/PointCloud2, x y z float32 [+ rgb], NaN invalid), both with
  the left image's stamp and ``frame_id``. As in ``stereo_image_proc``, the points are in
  the left RECTIFIED optical frame (the raw frame rotated by the left ``R``) although
  they carry the left image's frame id;
- with ``region.enabled:=true`` subscribes ``left/model_mask`` (tracker_node's, mono8,
  the body's projection into the raw left image) and matches only around it
  (:meth:`bodyfit_ros.driver.stages.StereoStage.region_for`);
- publishes ``/diagnostics``.

Messages nobody subscribes to are not built. Slow frames are dropped, not queued
(synchronizer + drop-stale worker, latest wins).

Faults: a camera whose images stop for ``sync.camera_timeout_s`` while the other's keep
coming is reported (a WARN status naming the silent topic; the other camera's images are
dropped, never queued, and pairs are served again with the stopped camera's next image,
logged once). Time jumping back by more than ``sync.time_jump_s`` (a bag looped) resets
the synchronizer, logged in one line. A camera_info that changes mid-stream (a new
calibration) is used from the next pair: the rectification maps are rebuilt from it, and
one line says what changed.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np

from bodyfit_ros.driver.config import StereoRegionConfig, StereoStageConfig
from bodyfit_ros.errors import BodyfitError, CalibrationError, ImageError
from bodyfit_ros.ros.params import Param
from bodyfit_ros.ros.qos import QOS_PARAMS
from bodyfit_ros.ros.sync import WORKER_PARAMS
from bodyfit_ros.settings import config_from, params_of
from bodyfit_ros.vision.stereo import StereoConfig
from bodyfit_ros.vision.subpixel import SubpixelConfig

NODE_NAME = 'stereo_node'

#: The matcher's settings, by StereoConfig field.
_MATCHER = {p.name: p for p in params_of(StereoConfig, '')}
#: StereoConfig fields whose parameter has another name (stereo_image_proc's).
_RENAMED = {'block_size': 'correlation_window_size', 'p1': 'P1', 'p2': 'P2'}
#: StereoConfig fields the node sets through other parameters (stereo_algorithm,
#: sgbm_mode and full_dp, integers as in stereo_image_proc).
_ENCODED = ('algorithm', 'sgbm_mode')


def _matcher(field: str) -> Param:
    """The parameter of a StereoConfig field, under stereo_image_proc's name."""
    p = _MATCHER[field]
    return replace(p, name=_RENAMED[field]) if field in _RENAMED else p


#: Parameters (stereo ones named as stereo_image_proc's disparity_node; descriptions,
#: units and ranges of those that are StereoConfig fields come from its settings).
PARAMS = (
    Param('use_rectified_input', False,
          'Subscribe to already rectified left/image_rect and right/image_rect instead of '
          'image_raw (no undistortion/rectification here).', read_only=True),
    Param('sync.tolerance_ms', 5.0,
          'Largest stamp difference of a left/right pair, milliseconds; 0 = exact stamps.',
          min=0.0, max=1000.0),
    Param('sync.queue_size', 8, 'Images buffered per camera while waiting for a partner.',
          min=1, max=100, read_only=True),
    Param('sync.camera_timeout_s', 2.0,
          'A camera whose images stop this long while the other\'s keep coming is reported '
          '(diagnostics WARN; 0 = never), seconds.', min=0.0, max=3600.0, read_only=True),
    Param('sync.time_jump_s', 1.0,
          'An image older than the newest by more than this means time jumped back (a bag '
          'looped): the synchronizer restarts (0 = never), seconds.', min=0.0, max=1e6,
          read_only=True),
    Param('stereo_algorithm', 1, 'Matcher: 0 = block matching (BM), 1 = semi-global (SGBM).',
          choices=(0, 1)),
    _matcher('prefilter_size'),
    _matcher('prefilter_cap'),
    _matcher('block_size'),
    _matcher('min_disparity'),
    _matcher('disparity_range'),
    _matcher('texture_threshold'),
    _matcher('speckle_size'),
    _matcher('speckle_range'),
    _matcher('disp12_max_diff'),
    _matcher('uniqueness_ratio'),
    _matcher('p1'),
    _matcher('p2'),
    Param('full_dp', False, 'SGBM full 8-direction dynamic programming (mode HH).'),
    Param('sgbm_mode', 2, 'SGBM mode: 0 SGBM, 1 HH, 2 SGBM_3WAY (parallel), 3 HH4 '
          '(full_dp forces 1).', choices=(0, 1, 2, 3)),
    replace(next(p for p in params_of(StereoStageConfig, 'subpixel')
                 if p.name == 'subpixel.refine_subpixel'), name='subpixel.enabled'),
    *params_of(SubpixelConfig, 'subpixel'),
    *params_of(StereoRegionConfig, 'region'),
    Param('points.organized', False,
          'Publish points2 organized (height x width, NaN invalid) instead of valid points '
          'only (height 1).'),
    Param('points.color', True, 'Add the packed rgb field from the rectified left image.'),
    Param('points.min_depth_m', 0.0, 'Points nearer than this become invalid, metres.',
          min=0.0, max=1000.0),
    Param('points.max_depth_m', 0.0, 'Points farther than this become invalid, metres '
          '(0 = no limit).', min=0.0, max=1000.0),
    Param('diagnostics.period_s', 1.0, 'Period of the /diagnostics status, seconds.',
          min=0.0, max=60.0, read_only=True),
    Param('log.throttle_s', 5.0, 'Repeated problems are logged once per this period, s.',
          min=0.0, max=3600.0, read_only=True),
) + QOS_PARAMS + WORKER_PARAMS

_SGBM_MODES = ('sgbm', 'hh', 'sgbm_3way', 'hh4')
#: The parameters that configure the matcher (changing one rebuilds it).
STEREO_PARAM_NAMES = ('stereo_algorithm', 'prefilter_size', 'prefilter_cap',
                      'correlation_window_size', 'min_disparity', 'disparity_range',
                      'texture_threshold', 'speckle_size', 'speckle_range', 'disp12_max_diff',
                      'uniqueness_ratio', 'P1', 'P2', 'full_dp', 'sgbm_mode')


def stereo_config_from(values: dict) -> StereoConfig:
    """The core's StereoConfig from the node's parameter values.

    Raises
    ------
    InputError
        A value or combination the matcher refuses (naming the StereoConfig field).
    """
    mode = 'hh' if values['full_dp'] else _SGBM_MODES[int(values['sgbm_mode'])]
    fields = {f: values[_RENAMED.get(f, f)] for f in _MATCHER if f not in _ENCODED}
    return StereoConfig(algorithm='sgbm' if values['stereo_algorithm'] == 1 else 'bm',
                        sgbm_mode=mode, **fields)


def stereo_stage_config_from(values: dict) -> StereoStageConfig:
    """The stereo stage's settings (matcher and sub-pixel step) from parameter values."""
    subpixel = {k: v for k, v in values.items()
                if k.startswith('subpixel.') and k != 'subpixel.enabled'}
    return StereoStageConfig(matcher=stereo_config_from(values),
                             refine_subpixel=values['subpixel.enabled'],
                             subpixel=config_from(SubpixelConfig, subpixel, 'subpixel'),
                             region=config_from(StereoRegionConfig, values, 'region'))


def make_node():
    """Create the node (imports rclpy lazily so ``--help`` never needs it)."""
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.node import Node
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from stereo_msgs.msg import DisparityImage

    from bodyfit_ros.driver.stages import StereoStage
    from bodyfit_ros.ros import conversions as conv
    from bodyfit_ros.ros.calibration import FIRST_INFO_WAIT_S, StereoCalibration
    from bodyfit_ros.ros.diagnostics import ERROR, WARN, Diagnostics
    from bodyfit_ros.ros.pace import Pace
    from bodyfit_ros.ros.params import declare_parameters
    from bodyfit_ros.ros.qos import create_publisher, create_subscription, qos_from_parameters
    from bodyfit_ros.ros.sync import LatestWorker, Synchronizer, TimeJump, describe_jump

    class StereoNode(Node):
        """Disparity and point cloud from a synchronized stereo pair."""

        def __init__(self):
            super().__init__(NODE_NAME)
            self.values = declare_parameters(self, PARAMS)
            v = self.values
            self.diagnostics = Diagnostics(self, period_s=v['diagnostics.period_s'],
                                           log_period_s=v['log.throttle_s'])
            self.stage = StereoStage(stereo_stage_config_from(v))
            self.calibration = StereoCalibration(
                lambda side: self.resolve_topic_name(f'{side}/camera_info'))
            self.time_jump = TimeJump(v['sync.time_jump_s'])
            self._silent = {}                     # input index -> seconds, while reported
            self.frames = 0
            self.pace = Pace(self.diagnostics.log, 'stereo pairs')
            sub_qos = qos_from_parameters(v, 'subscriber')
            pub_qos = qos_from_parameters(v, 'publisher')
            kind = 'image_rect' if v['use_rectified_input'] else 'image_raw'
            self.sync = Synchronizer(
                2, self._on_pair, tolerance_ns=int(round(v['sync.tolerance_ms'] * 1e6)),
                queue_size=v['sync.queue_size'], on_drop=self._on_sync_drop)
            # two pipeline stages (matching, then messages), each drop-stale: matching
            # (OpenCV, GIL released) of one frame overlaps building the previous' messages
            self.worker = LatestWorker(self._process, on_error=self._on_worker_error,
                                       name='stereo-match', depth=v['worker.queue_depth'])
            self.publisher = LatestWorker(self._publish, on_error=self._on_worker_error,
                                          name='stereo-publish',
                                          depth=v['worker.queue_depth'])
            self.pub_disparity = create_publisher(self, DisparityImage, 'disparity', pub_qos)
            self.pub_points = create_publisher(self, PointCloud2, 'points2', pub_qos)
            guard = self.diagnostics.guard
            self.image_topics = [self.resolve_topic_name(f'{s}/{kind}')
                                 for s in ('left', 'right')]
            self.subs = [
                create_subscription(self, Image, f'left/{kind}',
                                    guard(lambda m: self._on_image(0, m)), sub_qos),
                create_subscription(self, Image, f'right/{kind}',
                                    guard(lambda m: self._on_image(1, m)), sub_qos),
                create_subscription(self, CameraInfo, 'left/camera_info',
                                    guard(lambda m: self._on_info('left', m)), sub_qos),
                create_subscription(self, CameraInfo, 'right/camera_info',
                                    guard(lambda m: self._on_info('right', m)), sub_qos),
            ]
            if v['sync.camera_timeout_s'] > 0:
                self._camera_timer = self.create_timer(
                    min(0.5, v['sync.camera_timeout_s'] / 2), self._check_cameras)
            if v['region.enabled']:
                self.subs.append(create_subscription(
                    self, Image, 'left/model_mask', guard(self._on_model_mask), sub_qos))
            self.add_on_set_parameters_callback(self._on_params)
            self.get_logger().info(
                f'stereo_node: {kind} → {self.resolve_topic_name("disparity")}, '
                f'{self.resolve_topic_name("points2")}; {self.stage.config.matcher.algorithm} '
                f'disparities [{self.stage.config.matcher.min_disparity}, '
                f'{self.stage.config.matcher.max_disparity}], sync tolerance '
                f'{v["sync.tolerance_ms"]} ms')

        # -- parameters ---------------------------------------------------------------
        def _on_params(self, params):
            changed = {p.name: p.value for p in params}
            stereo_names = set(STEREO_PARAM_NAMES)
            merged = dict(self.values)
            merged.update(changed)
            try:
                config = stereo_stage_config_from(merged)
            except BodyfitError as err:
                return SetParametersResult(successful=False, reason=str(err))
            self.values = merged
            if stereo_names & set(changed) or any(n.startswith('subpixel.') for n in changed):
                self.stage = StereoStage(config)
            elif any(n.startswith('region.') for n in changed):
                self.stage.config = config
            if 'sync.tolerance_ms' in changed:
                self.sync.tolerance_ns = int(round(changed['sync.tolerance_ms'] * 1e6))
            return SetParametersResult(successful=True)

        # -- callbacks -------------------------------------------------------------------
        def _on_info(self, side: str, msg) -> None:
            update = self.calibration.update(side, msg)
            if update.rejected is not None:
                self.diagnostics.problem('calibration', f'{side}/camera_info rejected: '
                                         f'{update.rejected}', ERROR)
            if update.changed is not None:
                self.diagnostics.problem(f'camera_info.{side}', update.changed, WARN)

        def _on_image(self, index: int, msg) -> None:
            stamp = conv.stamp_to_ns(msg)
            before = self.time_jump.check(stamp)
            if before is not None:
                self.sync.reset()
                self.diagnostics.problem('time', describe_jump(before, stamp, 'synchronizer'),
                                         WARN)
            self.sync.add(index, stamp, msg)

        def _check_cameras(self) -> None:
            """Report a camera that stopped while the other goes on, and its return."""
            timeout = self.values['sync.camera_timeout_s']
            silent = dict(self.sync.silent_inputs(timeout))
            ages = self.sync.arrival_ages() or [0.0, 0.0]
            for index, seconds in silent.items():
                other = self.image_topics[1 - index]
                self.diagnostics.problem(
                    'camera', f'no image on {self.image_topics[index]} for {seconds:.1f} s '
                    f'while {other} keeps coming (camera stopped?); those are dropped '
                    'meanwhile, not queued', WARN)
            for index, seconds in self._silent.items():
                if index not in silent and ages[index] <= timeout:
                    self.get_logger().info(f'{self.image_topics[index]} is back (silent '
                                           f'for over {seconds:.1f} s); serving pairs again')
            # (a camera reported silent stays so while nothing at all comes)
            self._silent = silent | {i: t for i, t in self._silent.items()
                                     if i not in silent and ages[i] > timeout}
            self.diagnostics.set_values(silent_cameras=len(silent))

        def _on_sync_drop(self, event) -> None:
            self.diagnostics.problem('sync', event.describe(['left image', 'right image']),
                                     WARN)

        def _on_model_mask(self, msg) -> None:
            try:
                mask = conv.mask_to_numpy(msg, 'model mask')
            except ImageError as err:
                self.diagnostics.problem('model_mask', f'left/model_mask ignored: {err}', ERROR)
                return
            self.stage.set_model_mask(conv.stamp_to_ns(msg), mask)

        def _on_pair(self, pair) -> None:
            self.worker.submit(pair)

        def _on_worker_error(self, err: BaseException) -> None:
            self.diagnostics.problem('internal', f'frame failed: {type(err).__name__}: {err}',
                                     ERROR)

        # -- work ------------------------------------------------------------------------
        def _process(self, pair) -> None:
            left_msg, right_msg = pair
            stamp = conv.stamp_to_ns(left_msg.header)
            try:
                stereo = self.calibration.stereo('image', wait_s=FIRST_INFO_WAIT_S)
                left = conv.image_to_numpy(left_msg)
                right = conv.image_to_numpy(right_msg)
                self._check_images(left_msg, right_msg, left, right, stereo)
                # (an image too small for the matcher is an ImageError too)
                started = time.perf_counter()
                result = self.stage.process(stereo, left, right,
                                            rectified=self.values['use_rectified_input'],
                                            color_order='rgb',  # image_to_numpy gives RGB
                                            stamp_ns=stamp)
                stereo_s = time.perf_counter() - started
            except (ImageError, CalibrationError) as err:
                key = 'encoding' if 'encoding' in str(err) else (
                    'calibration' if isinstance(err, CalibrationError) else 'image')
                self.diagnostics.problem(key, f'frame at {stamp / 1e9:.6f} s skipped: {err}',
                                         ERROR)
                return
            self.publisher.submit((result, stereo, left_msg, stereo_s))

        def _publish(self, item) -> None:
            """Second pipeline stage: messages of frame k while frame k+1 is matched."""
            result, stereo, left_msg, stereo_s = item
            header_stamp = left_msg.header.stamp
            frame_id = left_msg.header.frame_id
            # lazy: a message nobody subscribes to is not built (as image_pipeline does)
            if self.pub_disparity.get_subscription_count():
                self.pub_disparity.publish(conv.disparity_to_msg(
                    result.disparity, stereo.f_px, stereo.baseline_m, result.min_disparity,
                    result.max_disparity, result.delta_d, result.valid_window,
                    stamp=header_stamp, frame_id=frame_id))
            if self.pub_points.get_subscription_count():
                self.pub_points.publish(self._cloud(result, header_stamp, frame_id))
            self.frames += 1
            self.pace.frame_done()
            dropped = (sum(self.sync.dropped.values()) + self.worker.dropped
                       + self.publisher.dropped)
            self.pace.check_dropped(dropped, f'last pair {stereo_s * 1e3:.0f} ms')
            self.diagnostics.ok(f'serving: {self.frames} frames, density '
                                f'{result.density:.2f}')
            region = 'whole' if result.region is None else ' '.join(map(str, result.region))
            self.diagnostics.set_values(
                frames=self.frames, sync_matched=self.sync.matched,
                sync_dropped=sum(self.sync.dropped.values()),
                worker_dropped=self.worker.dropped + self.publisher.dropped,
                density=f'{result.density:.3f}', stereo_ms=f'{stereo_s * 1e3:.1f}',
                region=region, **self.pace.values(dropped))

        def _check_images(self, left_msg, right_msg, left, right, stereo) -> None:
            if left_msg.encoding != right_msg.encoding:
                raise ImageError(f'left and right encodings differ: {left_msg.encoding!r} vs '
                                 f'{right_msg.encoding!r}')
            if left_msg.encoding == '32FC1':
                raise ImageError("unsupported image encoding '32FC1' for stereo; supported: "
                                 'rgb8, bgr8, mono8, mono16')
            if left.shape[:2] != right.shape[:2]:
                raise ImageError(f'left and right images differ in size: '
                                 f'{left.shape[1]}x{left.shape[0]} vs '
                                 f'{right.shape[1]}x{right.shape[0]}')
            width, height = stereo.size
            if left.shape[:2] != (height, width):
                raise ImageError(f'image size {left.shape[1]}x{left.shape[0]} differs from '
                                 f'camera_info size {width}x{height}')

        def _cloud(self, result, stamp, frame_id):
            v = self.values
            points = result.points
            valid = result.valid
            z = points[..., 2]
            if v['points.min_depth_m'] > 0 or v['points.max_depth_m'] > 0:
                far = v['points.max_depth_m'] or np.inf
                with np.errstate(invalid='ignore'):
                    valid = valid & (z >= v['points.min_depth_m']) & (z <= far)
                points = points.copy()
                points[~valid] = np.nan
            rgb = None
            if v['points.color']:
                image = result.left_rect
                if image.ndim == 2:
                    image = np.repeat((image if image.dtype == np.uint8
                                       else (image // 257).astype(np.uint8))[..., None],
                                      3, axis=2)
                rgb = image
            if v['points.organized']:
                return conv.points_to_pointcloud2(points, rgb, stamp=stamp, frame_id=frame_id)
            return conv.points_to_pointcloud2(points, rgb, stamp=stamp, frame_id=frame_id,
                                              valid=valid)

        def close(self) -> None:
            self.worker.stop()
            self.publisher.stop()

    return StereoNode()


def main(argv=None) -> int:
    """Console entry point ``stereo_node``."""
    from bodyfit_ros.ros.node_main import run_node

    return run_node(NODE_NAME, __doc__.split('\n\n')[0], PARAMS, make_node, argv)


if __name__ == '__main__':
    sys.exit(main())
