"""What a :class:`~bodyfit_ros.model.body.BodyModel` derives from its parts and skeleton.

:func:`build_layout` checks the body's structure and returns a :class:`BodyLayout`: the
part tree, the metaballs as flat arrays, the joints whose offsets the shape scales, the
keypoints' source points and the kinematic chains. It is built once per body, is
immutable (its arrays are read-only) and is what the field kernel
(:mod:`bodyfit_ros.model.field_kernel`), the keypoints, the exporters (BVH) and
:meth:`BodyModel.chain_mask` read of a body's structure.

Index conventions: ``B`` parts in :attr:`BodyModel.parts` order, ``M`` metaballs grouped
by part, ``n`` DoF in :attr:`BodyModel.dof_names` order, ``K`` scaled joint offsets.
"""

from dataclasses import dataclass

import numpy as np

from bodyfit_ros.errors import ModelError
from bodyfit_ros.keypoints import KEYPOINT_NAMES


def _frozen(*arrays):
    for arr in arrays:
        arr.setflags(write=False)


@dataclass(frozen=True)
class KeypointSources:
    """The points that the keypoints (:data:`~bodyfit_ros.keypoints.KEYPOINT_NAMES`) average.

    Keypoint k is ``weights[k] @ p`` over the S source points ``p_s``, each fixed in a joint
    frame (and scaled like the metaballs when that joint carries a part).

    Attributes
    ----------
    joint : ndarray of int, shape (S,)
        Joint frame of every source point.
    point : ndarray, shape (S, 3)
        Source point in its joint frame at unit shape, metres.
    part : ndarray of int, shape (S,)
        Part whose scale applies to the point (-1: the joint carries no part).
    weights : ndarray, shape (15, S)
        Keypoint = weighted mean of its sources (each row sums to 1).
    chain : ndarray, shape (S, n)
        1.0 where a DoF moves the source's joint frame, else 0.0.
    """

    joint: np.ndarray
    point: np.ndarray
    part: np.ndarray
    weights: np.ndarray
    chain: np.ndarray


@dataclass(frozen=True)
class BodyLayout:
    """A body's structure as index arrays (built once by :func:`build_layout`).

    Attributes
    ----------
    n_parts : int
        Number of body parts B.
    part_joint : ndarray of int, shape (B,)
        The joint whose frame each part moves with.
    parent_part : ndarray of int, shape (B,)
        The nearest part above each part in the skeleton (-1 for the root part).
    root_part : int
        The part no other part is above (the pelvis).
    parts_top_down : ndarray of int, shape (B,)
        Parts ordered parents before children (by their joint's index); the root first.
    parts_bottom_up : ndarray of int, shape (B,)
        ``parts_top_down`` reversed: the order of the subtree sums.
    part_of_joint : ndarray of int, shape (n,)
        The part each joint frame carries (-1: none).
    offset_part : ndarray of int, shape (n,)
        The part whose scale multiplies joint j's offset (the part of j's parent joint;
        -1: none, e.g. the root's DoF).
    head_part : ndarray of int, shape (n,)
        For every DoF the part whose subtree is exactly the set of parts the DoF moves: the
        pose Jacobian of eq. 13 needs that subtree's sums only.
    scaled_offset_joint, scaled_offset_part, scaled_offset_head : ndarray of int, shape (K,)
        The joints with a non-zero offset that a part's scale multiplies, that part, and
        the part heading the joint (whose subtree the offset moves): the skeleton's term
        of the shape Jacobian (eq. 14).
    segment_axis : ndarray of int, shape (B,)
        Per part, the axis of its frame scaled by the length coefficient.
    along, across : ndarray, shape (B, 3)
        Per part, 1.0 on the length axis (``along``) or on the two width axes (``across``).
    ball_part : ndarray of int, shape (M,)
        The part of every metaball.
    ball_start : ndarray of int, shape (B + 1,)
        Part b's metaballs are ``ball_start[b]:ball_start[b + 1]``.
    ball_centres, ball_radii : ndarray, shape (M, 3)
        Metaball centres ``c`` and radii ``l`` in the part frame at unit shape, metres.
    ball_centre_over_radius : ndarray, shape (M, 3)
        ``c / l`` (dimensionless), the constant of eq. 5 in units of the radius.
    chain_mask : ndarray of bool, shape (n, n)
        ``chain_mask[j, a]``: DoF a is on the chain from the root to joint j.
    keypoints : KeypointSources
    """

    n_parts: int
    part_joint: np.ndarray
    parent_part: np.ndarray
    root_part: int
    parts_top_down: np.ndarray
    parts_bottom_up: np.ndarray
    part_of_joint: np.ndarray
    offset_part: np.ndarray
    head_part: np.ndarray
    scaled_offset_joint: np.ndarray
    scaled_offset_part: np.ndarray
    scaled_offset_head: np.ndarray
    segment_axis: np.ndarray
    along: np.ndarray
    across: np.ndarray
    ball_part: np.ndarray
    ball_start: np.ndarray
    ball_centres: np.ndarray
    ball_radii: np.ndarray
    ball_centre_over_radius: np.ndarray
    chain_mask: np.ndarray
    keypoints: KeypointSources

    @property
    def n_metaballs(self) -> int:
        """Total number of metaballs M."""
        return int(self.ball_part.size)


def _part_tree(skeleton, part_joint: np.ndarray):
    """``part_of_joint``, ``parent_part`` and the subtree of every part (sets)."""
    n, B = skeleton.n, len(part_joint)
    part_of_joint = -np.ones(n, dtype=int)
    part_of_joint[part_joint] = np.arange(B)
    parent_part = -np.ones(B, dtype=int)
    for b in range(B):
        for j in reversed(skeleton.chains[part_joint[b]][:-1]):
            if part_of_joint[j] >= 0:
                parent_part[b] = part_of_joint[j]
                break
    if np.count_nonzero(parent_part < 0) != 1:
        raise ModelError('exactly one part (the root part) must have no part above it')
    order = np.argsort(part_joint)
    subtree = [set() for _ in range(B)]
    for b in order[::-1]:
        subtree[b].add(b)
        if parent_part[b] >= 0:
            subtree[parent_part[b]] |= subtree[b]
    return part_of_joint, parent_part, order, subtree


def _head_parts(skeleton, part_joint: np.ndarray, subtree: list) -> np.ndarray:
    """For every DoF the part whose subtree is exactly the parts the DoF moves."""
    n, B = skeleton.n, len(part_joint)
    head = -np.ones(n, dtype=int)
    for j in range(n):
        moved = {b for b in range(B) if j in skeleton.chains[part_joint[b]]}
        if not moved:
            continue
        top = min(moved, key=lambda b: len(skeleton.chains[part_joint[b]]))
        if subtree[top] != moved:
            raise ModelError(f'joint {skeleton.names[j]!r} moves parts that do not hang '
                             f'below one part; add a part frame')
        head[j] = top
    if np.any(head < 0):
        raise ModelError(f'every DoF must move at least one part: '
                         f'{[skeleton.names[j] for j in np.flatnonzero(head < 0)]} move none')
    return head


def _keypoint_sources(skeleton, keypoint_defs, part_of_joint) -> KeypointSources:
    names = tuple(k.name for k in keypoint_defs)
    if names != KEYPOINT_NAMES:
        raise ModelError(f'keypoints must be {list(KEYPOINT_NAMES)} in that order, '
                         f'got {list(names)}')
    sources = []
    for k, definition in enumerate(keypoint_defs):
        if not definition.sources:
            raise ModelError(f'keypoint {definition.name!r} has no sources')
        for joint, point in definition.sources:
            pt = np.asarray(point, dtype=float)
            if pt.shape != (3,) or not np.all(np.isfinite(pt)):
                raise ModelError(f'keypoint {definition.name!r}: point must be 3 finite '
                                 f'numbers')
            j = skeleton.index(joint)
            sources.append((k, j, pt, int(part_of_joint[j]), 1.0 / len(definition.sources)))
    S = len(sources)
    weights = np.zeros((len(keypoint_defs), S))
    chain = np.zeros((S, skeleton.n))
    for s, (k, j, _, _, weight) in enumerate(sources):
        weights[k, s] = weight
        chain[s, list(skeleton.chains[j])] = 1.0
    out = KeypointSources(joint=np.array([j for _, j, _, _, _ in sources]),
                          point=np.array([pt for _, _, pt, _, _ in sources]).reshape(S, 3),
                          part=np.array([pa for _, _, _, pa, _ in sources]),
                          weights=weights, chain=chain)
    _frozen(out.joint, out.point, out.part, out.weights, out.chain)
    return out


def build_layout(skeleton, parts: tuple, keypoint_defs: tuple) -> BodyLayout:
    """Check a body's structure and derive its :class:`BodyLayout`.

    Parameters
    ----------
    skeleton : Skeleton
    parts : tuple of Part
    keypoint_defs : tuple of KeypointDef

    Raises
    ------
    ModelError
        Parts sharing a joint frame, no or several root parts, a DoF that moves no part
        or parts not below one part, keypoints missing or out of order.
    """
    n, B = skeleton.n, len(parts)
    part_joint = np.array([skeleton.index(p.joint) for p in parts])
    if len(set(part_joint.tolist())) != B:
        raise ModelError('two parts share one joint frame')
    part_of_joint, parent_part, order, subtree = _part_tree(skeleton, part_joint)
    offset_part = np.array([part_of_joint[p] if p >= 0 else -1 for p in skeleton.parents])
    head = _head_parts(skeleton, part_joint, subtree)
    scaled = [(j, int(offset_part[j]), int(head[j])) for j in range(n)
              if offset_part[j] >= 0 and np.any(skeleton.offsets[j] != 0)]
    axis = np.array([p.segment_axis for p in parts])
    along = np.zeros((B, 3))
    along[np.arange(B), axis] = 1.0
    chain_mask = np.zeros((n, n), bool)
    for j, chain in enumerate(skeleton.chains):
        chain_mask[j, list(chain)] = True
    layout = BodyLayout(
        n_parts=B, part_joint=part_joint, parent_part=parent_part,
        root_part=int(np.flatnonzero(parent_part < 0)[0]), parts_top_down=order,
        parts_bottom_up=order[::-1].copy(),
        part_of_joint=part_of_joint, offset_part=offset_part, head_part=head,
        scaled_offset_joint=np.array([j for j, _, _ in scaled], dtype=int),
        scaled_offset_part=np.array([p for _, p, _ in scaled], dtype=int),
        scaled_offset_head=np.array([h for _, _, h in scaled], dtype=int),
        segment_axis=axis, along=along, across=1.0 - along,
        ball_part=np.concatenate([np.full(len(p.centres), b) for b, p in enumerate(parts)]),
        ball_start=np.cumsum([0] + [len(p.centres) for p in parts]),
        ball_centres=np.concatenate([p.centres for p in parts]),
        ball_radii=np.concatenate([p.radii for p in parts]),
        ball_centre_over_radius=np.concatenate([p.centres / p.radii for p in parts]),
        chain_mask=chain_mask,
        keypoints=_keypoint_sources(skeleton, keypoint_defs, part_of_joint))
    _frozen(*(value for value in vars(layout).values() if isinstance(value, np.ndarray)))
    return layout
