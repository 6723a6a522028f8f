"""Cost of ``refine_shape`` on a bag: total, per stage and frame, batch LM step, memory.

Runs the tool itself (in this process, so every stage can be clocked) on a bag with its
clicks, and reports

- the total wall and process time of the run, and per frame of each stage: reading the
  bag (what is left of the track loop), stereo, silhouettes, building the observations,
  the tracker's fit, the batch fit, and writing the outputs and the report;
- the batch fit's LM steps, and where its time goes (re-frozen evaluations of all frames'
  terms, the Jacobian products and arrow-matrix assembly, the Schur solves);
- the peak resident memory of the process (``ru_maxrss``);
- with ``--steps 30,60,120``: the time of one batch LM step on the first F batch frames
  of the same bag (tracked once more, with the observations kept): the re-frozen
  evaluation of all F frames' terms with their Jacobians (what every trial state costs,
  :meth:`BatchProblem.prepare_linearize`), the Jacobian products and the arrow normal
  matrix (an accepted state's), and the damped Schur solve. It should grow about
  linearly with F.

With ``--accuracy`` instead (no BAG): the rendered sequences of ``bench_accuracy.py``
(``--size``, ``--seed``, ``--only``), each tracked once in memory by the driver, then
refined by every ``--refine`` configuration (:class:`RefineConfig` changes as JSON; the
defaults when none is given); MPJPE, PA-MPJPE and limb-length error of the track and of
every refinement, with the batch fit's process time per frame. With ``--passes 2`` (the
default) each refinement is followed by ``refine_shape --passes 2``'s second pass: the
sequence tracked again by the driver with the refined shape held (rows ``track2 k``,
the tracking's process time per frame) and a second batch round from that track and
shape (``refine2 k``; ``refine2c k``: the same round with its shape pull centred on the
first track's shape instead of the first round's).

Run: ``.venv/bin/python bench/bench_refine.py BAG --clicks CLICKS [--truth DIR]
[--stop N] [--steps 30,60,120] [--repeats 2]``; BAG and ``--stop`` as for ``refine_shape``
(``--stop`` before that left-image index). ``.venv/bin/python bench/bench_refine.py
--accuracy [--size 640x480] [--seed 0] [--refine JSON ...] [--passes 2]
[--held-control]``.
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from bench_accuracy import sequences  # noqa: E402
from stage_clock import StageClock  # noqa: E402

import bodyfit_ros.driver.tracking as tracking_module  # noqa: E402
import bodyfit_ros.tools.refine_shape as tool  # noqa: E402
from bodyfit_ros.driver.stages import CameraSilhouette, StereoStage  # noqa: E402
from bodyfit_ros.fit.block_normal import ArrowNormalMatrix  # noqa: E402
from bodyfit_ros.fit.refine import BatchProblem, RefineConfig, refine_sequence  # noqa: E402
from bodyfit_ros.fit.tracker import Tracker  # noqa: E402
from bodyfit_ros.model.default_body import default_body  # noqa: E402
from bodyfit_ros.synth import StereoRenderer, segment_lengths  # noqa: E402
from bodyfit_ros.tools.bag_track import track_bag_pairs  # noqa: E402
from bodyfit_ros.tools.evaluate import KeypointTable, evaluate_keypoints  # noqa: E402
from bodyfit_ros.tools.synthetic_eval import simulated_clicks  # noqa: E402


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_refine(bag: Path, clicks: Path, truth: Path | None, stop: int | None,
               passes: int | None = None) -> None:
    """``refine_shape`` on the bag with every stage clocked; prints the table.

    ``passes``: ``refine_shape --passes`` (None: the tool's default); with two, the track
    stages and the batch fit are the sums over both passes.
    """
    clocks = [
        StageClock(StereoStage, ('process',), clock=time.process_time),
        StageClock(CameraSilhouette, ('mask',), clock=time.process_time),
        StageClock(tracking_module, ('build_frame_observations',), clock=time.process_time),
        StageClock(Tracker, ('step', 'start_from_keypoints'), clock=time.process_time),
        StageClock(tool, ('track_bag_pairs', 'refine_sequence'), clock=time.process_time),
        StageClock(BatchProblem, ('prepare_linearize', '_assemble'), clock=time.process_time),
        StageClock(ArrowNormalMatrix, ('solve',), clock=time.process_time),
    ]
    results = []
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        for clock in clocks:
            stack.enter_context(clock)
        clocked = tool.refine_sequence

        def keep(*args, **kwargs):
            results.append(clocked(*args, **kwargs))
            return results[-1]

        tool.refine_sequence = keep            # the clocks restore the original
        argv = [str(bag), '--init-clicks', str(clicks), '--output', str(Path(tmp) / 'out'),
                '--quiet']
        argv += ['--truth', str(truth)] if truth else []
        argv += ['--stop', str(stop)] if stop is not None else []
        argv += ['--passes', str(passes)] if passes is not None else []
        wall0, cpu0 = time.perf_counter(), time.process_time()
        status = tool._main(argv)
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    if status:
        sys.exit(f'refine_shape exited {status}')
    seconds = {}
    for clock in clocks:
        seconds.update(clock.seconds)
    rounds = len(results) or 1
    # Per frame of a pass: the stereo stage runs once a pair and pass.
    frames = (clocks[0].calls['process'] or 1) // rounds
    batch_frames = len(results[0].indices)
    track = seconds['track_bag_pairs']
    staged = {
        'stereo': seconds['process'],
        'silhouettes': seconds['mask'],
        'observations': seconds['build_frame_observations'],
        'tracker fit': seconds['step'] + seconds['start_from_keypoints'],
    }
    staged['bag reading, driver rest'] = track - sum(staged.values())
    staged['batch fit'] = seconds['refine_sequence']
    staged['write, report, checks'] = cpu - track - seconds['refine_sequence']
    print(f'{bag}: {frames} stereo pairs tracked, {batch_frames} in the batch'
          + (f'; {rounds} passes (totals summed over them, per frame = per pass)'
             if rounds > 1 else ''))
    print(f'total: {wall:.1f} s wall, {cpu:.1f} s process time; peak RSS '
          f'{_peak_rss_mb():.0f} MB')
    print(f'{"stage (process time)":<28s} {"total s":>8s} {"ms/frame":>9s}')
    for name, value in staged.items():
        per = batch_frames if name == 'batch fit' else frames
        per *= 1 if name.startswith('write') else rounds
        print(f'{name:<28s} {value:8.1f} {1e3 * value / per:9.0f}')
    for number, result in enumerate(results, 1):
        print(f'batch fit, round {number}: {result.message}')
    steps = max(sum(result.iterations for result in results), 1)
    print(f'  per accepted step ({steps}): {seconds["refine_sequence"] / steps:.2f} s;'
          f' re-frozen evaluations {seconds["prepare_linearize"]:.1f} s '
          f'({clocks[5].calls["prepare_linearize"]} calls), Jacobian products and '
          f'assembly {seconds["_assemble"]:.1f} s, Schur solves {seconds["solve"]:.2f} s '
          f'({clocks[6].calls["solve"]})')


def step_times(bag: Path, clicks: Path, sizes: list, repeats: int) -> None:
    """One batch LM step's parts on the first F batch frames of the bag."""
    args = tool.build_parser().parse_args([str(bag), '--init-clicks', str(clicks),
                                           '--output', '/nonexistent'])
    track = track_bag_pairs(args, keep_observations=True, progress=None)
    batch, _ = tool._batch_frames(track)
    frames = [frame for _, frame in batch]
    shape0 = np.median([record.result.estimate.shape for record, _ in batch], axis=0)
    print(f'batch LM step, first F of {len(frames)} tracked frames (process time, best of '
          f'{repeats}):')
    print(f'{"F":>4s} {"re-freeze s":>11s} {"normal s":>9s} {"solve s":>8s} {"step s":>7s} '
          f'{"ms/frame":>9s}')
    for size in sizes:
        if size > len(frames):
            print(f'{size:4d}  (only {len(frames)} frames tracked)')
            continue
        problem = BatchProblem(track.body, frames[:size], shape0, RefineConfig())
        rng = np.random.default_rng(0)
        best = None
        for _ in range(repeats):
            # A new state each time, as a trial is (the same state reuses its evaluation).
            x = np.clip(problem.x0 + rng.normal(0.0, 1e-3, problem.x0.size), problem.lower,
                        problem.upper)
            t0 = time.process_time()
            lin = problem.prepare_linearize(x)
            t1 = time.process_time()
            gradient, normal = lin.gradient, lin.normal
            t2 = time.process_time()
            step = normal.solve(normal.diagonal() + 1e-9, -gradient)
            t3 = time.process_time()
            times = (t1 - t0, t2 - t1, t3 - t2)
            best = times if best is None or sum(times) < sum(best) else best
        assert np.all(np.isfinite(step))
        total = sum(best)
        print(f'{size:4d} {best[0]:11.2f} {best[1]:9.2f} {best[2]:8.3f} {total:7.2f} '
              f'{1e3 * total / size:9.0f}')
    print(f'peak RSS {_peak_rss_mb():.0f} MB')


def _track_in_memory(sequence, seed: int, held_shape=None):
    """Track a rendered sequence with the driver; ``(track, truth table)``.

    ``track`` has what :func:`refine_shape._batch_frames` reads (records with their
    results, the driver). ``held_shape``: the driver holds it (the second pass).
    """
    from types import SimpleNamespace

    from bodyfit_ros.driver import DriverConfig, StereoFrameDriver
    config = DriverConfig()
    config = replace(config, silhouettes=replace(config.silhouettes, background=replace(
        config.silhouettes.background, learn_frames=max(1, sequence.empty_frames))))
    renderer = StereoRenderer(sequence)
    clicks = simulated_clicks(renderer, sequence.empty_frames, 2.0, seed)
    driver = StereoFrameDriver(default_body(), *renderer.calibration, config, clicks=clicks,
                               held_shape=held_shape)
    truth, records = {}, []
    for index in range(sequence.frame_count):
        frame = renderer.render_frame(index)
        if frame.keypoints is not None:
            truth[frame.stamp_ns] = frame.keypoints
        result = driver.process(frame.left_raw, frame.right_raw, frame.stamp_ns).frame
        records.append(SimpleNamespace(index=index, stamp_ns=frame.stamp_ns, result=result))
    return (SimpleNamespace(records=records, driver=driver),
            KeypointTable.from_mapping(truth, source='rendered truth'))


def _refined_rows(body, batch, shape0, changes, truth, segments, label: str,
                  shape_centre=None):
    """One batch round over ``batch``; its row and result."""
    frames = [frame for _, frame in batch]
    stamps = [record.stamp_ns for record, _ in batch]
    cpu = time.process_time()
    result = refine_sequence(body, frames, shape0, RefineConfig(**changes),
                             shape_centre=shape_centre)
    cpu = (time.process_time() - cpu) / len(frames)
    table = KeypointTable.from_arrays(
        stamps, body.keypoints_batch(result.poses, result.shape), source=label)
    return (label, evaluate_keypoints(truth, table, segments), result.iterations, cpu), result


def _track_row(batch, truth, segments, label: str, cpu: float):
    """The row of a track's batch frames (their tracked keypoints)."""
    tracked = KeypointTable.from_arrays(
        [record.stamp_ns for record, _ in batch],
        np.array([record.result.keypoints for record, _ in batch]), source=label)
    return (label, evaluate_keypoints(truth, tracked, segments), 0, cpu)


def accuracy(size: str, seed: int, only: str, configs: list, passes: int = 2,
             held_control: bool = False) -> None:
    """Track and refine the rendered sequences; one line per sequence and configuration.

    With ``passes`` 2 every refinement's shape is held by a second track of the sequence
    (the driver's ``held_shape``, as ``refine_shape --passes 2``), refined once more.
    The ``s/frame`` column is the batch fit's process time per batch frame, for the
    tracks the tracking's (rendering included) per rendered frame. ``held_control``
    adds the row ``track held``: the sequence tracked with the first track's own shape
    held (what holding a shape changes by itself, apart from the refined shape).
    """
    width, height = (int(v) for v in size.lower().split('x'))
    print(f'rendered {width}x{height}, click seed {seed}, passes {passes}; refine '
          'configurations: ' + '; '.join(f'{k}: {c}' for k, c in enumerate(configs)))
    print(f'{"sequence":<34s} {"variant":<10s} {"MPJPE":>7s} {"PA-MPJPE":>9s} {"limb %":>7s} '
          f'{"steps":>6s} {"s/frame":>8s}')
    scores = {}
    body = default_body()
    for name, sequence in sequences(False, width, height):
        if only not in name:
            continue
        cpu = time.process_time()
        track, truth = _track_in_memory(sequence, seed)
        cpu = (time.process_time() - cpu) / sequence.frame_count
        segments = segment_lengths(sequence.body)
        batch, _ = tool._batch_frames(track)
        shape0 = np.median([record.result.estimate.shape for record, _ in batch], axis=0)
        rows = [_track_row(batch, truth, segments, 'track', cpu)]
        if held_control:
            cpu = time.process_time()
            control, _ = _track_in_memory(sequence, seed, held_shape=shape0)
            cpu = (time.process_time() - cpu) / sequence.frame_count
            rows.append(_track_row(tool._batch_frames(control)[0], truth, segments,
                                   'track held', cpu))
            del control
        for k, changes in enumerate(configs):
            row, result = _refined_rows(body, batch, shape0, changes, truth, segments,
                                        f'refine {k}')
            rows.append(row)
            if passes < 2:
                continue
            cpu = time.process_time()
            track2, _ = _track_in_memory(sequence, seed, held_shape=result.shape)
            cpu = (time.process_time() - cpu) / sequence.frame_count
            batch2, _ = tool._batch_frames(track2)
            rows.append(_track_row(batch2, truth, segments, f'track2 {k}', cpu))
            rows.append(_refined_rows(body, batch2, result.shape, changes, truth, segments,
                                      f'refine2 {k}')[0])
            rows.append(_refined_rows(body, batch2, result.shape, changes, truth, segments,
                                      f'refine2c {k}', shape_centre=shape0)[0])
            del track2, batch2
        for variant, e, steps, cpu in rows:
            scores.setdefault(variant, []).append(
                (e.mpjpe_mm, e.pa_mpjpe_mm, e.limb_length_error_pct))
            print(f'{name:<34s} {variant:<10s} {e.mpjpe_mm:7.1f} {e.pa_mpjpe_mm:9.1f} '
                  f'{e.limb_length_error_pct:7.2f} {steps:6d} {cpu:8.2f}', flush=True)
    for variant, values in scores.items():
        mean = np.mean(values, axis=0)
        print(f'{"mean":<34s} {variant:<10s} {mean[0]:7.1f} {mean[1]:9.1f} {mean[2]:7.2f}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bag', type=Path, nargs='?')
    parser.add_argument('--clicks', type=Path)
    parser.add_argument('--truth', type=Path, default=None)
    parser.add_argument('--stop', type=int, default=None,
                        help='refine_shape --stop: before this left-image index')
    parser.add_argument('--steps', default='',
                        help='comma list of batch sizes F for the LM step timing')
    parser.add_argument('--repeats', type=int, default=2)
    parser.add_argument('--no-run', action='store_true', help='only the step timing')
    parser.add_argument('--accuracy', action='store_true',
                        help='track and refine the rendered sequences instead of a bag')
    parser.add_argument('--size', default='640x480')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--only', default='')
    parser.add_argument('--refine', nargs='*', default=['{}'],
                        help='RefineConfig changes as JSON objects, one refinement each')
    parser.add_argument('--held-control', action='store_true',
                        help='--accuracy: also track with the first track\'s own shape held')
    parser.add_argument('--passes', type=int, choices=(1, 2), default=None,
                        help='--accuracy: 2 (the default there) = also the second pass of '
                        'every refinement; BAG: refine_shape --passes (default: the tool\'s)')
    args = parser.parse_args()
    if args.accuracy:
        accuracy(args.size, args.seed, args.only, [json.loads(c) for c in args.refine],
                 2 if args.passes is None else args.passes, args.held_control)
        return
    if args.bag is None or args.clicks is None:
        parser.error('BAG and --clicks are required (or --accuracy)')
    if not args.no_run:
        run_refine(args.bag, args.clicks, args.truth, args.stop, args.passes)
    if args.steps:
        step_times(args.bag, args.clicks, [int(v) for v in args.steps.split(',')],
                   args.repeats)


if __name__ == '__main__':
    main()
