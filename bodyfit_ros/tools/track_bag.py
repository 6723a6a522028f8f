"""``track_bag``: track a whole recorded bag offline, without DDS.

Reads the stereo pairs of a rosbag2 bag with rosbags and runs them through the same
stereo, silhouette and tracker core the nodes use (:mod:`bodyfit_ros.fit.pipeline`),
then writes ``keypoints.csv`` (DESIGN.md §5) and ``track.csv`` (per-frame state,
iterations, inlier ratio, time) into the output directory, atomically. With ``--truth``
it also prints the evaluator's report. The input is never modified.
"""

from bodyfit_ros.threads import use_one_blas_thread

use_one_blas_thread()   # before numpy is imported (see bodyfit_ros.threads)

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bodyfit_ros.atomic import atomic_directory, write_text_atomic
from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.initialize import load_clicks
from bodyfit_ros.fit.pipeline import PipelineConfig, StereoTrackingPipeline
from bodyfit_ros.model.default_body import default_body
from bodyfit_ros.params_file import frame_config_from, read_node_parameters, tracker_config_from
from bodyfit_ros.tools.bagio import StereoTopics, open_bag
from bodyfit_ros.tools.cli import run_tool
from bodyfit_ros.tools.evaluate import (
    KeypointTable,
    evaluate_keypoints,
    format_report,
    read_keypoints_csv,
    read_shape_yaml,
    resolve_truth,
    write_keypoints_csv,
)

TRACK_COLUMNS = ('frame', 'stamp_ns', 'state', 'iterations', 'inlier_ratio', 'outside_px',
                 'cost', 'time_ms')


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog='track_bag',
        description='Track the person in a stereo rosbag2 bag offline (same core as the '
                    'nodes) and write keypoints.csv.')
    p.add_argument('bag', type=Path, help='rosbag2 directory or a single .mcap file')
    p.add_argument('--output', '-o', type=Path, required=True,
                   help='output directory (keypoints.csv, track.csv)')
    p.add_argument('--init-clicks', type=Path, default=None,
                   help='clicks.yaml: start the track at the clicked pair')
    p.add_argument('--truth', type=Path, default=None,
                   help='truth.csv or its directory: print the evaluation at the end')
    p.add_argument('--namespace', default='/stereo',
                   help='topic namespace of the four stereo topics (default /stereo)')
    p.add_argument('--start', type=int, default=0, help='first left-image index')
    p.add_argument('--stop', type=int, default=None, help='stop before this index')
    p.add_argument('--sync-tolerance-ms', type=float, default=5.0,
                   help='largest left/right stamp difference, ms (0 = exact)')
    p.add_argument('--background-frames', type=int, default=3,
                   help='leading frames learned as the empty background')
    p.add_argument('--no-silhouettes', action='store_true',
                   help='track from stereo points only')
    p.add_argument('--point-residual', choices=('metric', 'algebraic'), default=None,
                   help='residual of stereo points (default: the params file\'s, else metric)')
    p.add_argument('--params-file', type=Path, default=None,
                   help='ROS parameters file (e.g. config/bodyfit.yaml): the tracker_node '
                   'section\'s tracker.* and frame.* settings apply, with the node\'s checks '
                   '(a file without that section, or with parameters tracker_node lacks, is '
                   'refused); --no-silhouettes and --point-residual, when given, override '
                   'them')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')
    p.add_argument('--quiet', '-q', action='store_true', help='no progress lines')
    return p


#: Parameters every ROS 2 node has (a params file may set them for tracker_node).
ROS_BUILTIN_PARAMS = frozenset({'use_sim_time'})


def tracker_node_names() -> set[str] | None:
    """The parameter names tracker_node declares, or None where ROS cannot be imported.

    Without them only the ``tracker.*`` and ``frame.*`` keys of a params file are checked
    (:func:`bodyfit_ros.settings.config_from` refuses unknown ones).
    """
    try:
        from bodyfit_ros.nodes.tracker_node import PARAMS
    except ImportError:
        return None
    return {p.name for p in PARAMS} | ROS_BUILTIN_PARAMS


def _config(args) -> PipelineConfig:
    if args.background_frames < 0:
        raise InputError('--background-frames must be >= 0')
    values = (read_node_parameters(args.params_file, 'tracker_node', tracker_node_names())
              if args.params_file is not None else {})
    tracker, frame = tracker_config_from(values), frame_config_from(values)
    if args.point_residual is not None:
        tracker = replace(tracker, point_kind=args.point_residual)
    if args.no_silhouettes:
        tracker = replace(tracker, use_silhouettes=False, use_coverage=False, use_inside=False)
    masks_used = tracker.use_silhouettes or tracker.use_coverage or tracker.use_inside
    return PipelineConfig(background_frames=args.background_frames,
                          use_silhouettes=masks_used, frame=frame, tracker=tracker)


def track(args, progress=sys.stderr) -> tuple[KeypointTable, list]:
    """Run the pipeline over the bag; returns the keypoints and the per-frame rows."""
    clicks = load_clicks(args.init_clicks) if args.init_clicks else None
    config = _config(args)
    body = default_body()
    topics = StereoTopics.under(args.namespace)
    pipeline = None
    stamps, frames, points, rows = [], [], [], []
    started = time.perf_counter()
    with open_bag(args.bag) as bag:
        pairs = bag.stereo_pairs(topics, int(args.sync_tolerance_ms * 1e6), args.start,
                                 args.stop)
        for pair in pairs:
            if pipeline is None:
                pipeline = StereoTrackingPipeline(body, pair.left_info, pair.right_info,
                                                  config)
            t0 = time.perf_counter()
            if clicks is not None and not pipeline.tracker.initialized \
                    and pair.stamp_ns >= clicks.stamp_ns:
                result = pipeline.initialize_from_clicks(clicks, pair.left, pair.right,
                                                         pair.stamp_ns)
            elif clicks is not None and not pipeline.tracker.initialized:
                # Before the clicked pair: only learn the background.
                pipeline.learn_background(pair.left, pair.right)
                rows.append((pair.index, pair.stamp_ns, 'waiting_for_clicks', 0, 0.0, 0.0,
                             float('nan'), 1e3 * (time.perf_counter() - t0)))
                continue
            else:
                result = pipeline.process(pair.left, pair.right, pair.stamp_ns)
            elapsed_ms = 1e3 * (time.perf_counter() - t0)
            est = result.estimate
            rows.append((pair.index, pair.stamp_ns, est.state.value, est.iterations,
                         est.inlier_ratio, est.outside_px, est.cost, elapsed_ms))
            if est.keypoints is not None:
                stamps.append(pair.stamp_ns)
                frames.append(pair.index)
                points.append(est.keypoints)
            if not args.quiet:
                print(f'frame {pair.index:5d}  {est.state.value:<14s} it {est.iterations:3d}  '
                      f'inliers {est.inlier_ratio:4.0%}  {elapsed_ms:7.0f} ms', file=progress)
    if pipeline is None:
        raise InputError(f'{args.bag}: no stereo pairs on {", ".join(topics.as_tuple())}')
    if not args.quiet:
        total = time.perf_counter() - started
        print(f'{len(rows)} frames in {total:.1f} s', file=progress)
    table = KeypointTable.from_arrays(stamps, np.array(points).reshape(-1, 15, 3), frames,
                                      source='track_bag')
    return table, rows


def _main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not args.bag.exists():
        raise InputError(f'no such bag: {args.bag}')
    truth = resolve_truth(args.truth) if args.truth else None
    table, rows = track(args)
    with atomic_directory(args.output, overwrite=args.overwrite) as out:
        write_keypoints_csv(out / 'keypoints.csv', table)
        lines = [','.join(TRACK_COLUMNS)]
        lines += [f'{f},{s},{st},{it},{inl:.4f},{op:.3f},{c:.6g},{ms:.1f}'
                  for f, s, st, it, inl, op, c, ms in rows]
        write_text_atomic(out / 'track.csv', '\n'.join(lines) + '\n')
    print(f'wrote {args.output / "keypoints.csv"} ({len(table)} frames)')
    if truth is not None:
        truth_csv, shape = truth
        lengths = read_shape_yaml(shape) if shape is not None else None
        result = evaluate_keypoints(read_keypoints_csv(truth_csv),
                                    read_keypoints_csv(args.output / 'keypoints.csv'),
                                    segment_truth=lengths)
        print(format_report(result, str(truth_csv), str(args.output / 'keypoints.csv')))
    return 0


def main(argv=None) -> None:
    """Console-script entry point."""
    sys.exit(run_tool('track_bag', _main, argv))
