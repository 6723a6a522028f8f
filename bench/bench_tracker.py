"""Per-frame cost of the tracker on a rendered sequence (one core).

Renders the ``arms`` motion at 320×240 and 15 fps, initialises from simulated clicks, and
times every later frame's stages separately: stereo (SGBM + sub-pixel refinement),
silhouettes (colour background), building the observations (~4000 points, two
silhouettes' outline rays), and the tracker's LM fit. Prints medians and the LM
iterations per frame, and where the fit's time goes per iteration: the solver's
linearisations at trial states, the re-freezes of the per-fit constants at accepted
states (:meth:`FitProblem.prepare_linearize`), and the rest (steps, tracker overhead).

Run: ``.venv/bin/python bench/bench_tracker.py [--frames 20] [--tracker JSON]``, e.g.
``--tracker '{"iterations_per_round": 2}'`` to time other :class:`TrackerConfig` values.

A tracked sequence is chaotic: a small change of the fit changes the later frames' start
states, and with them which re-tries run, so two configurations are best compared on the
same frames. ``--compare JSON [JSON ...]`` replays the tracked frames (observations and
the tracker's state before each) with every configuration given, and prints per
configuration the fit's median, p90 and mean process time per frame, the LM iterations
and the summed final cost of all frames (lower: the fits went further).
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import copy  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402
from arms_track import start_arms_track  # noqa: E402
from stage_clock import StageClock  # noqa: E402

from bodyfit_ros.driver import DriverConfig, cloud_as_published  # noqa: E402
from bodyfit_ros.fit.problem import FitProblem  # noqa: E402
from bodyfit_ros.fit.tracker import Tracker  # noqa: E402


def _fit_clocks():
    """Clocks of the solver's evaluations (trials, re-freezes) and of the re-tries."""
    return (StageClock(FitProblem, ('linearize', 'prepare_linearize')),
            StageClock(Tracker, ('_unfold_hinges', '_retry_arms')))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=20)
    parser.add_argument('--tracker', default='{}',
                        help='TrackerConfig fields to change, as a JSON object')
    parser.add_argument('--compare', nargs='+', metavar='JSON',
                        help='replay the tracked frames with each of these TrackerConfig '
                        'changes')
    args = parser.parse_args()
    base = DriverConfig()
    driver_config = replace(base, tracking=replace(
        base.tracking, tracker=replace(base.tracking.tracker, **json.loads(args.tracker))))
    driver, to_track = start_arms_track(args.frames, driver_config)
    model = driver.stereo_model
    rows, replay = [], []
    clock, retries = _fit_clocks()
    retried_frames = 0
    for frame in to_track:
        t0 = time.perf_counter()
        cloud = cloud_as_published(driver.stereo.process(model, frame.left_raw,
                                                         frame.right_raw))
        t1 = time.perf_counter()
        left = driver.silhouettes['left'].mask(frame.left_raw)
        right = driver.silhouettes['right'].mask(frame.right_raw)
        t2 = time.perf_counter()
        track_before = copy.deepcopy(driver.tracker._track)
        c3 = time.process_time()
        before = dict(retries.seconds)
        with clock, retries:
            result = driver.tracking.track(model, cloud, left, right, frame.stamp_ns)
        obs, estimate = result.observations, result.estimate
        replay.append((obs, track_before))
        t3 = time.perf_counter() - result.fit_s
        # A re-try that ran spends more than a check (a start fitted at least once).
        retried_frames += any(retries.seconds[name] - before[name] > 2e-3
                              for name in retries.names)
        t4 = time.perf_counter()
        c4 = time.process_time()
        rays = sum(len(r) for r in obs.rays)
        rows.append((t1 - t0, t2 - t1, t3 - t2, t4 - t3, estimate.iterations, len(obs.points),
                     rays, c4 - c3))
    data = np.array(rows)
    ms = 1e3 * np.median(data[:, :4], axis=0)
    print(f'frames: {len(rows)} (320x240, arms, 15 fps), points {int(np.median(data[:, 5]))}, '
          f'outline rays {int(np.median(data[:, 6]))} (two silhouettes)')
    print(f'median per frame: stereo {ms[0]:.1f} ms, silhouettes {ms[1]:.1f} ms, '
          f'observations {ms[2]:.1f} ms, tracker fit {ms[3]:.1f} ms '
          f'(p90 {1e3 * np.percentile(data[:, 3], 90):.1f} ms; process CPU time median '
          f'{1e3 * np.median(data[:, 7]):.1f} ms, less sensitive to a loaded machine)')
    iterations = max(np.sum(data[:, 4]), 1)
    print(f'LM iterations per frame: median {np.median(data[:, 4]):.0f}, '
          f'max {data[:, 4].max():.0f}; ms per iteration '
          f'{1e3 * np.sum(data[:, 3]) / iterations:.1f}')
    trial = clock.seconds['linearize']
    refreeze = clock.seconds['prepare_linearize']
    rest = np.sum(data[:, 3]) - trial - refreeze
    print(f'per iteration: trial linearisations {1e3 * trial / iterations:.1f} ms '
          f'({clock.calls["linearize"] / iterations:.2f} per iteration), re-freezes '
          f'{1e3 * refreeze / iterations:.1f} ms '
          f'({clock.calls["prepare_linearize"] / iterations:.2f}), rest '
          f'{1e3 * rest / iterations:.1f} ms')
    print(f're-tries (folded hinges, arms): {retried_frames} of {len(rows)} frames; they took '
          f'{1e3 * retries.seconds["_unfold_hinges"] / len(rows):.1f} + '
          f'{1e3 * retries.seconds["_retry_arms"] / len(rows):.1f} ms per frame on average '
          f'(of {1e3 * np.mean(data[:, 3]):.1f} ms)')
    print(f'total per frame: {ms.sum():.1f} ms ({1000 / ms.sum():.1f} fps)')
    compare_with_scipy(driver.tracker, obs)
    for changes in args.compare or ():
        compare_on_replay(driver.tracker, replay, changes)


def compare_on_replay(recorded, replay, changes: str) -> None:
    """Every recorded frame fitted from its recorded state with a changed configuration."""
    tracker = Tracker(recorded.body, replace(recorded.config, **json.loads(changes)))
    rows = []
    clock, retries = _fit_clocks()
    for obs, track in replay:
        tracker._track = copy.deepcopy(track)
        c0 = time.process_time()
        with clock, retries:
            estimate = tracker.step(obs, 0)
        rows.append((time.process_time() - c0, estimate.iterations, estimate.cost))
    data = np.array(rows)
    ms = 1e3 * data[:, 0]
    print(f'replayed with {changes}: fit median {np.median(ms):.1f} ms, p90 '
          f'{np.percentile(ms, 90):.1f} ms, mean {ms.mean():.1f} ms (process time); LM '
          f'iterations {data[:, 1].sum():.0f} (median {np.median(data[:, 1]):.0f}); summed '
          f'cost {data[:, 2].sum():.1f}; evaluations: trials {clock.calls["linearize"]} '
          f'({1e3 * clock.seconds["linearize"]:.0f} ms), re-freezes '
          f'{clock.calls["prepare_linearize"]} '
          f'({1e3 * clock.seconds["prepare_linearize"]:.0f} ms); re-tries '
          f'{1e3 * retries.seconds["_unfold_hinges"]:.0f} + '
          f'{1e3 * retries.seconds["_retry_arms"]:.0f} ms in all')


def compare_with_scipy(tracker, obs) -> None:
    """Solve one frame's problem with our LM and with scipy's least_squares (TRF)."""
    import scipy.optimize

    from bodyfit_ros.fit.lm import LMOptions

    pose0 = tracker._track.poses[-1]
    shape = tracker.shape
    terms = tracker.terms(obs, pose0, shape)
    prior = tracker._motion_prior(pose0)

    def build():
        problem = FitProblem(tracker.body, terms, shape, pose_prior=prior)
        problem.prepare(pose0)
        return problem

    problem = build()
    t0 = time.perf_counter()
    ours = problem.solve(pose0, LMOptions(max_iterations=10))
    ours_s = time.perf_counter() - t0

    problem = build()

    def residuals(x):
        parts = [res.residuals / term.sigma for term, res in
                 ((t, t.evaluate(tracker.body, x, shape, False)) for t in problem.terms)]
        parts.append((x - prior.mean) / prior.sigma)
        return np.concatenate(parts)

    def jacobian(x):
        parts = [t.evaluate(tracker.body, x, shape, False).jac_pose / t.sigma
                 for t in problem.terms]
        parts.append(np.diag(1.0 / prior.sigma))
        return np.vstack(parts)

    t0 = time.perf_counter()
    theirs = scipy.optimize.least_squares(residuals, pose0, jac=jacobian, method='trf',
                                          bounds=(problem.lower, problem.upper),
                                          loss='cauchy', f_scale=2.0, max_nfev=20)
    theirs_s = time.perf_counter() - t0
    # Two costs per state: with the constants re-frozen at the state itself (what our
    # rounds compare), and frozen at the start (what scipy's residuals minimise).
    def costs(x):
        refrozen = FitProblem(tracker.body, terms, shape, pose_prior=prior)
        return refrozen.prepare_linearize(x).cost, problem.linearize(x).cost

    print('one frame, same problem (cost re-frozen at the state / frozen at the start): ours '
          f'{1e3 * ours_s:.0f} ms ({ours.iterations} iterations, cost %.1f / %.1f); scipy '
          f'least_squares TRF {1e3 * theirs_s:.0f} ms ({theirs.nfev} evaluations, cost '
          '%.1f / %.1f) from cost %.1f' % (*costs(ours.x), *costs(theirs.x),
                                           problem.linearize(pose0).cost))


if __name__ == '__main__':
    main()
