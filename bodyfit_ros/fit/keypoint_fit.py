"""Fit pose and shape to named 3-D keypoints (the start of every initialisation).

The paper initialises from "a few key-points" clicked in one image pair. Whatever gives
the 3-D positions (triangulated clicks, :mod:`bodyfit_ros.fit.initialize`), this module
finds the pose and a first shape whose keypoints (DESIGN.md §5) match them::

    Σ_k |kp_k(θ) − target_k|² / σ_k²  +  priors  ⇒  min

with the joints pulled weakly toward the rest pose (so unseen joints stay plausible) and
the shape toward 1. The root's orientation is started from a grid search against the
targets, the translation from their pelvis, so LM starts near the right basin.

The same residual, as the observation type :class:`KeypointTargets`, keeps the clicked key
points in the first fit to the image data, so that the skeleton stays where the user put
it while the surface data settle the widths and the depth.
"""

from dataclasses import dataclass

import numpy as np

from bodyfit_ros.errors import FitError
from bodyfit_ros.fit.lm import Linearization, LMOptions, LMResult, levenberg_marquardt
from bodyfit_ros.fit.observations import TermDefaults, TermResiduals
from bodyfit_ros.fit.problem import SHAPE_LOWER, SHAPE_UPPER
from bodyfit_ros.keypoints import KEYPOINT_INDEX


def initial_root(body, targets: dict) -> np.ndarray:
    """A rest pose at the targets' pelvis, turned to best match their directions.

    The root orientation is searched on a grid of the three root angles (evaluated in one
    batch of forward kinematics), comparing the pelvis-relative keypoints of the rest pose
    with the targets, so that the result does not depend on the root's angle convention.

    Parameters
    ----------
    body : BodyModel
    targets : dict of str to ndarray, shape (3,)
        Keypoint positions in the world (camera) frame, metres.

    Returns
    -------
    ndarray, shape (n_dof,)
    """
    names = list(body.dof_names)
    pelvis = _pelvis(targets)
    translation = slice(names.index('root_tx'), names.index('root_tz') + 1)
    angles = [names.index(n) for n in ('root_yaw', 'root_pitch', 'root_roll')]
    lower, upper = np.asarray(body.lower), np.asarray(body.upper)
    grids = [np.linspace(max(lower[i], -np.pi), min(upper[i], np.pi), count, endpoint=False)
             for i, count in zip(angles, (24, 9, 24), strict=True)]
    mesh = np.stack(np.meshgrid(*grids, indexing='ij'), axis=-1).reshape(-1, 3)
    poses = np.tile(body.rest_pose(), (len(mesh), 1))
    poses[:, angles] = mesh
    rows = [KEYPOINT_INDEX[n] for n in targets]
    goal = np.array([targets[n] for n in targets], dtype=float) - pelvis
    kp = body.keypoints_batch(poses, body.default_shape())
    kp = kp[:, rows] - kp[:, [KEYPOINT_INDEX['pelvis']]]
    best = int(np.argmin(np.sum((kp - goal) ** 2, axis=(1, 2))))
    pose = poses[best].copy()
    # Translate so that the model's pelvis keypoint lands on the target pelvis.
    pose[translation] = 0.0
    model_pelvis = body.keypoints(pose, body.default_shape()).positions[KEYPOINT_INDEX['pelvis']]
    pose[translation] = pelvis - model_pelvis
    return pose


def _pelvis(targets: dict) -> np.ndarray:
    if 'pelvis' in targets:
        return np.asarray(targets['pelvis'], dtype=float)
    hips = [targets[k] for k in ('l_hip', 'r_hip') if k in targets]
    if hips:
        return np.mean(hips, axis=0)
    raise FitError('keypoint fit needs the pelvis (or both hips)')


@dataclass(frozen=True)
class KeypointTargets(TermDefaults):
    """Named 3-D targets the model's keypoints must reach (an observation type).

    The residual of keypoint k is ``W_k (kp_k(θ) − target_k)`` (3 values), whitened by
    ``W_k = (I − v vᵀ)/σ_k + v vᵀ/σ_depth`` with ``v`` the unit viewing ray of the target
    (the camera at the origin): clicked key points are good across the ray and poor along
    it (DESIGN.md §6). The residuals are already whitened, so ``sigma`` is 1 (eq. 10).

    Build with :meth:`from_targets`.

    Attributes
    ----------
    rows : ndarray of int, shape (K,)
        Keypoint indices (:data:`bodyfit_ros.keypoints.KEYPOINT_INDEX`).
    goal : ndarray, shape (K, 3)
        Target positions, metres, in the fit's world frame.
    whiten : ndarray, shape (K, 3, 3)
        ``W_k``, 1/metres.
    """

    rows: np.ndarray
    goal: np.ndarray
    whiten: np.ndarray
    sigma: float = 1.0
    loss: str = 'linear'
    loss_scale: float = 1.0
    name: str = 'keypoints'

    @classmethod
    def from_targets(cls, targets: dict, sigma_m: float | dict = 0.03,
                     depth_sigma_m: float | dict | None = None,
                     **kwargs) -> 'KeypointTargets':
        """Targets by keypoint name (see :func:`fit_to_keypoints` for the parameters)."""
        unknown = sorted(set(targets) - set(KEYPOINT_INDEX))
        if unknown:
            raise FitError(f'unknown keypoint names: {", ".join(unknown)}; '
                           f'known: {", ".join(KEYPOINT_INDEX)}')
        names = [n for n in KEYPOINT_INDEX if n in targets]
        goal = np.array([np.asarray(targets[n], dtype=float) for n in names])
        if goal.shape != (len(names), 3) or not np.all(np.isfinite(goal)):
            raise FitError('keypoint targets must be finite 3-vectors')
        sigma = _by_name(sigma_m, names, 0.03)
        depth_sigma = sigma if depth_sigma_m is None else _by_name(depth_sigma_m, names, 0.03)
        view = goal / np.linalg.norm(goal, axis=1, keepdims=True)
        outer = view[:, :, None] * view[:, None, :]
        across = (np.eye(3)[None] - outer) / sigma[:, None, None]
        along = outer / depth_sigma[:, None, None]
        rows = np.array([KEYPOINT_INDEX[n] for n in names], dtype=int)
        return cls(rows, goal, across + along, **kwargs)

    def __len__(self) -> int:
        return 3 * len(self.rows)

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Whitened residuals (3K,) and their Jacobians."""
        kp = body.keypoints(pose, shape, jac=True)
        r = np.einsum('kij,kj->ki', self.whiten, kp.positions[self.rows] - self.goal)
        jac_pose = np.einsum('kij,kjn->kin', self.whiten, kp.d_dpose[self.rows])
        jac_shape = (np.einsum('kij,kjn->kin', self.whiten, kp.d_dshape[self.rows])
                     .reshape(len(self), -1) if want_shape else None)
        return TermResiduals(r.reshape(-1), jac_pose.reshape(len(self), -1), jac_shape,
                             np.ones(len(self), dtype=bool))


def _by_name(value: float | dict, names: list, default: float) -> np.ndarray:
    """One value per name, from a scalar or a dict by name (``default`` when missing)."""
    if isinstance(value, dict):
        return np.array([value.get(n, default) for n in names], dtype=float)
    return np.full(len(names), float(value))


def fit_to_keypoints(body, targets: dict, sigma_m: float | dict = 0.03,
                     pose0: np.ndarray | None = None, shape0: np.ndarray | None = None,
                     free_shape: bool = True, joint_sigma_rad: float = 0.6,
                     shape_sigma: float = 0.1, options: LMOptions = LMOptions(60),
                     depth_sigma_m: float | dict | None = None):
    """Pose (and shape) whose keypoints match 3-D targets.

    Parameters
    ----------
    body : BodyModel
    targets : dict of str to ndarray, shape (3,)
        Any subset of the keypoint names (at least the pelvis or both hips).
    sigma_m : float or dict
        A priori standard deviation of each target, metres (one for all, or by name).
    pose0 : ndarray, shape (n_dof,), optional
        Start; by default :func:`initial_root`.
    shape0 : ndarray, shape (n_shape,), optional
        Start (and prior mean) of the shape; by default all ones.
    free_shape : bool
        Fit the shape too.
    joint_sigma_rad, shape_sigma : float
        Weak priors toward the rest pose and toward ``shape0``.
    depth_sigma_m : float or dict, optional
        Standard deviation along the viewing ray (the camera at the origin), where
        clicked targets are least certain, metres (one for all, or by name); ``sigma_m``
        then applies across the ray only (:func:`bodyfit_ros.fit.initialize.click_sigmas`).
    options : LMOptions

    Returns
    -------
    pose : ndarray, shape (n_dof,)
    shape : ndarray, shape (n_shape,)
    lm : LMResult
    """
    term = KeypointTargets.from_targets(targets, sigma_m, depth_sigma_m)
    shape0 = body.default_shape() if shape0 is None else body.check_shape(shape0)
    pose0 = initial_root(body, targets) if pose0 is None else body.check_pose(pose0)
    n_dof, n_shape = body.n_dof, body.n_shape
    rest = body.rest_pose()

    def split(x):
        return x[:n_dof], (x[n_dof:] if free_shape else shape0)

    def linearize(x) -> Linearization:
        pose, shape = split(x)
        res = term.evaluate(body, pose, shape, free_shape)
        r = res.residuals
        J = res.jac_pose if not free_shape else np.hstack([res.jac_pose, res.jac_shape])
        g = J.T @ r
        H = J.T @ J
        cost = 0.5 * float(r @ r)
        z = (pose[6:] - rest[6:]) / joint_sigma_rad
        cost += 0.5 * float(z @ z)
        g[6:n_dof] += z / joint_sigma_rad
        H[np.arange(6, n_dof), np.arange(6, n_dof)] += 1.0 / joint_sigma_rad ** 2
        if free_shape:
            zs = (shape - shape0) / shape_sigma
            cost += 0.5 * float(zs @ zs)
            g[n_dof:] += zs / shape_sigma
            H[np.arange(n_dof, n_dof + n_shape), np.arange(n_dof, n_dof + n_shape)] += \
                1.0 / shape_sigma ** 2
        return Linearization(cost, g, H)

    lower, upper = np.asarray(body.lower, float), np.asarray(body.upper, float)
    x0 = pose0
    if free_shape:
        lower = np.concatenate([lower, np.full(n_shape, SHAPE_LOWER)])
        upper = np.concatenate([upper, np.full(n_shape, SHAPE_UPPER)])
        x0 = np.concatenate([pose0, shape0])
    lm: LMResult = levenberg_marquardt(linearize, x0, lower, upper, options)
    pose, shape = split(lm.x)
    return pose.copy(), np.array(shape, dtype=float), lm
