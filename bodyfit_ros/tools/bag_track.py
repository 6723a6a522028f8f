"""The offline bag loop shared by ``track_bag`` and ``refine_shape``.

Reads the stereo pairs of a rosbag2 bag (:func:`bodyfit_ros.tools.bagio.open_bag`), runs
each through the per-frame driver the nodes run
(:class:`bodyfit_ros.driver.StereoFrameDriver`) and keeps one :class:`FrameRecord` per
pair. The command-line options both tools take (topics, range, settings) and the
evaluation printout are here too, so the two tools mean the same by them.
"""

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bodyfit_ros.driver import DriverConfig, FrameResult, StereoFrameDriver
from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.initialize import load_clicks
from bodyfit_ros.model.default_body import default_body
from bodyfit_ros.tools.bagio import StereoTopics, open_bag
from bodyfit_ros.tools.evaluate import (
    KeypointTable,
    evaluate_keypoints,
    format_report,
    read_keypoints_csv,
    read_shape_yaml,
)
from bodyfit_ros.tools.node_settings import driver_config_from_file

#: Columns of ``track.csv`` (:meth:`FrameRecord.row`).
TRACK_COLUMNS = ('frame', 'stamp_ns', 'state', 'iterations', 'inlier_ratio', 'outside_px',
                 'cost', 'time_ms')


def add_tracking_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the bag loop: input, clicks, topics, range and settings."""
    parser.add_argument('bag', type=Path, help='rosbag2 directory or a single .mcap file')
    parser.add_argument('--init-clicks', type=Path, default=None,
                        help='clicks.yaml: start the track at the clicked pair')
    parser.add_argument('--truth', type=Path, default=None,
                        help='truth.csv or its directory: print the evaluation at the end')
    parser.add_argument('--namespace', default='/stereo',
                        help='topic namespace of the four stereo topics (default /stereo)')
    parser.add_argument('--start', type=int, default=0, help='first left-image index')
    parser.add_argument('--stop', type=int, default=None, help='stop before this index')
    parser.add_argument('--sync-tolerance-ms', type=float, default=5.0,
                        help='largest left/right stamp difference, ms (0 = exact)')
    parser.add_argument('--background-frames', type=int, default=None,
                        help='leading frames learned as the empty background (default: the '
                        'params file\'s silhouette_node background.learn_frames, else 3)')
    parser.add_argument('--no-silhouettes', action='store_true',
                        help='track from stereo points only')
    parser.add_argument('--point-residual', choices=('metric', 'algebraic'), default=None,
                        help='residual of stereo points (default: the params file\'s, else '
                        'metric)')
    parser.add_argument('--params-file', type=Path, default=None,
                        help='ROS parameters file (e.g. config/bodyfit.yaml): the settings of '
                        'its tracker_node, stereo_node and silhouette_node sections apply; '
                        '--no-silhouettes, --point-residual and --background-frames, when '
                        'given, override them')


def driver_config(args) -> DriverConfig:
    """The driver's settings: the params file's (or the defaults), then the options."""
    config = (driver_config_from_file(args.params_file) if args.params_file is not None
              else DriverConfig())
    tracking, silhouettes = config.tracking, config.silhouettes
    if args.background_frames is not None:
        silhouettes = replace(silhouettes, background=replace(
            silhouettes.background, learn_frames=args.background_frames))
    if args.point_residual is not None:
        tracking = replace(tracking, tracker=replace(tracking.tracker,
                                                     point_kind=args.point_residual))
    use_silhouettes = config.use_silhouettes and not args.no_silhouettes
    return replace(config, tracking=tracking, silhouettes=silhouettes,
                   use_silhouettes=use_silhouettes)


@dataclass(frozen=True)
class FrameRecord:
    """One stereo pair's answer.

    Attributes
    ----------
    index : int
        Left-image index in the bag (``frame`` of keypoints.csv).
    stamp_ns : int
    result : FrameResult
        Its ``observations`` only when the loop was asked to keep them.
    elapsed_ms : float
        Wall time of the driver on this pair.
    """

    index: int
    stamp_ns: int
    result: FrameResult
    elapsed_ms: float

    def row(self) -> tuple:
        """The ``track.csv`` row (:data:`TRACK_COLUMNS`)."""
        est = self.result.estimate
        if est is None:
            return (self.index, self.stamp_ns, self.result.state.value, 0, 0.0, 0.0,
                    float('nan'), self.elapsed_ms)
        return (self.index, self.stamp_ns, self.result.state.value, est.iterations,
                est.inlier_ratio, est.outside_px, est.cost, self.elapsed_ms)


@dataclass
class BagTrack:
    """The track of a whole bag.

    Attributes
    ----------
    records : list of FrameRecord
    driver : StereoFrameDriver
        After the last pair (its tracker builds the frames' terms).
    body : BodyModel
    frame_id : str
        The left camera's frame (the keypoints').
    seconds : float
        Wall time of the loop.
    """

    records: list
    driver: StereoFrameDriver
    body: object
    frame_id: str
    seconds: float

    def keypoint_table(self, source: str) -> KeypointTable:
        """The frames with a pose as a :class:`KeypointTable` (tracked keypoints)."""
        kept = [r for r in self.records if r.result.keypoints is not None]
        return KeypointTable.from_arrays([r.stamp_ns for r in kept],
                                         np.array([r.result.keypoints for r in kept])
                                         .reshape(-1, 15, 3),
                                         [r.index for r in kept], source=source)


def track_bag_pairs(args, keep_observations: bool = False, progress=sys.stderr,
                    held_shape: np.ndarray | None = None) -> BagTrack:
    """Run the driver over the bag of ``args`` (the :func:`add_tracking_arguments`).

    Parameters
    ----------
    args : argparse.Namespace
    keep_observations : bool
        Keep every frame's observations in its record (the batch refinement needs them).
    progress : file or None
        Per-frame lines (None: silent).
    held_shape : ndarray, shape (n_shape,), optional
        Track with this shape held (the driver's ``held_shape``: ``refine_shape``'s
        second pass) instead of fitting it on the first frame.

    Returns
    -------
    BagTrack

    Raises
    ------
    InputError
        The bag has no stereo pairs on the topics.
    """
    clicks = load_clicks(args.init_clicks) if args.init_clicks else None
    config = driver_config(args)
    body = default_body()
    topics = StereoTopics.under(args.namespace)
    driver, frame_id, records = None, '', []
    started = time.perf_counter()
    try:
        with open_bag(args.bag) as bag:
            pairs = bag.stereo_pairs(topics, int(args.sync_tolerance_ms * 1e6), args.start,
                                     args.stop)
            following = next(pairs, None)
            while following is not None:
                # One pair ahead: its stereo runs in the driver's worker while this one is
                # tracked (the same results; StereoFrameDriver.process's next_pair).
                pair, following = following, next(pairs, None)
                if driver is None:
                    driver = StereoFrameDriver(body, pair.left_info, pair.right_info, config,
                                               clicks=clicks, held_shape=held_shape)
                    frame_id = pair.left_info.frame_id
                ahead = (None if following is None
                         else (following.left, following.right, following.stamp_ns))
                t0 = time.perf_counter()
                result = driver.process(pair.left, pair.right, pair.stamp_ns,
                                        frame_id=pair.left_info.frame_id,
                                        next_pair=ahead).frame
                elapsed_ms = 1e3 * (time.perf_counter() - t0)
                if not keep_observations:
                    result = replace(result, observations=None)
                records.append(FrameRecord(pair.index, pair.stamp_ns, result, elapsed_ms))
                if progress is not None:
                    _print_frame(records[-1], progress)
    finally:
        if driver is not None:
            driver.close()
    if driver is None:
        raise InputError(f'{args.bag}: no stereo pairs on {", ".join(topics.as_tuple())}')
    seconds = time.perf_counter() - started
    if progress is not None:
        print(f'{len(records)} frames in {seconds:.1f} s', file=progress)
    return BagTrack(records, driver, body, frame_id, seconds)


def _print_frame(record: FrameRecord, progress) -> None:
    result, est = record.result, record.result.estimate
    for problem in result.problems:
        print(f'frame {record.index:5d}  {problem.severity.value}: {problem.message}',
              file=progress)
    iterations = est.iterations if est is not None else 0
    inliers = est.inlier_ratio if est is not None else 0.0
    print(f'frame {record.index:5d}  {result.state.value:<14s} it {iterations:3d}  '
          f'inliers {inliers:4.0%}  {record.elapsed_ms:7.0f} ms', file=progress)


def evaluation_report(truth, keypoints: Path | KeypointTable) -> str:
    """The evaluator's report of keypoints against ``(truth.csv, shape.yaml|None)``.

    ``keypoints`` is a keypoints.csv or a table in memory (named by its ``source``).
    """
    truth_csv, shape = truth
    lengths = read_shape_yaml(shape) if shape is not None else None
    if isinstance(keypoints, KeypointTable):
        pred, name = keypoints, keypoints.source
    else:
        pred, name = read_keypoints_csv(keypoints), str(keypoints)
    result = evaluate_keypoints(read_keypoints_csv(truth_csv), pred, segment_truth=lengths)
    return format_report(result, str(truth_csv), name)
