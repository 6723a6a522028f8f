"""The rendered body: tapered capsules and ellipsoids on the synthetic skeleton, ray cast.

Each part is a convex primitive given by an affine map from the camera frame to a local
frame where it is either the unit sphere (an ellipsoid) or a *round cone* along the local
z axis: the convex hull of a sphere of radius ``r1`` at the origin and one of radius ``r2``
at ``(0, 0, L)``. Anisotropic scales make elliptic cross sections (the torso) and
flattened end caps. A ray ``o + t d`` maps to ``A (o - a) + t A d`` with the same ``t``,
so hits are solved exactly in the local frame (quadratics, no marching).

The round cone's lateral surface is the cone tangent to both spheres: with
``sin(alpha) = (r1 - r2) / L`` and, for a point ``w``, the axial coordinate ``h = w_z``
and the radial distance ``rho``::

    rho * cos(alpha) = r1 - h * sin(alpha),    r1 sin(alpha) <= h <= L + r2 sin(alpha)
"""

from dataclasses import dataclass

import numpy as np

from bodyfit_ros.synth.skeleton import PosedSkeleton
from bodyfit_ros.synth.texture import HEAD, SHIRT, SHOES, SKIN, TROUSERS

ROUND_CONE, ELLIPSOID = 0, 1


@dataclass(frozen=True)
class Primitive:
    """One convex body part.

    Attributes
    ----------
    name : str
    kind : int
        :data:`ROUND_CONE` or :data:`ELLIPSOID`.
    origin : ndarray, shape (3,)
        Camera-frame point mapped to the local origin.
    A : ndarray, shape (3, 3)
        Linear map camera frame → local frame (``p_local = A (p - origin)``).
    length : float
        Local axis length of a round cone (0 for an ellipsoid).
    r1, r2 : float
        Local radii at the two ends of a round cone (1 for an ellipsoid).
    frame : ndarray, shape (3, 3)
        The part's texture frame (columns: X left, Y along, Z forward, camera frame).
    material : int
    texture_offset : ndarray, shape (3,)
    centre : ndarray, shape (3,)
        Centre of a bounding sphere (camera frame).
    radius : float
        Radius of that bounding sphere.
    """

    name: str
    kind: int
    origin: np.ndarray
    A: np.ndarray
    length: float
    r1: float
    r2: float
    frame: np.ndarray
    material: int
    texture_offset: np.ndarray
    centre: np.ndarray
    radius: float


def round_cone(name: str, a, b, r1: float, r2: float, frame: np.ndarray, material: int,
               scale=(1.0, 1.0, 1.0)) -> Primitive:
    """A tapered capsule from ``a`` (radius ``r1``) to ``b`` (radius ``r2``).

    Parameters
    ----------
    a, b : array_like, shape (3,)
        End centres, camera frame, metres.
    r1, r2 : float
        Radii in metres along the part's first cross-section axis.
    frame : ndarray, shape (3, 3)
        The joint frame it moves with; its X column (its Z column for a part along X)
        orients the cross section.
    scale : tuple of 3 float
        Relative extents along (cross-section X, cross-section depth, cap axis): e.g.
        ``(1, 0.6, 0.5)`` is an elliptic cross section 0.6 times as deep as wide with caps
        half as tall as wide.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    u = axis / length
    ref = frame[:, 0] if abs(frame[:, 0] @ u) < 0.9 else frame[:, 2]
    e1 = ref - (ref @ u) * u
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    E = np.column_stack([e1, e2, u])
    sx, sy, sz = (float(v) for v in scale)
    A = np.diag([1.0 / sx, 1.0 / sy, 1.0 / sz]) @ E.T
    ext = max(r1, r2) * max(sx, sy, sz)
    return Primitive(name, ROUND_CONE, a, A, length / sz, r1, r2, frame, material,
                     _offset(name), 0.5 * (a + b), 0.5 * length + ext)


def ellipsoid(name: str, centre, radii, frame: np.ndarray, material: int) -> Primitive:
    """An ellipsoid with semi-axes ``radii`` (metres) along the columns of ``frame``."""
    centre = np.asarray(centre, dtype=float)
    radii = np.asarray(radii, dtype=float)
    A = np.diag(1.0 / radii) @ frame.T
    return Primitive(name, ELLIPSOID, centre, A, 0.0, 1.0, 1.0, frame, material,
                     _offset(name), centre, float(radii.max()))


def _offset(name: str) -> np.ndarray:
    # A deterministic per-part offset into the noise (no hash(): it is salted per run).
    code = sum((i + 1) * ord(c) for i, c in enumerate(name))
    return np.array([code % 97, (code // 7) % 89, (code // 13) % 83], dtype=float) * 1.37


def body_primitives(skel: PosedSkeleton) -> list[Primitive]:
    """The body parts of a posed skeleton.

    Parameters
    ----------
    skel : PosedSkeleton

    Returns
    -------
    list of Primitive
    """
    shape = skel.shape
    k = shape.height_m / 1.75
    tw = shape.torso_width_scale * k
    lw = shape.limb_width_scale * k
    P, R = skel.positions, skel.rotations

    def at(joint, offset):
        return P[joint] + R[joint] @ (np.asarray(offset, dtype=float) * k)

    prims = [
        ellipsoid('pelvis', at('pelvis', (0.0, 0.035, -0.012)),
                  np.array([0.165 * tw, 0.125 * k, 0.115 * tw]), R['pelvis'], TROUSERS),
        round_cone('abdomen', at('pelvis', (0.0, 0.07, -0.012)), at('chest', (0.0, 0.0, -0.01)),
                   0.145 * tw, 0.14 * tw, R['lumbar'], SHIRT, scale=(1.0, 0.66, 0.6)),
        round_cone('chest', at('chest', (0.0, 0.0, -0.01)), at('neck', (0.0, -0.045, -0.01)),
                   0.145 * tw, 0.165 * tw, R['chest'], SHIRT, scale=(1.0, 0.62, 0.42)),
        round_cone('shoulders', at('l_shoulder', (-0.03, 0.0, 0.0)),
                   at('r_shoulder', (0.03, 0.0, 0.0)), 0.055 * tw, 0.055 * tw, R['chest'],
                   SHIRT, scale=(1.0, 1.0, 1.0)),
        round_cone('neck', at('neck', (0.0, -0.03, -0.005)), at('head', (0.0, -0.06, -0.01)),
                   0.056 * tw, 0.048 * tw, R['neck'], SKIN),
        ellipsoid('head', P['head'], np.array([0.078, 0.112, 0.096]) * k, R['head'], HEAD),
        ellipsoid('nose', at('head', (0.0, -0.012, 0.09)), np.array([0.014, 0.022, 0.02]) * k,
                  R['head'], SKIN),
    ]
    for s in ('l', 'r'):
        prims += [
            round_cone(f'{s}_upper_arm', P[f'{s}_shoulder'], P[f'{s}_elbow'], 0.05 * lw,
                       0.04 * lw, R[f'{s}_shoulder'], SHIRT),
            round_cone(f'{s}_forearm', P[f'{s}_elbow'], P[f'{s}_wrist'], 0.039 * lw,
                       0.028 * lw, R[f'{s}_elbow'], SKIN),
            ellipsoid(f'{s}_hand', at(f'{s}_wrist', (0.0, -0.075, 0.0)),
                      np.array([0.024 * lw, 0.085 * k, 0.045 * lw]), R[f'{s}_wrist'], SKIN),
            round_cone(f'{s}_thigh', P[f'{s}_hip'], P[f'{s}_knee'], 0.085 * lw, 0.056 * lw,
                       R[f'{s}_hip'], TROUSERS),
            round_cone(f'{s}_shin', P[f'{s}_knee'], P[f'{s}_ankle'], 0.053 * lw, 0.038 * lw,
                       R[f'{s}_knee'], TROUSERS),
            round_cone(f'{s}_foot', at(f'{s}_ankle', (0.0, -0.033, -0.04)),
                       at(f'{s}_ankle', (0.0, -0.045, 0.15)), 0.037 * k, 0.025 * k,
                       R[f'{s}_ankle'], SHOES),
        ]
    return prims


def intersect(prim: Primitive, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Ray parameters of the first hit of rays ``origin + t * dirs`` with ``prim``.

    Parameters
    ----------
    prim : Primitive
    origin : ndarray, shape (3,)
        Common ray origin (outside the primitive).
    dirs : ndarray, shape (N, 3)
        Ray directions (any length; ``t`` is in their units).

    Returns
    -------
    ndarray, shape (N,)
        ``t > 0`` of the entry point, ``inf`` where the ray misses.
    """
    o = prim.A @ (origin - prim.origin)
    d = dirs @ prim.A.T
    if prim.kind == ELLIPSOID:
        return _sphere_hit(o, d, np.zeros(3), 1.0)
    L, r1, r2 = prim.length, prim.r1, prim.r2
    t = np.minimum(_sphere_hit(o, d, np.zeros(3), r1),
                   _sphere_hit(o, d, np.array([0.0, 0.0, L]), r2))
    s = (r1 - r2) / L
    c2 = 1.0 - s * s
    qa = (d[:, 0] ** 2 + d[:, 1] ** 2) * c2 - d[:, 2] ** 2 * s * s
    qb = 2.0 * ((o[0] * d[:, 0] + o[1] * d[:, 1]) * c2 + (r1 - o[2] * s) * d[:, 2] * s)
    qc = (o[0] ** 2 + o[1] ** 2) * c2 - (r1 - o[2] * s) ** 2
    disc = qb * qb - 4.0 * qa * qc
    ok = (disc >= 0.0) & (np.abs(qa) > 1e-14)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    safe_a = np.where(ok, qa, 1.0)
    for root in ((-qb - sq) / (2.0 * safe_a), (-qb + sq) / (2.0 * safe_a)):
        h = o[2] + root * d[:, 2]
        valid = ok & (root > 0.0) & (h >= r1 * s) & (h <= L + r2 * s)
        t = np.where(valid & (root < t), root, t)
    return t


def _sphere_hit(o, d, c, r):
    oc = o - c
    a = np.einsum('ij,ij->i', d, d)
    b = d @ oc
    cc = oc @ oc - r * r
    disc = b * b - a * cc
    hit = disc >= 0.0
    t = (-b - np.sqrt(np.where(hit, disc, 0.0))) / a
    return np.where(hit & (t > 0.0), t, np.inf)


def surface_normals(prim: Primitive, points: np.ndarray) -> np.ndarray:
    """Unit outward normals of ``prim`` at surface points (camera frame), shape (N, 3)."""
    p = (points - prim.origin) @ prim.A.T
    if prim.kind == ELLIPSOID:
        n = p
    else:
        L, r1, r2 = prim.length, prim.r1, prim.r2
        s = (r1 - r2) / L
        c = np.sqrt(1.0 - s * s)
        h = p[:, 2]
        rho = np.maximum(np.hypot(p[:, 0], p[:, 1]), 1e-12)
        n = np.stack([c * p[:, 0] / rho, c * p[:, 1] / rho, np.full(len(p), s)], axis=1)
        low, high = h < r1 * s, h > L + r2 * s
        n[low] = p[low] / r1
        n[high] = (p[high] - np.array([0.0, 0.0, L])) / r2
    world = n @ prim.A
    return world / np.linalg.norm(world, axis=1, keepdims=True)


def bounding_candidates(prim: Primitive, origin: np.ndarray,
                        unit_dirs: np.ndarray) -> np.ndarray:
    """Indices of rays (unit directions) passing within the primitive's bounding sphere."""
    v = prim.centre - origin
    proj = unit_dirs @ v
    dist2 = v @ v - proj * proj
    return np.flatnonzero((dist2 <= prim.radius ** 2) & (proj > 0.0))
