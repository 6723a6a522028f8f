"""``track_bag``: track a whole recorded bag offline, without DDS.

Reads the stereo pairs of a rosbag2 bag with rosbags and runs them through the per-frame
driver the nodes run (:class:`bodyfit_ros.driver.StereoFrameDriver`: stereo_node's
stereo stage, silhouette_node's silhouettes, tracker_node's tracking), then writes
``keypoints.csv`` (DESIGN.md §5) and ``track.csv`` (per-frame status, iterations, inlier
ratio, time) into the output directory, atomically. ``--params-file`` takes the settings
of the three nodes' sections, so a file tuned here means the same live. With ``--truth``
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
from bodyfit_ros.driver import DriverConfig, StereoFrameDriver
from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.initialize import load_clicks
from bodyfit_ros.model.default_body import default_body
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
from bodyfit_ros.tools.node_settings import driver_config_from_file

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
    p.add_argument('--background-frames', type=int, default=None,
                   help='leading frames learned as the empty background (default: the '
                   'params file\'s silhouette_node background.learn_frames, else 3)')
    p.add_argument('--no-silhouettes', action='store_true',
                   help='track from stereo points only')
    p.add_argument('--point-residual', choices=('metric', 'algebraic'), default=None,
                   help='residual of stereo points (default: the params file\'s, else metric)')
    p.add_argument('--params-file', type=Path, default=None,
                   help='ROS parameters file (e.g. config/bodyfit.yaml): the settings of its '
                   'tracker_node, stereo_node and silhouette_node sections apply; '
                   '--no-silhouettes, --point-residual and --background-frames, when '
                   'given, override them')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')
    p.add_argument('--quiet', '-q', action='store_true', help='no progress lines')
    return p


def _config(args) -> DriverConfig:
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


def track(args, progress=sys.stderr) -> tuple[KeypointTable, list]:
    """Run the driver over the bag; returns the keypoints and the per-frame rows."""
    clicks = load_clicks(args.init_clicks) if args.init_clicks else None
    config = _config(args)
    body = default_body()
    topics = StereoTopics.under(args.namespace)
    driver = None
    stamps, frames, points, rows = [], [], [], []
    started = time.perf_counter()
    with open_bag(args.bag) as bag:
        pairs = bag.stereo_pairs(topics, int(args.sync_tolerance_ms * 1e6), args.start,
                                 args.stop)
        for pair in pairs:
            if driver is None:
                driver = StereoFrameDriver(body, pair.left_info, pair.right_info, config,
                                           clicks=clicks)
            t0 = time.perf_counter()
            result = driver.process(pair.left, pair.right, pair.stamp_ns,
                                    frame_id=pair.left_info.frame_id).frame
            elapsed_ms = 1e3 * (time.perf_counter() - t0)
            est = result.estimate
            if est is None:
                rows.append((pair.index, pair.stamp_ns, result.state.value, 0, 0.0, 0.0,
                             float('nan'), elapsed_ms))
            else:
                rows.append((pair.index, pair.stamp_ns, result.state.value, est.iterations,
                             est.inlier_ratio, est.outside_px, est.cost, elapsed_ms))
            if result.keypoints is not None:
                stamps.append(pair.stamp_ns)
                frames.append(pair.index)
                points.append(result.keypoints)
            if not args.quiet:
                for problem in result.problems:
                    print(f'frame {pair.index:5d}  {problem.severity.value}: '
                          f'{problem.message}', file=progress)
                iterations = est.iterations if est is not None else 0
                inliers = est.inlier_ratio if est is not None else 0.0
                print(f'frame {pair.index:5d}  {result.state.value:<14s} it {iterations:3d}  '
                      f'inliers {inliers:4.0%}  {elapsed_ms:7.0f} ms', file=progress)
    if driver is None:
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
