"""Batch refinement: one LM over all tracked frames for the shape and every pose (paper §4).

After the incremental track, the paper's "fitting step" solves for the shape of eq. 1 —
one width and one length coefficient per body part, constant over the sequence — together
with the pose of every frame, against all frames' observations at once::

    Σ_f Σ_type Σ_i ρ_type((r_fi / σ_type)²)                        (eq. 10, 11 per frame)
      + Σ_f Σ_k ((q_{f+1,k} − q_{f,k}) / (σ_k √Δ_f))²             temporal smoothness
      + Σ_f Σ_k ((q_{f,k} − q̂_{f,k}) / σ_a,k)²                     anchor to the track
      + Σ_c ((θ_c − θ̂_c) / σ_c)²                                   pull to the tracked shape
      ⇒ min  over  q_0 … q_{F-1} ∈ [joint limits],  θ ∈ [shape bounds]

(all halved). The anchor is wide (0.3 rad): it holds what the data does not fix (the
head's twist) and the smoothness alone would let drift together over the sequence. The
smoothness and shape-pull defaults are tight (:class:`RefineConfig`, notes): the batch
smooths the track and nudges the shape, because the objective's minimum on a real body is
not its truth.

Each frame's observation terms are the ones the tracker builds for it
(:meth:`bodyfit_ros.fit.tracker.Tracker.terms`), held in one
:class:`~bodyfit_ros.fit.problem.FitProblem` per frame with the shape free, so a frame's
whitening, robust loss and per-round re-freezing of metric scales and ray closest points
are exactly the tracker's, on an even subsample of its stereo points and outline rays
(:attr:`RefineConfig.max_points`, :attr:`RefineConfig.max_rays`; each kept one weighted to
stand for those it replaces). ``Δ_f`` is the number of sequence steps between neighbouring
batch frames (a lost frame left out doubles the gap: the prior is a random walk, so its
variance grows with the gap).

The normal matrix is the arrow matrix of :mod:`bodyfit_ros.fit.block_normal` (per-frame
pose blocks, block-tridiagonal coupling of neighbours by the smoothness prior, shared
shape columns); the damped steps are solved by its Schur complement with a block-Cholesky
elimination of the poses, inside the bounded LM of :mod:`bodyfit_ros.fit.lm`. The LM
judges every trial state by its *re-frozen* cost (:meth:`BatchProblem.solve`), so the cost
falls monotonically. The shape columns of every term's Jacobian are those of that
re-frozen cost: the metric residuals' include the change of their metric scale (and of a
ray's closest point) with the shape (:func:`bodyfit_ros.fit.observations._metric_shape_jacobian`),
the inside and interpenetration terms' the points and radii the shape moves.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from bodyfit_ros.errors import FitError, InputError
from bodyfit_ros.fit.block_normal import ArrowNormalMatrix
from bodyfit_ros.fit.lm import LMOptions, LMStatus, levenberg_marquardt
from bodyfit_ros.fit.observations import PointObservations, SilhouetteObservations
from bodyfit_ros.fit.problem import SHAPE_LOWER, SHAPE_UPPER, FitProblem, LazyLinearization
from bodyfit_ros.settings import check_settings, setting


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the batch refinement (each a :func:`~bodyfit_ros.settings.setting`).

    Notes
    -----
    Why the priors are what they are (BENCHMARKS.md, "Session 8: why the batch moved
    away from the truth"): the batch's objective is the tracker's, and on a body that is
    not a metaball model its minimum is not at the truth. At poses fitted to the true
    keypoints (5.5 mm) the observation terms cost more than at the track (points 32 101
    against 29 912 on ``arms``), and with the lengths free (σ 0.05) the surface data move
    the joints between parts (walking sequences: upper arms +5 … +20 %, thighs
    +2 … +9 %, the neck up: spine +5 … +9 %, neck–head −3 … −13 %), limb error
    2.64 → 5.26 % (640×480, 5 sequences). On the model's own data the
    same fit recovers poses and shape
    (``test_recovers_the_truth_from_the_trackers_terms_on_the_models_own_data``), so it
    is the objective, not the solver. What the batch adds over the track is the
    sequence: the smoothness σ are those of a smoother (0.05 rad a frame for the joints),
    not the tracker's prediction σ (0.25 rad, which let each frame keep its jitter), and
    the shape moves only a little from the clicked frame's (σ 0.01 / 0.002), the widths
    that place joints (:func:`skeleton_coefficients`) as little as the lengths. The
    outline rays weigh twice what they do in the tracker (``outline_sigma_scale`` 0.7):
    measured better on all 5 sequences at seed 0 (MPJPE 24.3 → 23.8 mm, limb
    2.27 → 2.19 %), seed 1 and 320×240; 0.5 lengthened the tall body's skeleton.
    """

    max_iterations: int = setting(15, 'Accepted LM steps of the batch fit at most.', min=1,
                                  max=10000)
    cost_tol: float = setting(
        1e-4, 'The batch fit ends when a step lowers the cost by less than this fraction.',
        min=0.0, max=1.0)
    smooth_sigma_m: float = setting(
        0.01, 'Temporal smoothness: root translation sigma between neighbouring frames '
        "(a smoother's, tighter than the tracker's motion_sigma_m; see the notes).",
        unit='metres', min=1e-5, max=100.0)
    smooth_sigma_root_rad: float = setting(
        0.03, 'Temporal smoothness: root rotation sigma between neighbouring frames.',
        unit='radians', min=1e-5, max=100.0)
    smooth_sigma_joint_rad: float = setting(
        0.05, 'Temporal smoothness: joint angle sigma between neighbouring frames '
        "(the tracker's 0.25 left each frame's jitter in; see the notes).",
        unit='radians', min=1e-5, max=100.0)
    anchor_sigma_m: float = setting(
        0.10, "Pull of every frame's root translation toward its tracked value (keeps DoF the "
        'data does not fix, which smoothness alone lets drift together).', unit='metres',
        min=1e-5, max=1e6)
    anchor_sigma_rad: float = setting(
        0.30, "Pull of every frame's angles toward their tracked values (e.g. the head's "
        'twist, which a round head does not fix).', unit='radians', min=1e-5, max=1e6)
    initial_damping: float = setting(
        1.0, 'LM damping at the start, relative to the normal matrix diagonal (large: '
        'short first steps, which keep the frozen metric scales and ray closest points '
        'valid).', min=1e-12, max=1e6)
    max_points: int = setting(
        1000, "Stereo points per frame in the batch fit: an even subsample of the frame's, "
        'each weighted to stand for those it replaces (the cost keeps its scale). 1000 '
        "(with 150 rays) halves the fit's time at the accuracy of the tracker's 4000 "
        'under the session-8 priors (BENCHMARKS.md, session 8).', min=1, max=1000000)
    max_rays: int = setting(
        150, 'Outline rays per silhouette term and frame in the batch fit (an even, '
        "weighted subsample as for the points; the tracker's is 300).",
        min=1, max=1000000)
    outline_sigma_scale: float = setting(
        0.7, "The outline rays' sigma in the batch, relative to the tracker's (the "
        "'silhouette' term; coverage rays keep theirs): 0.7 weights the person's occluding "
        'contour twice as much against the stereo points, whose depth the metaball '
        "shape's mismatch biases (BENCHMARKS.md, session 8).", min=1e-3, max=1e3)
    width_sigma: float = setting(
        0.01, 'Pull of the width coefficients toward the tracked shape (relative sigma; '
        "0.10 let the surface data trade widths against the poses, see the notes). The "
        'widths that place joints (pelvis, torso, head) take length_sigma.',
        min=1e-5, max=100.0)
    length_sigma: float = setting(
        0.002, 'Pull of the length coefficients, and of the widths that place joints, '
        'toward the tracked shape (relative sigma; the surface data alone lengthen parts '
        "to make up for the metaballs' mismatch with the person's shape: 0.05 doubled "
        'the limb-length error).', min=1e-5, max=100.0)

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class BatchLayout:
    """Where every unknown sits in the batch vector ``[q_0, …, q_{F-1}, θ]``.

    Attributes
    ----------
    n_frames, n_dof, n_shape : int
    """

    n_frames: int
    n_dof: int
    n_shape: int

    @property
    def size(self) -> int:
        """Length of the batch vector, ``F n_dof + n_shape``."""
        return self.n_frames * self.n_dof + self.n_shape

    def pack(self, poses: np.ndarray, shape: np.ndarray) -> np.ndarray:
        """The batch vector of poses (F, n_dof) and a shape (n_shape,)."""
        poses = np.asarray(poses, dtype=float).reshape(self.n_frames, self.n_dof)
        return np.concatenate([poses.reshape(-1), np.asarray(shape, dtype=float)])

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(poses (F, n_dof), shape (n_shape,))`` of a batch vector (views)."""
        split = self.n_frames * self.n_dof
        return x[:split].reshape(self.n_frames, self.n_dof), x[split:]

    def frame_vector(self, x: np.ndarray, frame: int) -> np.ndarray:
        """Frame ``frame``'s own unknowns ``[q_f, θ]``, what its FitProblem takes."""
        poses, shape = self.unpack(x)
        return np.concatenate([poses[frame], shape])


@dataclass(frozen=True)
class TrackedFrame:
    """One frame of the incremental track, as the refinement sees it.

    Attributes
    ----------
    index : int
        Position in the sequence (gaps between batch frames widen the smoothness prior).
    terms : sequence
        The frame's observation terms (:meth:`Tracker.terms`).
    pose : ndarray, shape (n_dof,)
        The tracked pose (the start).
    """

    index: int
    terms: Sequence
    pose: np.ndarray


@dataclass(frozen=True)
class RefineResult:
    """The outcome of :func:`refine_sequence`.

    Attributes
    ----------
    indices : ndarray of int, shape (F,)
        Sequence positions of the batch frames.
    poses : ndarray, shape (F, n_dof)
        Refined poses.
    shape : ndarray, shape (n_shape,)
        The refined shape (widths, then lengths; 1.0 = default body).
    initial_shape : ndarray, shape (n_shape,)
    initial_cost, cost : float
        Batch cost (eq. 11 summed over frames + priors) before and after.
    frame_costs_before, frame_costs_after : ndarray, shape (F,)
        Each frame's observation cost (no priors) before and after.
    inlier_ratio_before, inlier_ratio_after : ndarray, shape (F,)
        Fraction of stereo points within the loss scale.
    iterations : int
        Accepted LM steps.
    status : LMStatus
    stats : list of dict
        Per frame, the per-type :class:`~bodyfit_ros.fit.problem.TermStats` after.
    """

    indices: np.ndarray
    poses: np.ndarray
    shape: np.ndarray
    initial_shape: np.ndarray
    initial_cost: float
    cost: float
    frame_costs_before: np.ndarray
    frame_costs_after: np.ndarray
    inlier_ratio_before: np.ndarray
    inlier_ratio_after: np.ndarray
    iterations: int
    status: LMStatus
    stats: list = field(default_factory=list)

    @property
    def message(self) -> str:
        """One line: what the batch fit did."""
        return (f'{len(self.indices)} frames, {self.iterations} LM steps, cost '
                f'{self.initial_cost:.6g} -> {self.cost:.6g} ({self.status.value})')


class _BatchLinearization(LazyLinearization):
    """A batch state's cost and per-frame costs; gradient and normal matrix when read.

    The normal matrix is an :class:`ArrowNormalMatrix`.
    """

    __slots__ = ('frame_costs',)

    def __init__(self, cost: float, frame_costs: np.ndarray, finish):
        super().__init__(cost, finish)
        self.frame_costs = frame_costs


class BatchProblem:
    """All frames' observations, the smoothness prior and the shape pull, over one vector.

    Parameters
    ----------
    body : BodyModel
    frames : sequence of TrackedFrame
        In sequence order (strictly increasing ``index``).
    shape0 : ndarray, shape (n_shape,)
        The tracked shape: the start and the centre of the shape pull.
    config : RefineConfig
    shape_centre : ndarray, shape (n_shape,), optional
        Another centre of the shape pull than ``shape0`` (a second round started from
        the first's shape and pulled toward the clicked frame's).
    """

    def __init__(self, body, frames: Sequence[TrackedFrame], shape0, config: RefineConfig,
                 shape_centre=None):
        if not len(frames):
            raise FitError('no tracked frame to refine')
        indices = np.array([f.index for f in frames])
        if np.any(np.diff(indices) <= 0):
            raise InputError('batch frames must be in increasing sequence order')
        self.body = body
        self.config = config
        self.indices = indices
        self.shape0 = body.check_shape(shape0).copy()
        #: The centre of the shape pull, shape (n_shape,).
        self.shape_centre = (self.shape0 if shape_centre is None
                             else body.check_shape(shape_centre, 'shape_centre').copy())
        self.layout = BatchLayout(len(frames), body.n_dof, body.n_shape)
        self.frames = [FitProblem(body, [_batch_term(t, config) for t in f.terms],
                                  self.shape0, free_shape=True) for f in frames]
        step_sigma = np.full(body.n_dof, config.smooth_sigma_joint_rad)
        step_sigma[:3] = config.smooth_sigma_m
        step_sigma[3:6] = config.smooth_sigma_root_rad
        gaps = np.diff(indices).astype(float)
        #: Smoothness σ of every neighbour pair, shape (F - 1, n_dof).
        self.smooth_sigma = step_sigma[None, :] * np.sqrt(gaps)[:, None]
        anchor = np.full(body.n_dof, config.anchor_sigma_rad)
        anchor[:3] = config.anchor_sigma_m
        #: Anchor σ of every DoF, shape (n_dof,).
        self.anchor_sigma = anchor
        #: Pull σ of every shape coefficient, shape (n_shape,): ``length_sigma`` for those
        #: that place the joint centres (:func:`skeleton_coefficients`), else ``width_sigma``.
        self.shape_sigma = np.where(skeleton_coefficients(body), config.length_sigma,
                                    config.width_sigma)
        F = self.layout.n_frames
        self.lower = np.concatenate([np.tile(body.lower, F), np.full(body.n_shape, SHAPE_LOWER)])
        self.upper = np.concatenate([np.tile(body.upper, F), np.full(body.n_shape, SHAPE_UPPER)])
        self.x0 = np.clip(self.layout.pack(np.array([f.pose for f in frames]), self.shape0),
                          self.lower, self.upper)
        #: The tracked poses, shape (F, n_dof): the start and the anchors' centres.
        self.poses0 = self.layout.unpack(self.x0)[0].copy()

    # -- priors --------------------------------------------------------------------------
    def _prior_cost(self, x: np.ndarray) -> float:
        poses, shape = self.layout.unpack(x)
        steps = np.diff(poses, axis=0) / self.smooth_sigma
        anchor = (poses - self.poses0) / self.anchor_sigma
        pull = (shape - self.shape_centre) / self.shape_sigma
        return 0.5 * float(np.sum(steps ** 2) + np.sum(anchor ** 2) + pull @ pull)

    def _assemble(self, x: np.ndarray, frame_lins) -> tuple[np.ndarray, ArrowNormalMatrix]:
        """The batch gradient and arrow normal matrix from the frames' own (eq. 11)."""
        layout = self.layout
        F, n, m = layout.n_frames, layout.n_dof, layout.n_shape
        poses, shape = layout.unpack(x)
        grad_pose = np.empty((F, n))
        grad_shape = np.zeros(m)
        blocks = np.empty((F, n, n))
        border = np.empty((F, n, m))
        corner = np.zeros((m, m))
        for f, lin in enumerate(frame_lins):
            g, h = lin.gradient, lin.normal
            grad_pose[f] = g[:n]
            grad_shape += g[n:]
            blocks[f] = h[:n, :n]
            border[f] = h[:n, n:]
            corner += h[n:, n:]
        # Smoothness: ½ Σ ((q_{f+1} − q_f)/σ)², diagonal weights w = 1/σ².
        weight = 1.0 / self.smooth_sigma ** 2                          # (F - 1, n)
        step = np.diff(poses, axis=0) * weight
        grad_pose[:-1] -= step
        grad_pose[1:] += step
        diagonal = np.zeros((F, n))
        diagonal[:-1] += weight
        diagonal[1:] += weight
        # The anchor: ½ Σ ((q_f − q̂_f)/σ_a)².
        grad_pose += (poses - self.poses0) / self.anchor_sigma ** 2
        diagonal += 1.0 / self.anchor_sigma ** 2
        blocks[:, np.arange(n), np.arange(n)] += diagonal
        coupling = np.zeros((F - 1, n, n))
        coupling[:, np.arange(n), np.arange(n)] = -weight
        # The pull toward the tracked shape.
        grad_shape += (shape - self.shape_centre) / self.shape_sigma ** 2
        corner[np.arange(m), np.arange(m)] += 1.0 / self.shape_sigma ** 2
        gradient = np.concatenate([grad_pose.reshape(-1), grad_shape])
        return gradient, ArrowNormalMatrix(blocks, coupling, border, corner)

    def _combine(self, x: np.ndarray, frame_lins) -> _BatchLinearization:
        x = np.array(x, dtype=float)
        frame_costs = np.array([lin.cost for lin in frame_lins])
        cost = float(frame_costs.sum()) + self._prior_cost(x)
        return _BatchLinearization(cost, frame_costs, lambda: self._assemble(x, frame_lins))

    # -- what the solver calls -----------------------------------------------------------
    def linearize(self, x: np.ndarray) -> _BatchLinearization:
        """Batch cost at ``x``; gradient and normal matrix when read (terms held frozen)."""
        return self._combine(x, [problem.linearize(self.layout.frame_vector(x, f))
                                 for f, problem in enumerate(self.frames)])

    def prepare_linearize(self, x: np.ndarray) -> _BatchLinearization:
        """Re-freeze every frame's per-fit constants at ``x``, then :meth:`linearize`."""
        return self._combine(x, [problem.prepare_linearize(self.layout.frame_vector(x, f))
                                 for f, problem in enumerate(self.frames)])

    def frame_statistics(self, x: np.ndarray) -> list[dict]:
        """Per frame, the per-type :class:`~bodyfit_ros.fit.problem.TermStats` at ``x``."""
        return [problem.statistics(self.layout.frame_vector(x, f))
                for f, problem in enumerate(self.frames)]

    def solve(self, options: LMOptions, initial: _BatchLinearization | None = None):
        """Bounded LM from :attr:`x0` whose every trial state is re-frozen at itself.

        The cost a state is judged by is the one with the terms' per-fit constants (metric
        scales, ray closest points) frozen at that state — what :meth:`FitProblem.solve`
        compares its rounds by. Here every trial goes through :meth:`prepare_linearize`, so a
        step is accepted only when it lowers that cost: the fit decreases the re-frozen cost
        monotonically, and the terms' shape Jacobians are that cost's. (Freezing once and
        iterating on the frozen function, or re-freezing between rounds and keeping the
        last state, was measured on the demo bag with shape Jacobians that held the scales:
        they missed the scales' own change and pointed the widths of shins and feet the
        wrong way — they inflated by 0.2–0.6 and MPJPE rose from 45 to 63–73 mm on its
        first 12 frames.)

        Parameters
        ----------
        options : LMOptions
        initial : _BatchLinearization, optional
            :meth:`prepare_linearize` at :attr:`x0`, when the caller has it.

        Returns
        -------
        LMResult
            ``x`` the solution; the frames' terms stay frozen there.
        """
        result = levenberg_marquardt(self.prepare_linearize, self.x0, self.lower, self.upper,
                                     options, initial=initial)
        self.prepare_linearize(result.x)             # the frames' terms at the solution
        return result


def refine_sequence(body, frames: Sequence[TrackedFrame], shape0,
                    config: RefineConfig = RefineConfig(), shape_centre=None) -> RefineResult:
    """Refine the shape and every frame's pose of a track in one batch LM (paper §4).

    Parameters
    ----------
    body : BodyModel
    frames : sequence of TrackedFrame
        The frames to refine (the caller leaves lost ones out), in sequence order.
    shape0 : ndarray, shape (n_shape,)
        The tracked shape (the start, and the centre of the shape pull).
    config : RefineConfig
    shape_centre : ndarray, shape (n_shape,), optional
        Another centre of the shape pull (:class:`BatchProblem`).

    Returns
    -------
    RefineResult

    Raises
    ------
    FitError
        No frames.
    """
    problem = BatchProblem(body, frames, shape0, config, shape_centre)
    options = LMOptions(max_iterations=config.max_iterations, cost_tol=config.cost_tol,
                        initial_damping=config.initial_damping)
    first = problem.prepare_linearize(problem.x0)
    first_stats = problem.frame_statistics(problem.x0)
    lm = problem.solve(options, initial=first)
    x = lm.x
    best = problem.linearize(x)
    stats = problem.frame_statistics(x)
    poses, shape = problem.layout.unpack(x)
    return RefineResult(problem.indices.copy(), poses.copy(), shape.copy(),
                        problem.shape0.copy(), first.cost, best.cost, first.frame_costs,
                        best.frame_costs, _inlier_ratios(first_stats), _inlier_ratios(stats),
                        lm.iterations, lm.status, stats)


def skeleton_coefficients(body, step: float = 1e-3) -> np.ndarray:
    """The skeleton's shape coefficients: every length, and the widths that move joints.

    Of the widths, those whose part carries joint centres across its segment (the pelvis
    places the hips, the torso the shoulders, the head its own centre). The batch holds
    all of these with ``length_sigma``: the surface data bias them as they bias the
    lengths (on the tall, slim body a torso width held only by ``width_sigma`` pulled the
    shoulders 2.4 cm together, shoulder-width error 3 → 9 %).

    Parameters
    ----------
    body : BodyModel
    step : float
        Change of a coefficient for the test, relative.

    Returns
    -------
    ndarray of bool, shape (n_shape,)
        True for the lengths (the second half, :attr:`BodyModel.shape_names`) and for the
        widths whose change moves a keypoint (at the rest pose and the default shape).
    """
    pose, shape = body.rest_pose(), body.default_shape()
    base = body.keypoints(pose, shape).positions
    moves = np.arange(body.n_shape) >= body.n_parts
    for c in range(body.n_shape):
        changed = shape.copy()
        changed[c] += step
        moves[c] |= np.max(np.abs(body.keypoints(pose, changed).positions - base)) > 1e-9
    return moves


def _batch_term(term, config: RefineConfig):
    """A frame's term as the batch fits it: stereo points and rays evenly subsampled.

    Each kept observation stands for those it replaces (:meth:`ObservationTerm.subsample`),
    so a frame's cost keeps its scale against the priors; the other types are kept whole.
    The outline rays' σ is the tracker's times :attr:`RefineConfig.outline_sigma_scale`.
    """
    if isinstance(term, PointObservations):
        return term.subsample(config.max_points)
    if isinstance(term, SilhouetteObservations):
        term = term.subsample(config.max_rays)
        if term.name == 'silhouette':
            term = replace(term, sigma=term.sigma * config.outline_sigma_scale)
        return term
    return term


def _inlier_ratios(stats: list[dict]) -> np.ndarray:
    return np.array([s['points'].inlier_ratio if 'points' in s else 0.0 for s in stats])
