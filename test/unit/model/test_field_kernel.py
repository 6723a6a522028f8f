"""Known answers of the field (bodyfit_ros.model.field_kernel) and its box culling."""

import model_reference
import numpy as np
from model_helpers import near_skin_points, random_pose, random_shape

from bodyfit_ros.model.body import BodyModel


def _state(body, seed, n=400):
    rng = np.random.default_rng(seed)
    pose = random_pose(body, rng)
    shape = random_shape(body, rng)
    return pose, shape, near_skin_points(body, pose, shape, n, rng, spread=(0.3, 2.5))


def _boxes(body, pose, shape):
    """Every part's box, (3 B, 4) (the kernel's plan holds the same as (12, B))."""
    return model_reference.field_plan(body, pose, shape)[3]


def test_compiled_field_plan_agrees_with_numpy(body):
    pose, shape, _ = _state(body, 4)
    _, _, _, boxes, rows, _, screws = model_reference.field_plan(body, pose, shape)
    q, scales = body.check_pose(pose), body.part_scales(shape)
    R, t = body._fk(q, scales)
    plan = body._field_plan(q, scales, R, t)
    np.testing.assert_allclose(plan.part_boxes, boxes.reshape(body.n_parts, 12).T, rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(plan.ball_rows, rows, rtol=1e-12, atol=1e-11)
    np.testing.assert_allclose(plan.dof_screws, screws, rtol=1e-12, atol=1e-14)


def test_pairs_are_the_points_in_each_part_box(body):
    pose, shape, points = _state(body, 0)
    Ab = _boxes(body, pose, shape)
    pairs = model_reference.cull(Ab, points)
    xh = np.hstack([points, np.ones((len(points), 1))])
    for b in range(body.n_parts):
        u = xh @ Ab[3 * b:3 * b + 3].T                       # box coordinates, (N, 3)
        expected = np.flatnonzero(np.all(np.abs(u) <= 1.0, axis=1))
        got = pairs.point[pairs.bounds[b]:pairs.bounds[b + 1]]
        np.testing.assert_array_equal(got, expected)
        np.testing.assert_array_equal(pairs.xh[:3, pairs.bounds[b]:pairs.bounds[b + 1]],
                                      points[expected].T)
    assert pairs.bounds[-1] == pairs.point.size


def test_points_outside_every_box_are_exact_zeros_and_change_nothing(body):
    pose, shape, points = _state(body, 1)
    far = points[:7] + np.array([5.0, -4.0, 30.0])          # metres away from the body
    mixed = np.concatenate([points[:150], far, points[150:]])
    res = body.evaluate(mixed, pose, shape)
    alone = body.evaluate(points, pose, shape)
    is_far = np.zeros(len(mixed), bool)
    is_far[150:157] = True
    for name in ('F', 'dF_dx', 'dF_dpose', 'dF_dshape'):
        value = getattr(res, name)
        assert np.all(value[is_far] == 0), name
        # The same numbers: the kernel works point by point.
        np.testing.assert_array_equal(value[~is_far], getattr(alone, name), err_msg=name)


def _one_part_by_hand(body, pose, shape, b, x):
    """F, dF/dx and dF/dpose of part b's metaballs alone at the points x (eq. 2-6', 13)."""
    frames = body.joint_frames(pose, shape)
    R, t = frames.part_R[b], frames.part_t[b]
    s = body.part_scales(shape)[b]
    part = body.parts[b]
    cut = body.cutoff_d
    F = np.zeros(len(x))
    grad = np.zeros((len(x), 3))
    for c, r in zip(part.centres, part.radii, strict=True):
        z = ((x - t) @ R - s * c) / (s * r)                     # part frame, eq. 5
        d = np.sum(z ** 2, axis=1)
        e = np.where(d < cut, np.exp(-2 * np.minimum(d, cut)), 0.0)
        F += np.where(d < cut, e - np.exp(-2 * cut), 0.0)
        grad += (-4 * e[:, None] * z / (s * r)) @ R.T            # back to world axes
    sk = body.skeleton
    jac = np.zeros((len(x), body.n_dof))
    for j in sk.chains[sk.index(part.joint)]:                   # the DoF that move part b
        w = frames.R[j] @ sk.axes[j]
        move = np.cross(w, x - frames.t[j]) if sk.revolute[j] else np.broadcast_to(w, x.shape)
        jac[:, j] = -np.sum(grad * move, axis=1)                 # eq. 13, point fixed
    return F, grad, jac


def test_points_in_one_box_are_that_parts_metaballs(body):
    """Where a point lies in one part's box only, evaluate is that part summed by hand."""
    pose, shape, points = _state(body, 2, n=1500)
    pairs = model_reference.cull(_boxes(body, pose, shape), points)
    count = np.bincount(pairs.point, minlength=len(points))
    res = body.evaluate(points, pose, shape)
    checked = 0
    for b in range(body.n_parts):
        idx = pairs.point[pairs.bounds[b]:pairs.bounds[b + 1]]
        idx = idx[count[idx] == 1]
        if idx.size == 0:
            continue
        F, grad, jac = _one_part_by_hand(body, pose, shape, b, points[idx])
        scale = max(1.0, float(np.abs(jac).max()))
        np.testing.assert_allclose(res.F[idx], F, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(res.dF_dx[idx], grad, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(res.dF_dpose[idx], jac, rtol=0, atol=1e-12 * scale)
        checked += 1
    assert checked >= 8


def test_parts_listed_in_another_order(body):
    """The part tree's order, not the list's, drives the sums (shape columns follow)."""
    order = [0, 9, 12, 1, 14, 13, 6, 3, 2, 8, 7, 5, 4, 11, 10]
    other = BodyModel(body.skeleton, tuple(body.parts[k] for k in order), body.keypoint_defs)
    B = body.n_parts
    columns = np.concatenate([order, B + np.array(order)])
    pose, shape, points = _state(body, 3)
    res = body.evaluate(points, pose, shape)
    res_other = other.evaluate(points, pose, shape[columns])
    np.testing.assert_allclose(res_other.F, res.F, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(res_other.dF_dx, res.dF_dx, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res_other.dF_dpose, res.dF_dpose, rtol=1e-12, atol=1e-11)
    np.testing.assert_allclose(res_other.dF_dshape, res.dF_dshape[:, columns], rtol=1e-12,
                               atol=1e-11)
