"""Benchmark of the body model: field + pose Jacobian for 4000 points near the skin.

Single thread (BLAS/OpenMP pinned to one thread before numpy is imported). Points are
sampled on the skin mesh of the default body in a camera-facing pose, 3 m in front of the
camera, with 1 cm of noise, as stereo points would be. Prints the median, 10th and 90th
percentile of the wall-clock time over the repeats of each variant of
:meth:`BodyModel.evaluate`, and the median CPU time (robust to other processes). The last
line evaluates a new state on every call (as the solver does), so it includes the
state's forward kinematics and field plan, which the other lines take from the cache.

Run: ``.venv/bin/python bench/bench_model.py [--repeats 200] [--points 4000]``
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import itertools  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from bodyfit_ros.model import default_body, skin_mesh  # noqa: E402
from bodyfit_ros.model.body import FK_CACHE_SIZE  # noqa: E402


def _points(body, pose, shape, n, rng):
    verts, faces = skin_mesh(body, shape, pose, spacing_m=0.02)
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    k = rng.choice(len(faces), size=n, p=area / area.sum())
    w = rng.dirichlet(np.ones(3), size=n)
    return np.einsum('nk,nki->ni', w, tri[k]) + rng.normal(scale=0.01, size=(n, 3))


def _time(fn, repeats):
    """Wall-clock and CPU milliseconds of each call."""
    fn()
    wall, cpu = np.empty(repeats), np.empty(repeats)
    for i in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall[i], cpu[i] = time.perf_counter() - t0, time.process_time() - c0
    return 1e3 * wall, 1e3 * cpu


def main():
    """Run the benchmark and print one line per variant."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--repeats', type=int, default=200)
    p.add_argument('--points', type=int, default=4000)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--cutoff-d', type=float, default=None,
                   help='metaball cut-off d (default: the model default)')
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    body = default_body()
    if args.cutoff_d is not None:
        body = dataclasses.replace(body, cutoff_d=args.cutoff_d)
    pose = body.rest_pose()
    pose[:6] = [0.1, 0.0, 3.0, np.pi, 0.0, 0.0]
    for name, value in (('l_p_shoulder', 0.6), ('r_r_shoulder', 0.5), ('l_elbow', 0.8),
                        ('r_elbow', 0.3), ('l_p_hip', 0.3), ('l_knee', 0.4), ('waist', 0.1)):
        pose[body.dof_names.index(name)] = value
    shape = body.default_shape()
    pts = _points(body, pose, shape, args.points, rng)
    variants = [
        ('value only', dict(want_grad_x=False, want_jac_pose=False, want_jac_shape=False)),
        ('value + dF/dx', dict(want_grad_x=True, want_jac_pose=False, want_jac_shape=False)),
        ('value + full pose Jacobian', dict(want_grad_x=False, want_jac_pose=True,
                                            want_jac_shape=False)),
        # What the tracker asks for (fit.observations.field_samples without free shape).
        ('value + dF/dx + pose', dict(want_grad_x=True, want_jac_pose=True,
                                      want_jac_shape=False)),
        ('value + dF/dx + pose + shape', dict()),
    ]
    print(f'bench_model: {args.points} points near the skin, {body.n_metaballs} metaballs, '
          f'{body.n_dof} DoF, {body.n_shape} shape coefficients, cutoff_d '
          f'{body.cutoff_d:g}; numpy {np.__version__}, python {platform.python_version()}, '
          f'1 thread, {args.repeats} repeats, load average {os.getloadavg()[0]:.2f}')
    # More states than the body's per-state cache keeps: each call misses it.
    states = [pose + rng.normal(scale=1e-3, size=pose.shape) for _ in range(2 * FK_CACHE_SIZE)]
    calls = [(label, lambda flags=flags: body.evaluate(pts, pose, shape, **flags))
             for label, flags in variants]
    cycle = itertools.cycle(states)
    calls.append(('dF/dx + pose, a new state', lambda: body.evaluate(
        pts, next(cycle), shape, want_jac_shape=False)))
    for label, call in calls:
        ms, cpu = _time(call, args.repeats)
        p10, p50, p90 = np.percentile(ms, [10, 50, 90])
        print(f'  {label:30s} median {p50:5.2f} ms  (p10 {p10:.2f}, p90 {p90:.2f}; '
              f'CPU median {np.median(cpu):.2f} ms)')


if __name__ == '__main__':
    main()
