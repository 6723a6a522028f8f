"""Helpers shared by the body model tests.

Sample points and poses, finite differences and an independent brute-force eq. 2-6.
"""

import numpy as np


def near_skin_points(body, pose, shape, n, rng, spread=(0.7, 1.4)):
    """Points scattered around the metaballs' iso-T ellipsoids (inside, on and outside)."""
    ell = body.metaball_ellipsoids(pose, shape)
    k = rng.integers(0, len(ell.centres), n)
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    local = dirs * ell.radii[k] * rng.uniform(*spread, (n, 1))
    return ell.centres[k] + np.einsum('nij,nj->ni', ell.rotations[k], local)


def random_pose(body, rng, scale=0.6):
    """A random pose inside the limits, the root a few metres in front of the camera."""
    mid = 0.5 * (body.lower + body.upper)
    half = 0.5 * (body.upper - body.lower)
    pose = mid + scale * half * rng.uniform(-1, 1, body.n_dof)
    pose[:6] = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(2.0, 3.5),
                rng.uniform(-np.pi, np.pi), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)]
    return pose


def random_shape(body, rng, lo=0.8, hi=1.25):
    return rng.uniform(lo, hi, body.n_shape)


def central_difference(fun, x0, h=1e-6):
    """Jacobian of ``fun`` at ``x0`` by central differences, shape fun(x0).shape + (n,)."""
    x0 = np.asarray(x0, dtype=float)
    cols = []
    for k in range(x0.size):
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h
        xm[k] -= h
        cols.append((np.asarray(fun(xp)) - np.asarray(fun(xm))) / (2 * h))
    return np.stack(cols, axis=-1)


def reference_field(body, points, pose, shape):
    """F of eq. 2-6' metaball by metaball, point by metaball, without any culling."""
    frames = body.joint_frames(pose, shape)
    scales = body.part_scales(shape)
    cut = body.cutoff_d
    total = np.zeros(len(points))
    for b, part in enumerate(body.parts):
        R, t = frames.part_R[b], frames.part_t[b]
        u = (points - t) @ R                                   # R^T (x - t) per row
        s = scales[b]
        for c, r in zip(part.centres, part.radii, strict=True):
            d = np.sum(((u - s * c) / (s * r)) ** 2, axis=1)
            total += np.where(d < cut, np.exp(-2 * d) - np.exp(-2 * cut), 0.0)
    return total
