"""Track rendered sequences in memory and score them against their truth.

Used by the accuracy benchmark (``bench/bench_accuracy.py``) and the tracker's known-answer
tests: render a :class:`bodyfit_ros.synth.SequenceConfig`, simulate the user's clicks on
the first frame with a person (Gaussian pixel noise, as ``make_demo_bag`` does), run the
same per-frame driver as ``track_bag`` and evaluate with the evaluator of ``evaluate``.
"""

import time
from dataclasses import dataclass, field, replace

import numpy as np

from bodyfit_ros.driver import DriverConfig, StereoFrameDriver
from bodyfit_ros.fit.initialize import Clicks
from bodyfit_ros.keypoints import KEYPOINT_NAMES
from bodyfit_ros.model.default_body import default_body
from bodyfit_ros.synth import StereoRenderer, segment_lengths
from bodyfit_ros.tools.evaluate import EvaluationResult, KeypointTable, evaluate_keypoints
from bodyfit_ros.vision.silhouette import iou


@dataclass(frozen=True)
class SyntheticRun:
    """The outcome of :func:`track_rendered`.

    Attributes
    ----------
    evaluation : EvaluationResult
    states : list of str
        Track state of every frame after the background frames.
    frame_times_s : list of float
        Wall time of every tracked frame (stereo + silhouettes + fit), seconds.
    iterations : list of int
        LM iterations of every tracked frame.
    shape : ndarray, shape (n_shape,) or None
        The tracker's final shape (widths, then lengths).
    silhouette_iou : dict of str to list of float
        ``'left'`` / ``'right'``: IoU of the silhouette with the renderer's true mask on
        every frame with the person (0 where the driver gave no silhouette).
    model_mask_used : list of bool
        Per frame with the person: whether the silhouettes used the model masks.
    """

    evaluation: EvaluationResult
    states: list
    frame_times_s: list
    iterations: list
    shape: np.ndarray | None = None
    silhouette_iou: dict = field(default_factory=dict)
    model_mask_used: list = field(default_factory=list)


def simulated_clicks(renderer: StereoRenderer, index: int, noise_px: float,
                     seed: int) -> Clicks:
    """Clicks of all 15 keypoints on frame ``index``'s raw images, with pixel noise."""
    rng = np.random.default_rng(seed)
    keypoints = renderer.render_frame(index).keypoints
    sides = {}
    for side, camera in (('left', renderer.left_camera), ('right', renderer.right_camera)):
        cal = camera.calibration
        uv = camera.project(keypoints) + rng.normal(0.0, noise_px, (len(keypoints), 2))
        uv = np.clip(uv, 0.0, [cal.width - 1.0, cal.height - 1.0])
        sides[side] = {n: (float(u), float(v)) for n, (u, v) in zip(KEYPOINT_NAMES, uv,
                                                                     strict=True)}
    return Clicks(index, renderer.stamp_ns(index), sides['left'], sides['right'])


def track_rendered(sequence, config: DriverConfig = DriverConfig(),
                   init: str = 'clicks', click_noise_px: float = 2.0,
                   seed: int = 0, held_shape=None) -> SyntheticRun:
    """Render, track and evaluate one synthetic sequence.

    Parameters
    ----------
    sequence : SequenceConfig
        What to render; its ``empty_frames`` leading frames train the background.
    config : DriverConfig
        Its silhouettes' ``background.learn_frames`` is set to the sequence's empty
        frames (at least 1: the ``background`` method then learns the person).
    init : {'clicks', 'auto'}
        Start from simulated clicks on the first person frame, or automatically.
    click_noise_px : float
    seed : int
        Seed of the click noise.
    held_shape : ndarray, shape (n_shape,), optional
        The driver's ``held_shape``: track with this shape instead of fitting it.

    Returns
    -------
    SyntheticRun
    """
    renderer = StereoRenderer(sequence)
    left, right = renderer.calibration
    silhouettes = config.silhouettes
    config = replace(config, silhouettes=replace(silhouettes, background=replace(
        silhouettes.background, learn_frames=max(1, sequence.empty_frames))))
    first = sequence.empty_frames
    clicks = simulated_clicks(renderer, first, click_noise_px, seed) if init == 'clicks' \
        else None
    driver = StereoFrameDriver(default_body(), left, right, config, clicks=clicks,
                               held_shape=held_shape)
    truth, predicted = {}, {}
    states, times, iterations = [], [], []
    ious, used = {'left': [], 'right': []}, []
    for index in range(sequence.frame_count):
        frame = renderer.render_frame(index)
        if frame.keypoints is not None:
            truth[frame.stamp_ns] = frame.keypoints
        start = time.perf_counter()
        result = driver.process(frame.left_raw, frame.right_raw, frame.stamp_ns)
        elapsed = time.perf_counter() - start
        if index < first:
            continue
        states.append(result.state.value)
        times.append(elapsed)
        iterations.append(result.estimate.iterations if result.estimate is not None else 0)
        if result.frame.keypoints is not None:
            predicted[frame.stamp_ns] = result.frame.keypoints
        if frame.keypoints is not None:
            for side, mask, truth_mask in (('left', result.left_mask, frame.left_mask),
                                           ('right', result.right_mask, frame.right_mask)):
                ious[side].append(0.0 if mask is None else iou(mask, truth_mask))
            used.append(result.model_mask is not None and result.model_mask.used)
    truth_table = KeypointTable.from_mapping(truth, source='rendered truth')
    pred_table = (KeypointTable.from_mapping(predicted, source='tracker') if predicted else
                  KeypointTable.from_arrays([], np.zeros((0, 15, 3)), source='tracker'))
    evaluation = evaluate_keypoints(truth_table, pred_table,
                                    segment_truth=segment_lengths(sequence.body))
    return SyntheticRun(evaluation, states, times, iterations, driver.tracker.shape, ious,
                        used)
