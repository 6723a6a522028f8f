"""Diagnose the batch refinement on cached tracks (``bench/refine_cache.py``).

For every cached sequence and every ``--refine`` configuration (:class:`RefineConfig`
changes as JSON): MPJPE, PA-MPJPE and limb-length error of the track and of the
refinement, and with ``--terms`` the batch cost term by term (every observation type summed
over the frames, the smoothness, the anchor and the shape pull) at the tracked state and
at the refined one. ``--oracle`` also fits every frame's pose to the true keypoints (the
tracked shape held) and reports the batch cost there: an objective whose minimum lies near
the truth costs less there than at the track. ``--segments`` prints every row's signed
segment-length errors (where the joints between parts moved).

Run: ``PYTHONPATH=.:bench .venv/bin/python bench/refine_diagnose.py out/diag/*_640x480_s0.pkl
--refine '{}' '{"length_sigma": 0.01}' [--terms] [--oracle] [--segments]``.
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import json  # noqa: E402
import pickle  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from bodyfit_ros.fit.lm import LMOptions  # noqa: E402
from bodyfit_ros.fit.refine import BatchProblem, RefineConfig  # noqa: E402
from bodyfit_ros.model.default_body import default_body  # noqa: E402
from bodyfit_ros.tools.evaluate import KeypointTable, evaluate_keypoints  # noqa: E402


def score(body, data, poses, shape):
    table = KeypointTable.from_arrays(data['stamps'], body.keypoints_batch(poses, shape),
                                      source='pred')
    e = evaluate_keypoints(data['truth'], table, data['segments'])
    signed = {s: 100.0 * (e.segment_pred_m[s] - t) / t for s, t in e.segment_true_m.items()
              if s in e.segment_errors_pct}
    return e.mpjpe_mm, e.pa_mpjpe_mm, e.limb_length_error_pct, signed


def breakdown(problem, x) -> dict:
    """Batch cost by term at ``x`` (the frames' terms re-frozen there)."""
    problem.prepare_linearize(x)
    out = {}
    for stats in problem.frame_statistics(x):
        for name, s in stats.items():
            out[name] = out.get(name, 0.0) + s.cost
    poses, shape = problem.layout.unpack(x)
    out['smooth'] = 0.5 * float(np.sum((np.diff(poses, axis=0) / problem.smooth_sigma) ** 2))
    out['anchor'] = 0.5 * float(np.sum(((poses - problem.poses0) / problem.anchor_sigma) ** 2))
    out['pull'] = 0.5 * float(np.sum(((shape - problem.shape0) / problem.shape_sigma) ** 2))
    out['total'] = sum(out.values())
    return out


def solve(body, data, config, x0=None):
    problem = BatchProblem(body, data['frames'], data['shape0'], config)
    if x0 is not None:
        problem.x0 = np.clip(x0, problem.lower, problem.upper)
    options = LMOptions(max_iterations=config.max_iterations, cost_tol=config.cost_tol,
                        initial_damping=config.initial_damping)
    cpu = time.process_time()
    lm = problem.solve(options)
    return problem, lm, time.process_time() - cpu


def oracle_poses(body, data):
    """Every frame's pose fitted to its true keypoints with the tracked shape held."""
    from bodyfit_ros.fit.keypoint_fit import fit_to_keypoints
    from bodyfit_ros.keypoints import KEYPOINT_NAMES
    truth = data['truth']
    index = {int(s): k for k, s in enumerate(truth.stamps)}
    poses = []
    for stamp, frame in zip(data['stamps'], data['frames'], strict=True):
        points = truth.points[index[int(stamp)]]
        targets = dict(zip(KEYPOINT_NAMES, points, strict=True))
        pose, _, _ = fit_to_keypoints(body, targets, sigma_m=0.005, pose0=frame.pose,
                                      shape0=data['shape0'], free_shape=False)
        poses.append(pose)
    return np.array(poses)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('cache', type=Path, nargs='+')
    parser.add_argument('--refine', nargs='*', default=['{}'])
    parser.add_argument('--terms', action='store_true')
    parser.add_argument('--oracle', action='store_true')
    parser.add_argument('--segments', action='store_true',
                        help='every row: signed error of each segment length, %%')
    args = parser.parse_args()
    body = default_body()
    configs = [json.loads(c) for c in args.refine]
    print('configurations: ' + '; '.join(f'{k}: {c}' for k, c in enumerate(configs)))
    scores = {}
    for path in args.cache:
        with open(path, 'rb') as stream:
            data = pickle.load(stream)
        name = data['name']
        poses0 = np.array([f.pose for f in data['frames']])
        rows = [('track', score(body, data, poses0, data['shape0']), 0, 0.0, None)]
        for k, changes in enumerate(configs):
            changes = dict(changes)
            clicks = changes.pop('_clicks', False)
            stages = changes.get('_stages', [changes])
            staged, cpu, steps = dict(data), 0.0, 0
            if clicks:                      # the clicked frame keeps its keypoint term
                staged['frames'] = list(data['frames'])
                for c in data['clicked']:
                    f = staged['frames'][c]
                    staged['frames'][c] = replace(
                        f, terms=list(f.terms) + [data['click_terms'][-1]])
            for stage in stages:
                config = RefineConfig(**stage)
                problem, lm, seconds = solve(body, staged, config)
                cpu, steps = cpu + seconds, steps + lm.iterations
                poses, shape = problem.layout.unpack(lm.x)
                staged['frames'] = [replace(f, pose=p.copy())
                                    for f, p in zip(staged['frames'], poses, strict=True)]
                staged['shape0'] = shape.copy()
            problem = BatchProblem(body, staged['frames'] if clicks else data['frames'],
                                   data['shape0'], config)
            lm = replace(lm, x=problem.layout.pack(poses, shape), iterations=steps)
            dshape = shape - data['shape0']
            print(f'  {k}: shape change widths {np.round(dshape[:body.n_parts], 3)}; '
                  f'lengths {np.round(dshape[body.n_parts:], 3)}')
            terms = None
            if args.terms:
                terms = (breakdown(problem, problem.x0), breakdown(problem, lm.x))
            rows.append((f'refine {k}', score(body, data, poses, shape), lm.iterations,
                         cpu / len(poses), terms))
        if args.oracle:
            oracle = oracle_poses(body, data)
            problem = BatchProblem(body, data['frames'], data['shape0'], RefineConfig())
            x_or = problem.layout.pack(oracle, data['shape0'])
            rows.append(('oracle', score(body, data, oracle, data['shape0']), 0, 0.0,
                         (breakdown(problem, problem.x0), breakdown(problem, x_or))))
            from_oracle = dict(data)
            from_oracle['frames'] = [replace(f, pose=p.copy())
                                     for f, p in zip(data['frames'], oracle, strict=True)]
            for k, changes in enumerate(configs):
                problem, lm, cpu = solve(body, from_oracle, RefineConfig(**changes))
                poses, shape = problem.layout.unpack(lm.x)
                rows.append((f'orc->{k}', score(body, data, poses, shape), lm.iterations,
                             cpu / len(poses), (breakdown(problem, problem.x0),
                                                breakdown(problem, lm.x))))
        for variant, (mpjpe, pa, limb, signed), steps, cpu, terms in rows:
            scores.setdefault(variant, []).append((mpjpe, pa, limb))
            print(f'{name:<32s} {variant:<9s} {mpjpe:6.1f} {pa:6.1f} {limb:6.2f} '
                  f'{steps:4d} {cpu:6.2f}', flush=True)
            if args.segments:
                print('  segments %: ' + ' '.join(f'{s} {v:+.1f}' for s, v in signed.items()))
            if terms:
                for label, t in zip(('  at track', '  at result'), terms, strict=True):
                    print(label + ': ' + ', '.join(f'{n} {v:.1f}' for n, v in t.items()))
    for variant, values in scores.items():
        mean = np.mean(values, axis=0)
        print(f'{"mean":<32s} {variant:<9s} {mean[0]:6.1f} {mean[1]:6.1f} {mean[2]:6.2f}')


if __name__ == '__main__':
    main()
