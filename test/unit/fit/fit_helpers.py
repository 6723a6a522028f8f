"""Helpers for the fitter's tests: sample poses facing the camera and skin samples."""

import numpy as np


def facing_pose(body, distance_m=2.8, rng=None, spread=0.0):
    """A pose facing the camera at ``distance_m``, optionally with random joint angles."""
    pose = np.zeros(body.n_dof)
    names = list(body.dof_names)
    pose[names.index('root_tz')] = distance_m
    pose[names.index('root_yaw')] = np.pi
    if rng is not None and spread > 0:
        joints = np.arange(6, body.n_dof)
        span = np.asarray(body.upper)[joints] - np.asarray(body.lower)[joints]
        pose[joints] = np.clip(rng.normal(0, spread, joints.size) * span,
                               np.asarray(body.lower)[joints], np.asarray(body.upper)[joints])
    return pose


def skin_samples(body, pose, shape, count, rng, visible_from=None):
    """Points on the skin F = T: random points near metaballs projected by Newton steps."""
    ell = body.metaball_ellipsoids(pose, shape)
    pick = rng.integers(0, len(ell.centres), count * 3)
    direction = rng.normal(size=(pick.size, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    points = ell.centres[pick] + direction * ell.radii[pick].max(axis=1, keepdims=True)
    for _ in range(30):
        res = body.evaluate(points, pose, shape, want_grad_x=True, want_jac_pose=False,
                            want_jac_shape=False)
        g2 = np.maximum(np.sum(res.dF_dx ** 2, axis=1), 1e-12)
        points = points - ((res.F - body.threshold) / g2)[:, None] * res.dF_dx
    F = body.field(points, pose, shape)
    good = np.abs(F - body.threshold) < 1e-6
    if visible_from is not None:
        normal = body.evaluate(points, pose, shape, True, False, False).dF_dx
        good &= np.einsum('ij,ij->i', -normal, visible_from - points) > 0
    return points[good][:count]
