"""The weighted least-squares problem of one fit: observation types, priors, bounds.

Combines every observation type's residuals into the joint minimum of eq. 11::

    Σ_type Σ_i ρ_type( (r_i / σ_type)² )  ⇒  min

whitening each type by its a priori standard deviation (eq. 10, with σ₀ = 1) and applying
its robust loss. The unknowns are the pose of one frame and, optionally, the shape
(θw, θl of eq. 1); Gaussian priors tie them to a prediction (temporal smoothness) and to
the previous shape (a weak pull), and box bounds keep the joint angles in their
anatomical intervals (§1.1).
"""

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.lm import (
    Linearization,
    LMOptions,
    LMResult,
    LMStatus,
    levenberg_marquardt,
)
from bodyfit_ros.fit.losses import check_loss, robust_cost
from bodyfit_ros.fit.observations import ObservationTerm, evaluate_fields
from bodyfit_ros.model.state import SHAPE_LOWER, SHAPE_UPPER, StateLayout  # noqa: F401

#: States whose evaluation a problem keeps (the solver's latest: its solution, the
#: accepted state a re-freeze starts from).
RECENT_STATES = 4


@dataclass(frozen=True)
class GaussianPrior:
    """A prior ``x[indices] ~ N(mean, sigma²)`` on some unknowns.

    Attributes
    ----------
    mean : ndarray, shape (k,)
    sigma : ndarray, shape (k,)
        Standard deviations (> 0), in the unknowns' units (rad, m, or coefficient).
    """

    mean: np.ndarray
    sigma: np.ndarray
    name: str = 'prior'

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=float).reshape(-1)
        sigma = np.broadcast_to(np.asarray(self.sigma, dtype=float), mean.shape).copy()
        if not (np.all(np.isfinite(mean)) and np.all(sigma > 0)):
            raise InputError(f'{self.name}: mean must be finite and sigma > 0')
        object.__setattr__(self, 'mean', mean)
        object.__setattr__(self, 'sigma', sigma)


@dataclass(frozen=True)
class TermStats:
    """How one observation type fits at the solution.

    Attributes
    ----------
    count : int
        Observations.
    explained : int
        Observations the model's field reaches at all.
    inliers : int
        Explained observations within ``loss_scale`` σ.
    rms : float
        Root-mean-square raw residual of the inliers (metres for metric types).
    cost : float
        This type's share of the cost.
    """

    count: int
    explained: int
    inliers: int
    rms: float
    cost: float

    @property
    def inlier_ratio(self) -> float:
        """Inliers over all observations (0 when there are none)."""
        return self.inliers / self.count if self.count else 0.0


class _TermPart:
    """One term's evaluation and its share of a linearisation.

    The cost needs the residuals only; the gradient and normal matrix, which need the
    Jacobian, are filled in by :meth:`FitProblem._products` when the solver first asks for
    them (it does at the states it accepts and continues from, not at rejected trials nor
    before a re-freeze).
    """

    __slots__ = ('term', 'res', 'cost', 'z', 'weight', 'gradient', 'normal')

    def __init__(self, term, res, cost: float, z: np.ndarray, weight: np.ndarray):
        self.term = term
        self.res = res                      # TermResiduals, Jacobians possibly None
        self.cost = cost
        self.z = z                          # whitened residuals
        self.weight = weight                # ρ′, 0 for invalid rows
        self.gradient = None
        self.normal = None

    def stats(self) -> TermStats:
        """The term's :class:`TermStats` in this linearisation."""
        res, term = self.res, self.term
        inlier = res.valid & (np.abs(self.z) <= term.loss_scale)
        rms = float(np.sqrt(np.mean(res.residuals[inlier] ** 2))) if inlier.any() else 0.0
        return TermStats(len(self.z), int(res.valid.sum()), int(inlier.sum()), rms,
                         self.cost)


class LazyLinearization:
    """A :class:`Linearization` whose gradient and normal matrix are summed when first read.

    Attributes
    ----------
    cost : float
    gradient : ndarray, shape (n,)
    normal : ndarray, shape (n, n)
    """

    __slots__ = ('cost', '_finish', '_gradient', '_normal')

    def __init__(self, cost: float, finish):
        self.cost = cost
        self._finish = finish               # () -> (gradient, normal)
        self._gradient = self._normal = None

    def _done(self):
        if self._gradient is None:
            self._gradient, self._normal = self._finish()
            self._finish = None
        return self._gradient, self._normal

    @property
    def gradient(self) -> np.ndarray:
        """``∂cost/∂θ``, shape (n,)."""
        return self._done()[0]

    @property
    def normal(self) -> np.ndarray:
        """Gauss–Newton normal matrix, shape (n, n)."""
        return self._done()[1]


@dataclass(frozen=True)
class FitResult:
    """The outcome of :func:`fit_pose_and_shape`."""

    pose: np.ndarray
    shape: np.ndarray
    lm: LMResult
    stats: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """Whether the solver converged or improved within its iteration budget."""
        return self.lm.success or (self.lm.iterations > 0 and self.lm.cost < self.lm.initial_cost)


class FitProblem:
    """Observations + priors over (pose[, shape]) for one frame.

    Parameters
    ----------
    body : BodyModel
    terms : sequence of ObservationTerm
        Observation types (:class:`bodyfit_ros.fit.observations.ObservationTerm`). Those
        with per-fit constants freeze them in ``prepare``; those whose residuals come from
        the model's field at points (``field_points``) share one evaluation of the model
        per state (the staged form: ``stage``, ``freeze``, ``residuals_from_field``).
    shape : ndarray, shape (n_shape,)
        The shape when it is held, or the start when it is free.
    free_shape : bool
        Whether the shape is an unknown.
    pose_prior, shape_prior : GaussianPrior, optional
        Priors on the whole pose and the whole shape.
    """

    def __init__(self, body, terms: 'Sequence[ObservationTerm]', shape, free_shape: bool = False,
                 pose_prior: GaussianPrior | None = None,
                 shape_prior: GaussianPrior | None = None):
        self.body = body
        self.terms = tuple(terms)
        self._recent: dict = {}
        self.shape = body.check_shape(shape)
        self.free_shape = bool(free_shape)
        self.pose_prior = pose_prior
        self.shape_prior = shape_prior
        n_dof, n_shape = body.n_dof, body.n_shape
        if pose_prior is not None and pose_prior.mean.shape != (n_dof,):
            raise InputError(f'pose prior must have {n_dof} entries, got {pose_prior.mean.size}')
        if shape_prior is not None and shape_prior.mean.shape != (n_shape,):
            raise InputError(f'shape prior must have {n_shape} entries, '
                             f'got {shape_prior.mean.size}')
        self.layout = StateLayout.of(body, 1, self.free_shape)
        self.n = self.layout.size
        self.lower, self.upper = self.layout.lower, self.layout.upper

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(pose, shape)`` of a vector of unknowns."""
        return self.layout.pose(x), self.layout.shape(x, self.shape)

    def pack(self, pose: np.ndarray, shape: np.ndarray | None = None) -> np.ndarray:
        """The vector of unknowns for a pose (and shape, when free)."""
        pose = self.body.check_pose(pose)
        return self.layout.pack(pose, self.shape if shape is None else shape)

    def linearize(self, x: np.ndarray) -> Linearization:
        """Cost ½Σρ, gradient and Gauss–Newton normal matrix at ``x`` (eq. 11).

        The cost is computed at once; the gradient and normal matrix when first read (a
        trial state the solver rejects, or accepts at the end of a round, needs only its
        cost). Terms with ``cost_residuals`` give the cost without their Jacobians (the
        silhouette rays, from their quadratics, without evaluating the body there); the
        Jacobians follow when asked for, the same as :meth:`evaluate`'s.
        """
        pose, shape = self.split(x)
        parts, staged = {}, list(self.terms)
        for k, term in enumerate(self.terms):
            res = term.cost_residuals(self.body, pose, shape)
            if res is not None:
                parts[k] = self._part(term, res)
                staged[k] = None
        samples = self._samples(staged, pose, shape)
        for k, term in enumerate(self.terms):
            if k not in parts:
                parts[k] = self._part(term, self._residuals(term, samples.get(k), pose, shape,
                                                            jacobians=False))
        return self._combine(x, [parts[k] for k in range(len(self.terms))])

    def _samples(self, terms, pose, shape, previous=None) -> dict:
        """The field at every term's ``field_points``, from one evaluation of the model.

        ``previous[k]`` (TermResiduals of term k at this state, or None) is used instead
        when it holds the field at the same points. Terms that are None or have no
        ``field_points`` are left out. Returns ``{k: FieldSample}``.
        """
        samples, wanted = {}, {}
        for k, term in enumerate(terms):
            points = None if term is None else term.field_points(self.body, pose, shape)
            if points is None:
                continue
            old = None if previous is None or previous[k] is None else previous[k].field
            if old is not None and old.covers(points, self.free_shape):
                samples[k] = old
            else:
                wanted[k] = points
        fresh = evaluate_fields(self.body, pose, shape, wanted.values(), self.free_shape)
        samples.update(zip(wanted, fresh, strict=True))
        return samples

    def _residuals(self, term, sample, pose, shape, jacobians: bool = True):
        if sample is not None:
            return term.residuals_from_field(self.body, sample, jacobians=jacobians)
        return term.evaluate(self.body, pose, shape, self.free_shape)

    def _part(self, term, res) -> _TermPart:
        """One term's whitened, robust share of the cost (:meth:`_products` adds the rest)."""
        code = check_loss(term.loss, term.loss_scale)
        count = len(res.residuals)
        z, weight, rho = np.empty(count), np.empty(count), np.empty(count)
        cost = robust_cost(np.ascontiguousarray(res.residuals, dtype=np.float64),
                           np.ascontiguousarray(res.valid, dtype=np.bool_),
                           float(term.sigma), code, float(term.loss_scale),
                           z, weight, rho)
        return _TermPart(term, res, cost, z, weight)

    def _products(self, parts: list, x: np.ndarray) -> None:
        """Fill in the parts' gradients and normal matrices at ``x`` (their state).

        Parts evaluated without Jacobians get them here: staged terms from the field at
        their ``field_points`` (one evaluation of the model for all of them; none when
        the part holds that field already), the others from ``evaluate``.
        """
        todo = [part for part in parts if part.gradient is None]
        if not todo:
            return
        pose, shape = self.split(x)
        missing = [part for part in todo if part.res.jac_pose is None]
        staged = [part.term if part.res.field is None else None for part in missing]
        samples = self._samples(staged, pose, shape)
        for k, part in enumerate(missing):
            sample = part.res.field if part.res.field is not None else samples.get(k)
            full = self._residuals(part.term, sample, pose, shape)
            if full is not part.res:
                fresh = self._part(part.term, full)
                part.res, part.z, part.weight = fresh.res, fresh.z, fresh.weight
        for part in todo:
            self._product(part)

    def _product(self, part: _TermPart) -> None:
        """``Jᵀ W r / σ`` and ``Jᵀ W J / σ²`` of one part whose residuals hold the Jacobian."""
        res, term = part.res, part.term
        jac_pose, jac_shape, rows = res.jac_pose, res.jac_shape, res.active
        z_rows, weight_rows = part.z, part.weight
        if rows is not None:                # the other rows' Jacobian is zero
            jac_pose = jac_pose[rows]
            jac_shape = None if jac_shape is None else jac_shape[rows]
            z_rows, weight_rows = z_rows[rows], weight_rows[rows]
        jac = jac_pose if not self.free_shape else np.hstack([jac_pose, jac_shape])
        # H = Jᵀ W J / σ² as (√w J / σ)ᵀ (√w J / σ), a symmetric product (ρ′ ≥ 0).
        root = np.sqrt(np.maximum(weight_rows, 0.0)) / term.sigma
        jw = jac * root[:, None]
        part.gradient = jac.T @ (weight_rows * z_rows / term.sigma)
        part.normal = jw.T @ jw

    def _priors(self, x: np.ndarray):
        """``(prior, offset, z)`` of the priors that apply to ``x``."""
        n_dof = self.body.n_dof
        for prior, offset in ((self.pose_prior, 0), (self.shape_prior, n_dof)):
            if prior is None or (offset and not self.free_shape):
                continue
            yield prior, offset, (x[offset:offset + prior.mean.size] - prior.mean) / prior.sigma

    def _combine(self, x: np.ndarray, parts: list) -> Linearization:
        """Sum the terms' parts and the priors at ``x``; remember them for this state."""
        x = np.array(x, dtype=float)
        cost = sum(part.cost for part in parts)
        for _, _, z in self._priors(x):
            cost += 0.5 * float(z @ z)

        def finish():
            self._products(parts, x)
            gradient = np.zeros(self.n)
            normal = np.zeros((self.n, self.n))
            for part in parts:
                gradient += part.gradient
                normal += part.normal
            for prior, offset, z in self._priors(x):
                index = np.arange(offset, offset + prior.mean.size)
                gradient[index] += z / prior.sigma
                normal[index, index] += 1.0 / prior.sigma ** 2
            return gradient, normal

        # The solver's last few states, so that :meth:`statistics` at its solution and
        # :meth:`prepare_linearize` at an accepted state do not evaluate every term again.
        self._recent[x.tobytes()] = (parts, self.terms)
        while len(self._recent) > RECENT_STATES:
            self._recent.pop(next(iter(self._recent)))
        return LazyLinearization(float(cost), finish)

    def statistics(self, x: np.ndarray) -> dict:
        """Per-type :class:`TermStats` at ``x``."""
        cached = self._recent.get(np.asarray(x, dtype=float).tobytes())
        if cached is None:
            self.linearize(x)
            cached = self._recent[np.asarray(x, dtype=float).tobytes()]
        parts, terms = cached
        return {term.name: part.stats() for term, part in zip(terms, parts, strict=True)}

    def prepare(self, x: np.ndarray) -> None:
        """Freeze every term's per-fit constants (metric scales) at the state ``x``."""
        pose, shape = self.split(np.clip(x, self.lower, self.upper))
        self._recent.clear()                # the terms change: earlier states are stale
        self.terms = tuple(term.prepare(self.body, pose, shape) for term in self.terms)

    def prepare_linearize(self, x: np.ndarray) -> Linearization:
        """:meth:`prepare` at ``x`` and :meth:`linearize` there, sharing the work.

        ``x`` must lie inside the bounds. Terms with the staged form (``stage``,
        ``field_points``, ``freeze``, ``residuals_from_field``; see
        :class:`bodyfit_ros.fit.observations.PointObservations`) are evaluated together,
        once. When the terms were evaluated at ``x`` since the last re-freeze (the
        solver's accepted state), terms without per-fit constants keep that evaluation,
        and staged terms that ask for the field at the same points (stereo points) re-freeze
        from it. The result is the same as ``prepare(x); linearize(x)``.
        """
        pose, shape = self.split(x)
        cached = self._recent.get(np.asarray(x, dtype=float).tobytes())
        self._recent.clear()                # the terms change: earlier states are stale
        previous = [None] * len(self.terms) if cached is None else [p.res for p in cached[0]]
        keep, staged = {}, []
        for k, term in enumerate(self.terms):
            ready = term.stage(self.body, pose, shape)
            # A term without per-fit constants nor field points is the same function
            # after the re-freeze: its evaluation at x stands.
            if (ready is term and cached is not None
                    and term.field_points(self.body, pose, shape) is None):
                keep[k] = cached[0][k]
                staged.append(None)
            else:
                staged.append(ready)
        samples = self._samples(staged, pose, shape, previous)
        terms, parts = [], []
        for k, term in enumerate(self.terms):
            if k in keep:
                terms.append(term)
                parts.append(keep[k])
                continue
            term = staged[k]
            if k in samples:
                term = term.freeze(self.body, samples[k])
            terms.append(term)
            parts.append(self._part(term, self._residuals(term, samples.get(k), pose, shape)))
        self.terms = tuple(terms)
        return self._combine(x, parts)

    def solve(self, x0: np.ndarray, options: LMOptions = LMOptions(),
              iterations_per_round: int = 1, stall_rounds: int = 2) -> LMResult:
        """Bounded LM from ``x0`` in rounds, re-freezing the per-fit constants.

        Each round (of ``iterations_per_round`` accepted LM steps) freezes the terms'
        constants (the metric scales and the silhouette rays' closest points of
        :mod:`bodyfit_ros.fit.observations`) at the current state, so that the solver
        minimises one fixed function with an exact Jacobian within the round, while the
        constants still follow the model as it moves (a scale frozen once, at a far start,
        would weight points by the wrong metaball).

        A re-freeze changes the function: the cost a round ends with is not the cost the
        next round starts from (on the tracked sequences the re-frozen cost is often
        higher, by up to a quarter on fast frames). What the rounds minimise is the cost
        each state has with the constants frozen at itself, so rounds are compared by
        their starting costs: the fit ends when ``stall_rounds`` rounds in a row start
        less than ``cost_tol`` below the best start so far, and returns that best state,
        with its terms (for :meth:`statistics`) and its cost. So the costs of two fits of
        the same data compare like for like (the tracker's re-tries keep the lower).

        Returns
        -------
        LMResult
            ``x`` the best re-frozen state, ``cost`` its cost, ``iterations`` the accepted
            steps of all rounds.
        """
        per_round = max(1, int(iterations_per_round))
        x = np.clip(np.asarray(x0, dtype=float), self.lower, self.upper)
        iterations = evaluations = 0
        initial_cost = best = None
        status = LMStatus.MAX_ITERATIONS
        stalls = 0
        while True:
            start = self.prepare_linearize(x)
            evaluations += 1
            if initial_cost is None:
                initial_cost = start.cost
            elif not start.cost < best[1] * (1.0 - options.cost_tol):
                stalls += 1
                if stalls >= stall_rounds:
                    status = LMStatus.COST
            else:
                stalls = 0
            if best is None or start.cost < best[1]:
                best = (x, start.cost, self.terms, dict(self._recent))
            if status is LMStatus.COST or iterations >= options.max_iterations:
                break
            result = levenberg_marquardt(
                self.linearize, x, self.lower, self.upper,
                replace(options, max_iterations=min(per_round,
                                                    options.max_iterations - iterations)),
                initial=start)
            iterations += result.iterations
            evaluations += result.evaluations - 1      # its first is ``start``
            if result.iterations == 0:                  # no step lowers the cost
                status = result.status
                break
            x = result.x
        x, cost, self.terms, self._recent = best
        return LMResult(x.copy(), cost, initial_cost, iterations, evaluations, status)


def fit_pose_and_shape(body, terms, pose0, shape0, free_shape: bool = False,
                       pose_prior: GaussianPrior | None = None,
                       shape_prior: GaussianPrior | None = None,
                       options: LMOptions = LMOptions(),
                       iterations_per_round: int = 1, stall_rounds: int = 2) -> FitResult:
    """Fit one frame's pose (and optionally the shape) to observations.

    Parameters
    ----------
    body : BodyModel
    terms : sequence
        Observation types (:mod:`bodyfit_ros.fit.observations`).
    pose0 : ndarray, shape (n_dof,)
        Starting pose (clipped into the joint limits).
    shape0 : ndarray, shape (n_shape,)
        The held shape, or the start when ``free_shape``.
    free_shape : bool
    pose_prior, shape_prior : GaussianPrior, optional
    options : LMOptions
    iterations_per_round : int
        LM steps between re-freezing the terms' constants (:meth:`FitProblem.solve`).
    stall_rounds : int
        Rounds in a row without a lower re-frozen cost that end the fit
        (:meth:`FitProblem.solve`).

    Returns
    -------
    FitResult
        With per-type statistics at the solution.
    """
    problem = FitProblem(body, terms, shape0, free_shape, pose_prior, shape_prior)
    lm = problem.solve(problem.pack(pose0, shape0), options, iterations_per_round,
                       stall_rounds)
    pose, shape = problem.split(lm.x)
    return FitResult(pose.copy(), np.array(shape, dtype=float), lm, problem.statistics(lm.x))
