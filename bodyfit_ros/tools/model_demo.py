"""model_demo: fit the metaball body's shape and pose to a synthetic point cloud.

A small real job for the body model alone (until the tracker exists): draw a random
plausible pose and body shape, sample noisy points on that body's skin as a camera at the
origin sees them (or all around), then recover shape and pose from a perturbed start
with ``scipy.optimize.least_squares`` and the model's analytic Jacobians, and print the
recovered segment lengths against the truth and the pose error.

Residual per point: the log-field ``r = ln(T / F(x)) / 2`` (a pseudo-distance: for a lone
metaball it is ``d - d_T``, zero on the skin, negative inside, and its gradient does not
vanish away from the skin as F's does); smooth wherever F > 0.
"""

import os

from bodyfit_ros.threads import use_one_blas_thread

use_one_blas_thread()   # before numpy is imported (see bodyfit_ros.threads)

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from bodyfit_ros.atomic import atomic_directory, write_text_atomic  # noqa: E402
from bodyfit_ros.errors import InputError  # noqa: E402
from bodyfit_ros.keypoints import SEGMENTS  # noqa: E402
from bodyfit_ros.model import (  # noqa: E402
    default_body,
    save_body,
    skin_mesh,
    write_ply,
    write_urdf,
)
from bodyfit_ros.tools.cli import run_tool  # noqa: E402

#: Joint DoF the random pose moves, with the half-range (rad) of the draw around 0.
_POSE_SPREAD = {'waist': 0.3, 'r_waist': 0.15, 'y_waist': 0.3, 'p_head': 0.3,
                'y_head': 0.5, 'l_p_shoulder': 0.8, 'l_r_shoulder': 0.5,
                'l_y_shoulder': 0.4, 'l_elbow': 0.9, 'r_p_shoulder': 0.8,
                'r_r_shoulder': 0.5, 'r_y_shoulder': 0.4, 'r_elbow': 0.9, 'l_p_hip': 0.5,
                'l_r_hip': 0.2, 'l_knee': 0.7, 'r_p_hip': 0.5, 'r_r_hip': 0.2,
                'r_knee': 0.7, 'l_p_wrist': 0.3, 'r_p_wrist': 0.3}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='model_demo',
        description='Fit the metaball body model (shape and pose) to noisy points sampled '
                    'on a randomly posed and shaped body, and report the recovery.')
    p.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    p.add_argument('--points', type=int, default=3000,
                   help='number of observed points (default 3000)')
    p.add_argument('--noise-mm', type=float, default=5.0,
                   help='Gaussian noise of the points, mm (default 5)')
    p.add_argument('--view', choices=('camera', 'all'), default='camera',
                   help="'camera': only the surface a camera at the origin sees; "
                        "'all': points all around the body (default camera)")
    p.add_argument('--max-evaluations', type=int, default=150,
                   help='evaluations of the joint shape and pose fit (default 150)')
    p.add_argument('--output', metavar='DIR', default=None,
                   help='also write the fitted model.yaml, body.urdf, body.ply (rest pose) '
                        'and the observed points points.csv into DIR')
    p.add_argument('--overwrite', action='store_true', help='replace an existing --output DIR')
    return p


def random_truth(body, rng):
    """A plausible pose (facing the camera 2.5-3 m away) and shape."""
    pose = body.rest_pose()
    pose[:6] = [rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1), rng.uniform(2.5, 3.0),
                np.pi + rng.uniform(-0.5, 0.5), rng.uniform(-0.1, 0.1),
                rng.uniform(-0.1, 0.1)]
    for name, spread in _POSE_SPREAD.items():
        j = body.dof_names.index(name)
        pose[j] = np.clip(rng.uniform(-spread, spread), body.lower[j], body.upper[j])
    for name in ('l_elbow', 'r_elbow', 'l_knee', 'r_knee'):
        j = body.dof_names.index(name)
        pose[j] = abs(pose[j])
    shape = rng.uniform(0.88, 1.12, body.n_shape)
    return pose, shape


def sample_skin(body, pose, shape, n, noise_m, view, rng):
    """``n`` points on the skin ``F = T`` (world frame) plus Gaussian noise."""
    verts, faces = skin_mesh(body, shape, pose, spacing_m=0.02)
    tri = verts[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(normal, axis=1)
    centre = tri.mean(axis=1)
    if view == 'camera':                       # faces turned to the camera at the origin
        area = area * (np.einsum('ti,ti->t', normal, -centre) > 0)
    k = rng.choice(len(faces), size=4 * n, p=area / area.sum())
    w = rng.dirichlet(np.ones(3), size=4 * n)
    pts = np.einsum('nk,nki->ni', w, tri[k])
    for _ in range(3):                          # Newton steps onto F = T
        res = body.evaluate(pts, pose, shape, True, False, False)
        g2 = np.maximum(np.einsum('ni,ni->n', res.dF_dx, res.dF_dx), 1e-12)
        pts = pts - ((res.F - body.threshold) / g2)[:, None] * res.dF_dx
    if view == 'camera':                        # z-buffer: drop self-occluded points
        u = np.round(300.0 * pts[:, 0] / pts[:, 2] / 1.5).astype(int)
        v = np.round(300.0 * pts[:, 1] / pts[:, 2] / 1.5).astype(int)
        key = u * 100003 + v
        order = np.lexsort((pts[:, 2], key))
        first = np.ones(len(order), bool)
        first[1:] = key[order][1:] != key[order][:-1]
        nearest = np.empty(len(pts))
        idx = np.maximum.accumulate(np.where(first, np.arange(len(order)), 0))
        nearest[order] = pts[order][idx, 2]
        pts = pts[pts[:, 2] < nearest + 0.03]
    if len(pts) < n:
        raise InputError(f'only {len(pts)} visible skin points; ask for fewer --points')
    pts = pts[rng.choice(len(pts), size=n, replace=False)]
    return pts + rng.normal(scale=noise_m, size=pts.shape)


class PointFit:
    """Residuals ``ln(T / F) / 2`` of all points and a weak shape prior, with Jacobians."""

    def __init__(self, body, points, prior_sigma=0.3):
        self.body, self.points = body, points
        self.log_t = np.log(body.threshold)
        self.prior_w = 1.0 / prior_sigma / np.sqrt(len(points)) * 10.0
        self._cache = (None, None)

    def _eval(self, x):
        if self._cache[0] is None or not np.array_equal(self._cache[0], x):
            body = self.body
            shape, pose = x[:body.n_shape], x[body.n_shape:]
            res = body.evaluate(self.points, pose, shape, want_grad_x=False)
            F = np.maximum(res.F, 1e-12)
            dr_dF = np.where(res.F > 1e-12, -0.5 / F, 0.0)[:, None]
            J = np.hstack([res.dF_dshape * dr_dF, res.dF_dpose * dr_dF])
            r = np.concatenate([0.5 * (self.log_t - np.log(F)), self.prior_w * (shape - 1.0)])
            prior = np.zeros((body.n_shape, len(x)))
            prior[:, :body.n_shape] = self.prior_w * np.eye(body.n_shape)
            self._cache = (x.copy(), (r, np.vstack([J, prior])))
        return self._cache[1]

    def residuals(self, x):
        """Residual vector at ``x = [shape, pose]``."""
        return self._eval(x)[0]

    def jacobian(self, x):
        """Analytic Jacobian at ``x`` (eq. 12-14 through the pseudo-distance)."""
        return self._eval(x)[1]


def _main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.points < 100:
        raise InputError(f'--points must be at least 100, got {args.points}')
    if not args.noise_mm >= 0:
        raise InputError(f'--noise-mm must be >= 0, got {args.noise_mm}')
    if args.output and os.path.exists(args.output) and not args.overwrite:
        raise InputError(f'{args.output} exists (use --overwrite to replace it)')
    rng = np.random.default_rng(args.seed)
    body = default_body()
    t0 = time.perf_counter()
    pose_true, shape_true = random_truth(body, rng)
    points = sample_skin(body, pose_true, shape_true, args.points, args.noise_mm / 1000.0,
                         args.view, rng)
    # Perturbed start: the default shape, the pose off by 0.1 rad per joint and
    # 3 cm / 0.05 rad at the root (a frame-to-frame change at camera rate is smaller).
    pose0 = pose_true.copy()
    pose0[:3] += rng.normal(scale=0.03, size=3)
    pose0[3:6] += rng.normal(scale=0.05, size=3)
    pose0[6:] += rng.normal(scale=0.1, size=body.n_dof - 6)
    pose0 = np.clip(pose0, body.lower, body.upper)
    n_shape = body.n_shape
    problem = PointFit(body, points)
    robust = dict(method='trf', loss='soft_l1', f_scale=0.3)
    t1 = time.perf_counter()
    # Stage 1: the pose alone at the default shape; stage 2: shape and pose together.
    ones = body.default_shape()
    first = least_squares(
        lambda p: problem.residuals(np.concatenate([ones, p]))[:len(points)], pose0,
        jac=lambda p: problem.jacobian(np.concatenate([ones, p]))[:len(points), n_shape:],
        bounds=(body.lower, body.upper), max_nfev=30, **robust)
    lower = np.concatenate([np.full(n_shape, 0.5), body.lower])
    upper = np.concatenate([np.full(n_shape, 2.0), body.upper])
    fit = least_squares(problem.residuals, np.concatenate([ones, first.x]),
                        jac=problem.jacobian, bounds=(lower, upper),
                        max_nfev=args.max_evaluations, **robust)
    t2 = time.perf_counter()
    shape_fit, pose_fit = fit.x[:body.n_shape], fit.x[body.n_shape:]

    seg_true = body.segment_lengths(shape_true)
    seg_fit = body.segment_lengths(shape_fit)
    seg_start = body.segment_lengths(body.default_shape())
    kp_true = body.keypoints(pose_true, shape_true).positions
    kp_start = body.keypoints(pose0, body.default_shape()).positions
    kp_fit = body.keypoints(pose_fit, shape_fit).positions
    print(f'model_demo: seed {args.seed}, {args.points} points ({args.view} view, '
          f'{args.noise_mm:g} mm noise), {body.n_metaballs} metaballs, '
          f'{body.n_shape} shape + {body.n_dof} pose unknowns')
    print(f'least_squares (soft_l1): pose {first.nfev} + shape and pose {fit.nfev} '
          f'evaluations, status {fit.status} ({fit.message}); '
          f'sampling {t1 - t0:.2f} s, fit {t2 - t1:.2f} s')
    print(f'{"segment":16s} {"truth mm":>9s} {"start mm":>9s} {"fit mm":>9s} {"error %":>8s}')
    errors = []
    for name in SEGMENTS:
        err = 100.0 * (seg_fit[name] - seg_true[name]) / seg_true[name]
        errors.append(abs(err))
        print(f'{name:16s} {1000 * seg_true[name]:9.1f} {1000 * seg_start[name]:9.1f} '
              f'{1000 * seg_fit[name]:9.1f} {err:+8.2f}')
    mpjpe0 = 1000 * np.linalg.norm(kp_start - kp_true, axis=1).mean()
    mpjpe = 1000 * np.linalg.norm(kp_fit - kp_true, axis=1).mean()
    joint_err = np.degrees(np.abs(pose_fit[6:] - pose_true[6:]))
    rms0 = np.degrees(np.sqrt(np.mean((pose0[6:] - pose_true[6:]) ** 2)))
    rms = np.sqrt(np.mean(joint_err ** 2))
    root_mm = 1000 * np.linalg.norm(pose_fit[:3] - pose_true[:3])
    F = np.maximum(body.field(points, pose_fit, shape_fit), 1e-12)
    resid = float(np.median(np.abs(0.5 * (problem.log_t - np.log(F)))))
    print(f'keypoint error (MPJPE): start {mpjpe0:.1f} mm -> fit {mpjpe:.1f} mm; '
          f'joint angles RMS: start {rms0:.1f} deg -> fit {rms:.1f} deg '
          f'(worst {body.dof_names[6 + int(np.argmax(joint_err))]} {joint_err.max():.1f} deg)')
    print(f'root position error {root_mm:.1f} mm; median |r| {resid:.4f}; '
          f'segment lengths: median error {np.median(errors):.2f} %, max {max(errors):.2f} %')
    if args.output:
        with atomic_directory(args.output, overwrite=args.overwrite) as tmp:
            save_body(tmp / 'model.yaml', body, shape_fit)
            write_urdf(tmp / 'body.urdf', body, shape_fit)
            write_ply(tmp / 'body.ply', *skin_mesh(body, shape_fit))
            write_text_atomic(tmp / 'points.csv', 'x,y,z\n' + '\n'.join(
                f'{a:.5f},{b:.5f},{c:.5f}' for a, b, c in points) + '\n')
        print(f'wrote {args.output}/: model.yaml, body.urdf, body.ply, points.csv')
    return 0


def main(argv=None):
    """Console entry point (``model_demo``)."""
    sys.exit(run_tool('model_demo', _main, argv))


if __name__ == '__main__':
    main()
