"""Per-iteration cost of the silhouette-ray terms and the two small priors (one core).

Renders the ``arms`` motion at 320×240 (as ``bench/bench_tracker.py`` does), tracks a few
frames, and takes the last frame's terms at the tracker's state: the outline rays
(:class:`SilhouetteObservations`), the coverage rays (``must_hit``, spread over the
silhouettes),
:class:`InsideSilhouette` and :class:`Interpenetration`. Every repeat moves to a new state
near the tracked one (as an LM trial does) and first computes the kinematics there
(``metaball_ellipsoids``, ``joint_frames``, which other terms share), untimed; then it times
what one LM iteration asks of these terms: each ray term's quadratics at the new state, its
global search (``stage``) and a trial cost (``cost_residuals``), and one evaluation of each
prior. Prints the median CPU time (``time.process_time``) of every function, and the sum per
iteration.

Run: ``.venv/bin/python bench/bench_rays.py [--frames 6] [--repeats 200]``
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from arms_track import start_arms_track  # noqa: E402

from bodyfit_ros.fit.inside import InsideSilhouette  # noqa: E402
from bodyfit_ros.fit.interpenetration import Interpenetration  # noqa: E402
from bodyfit_ros.fit.observations import SilhouetteObservations  # noqa: E402
from bodyfit_ros.fit.rays import (  # noqa: E402
    field_along_rays,
    newton_along_rays,
    ray_quadratics,
    search_along_rays,
)


def tracked_frame(frames: int):
    """The body and state after tracking ``frames`` rendered frames, and the last terms."""
    driver, to_track = start_arms_track(frames)
    for frame in to_track:
        obs = driver.process(frame.left_raw, frame.right_raw, frame.stamp_ns).observations
    tracker = driver.tracker
    pose, shape = tracker._track.poses[-1], tracker.shape
    # Coverage rays spread over the whole silhouettes (without a pose): the tracker picks
    # those the model leaves uncovered, which at a converged state can be none.
    return tracker.body, pose, shape, tracker.terms(obs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=6)
    parser.add_argument('--repeats', type=int, default=200)
    args = parser.parse_args()
    body, pose, shape, terms = tracked_frame(args.frames)
    silhouette = next(t for t in terms if isinstance(t, SilhouetteObservations)
                      and not t.must_hit)
    coverage = next(t for t in terms if isinstance(t, SilhouetteObservations) and t.must_hit)
    inside = next(t for t in terms if isinstance(t, InsideSilhouette))
    interpenetration = next(t for t in terms if isinstance(t, Interpenetration))
    # Frozen as in a fit (metric scale, search start) at the tracked state.
    silhouette = silhouette.prepare(body, pose, shape)
    coverage = coverage.prepare(body, pose, shape)
    rng = np.random.default_rng(0)
    steps = 0.003 * rng.standard_normal((args.repeats + 1, len(pose)))
    quadratics = {}

    def at_state(k):
        state = pose + steps[k]
        body.metaball_ellipsoids(state, shape)           # shared kinematics, untimed
        body.joint_frames(state, shape)
        return state

    timings = {}

    def clock(name, fn):
        c0 = time.process_time()
        value = fn()
        timings.setdefault(name, []).append(time.process_time() - c0)
        return value

    for k in range(args.repeats + 1):
        state = at_state(k)
        for label, term in (('silhouette', silhouette), ('coverage', coverage)):
            rays = term.rays
            q = clock(f'{label}: ray_quadratics (new state)',
                      lambda rays=rays, state=state: ray_quadratics(body, rays, state, shape))
            quadratics[label] = q
            t = clock(f'{label}: search_along_rays', lambda q=q: search_along_rays(q, 4))
            clock(f'{label}: field_along_rays (R,), derivatives',
                  lambda q=q, t=t: field_along_rays(q, t))
            clock(f'{label}: field_along_rays (R,), value', lambda q=q, t=t:
                  field_along_rays(q, t, derivatives=False))
            clock(f'{label}: newton_along_rays, 3 steps', lambda q=q, t=t:
                  newton_along_rays(q, t, 3))
        # What an LM iteration asks: a re-freeze (stage) and a trial cost, each at its own
        # state (so each computes its quadratics), and one evaluation of each prior.
        for label, term in (('silhouette', silhouette), ('coverage', coverage)):
            clock(f'{label}: stage', lambda term=term, state=state: term.stage(body, state, shape))
        state = at_state(k)
        state = state + 1e-4
        body.metaball_ellipsoids(state, shape)
        body.joint_frames(state, shape)
        for label, term in (('silhouette', silhouette), ('coverage', coverage)):
            clock(f'{label}: cost_residuals', lambda term=term, state=state:
                  term.cost_residuals(body, state, shape))
        clock('InsideSilhouette.evaluate', lambda state=state:
              inside.evaluate(body, state, shape, False))
        clock('Interpenetration.evaluate', lambda state=state:
              interpenetration.evaluate(body, state, shape, False))
    q = quadratics['silhouette']
    print(f'bench_rays: {len(silhouette)} outline rays ({len(q.ray)} pairs), '
          f'{len(coverage)} coverage rays ({len(quadratics["coverage"].ray)} pairs), '
          f'{body.n_metaballs} metaballs; {args.repeats} repeats, 1 thread, load average '
          f'{os.getloadavg()[0]:.2f}; median process time:')
    medians = {name: 1e3 * np.median(values[1:]) for name, values in timings.items()}
    for name, ms in medians.items():
        print(f'  {name:48s} {ms:6.3f} ms')
    per_iteration = sum(medians[f'{label}: {what}'] for label in ('silhouette', 'coverage')
                        for what in ('stage', 'cost_residuals'))
    per_iteration += medians['InsideSilhouette.evaluate'] + medians['Interpenetration.evaluate']
    print(f'  {"per LM iteration (stage + cost_residuals, priors)":48s} {per_iteration:6.3f} ms')


if __name__ == '__main__':
    main()
