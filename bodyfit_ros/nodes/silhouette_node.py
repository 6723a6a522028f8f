"""silhouette_node: per-camera person silhouettes (mono8, 255 = person).

With ``auto`` settled on ``guided``, and ``guided``, person pixels that are the person
only because the tracker's model mask says so (their background never seen, the colours
and the disparity undecided) are 128 (:func:`bodyfit_ros.vision.silhouette.to_mono8`):
tracker_node fits no outline there (``frame.use_doubtful_labels``).

Topics (relative, so ``--ros-args -r __ns:=/stereo`` places them):

- ``method:=auto`` (default, :class:`~bodyfit_ros.driver.stages.AutoSilhouetteStage`):
  subscribes what ``guided`` does (below). While the first ``background.learn_frames``
  pairs are learned nothing is published; when they are empty (nothing person-sized in
  front of the scene in their disparity) it goes on as ``background``, else — the person
  was in view first — as ``guided``; one log line and ``silhouette_method`` in
  ``/diagnostics`` say which.
- ``method:=guided`` (:class:`~bodyfit_ros.driver.stages.GuidedSilhouetteStage`, no
  empty scene needed; where the scene does start empty it costs a few mm against
  ``background``, hence ``auto``):
  subscribes ``disparity``, both camera infos, ``left/image_raw`` and
  ``right/image_raw`` (paired with each disparity by stamp, as for ``disparity``), and
  tracker_node's ``left/model_mask`` / ``right/model_mask`` (mono8, the body's projection
  at its latest fit, raw image pixels). The latest pair of model masks older than the
  images by at most ``model_mask_max_age_s`` guides the silhouettes; without one (none
  yet, too old, the wrong size) they come from the disparity alone and the diagnostics
  say so. A per-pixel background is learned outside the person's dilated projection.
  Stamps = the disparity's, frames = the camera infos'.
- ``method:=background`` or ``median``: subscribes ``left/image_raw`` and
  ``right/image_raw``; each image gives a silhouette with the image's stamp and
  ``frame_id`` on ``left/silhouette`` / ``right/silhouette``, in raw image pixels.
  ``background`` learns the empty scene from the first ``background.learn_frames`` images
  of each camera (nobody may be in view then) or reads ``background.left_image`` /
  ``background.right_image``; ``median`` keeps a running temporal median of recent frames.
- ``method:=disparity`` (:class:`~bodyfit_ros.vision.disparity_silhouette.DisparitySilhouette`):
  subscribes ``disparity`` (from stereo_node) and both camera infos, and with
  ``disparity.refine_edges`` (default) also ``left/image_raw`` and ``right/image_raw``,
  paired with each disparity by stamp (``disparity.sync_tolerance_ms``; images without a
  disparity, which stereo_node skipped, are dropped silently). The first
  ``background.learn_frames`` disparities (and images) are the empty scene: background
  disparity, floor plane, appearance. Foreground = what stands in front of the background
  disparity (floor pixels: what stands above the floor), the left mask carried to the
  right image through the disparity, resampled onto the raw images, its outline located by
  the appearance change near it; stamps = the disparity's, frames = the camera infos'.
- publishes ``/diagnostics``.

Faults: time jumping back by more than ``time_jump_s`` (a bag looped) is a clean restart,
logged in one line: the synchronizer, the learned backgrounds (``background``, ``median``,
``disparity``, ``guided``: learned again from the next images, as on the first pass; a
background read from a file is read again) and the stored model masks are forgotten. A
camera_info that changes mid-stream (``disparity``, ``guided``) is used from the next
disparity: the stage is rebuilt for the new rectification, so its background disparity is
learned again; one line says what changed.
"""

from __future__ import annotations

import sys
import threading
from dataclasses import replace

import numpy as np

from bodyfit_ros.driver.config import (
    SILHOUETTE_METHODS,
    BackgroundConfig,
    MedianConfig,
    SilhouetteStageConfig,
)
from bodyfit_ros.errors import BodyfitError, CalibrationError, ImageError
from bodyfit_ros.ros.params import Param
from bodyfit_ros.ros.qos import QOS_PARAMS
from bodyfit_ros.ros.sync import WORKER_PARAMS
from bodyfit_ros.settings import config_from, params_of
from bodyfit_ros.vision import silhouette as sil
from bodyfit_ros.vision.disparity_silhouette import DisparitySilhouette, DisparitySilhouetteConfig
from bodyfit_ros.vision.guided_silhouette import GuidedSilhouetteConfig

NODE_NAME = 'silhouette_node'

#: The settings of DisparitySilhouetteConfig as parameters ``disparity.<field>`` (its nested
#: DisparityForegroundConfig as ``disparity.disparity.<field>``); the node exposes the
#: margin test's settings as ``disparity.<field>`` too (see :func:`configs_from`).
_DISPARITY = {p.name: p for p in params_of(DisparitySilhouetteConfig, 'disparity')}
_DISPARITY.update({name: replace(p, name=name.replace('disparity.disparity.', 'disparity.'))
                   for name, p in _DISPARITY.items()
                   if name.startswith('disparity.disparity.')})

#: Parameters; those that are fields of the core's configs take their description, unit
#: and range from the settings declared there.
_STAGE = {p.name: p for p in params_of(SilhouetteStageConfig, '')}

PARAMS = (
    replace(_STAGE['method'], choices=SILHOUETTE_METHODS + ('disparity',),
            description=_STAGE['method'].description + ' disparity = in front of the '
            'background disparity of an empty scene seen first.', read_only=True),
    _STAGE['model_mask_max_age_s'],
    *params_of(GuidedSilhouetteConfig, 'guided'),
    *params_of(BackgroundConfig, 'background'),
    *params_of(MedianConfig, 'median'),
    *params_of(sil.ColorBackgroundConfig, 'color'),
    _DISPARITY['disparity.disparity.margin_px'],
    _DISPARITY['disparity.disparity.min_depth_m'],
    Param('disparity.max_depth_m', 0.0, 'Farthest foreground depth, metres (0 = no limit).',
          min=0.0, max=1000.0),
    _DISPARITY['disparity.floor'],
    _DISPARITY['disparity.floor_min_height_m'],
    _DISPARITY['disparity.refine_edges'],
    _DISPARITY['disparity.search_radius_px'],
    _DISPARITY['disparity.reach_px'],
    Param('disparity.sync_tolerance_ms', 5.0, 'Largest stamp difference between a disparity '
          'and its images, milliseconds; 0 = exact stamps.', min=0.0, max=1000.0,
          read_only=True),
    Param('disparity.sync_queue_size', 10, 'Images buffered per camera while their '
          'disparity is being matched.', min=1, max=100, read_only=True),
    Param('time_jump_s', 1.0,
          'An input older than the newest by more than this means time jumped back (a bag '
          'looped): synchronizer and backgrounds restart (0 = never), seconds.', min=0.0,
          max=1e6, read_only=True),
    *params_of(sil.CleanupConfig, 'cleanup'),
    Param('diagnostics.period_s', 1.0, 'Period of the /diagnostics status, seconds.',
          min=0.0, max=60.0, read_only=True),
    Param('log.throttle_s', 5.0, 'Repeated problems are logged once per this period, s.',
          min=0.0, max=3600.0, read_only=True),
) + QOS_PARAMS + WORKER_PARAMS

SIDES = ('left', 'right')


def silhouette_config_from(values: dict) -> SilhouetteStageConfig:
    """The silhouette stage's settings (colour methods) from the node's parameter values."""
    color, _, cleanup = configs_from(values)
    method = values['method'] if values['method'] in SILHOUETTE_METHODS else 'background'
    return SilhouetteStageConfig(
        method=method, model_mask_max_age_s=float(values['model_mask_max_age_s']),
        guided=config_from(GuidedSilhouetteConfig, values, 'guided'),
        background=config_from(BackgroundConfig, values, 'background'),
        median=config_from(MedianConfig, values, 'median'), color=color, cleanup=cleanup)


def configs_from(values: dict):
    """Core configs ``(color, disparity, cleanup)`` from the node's parameter values.

    Raises
    ------
    InputError
        A value out of its range, or a combination a config refuses.
    """
    color = config_from(sil.ColorBackgroundConfig, values, 'color')
    disparity = DisparitySilhouetteConfig(
        disparity=sil.DisparityForegroundConfig(
            margin_px=float(values['disparity.margin_px']),
            min_depth_m=float(values['disparity.min_depth_m']),
            max_depth_m=float(values['disparity.max_depth_m'] or 'inf')),
        floor=values['disparity.floor'],
        floor_min_height_m=float(values['disparity.floor_min_height_m']),
        refine_edges=values['disparity.refine_edges'],
        search_radius_px=values['disparity.search_radius_px'],
        reach_px=values['disparity.reach_px'],
        color_threshold=color.threshold,
        color_min_spread=color.min_spread)
    cleanup = config_from(sil.CleanupConfig, values, 'cleanup')
    return color, disparity, cleanup


def make_node():
    """Create the node (imports rclpy lazily so ``--help`` never needs it)."""
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.node import Node
    from sensor_msgs.msg import CameraInfo, Image
    from stereo_msgs.msg import DisparityImage

    from bodyfit_ros.driver.stages import (
        AutoSilhouetteStage,
        CameraSilhouette,
        GuidedSilhouetteStage,
        read_background_image,
    )
    from bodyfit_ros.ros import conversions as conv
    from bodyfit_ros.ros.calibration import StereoCalibration
    from bodyfit_ros.ros.diagnostics import ERROR, WARN, Diagnostics
    from bodyfit_ros.ros.pace import Pace
    from bodyfit_ros.ros.params import declare_parameters
    from bodyfit_ros.ros.qos import create_publisher, create_subscription, qos_from_parameters
    from bodyfit_ros.ros.sync import LatestWorker, Synchronizer, TimeJump, describe_jump

    class SilhouetteNode(Node):
        """Person masks per camera."""

        def __init__(self):
            super().__init__(NODE_NAME)
            self.values = declare_parameters(self, PARAMS)
            v = self.values
            self.color_cfg, self.disp_cfg, self.cleanup_cfg = configs_from(v)
            self.stage_config = silhouette_config_from(v)
            self.diagnostics = Diagnostics(self, period_s=v['diagnostics.period_s'],
                                           log_period_s=v['log.throttle_s'])
            self.method = v['method']
            sub_qos = qos_from_parameters(v, 'subscriber')
            pub_qos = qos_from_parameters(v, 'publisher')
            self.pubs = {s: create_publisher(self, Image, f'{s}/silhouette', pub_qos)
                         for s in SIDES}
            self.published = dict.fromkeys(SIDES, 0)
            self.pace = Pace(self.diagnostics.log, 'images')
            self.workers, self.worker, self.sync = {}, None, None
            self.extractors = dict.fromkeys(SIDES)
            self.time_jump = TimeJump(v['time_jump_s'])
            self._reset_lock = threading.Lock()
            self._resets = set()                    # workers to restart: 'left', 'right', ...
            self.subs = []
            if self.method in ('disparity', 'guided', 'auto'):
                self.calibration = StereoCalibration(
                    lambda side: self.resolve_topic_name(f'{side}/camera_info'))
                self.disp_model = None
                self.guided = None                  # GuidedSilhouetteStage, per stereo
                self._model_lock = threading.Lock()
                self._model_masks = dict.fromkeys(SIDES)   # side -> (stamp_ns, mask)
                self._model_masks_seen = False
                self.worker = LatestWorker(self._process_disparity,
                                           on_error=self._on_worker_error,
                                           name='silhouette-disparity',
                                           depth=v['worker.queue_depth'])
                guard = self.diagnostics.guard
                if self.method in ('guided', 'auto'):
                    for s in SIDES:
                        self.subs.append(create_subscription(
                            self, Image, f'{s}/model_mask',
                            guard(lambda m, s=s: self._on_model_mask(s, m)), sub_qos))
                if self.method in ('guided', 'auto') or v['disparity.refine_edges']:
                    self.sync = Synchronizer(
                        3, self.worker.submit,
                        tolerance_ns=int(round(v['disparity.sync_tolerance_ms'] * 1e6)),
                        queue_size=v['disparity.sync_queue_size'], on_drop=self._on_sync_drop)
                    feeds = [self.sync.input(i, conv.stamp_to_ns) for i in range(3)]
                    for i, s in enumerate(SIDES):
                        self.subs.append(create_subscription(
                            self, Image, f'{s}/image_raw',
                            guard(self._checking_time(feeds[i + 1])), sub_qos))
                    on_disparity = feeds[0]
                else:
                    self.sync = None

                    def on_disparity(msg):
                        self.worker.submit((msg, None, None))
                self.subs.append(create_subscription(
                    self, DisparityImage, 'disparity',
                    guard(self._checking_time(on_disparity)), sub_qos))
                for s in SIDES:
                    self.subs.append(create_subscription(
                        self, CameraInfo, f'{s}/camera_info',
                        guard(lambda m, s=s: self._on_info(s, m)), sub_qos))
            else:
                self.workers = {s: LatestWorker(lambda m, s=s: self._process_image(s, m),
                                                on_error=self._on_worker_error,
                                                name=f'silhouette-{s}',
                                                depth=v['worker.queue_depth'])
                                for s in SIDES}
                for s in SIDES:
                    self.subs.append(create_subscription(
                        self, Image, f'{s}/image_raw',
                        self._checking_time(self.workers[s].submit), sub_qos))
            self.add_on_set_parameters_callback(self._on_params)
            self.get_logger().info(
                f'silhouette_node: method {self.method} → '
                f'{self.resolve_topic_name("left/silhouette")}, '
                f'{self.resolve_topic_name("right/silhouette")}')

        def _on_params(self, params):
            merged = dict(self.values)
            merged.update({p.name: p.value for p in params})
            try:
                configs = configs_from(merged)
            except BodyfitError as err:
                return SetParametersResult(successful=False, reason=str(err))
            self.values = merged
            self.color_cfg, self.disp_cfg, self.cleanup_cfg = configs
            self.stage_config = silhouette_config_from(merged)
            for extractor in self.extractors.values():
                if extractor is not None:
                    extractor.config = self.stage_config
            return SetParametersResult(successful=True)

        # -- time jumping back ---------------------------------------------------------
        def _checking_time(self, feed):
            """A subscription callback: a time jump restarts the node, then ``feed(msg)``."""
            def on_message(msg):
                stamp = conv.stamp_to_ns(msg)
                before = self.time_jump.check(stamp)
                if before is not None:
                    self._restart(before, stamp)
                feed(msg)
            return on_message

        def _restart(self, before: int, stamp: int) -> None:
            """Forget what was keyed on the old time line (the workers at their next item)."""
            if self.sync is not None:
                self.sync.reset()
            with self._reset_lock:
                self._resets.update(SIDES + ('stereo',))
            if self.method in ('guided', 'auto'):
                with self._model_lock:
                    self._model_masks = dict.fromkeys(SIDES)
            self.diagnostics.problem('time', describe_jump(
                before, stamp, 'synchronizer, backgrounds and model masks'), WARN)

        def _take_reset(self, what: str) -> bool:
            """Whether the worker of ``what`` has to restart (once per time jump)."""
            with self._reset_lock:
                if what not in self._resets:
                    return False
                self._resets.discard(what)
                return True

        def _on_worker_error(self, err: BaseException) -> None:
            self.diagnostics.problem('internal', f'frame failed: {type(err).__name__}: {err}',
                                     ERROR)

        def _publish(self, side: str, mask: np.ndarray, stamp, frame_id: str,
                     doubtful: np.ndarray | None = None) -> None:
            self.pubs[side].publish(conv.numpy_to_image(sil.to_mono8(mask, doubtful), 'mono8',
                                                        stamp=stamp, frame_id=frame_id))
            self.published[side] += 1
            self.pace.frame_done()
            workers = [*self.workers.values(), *([self.worker] if self.worker else [])]
            dropped = sum(w.dropped for w in workers) + (
                sum(self.sync.dropped.values()) if self.sync is not None else 0)
            self.pace.check_dropped(dropped)
            self.diagnostics.ok(f'serving: {self.published["left"]} left, '
                                f'{self.published["right"]} right silhouettes')
            self.diagnostics.set_values(published_left=self.published['left'],
                                        published_right=self.published['right'],
                                        **self.pace.values(dropped))

        # -- colour methods ------------------------------------------------------------
        def _process_image(self, side: str, msg) -> None:
            stamp_s = conv.stamp_to_ns(msg) / 1e9
            if self._take_reset(side):
                self.extractors[side] = None        # learned again, or re-read from its file
            try:
                if msg.encoding == '32FC1':
                    raise ImageError("unsupported image encoding '32FC1' for silhouettes; "
                                     'supported: rgb8, bgr8, mono8, mono16')
                image = conv.image_to_numpy(msg)
                mask = self._color_mask(side, image, msg.encoding)
            except ImageError as err:
                key = 'encoding' if 'encoding' in str(err) else 'image'
                self.diagnostics.problem(key, f'{side} image at {stamp_s:.6f} s skipped: '
                                         f'{err}', ERROR)
                return
            if mask is not None:
                self._publish(side, mask, msg.header.stamp, msg.header.frame_id)

        def _color_mask(self, side: str, image: np.ndarray, encoding: str):
            extractor = self.extractors[side]
            if extractor is None:
                path = self.values[f'background.{side}_image']
                extractor = self.extractors[side] = CameraSilhouette(
                    self.stage_config, read_background_image(path) if path else None)
            learned = extractor.image_shape
            if learned is not None and learned != image.shape[:2]:
                self.diagnostics.problem(
                    'image', f'{side} image size changed to {image.shape[1]}x'
                    f'{image.shape[0]}; relearning the background', WARN)
            return extractor.mask(image)

        # -- disparity method ----------------------------------------------------------
        def _on_sync_drop(self, event) -> None:
            # stereo_node skips pairs under load (latest wins): images without a disparity
            # are expected; a disparity without its images is not
            if event.input_index == 0 or event.reason not in ('unmatched', 'overflow'):
                self.diagnostics.problem('sync', event.describe(
                    ['disparity', 'left image', 'right image']), WARN)

        def _on_info(self, side: str, msg) -> None:
            update = self.calibration.update(side, msg)
            if update.rejected is not None:
                self.diagnostics.problem('calibration', f'{side}/camera_info rejected: '
                                         f'{update.rejected}', ERROR)
            if update.changed is not None:
                self.diagnostics.problem(f'camera_info.{side}', update.changed + ' (background '
                                         'disparity learned again)', WARN)

        def _process_disparity(self, item) -> None:
            msg, *image_msgs = item
            stamp_s = conv.stamp_to_ns(msg) / 1e9
            if self._take_reset('stereo'):
                self.disp_model = self.guided = None  # backgrounds learned again
            try:
                stereo = self.calibration.stereo('disparity')
                disparity = conv.msg_to_disparity(msg)
                width, height = stereo.size
                if disparity.shape != (height, width):
                    raise ImageError(f'disparity is {disparity.shape[1]}x{disparity.shape[0]}'
                                     f' but camera_info is {width}x{height}')
                images = [None if m is None else self._raw_image(s, m, width, height)
                          for s, m in zip(SIDES, image_msgs, strict=True)]
            except (ImageError, CalibrationError) as err:
                key = 'calibration' if isinstance(err, CalibrationError) else (
                    'encoding' if 'encoding' in str(err) else 'image')
                self.diagnostics.problem(key, f'disparity at {stamp_s:.6f} s skipped: {err}',
                                         ERROR)
                return
            if self.method in ('guided', 'auto'):
                self._process_guided(stereo, disparity, images, msg.header.stamp)
                return
            if self.disp_model is None or self.disp_model.stereo is not stereo:
                self.disp_model = DisparitySilhouette(stereo, self.disp_cfg, self.cleanup_cfg)
            model = self.disp_model
            model.config, model.cleanup = self.disp_cfg, self.cleanup_cfg
            if model.frames_learned < self.values['background.learn_frames']:
                model.learn(disparity, *images)
                return
            try:
                masks = model.masks(disparity, *images)
            except ImageError as err:  # e.g. images of another encoding than the learned ones
                self.diagnostics.problem('image', f'disparity at {stamp_s:.6f} s skipped: '
                                         f'{err}', ERROR)
                return
            for s, mask in zip(SIDES, masks, strict=True):
                self._publish(s, mask, msg.header.stamp,
                              getattr(stereo, s).calibration.frame_id)

        # -- guided method -------------------------------------------------------------
        def _on_model_mask(self, side: str, msg) -> None:
            stamp = conv.stamp_to_ns(msg)
            try:
                mask = conv.mask_to_numpy(msg, 'model mask')
            except ImageError as err:
                self.diagnostics.problem('model_mask', f'{side} model mask at '
                                         f'{stamp / 1e9:.6f} s ignored: {err}', ERROR)
                return
            with self._model_lock:
                self._model_masks[side] = (stamp, mask)
                self._model_masks_seen = True

        def _latest_model_masks(self):
            """The newest model masks of both cameras with one stamp, or None."""
            with self._model_lock:
                left, right = self._model_masks['left'], self._model_masks['right']
            if left is None or right is None or left[0] != right[0]:
                return None
            return left[0], left[1], right[1]

        def _process_guided(self, stereo, disparity, images, stamp) -> None:
            stamp_ns = conv.stamp_to_ns(stamp)
            stamp_s = stamp_ns / 1e9
            if self.guided is None or self.guided.stereo is not stereo:
                backgrounds = []
                for s in SIDES:
                    path = self.values[f'background.{s}_image']
                    backgrounds.append(read_background_image(path) if path else None)
                stage_type = (AutoSilhouetteStage if self.method == 'auto'
                              else GuidedSilhouetteStage)
                self.guided = stage_type(stereo, self.stage_config, backgrounds)
            stage = self.guided
            stage.reconfigure(self.stage_config)
            latest = self._latest_model_masks()
            if latest is not None:
                stage.set_model_masks(*latest)
            undecided = getattr(stage, 'method', '') is None
            try:
                out = stage.masks(images[0], images[1], disparity, stamp_ns)
            except ImageError as err:
                self.diagnostics.problem('image', f'images at {stamp_s:.6f} s skipped: '
                                         f'{err}', ERROR)
                return
            if undecided and stage.method is not None:
                self.get_logger().info(f'silhouette_node: method auto → {stage.method} '
                                       f'({stage.reason})')
                self.diagnostics.set_values(silhouette_method=stage.method)
            if out is None:                 # auto, learning the empty scene
                self.diagnostics.set_values(silhouette_method='undecided: learning the '
                                            'background')
                return
            masks, use = out
            for note in masks.notes:
                self.diagnostics.problem('model_mask' if 'model mask' in note
                                         else 'background', f'images at {stamp_s:.6f} s: '
                                         f'{note}', WARN)
            for s, mask, doubtful in zip(SIDES, (masks.left, masks.right),
                                         (masks.left_doubtful, masks.right_doubtful),
                                         strict=True):
                self._publish(s, mask, stamp, getattr(stereo, s).calibration.frame_id,
                              doubtful)
            self.diagnostics.set_values(prior=masks.prior, model_mask=use.message,
                                        background_known=f'{masks.known_fraction:.3f}')
            if not use.used and self._model_masks_seen:
                # the tracker sent model masks before: a late or unusable one is news
                self.diagnostics.problem('model_mask', f'images at {stamp_s:.6f} s: '
                                         f'{use.message}', WARN)

        def _raw_image(self, side: str, msg, width: int, height: int) -> np.ndarray:
            if msg.encoding == '32FC1':
                raise ImageError("unsupported image encoding '32FC1' for silhouettes; "
                                 'supported: rgb8, bgr8, mono8, mono16')
            image = conv.image_to_numpy(msg)
            if image.shape[:2] != (height, width):
                raise ImageError(f'{side} image is {image.shape[1]}x{image.shape[0]} but '
                                 f'camera_info is {width}x{height}')
            return image

        def close(self) -> None:
            if self.method in ('disparity', 'guided', 'auto'):
                self.worker.stop()
            else:
                for w in self.workers.values():
                    w.stop()

    return SilhouetteNode()


def main(argv=None) -> int:
    """Console entry point ``silhouette_node``."""
    from bodyfit_ros.ros.node_main import run_node

    return run_node(NODE_NAME, __doc__.split('\n\n')[0], PARAMS, make_node, argv)


if __name__ == '__main__':
    sys.exit(main())
