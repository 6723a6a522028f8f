"""``refine_shape``: track a recorded bag, refine shape and motion in one batch, write the model.

Stages (each announced on stderr unless ``--quiet``):

1. *track* — the bag loop of ``track_bag`` (:func:`bodyfit_ros.tools.bag_track.track_bag_pairs`:
   the per-frame driver the nodes run), keeping every frame's observations;
2. *refine* — one batch LM over the tracked frames for the shape and every pose
   (:func:`bodyfit_ros.fit.refine.refine_sequence`, paper §4), each frame with the terms the
   tracker built for it; frames whose track was lost are left out and listed (their tracked
   pose is kept, with the refined shape); ``--no-refine`` skips this stage;
2b. with ``--passes 2``, a second pass (the issue's "a second tracking pass with the
   refined shape and a second batch round"): the bag is tracked again by the same driver
   with the batch's shape held from the clicked frame on (the clicks still place the
   first pose; :meth:`bodyfit_ros.fit.tracker.Tracker.hold_shape`), and a second batch
   round starts from that track and shape. Its outputs are the second round's;
   ``track.csv`` and ``keypoints_tracked.csv`` stay the first track's (the track alone).
   Not the default: it measured better on some sequences and worse on others (worse on
   the means of the 640×480 seed-0 and 320×240 sequences, better MPJPE on the demo bag)
   at about twice the time (BENCHMARKS.md, "Session 10");
3. *write* — into ``--output`` atomically (:func:`bodyfit_ros.atomic.atomic_directory`):
   ``keypoints.csv`` (DESIGN.md §5), ``model.yaml``, ``body.urdf``, ``motion.bvh``,
   ``body.ply``, ``refined/`` (rosbag2 MCAP bag of JointState), ``report.html``, and
   ``track.csv`` / ``keypoints_tracked.csv`` (the incremental track alone).

With ``--truth`` the evaluator's summary is printed for the track alone and after the
refinement (with ``--passes 2`` also after the first round and for the second track).
Bad input gives one line on stderr and exit status 2, and no output.
"""

from bodyfit_ros.threads import use_one_blas_thread

use_one_blas_thread()   # before numpy is imported (see bodyfit_ros.threads)

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bodyfit_ros.atomic import atomic_directory, write_text_atomic
from bodyfit_ros.errors import FitError, InputError
from bodyfit_ros.fit.initialize import load_clicks
from bodyfit_ros.fit.refine import RefineConfig, TrackedFrame, refine_sequence
from bodyfit_ros.fit.tracker import TrackState
from bodyfit_ros.tools.bag_track import (
    TRACK_COLUMNS,
    add_tracking_arguments,
    driver_config,
    evaluation_report,
    track_bag_pairs,
)
from bodyfit_ros.tools.bagio import StereoTopics, open_bag
from bodyfit_ros.tools.cli import run_tool
from bodyfit_ros.tools.evaluate import KeypointTable, resolve_truth, write_keypoints_csv
from bodyfit_ros.tools.refine_outputs import write_model_files
from bodyfit_ros.tools.refine_report import (
    ReportData,
    overlay_model,
    report_html,
    sheet_frames,
)
from bodyfit_ros.vision.camera import StereoCameraModel

#: Frame states whose pose goes into the batch (lost frames are left out).
BATCH_STATES = (TrackState.INITIALIZED, TrackState.TRACKING, TrackState.REINITIALIZED)

#: Tracking passes, each followed by a batch round (``--passes``): 1 = track, refine;
#: 2 = then track again with the refined shape held and refine once more.
PASSES = (1, 2)
DEFAULT_PASSES = 1


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog='refine_shape',
        description='Track the person in a stereo rosbag2 bag, refine the body shape and '
                    'every pose in one batch fit, and write the animation model, motion and '
                    'a report.')
    add_tracking_arguments(p)
    p.add_argument('--output', '-o', type=Path, required=True,
                   help='output directory (keypoints.csv, model.yaml, body.urdf, motion.bvh, '
                   'body.ply, refined/, report.html)')
    p.add_argument('--no-refine', action='store_true',
                   help='write the incremental track only (no batch fit)')
    p.add_argument('--refine-iterations', type=int, default=RefineConfig().max_iterations,
                   help='LM steps of the batch fit at most (default %(default)s)')
    p.add_argument('--passes', type=int, choices=PASSES, default=DEFAULT_PASSES,
                   help='tracking passes, each followed by a batch fit: 2 tracks the bag '
                   'again with the refined shape held from the clicked frame on, then '
                   'refines once more (about twice the time, not better everywhere: see '
                   'BENCHMARKS.md; default %(default)s)')
    p.add_argument('--sheet-frames', type=int, default=6,
                   help='frames in the report\'s contact sheet (default 6)')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')
    p.add_argument('--quiet', '-q', action='store_true', help='no progress lines')
    return p


def _check_output(path: Path, overwrite: bool) -> None:
    """Fail before the long run when the output cannot be written."""
    if path.exists() and not overwrite:
        raise FileExistsError(17, 'output exists (use --overwrite)', str(path))
    parent = path.absolute().parent
    existing = parent
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f'cannot write the output directory {path}: {existing} is not a '
                         'writable directory')
    if parent.exists():
        tempfile.TemporaryDirectory(dir=parent).cleanup()


def _check_inputs(args) -> None:
    """Fail before the long run on bad clicks, settings or topics (one line, no output).

    The clicks must name known keypoints inside the images and be for a stereo pair of
    the bag in the range (their ``stamp_ns`` within the sync tolerance of its stamp):
    the live tracker falls back to an automatic start instead, here they are the user's
    explicit start.
    """
    clicks = load_clicks(args.init_clicks) if args.init_clicks else None
    driver_config(args)
    tolerance_ns = int(args.sync_tolerance_ms * 1e6)
    with open_bag(args.bag) as bag:
        pairs = iter(bag.stereo_pairs(StereoTopics.under(args.namespace), tolerance_ns,
                                      args.start, args.stop))
        first = next(pairs, None)
        if first is None:
            raise InputError(f'{args.bag}: no stereo pairs in the range')
        if clicks is None:
            return
        clicks.validate(first.left_info.width, first.left_info.height)
        pair = first
        while pair is not None and pair.stamp_ns < clicks.stamp_ns - tolerance_ns:
            pair = next(pairs, None)
        if pair is None or abs(pair.stamp_ns - clicks.stamp_ns) > tolerance_ns:
            raise InputError(f'clicks: no stereo pair of {args.bag} in the range has the '
                             f'clicked stamp {clicks.stamp_ns} (frame {clicks.frame})')


def _batch_frames(track):
    """The records refined in the batch, and those left out (lost) with a pose."""
    batch, left_out = [], []
    tracker = track.driver.tracker
    for k, record in enumerate(track.records):
        result = record.result
        if not result.has_pose:
            continue
        if result.state in BATCH_STATES and result.observations is not None:
            est = result.estimate
            batch.append((record, TrackedFrame(
                k, tracker.terms(result.observations, est.pose, est.shape), est.pose)))
        else:
            left_out.append(record)
    return batch, left_out


def _without_observations(track) -> None:
    """Drop the frames' observations from ``track``'s records (free them for a next pass)."""
    track.records = [replace(r, result=replace(r.result, observations=None))
                     for r in track.records]


def _say(args, text: str) -> None:
    if not args.quiet:
        print(f'refine_shape: {text}', file=sys.stderr)


def _sheet(args, track, body, shape, pose_of: dict) -> list:
    """``(frame, left, right)`` overlays of frames spread over the sequence."""
    picks = set(sheet_frames(sorted(pose_of), args.sheet_frames))
    stereo, sheet = None, []
    with open_bag(args.bag) as bag:
        pairs = bag.stereo_pairs(StereoTopics.under(args.namespace),
                                 int(args.sync_tolerance_ms * 1e6),
                                 args.start, args.stop)
        for pair in pairs:
            if pair.index not in picks:
                continue
            if stereo is None:
                stereo = StereoCameraModel(pair.left_info, pair.right_info)
            pose = pose_of[pair.index]
            sheet.append((pair.index, overlay_model(pair.left, stereo.left, body, pose, shape),
                          overlay_model(pair.right, stereo.right, body, pose, shape)))
    return sheet


def _main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not args.bag.exists():
        raise InputError(f'no such bag: {args.bag}')
    if args.sheet_frames < 0:
        raise InputError('--sheet-frames must be >= 0')
    if args.no_refine and args.passes > 1:
        raise InputError('--passes 2 refines twice; it cannot go with --no-refine')
    truth = resolve_truth(args.truth) if args.truth else None
    refine_config = RefineConfig(max_iterations=args.refine_iterations)
    _check_output(args.output, args.overwrite)
    _check_inputs(args)

    _say(args, f'tracking {args.bag}')
    progress = None if args.quiet else sys.stderr
    first_track = track = track_bag_pairs(args, keep_observations=True, progress=progress)
    body = track.body
    batch, left_out = _batch_frames(track)
    if not batch:
        raise FitError(f'{args.bag}: no frame was tracked (nothing to refine; '
                       f'{len(track.records)} stereo pairs)')
    tracked_shape = np.median([record.result.estimate.shape for record, _ in batch], axis=0)
    shape = tracked_shape
    lines, records, pose_of = [], [], {}
    between = []                       # (label, KeypointTable) of the passes' in-betweens
    passes = 1 if args.no_refine else args.passes
    for number in range(1, passes + 1):
        label = f' (pass {number})' if passes > 1 else ''
        if number > 1:
            between.append(('after round 1:  ', _keypoints(body, records, pose_of, shape,
                                                           'refine_shape (round 1)')))
            _without_observations(track)
            batch = None
            _say(args, f'tracking {args.bag} again with the refined shape held{label}')
            track = track_bag_pairs(args, keep_observations=True, progress=progress,
                                    held_shape=shape)
            batch, left_out = _batch_frames(track)
            if not batch:
                raise FitError(f'{args.bag}: no frame was tracked in pass {number} '
                               f'(nothing to refine; {len(track.records)} stereo pairs)')
            between.append(('second track:   ', track.keypoint_table(
                'refine_shape (tracked, pass 2)')))
        records = [r for r in track.records if r.result.has_pose]
        start_pose = {r.index: r.result.estimate.pose for r in records}
        pose_of = dict(start_pose)
        frames = np.array([r.index for r, _ in batch])
        tracked_cost = np.array([r.result.estimate.cost for r, _ in batch])
        tracked_inliers = np.array([r.result.estimate.inlier_ratio for r, _ in batch])
        refined_cost, refined_inliers = np.full(len(batch), np.nan), tracked_inliers.copy()
        lines.append(f'{len(track.records)} stereo pairs, {len(records)} with a pose, '
                     f'{len(batch)} in the batch{label}')
        if left_out:
            lines.append(f'left out of the batch (track lost){label}: frames '
                         + ', '.join(str(r.index) for r in left_out))
            _say(args, lines[-1])
        if args.no_refine:
            break
        _say(args, f'refining the shape and {len(batch)} poses in one batch fit{label}')
        cpu0, wall0 = time.process_time(), time.perf_counter()
        result = refine_sequence(body, [frame for _, frame in batch], shape, refine_config)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        shape = result.shape
        for (record, _), pose in zip(batch, result.poses, strict=True):
            pose_of[record.index] = pose
        tracked_cost, refined_cost = result.frame_costs_before, result.frame_costs_after
        tracked_inliers, refined_inliers = result.inlier_ratio_before, result.inlier_ratio_after
        lines.append(f'batch fit{label}: {result.message}')
        lines.append(f'batch fit time{label}: {cpu:.1f} s process time ({wall:.1f} s wall), '
                     f'{1e3 * cpu / len(batch):.0f} ms per frame')
        for line in lines[-2:]:
            _say(args, line)
    if passes > 1:
        lines.append('pass 2 tracked the bag again with the first batch fit\'s shape held; '
                     'the poses and costs shown as tracked are that track\'s, the tracked '
                     'shape the first track\'s')

    stamps = [r.stamp_ns for r in records]
    indices = [r.index for r in records]
    poses = np.array([pose_of[i] for i in indices])
    tracked_table = first_track.keypoint_table('refine_shape (tracked)')
    refined_table = _keypoints(body, records, pose_of, shape, 'refine_shape')
    _say(args, f'writing {args.output}')
    sheet = _sheet(args, track, body, shape, pose_of) if args.sheet_frames else []
    report = ReportData(
        title=f'refine_shape: {args.bag}', frames=frames, tracked_cost=tracked_cost,
        refined_cost=refined_cost, tracked_inliers=tracked_inliers,
        refined_inliers=refined_inliers,
        tracked_poses=np.array([start_pose[i] for i in frames]),
        refined_poses=np.array([pose_of[i] for i in frames]), dof_names=body.dof_names,
        shape_names=body.shape_names, tracked_shape=tracked_shape, refined_shape=shape,
        tracked_segments=body.segment_lengths(tracked_shape),
        refined_segments=body.segment_lengths(shape), sheet=sheet, lines=lines)
    with atomic_directory(args.output, overwrite=args.overwrite) as out:
        write_keypoints_csv(out / 'keypoints.csv', refined_table)
        write_keypoints_csv(out / 'keypoints_tracked.csv', tracked_table)
        rows = [','.join(TRACK_COLUMNS)]
        rows += [f'{f},{s},{st},{it},{inl:.4f},{op:.3f},{c:.6g},{ms:.1f}'
                 for f, s, st, it, inl, op, c, ms in (r.row() for r in first_track.records)]
        write_text_atomic(out / 'track.csv', '\n'.join(rows) + '\n')
        write_model_files(out, body, shape, poses, stamps, tracked_shape, track.frame_id)
        write_text_atomic(out / 'report.html', report_html(report))
    print(f'wrote {args.output} ({len(refined_table)} frames)')
    if truth is not None:
        tracked = evaluation_report(truth, args.output / 'keypoints_tracked.csv')
        print('tracking alone:  ' + tracked.splitlines()[-1])
        for name, table in between:
            print(f'{name} ' + evaluation_report(truth, table).splitlines()[-1])
        if not args.no_refine:
            refined = evaluation_report(truth, args.output / 'keypoints.csv')
            print('after refinement: ' + refined.splitlines()[-1])
    return 0


def _keypoints(body, records, pose_of: dict, shape, source: str) -> KeypointTable:
    """The keypoints of ``records``' frames at ``pose_of[frame]`` and ``shape``."""
    poses = np.array([pose_of[r.index] for r in records])
    return KeypointTable.from_arrays([r.stamp_ns for r in records],
                                     body.keypoints_batch(poses, shape),
                                     [r.index for r in records], source=source)


def main(argv=None) -> None:
    """Console-script entry point."""
    sys.exit(run_tool('refine_shape', _main, argv))


if __name__ == '__main__':
    main()
