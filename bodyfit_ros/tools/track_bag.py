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
from pathlib import Path

from bodyfit_ros.atomic import atomic_directory, write_text_atomic
from bodyfit_ros.errors import InputError
from bodyfit_ros.tools.bag_track import (
    TRACK_COLUMNS,
    add_tracking_arguments,
    evaluation_report,
    track_bag_pairs,
)
from bodyfit_ros.tools.cli import run_tool
from bodyfit_ros.tools.evaluate import resolve_truth, write_keypoints_csv

__all__ = ['TRACK_COLUMNS', 'build_parser', 'main']


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog='track_bag',
        description='Track the person in a stereo rosbag2 bag offline (same core as the '
                    'nodes) and write keypoints.csv.')
    add_tracking_arguments(p)
    p.add_argument('--output', '-o', type=Path, required=True,
                   help='output directory (keypoints.csv, track.csv)')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')
    p.add_argument('--quiet', '-q', action='store_true', help='no progress lines')
    return p


def _main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not args.bag.exists():
        raise InputError(f'no such bag: {args.bag}')
    truth = resolve_truth(args.truth) if args.truth else None
    track = track_bag_pairs(args, progress=None if args.quiet else sys.stderr)
    table = track.keypoint_table('track_bag')
    with atomic_directory(args.output, overwrite=args.overwrite) as out:
        write_keypoints_csv(out / 'keypoints.csv', table)
        lines = [','.join(TRACK_COLUMNS)]
        lines += [f'{f},{s},{st},{it},{inl:.4f},{op:.3f},{c:.6g},{ms:.1f}'
                  for f, s, st, it, inl, op, c, ms in (r.row() for r in track.records)]
        write_text_atomic(out / 'track.csv', '\n'.join(lines) + '\n')
    print(f'wrote {args.output / "keypoints.csv"} ({len(table)} frames)')
    if truth is not None:
        print(evaluation_report(truth, args.output / 'keypoints.csv'))
    return 0


def main(argv=None) -> None:
    """Console-script entry point."""
    sys.exit(run_tool('track_bag', _main, argv))
