"""Skin mesh of the iso-surface ``F = T`` (eq. 3): marching tetrahedra and PLY files.

The field is sampled on a regular grid; every cube is split into the six Kuhn
tetrahedra around its main diagonal (the same split in every cube, so neighbouring
tetrahedra share faces) and each tetrahedron contributes one triangle (one corner on the
other side) or two (two and two). Surface vertices are identified by the grid edge they
lie on, so neighbouring pieces share them: with the surface inside the grid the mesh is
closed (every edge in exactly two triangles). Triangles are oriented with the normal
pointing out of the body (toward lower F).
"""

import os
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from bodyfit_ros.atomic import write_bytes_atomic
from bodyfit_ros.errors import InputError, ModelError

# Corner c of a cube is at (c & 1, (c >> 1) & 1, (c >> 2) & 1).
_CORNERS = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)])
_KUHN = np.array([[0, 1, 3, 7], [0, 2, 3, 7], [0, 2, 6, 7],
                  [0, 4, 6, 7], [0, 4, 5, 7], [0, 1, 5, 7]])


def _marching_tetrahedra(values: np.ndarray, level: float):
    """Triangles of ``{values = level}`` on a grid of unit spacing (inside: > level).

    Returns
    -------
    vertices : ndarray, shape (V, 3)
        In grid index coordinates.
    faces : ndarray of int, shape (T, 3)
    """
    nx, ny, nz = values.shape
    inside = values > level
    flat_v = values.reshape(-1)
    stride = np.array([ny * nz, nz, 1])
    # Cubes with both inside and outside corners.
    cube_in = np.stack([inside[cx:nx - 1 + cx, cy:ny - 1 + cy, cz:nz - 1 + cz]
                        for cx, cy, cz in _CORNERS], axis=-1)
    mixed = cube_in.any(-1) & ~cube_in.all(-1)
    origin = np.argwhere(mixed)                                      # (C, 3)
    corner_ids = (origin[:, None, :] + _CORNERS[None]) @ stride      # (C, 8)
    tet = corner_ids[:, _KUHN].reshape(-1, 4)                        # (C*6, 4) vertex ids
    tin = inside.reshape(-1)[tet]
    n_in = tin.sum(1)
    coords = np.stack(np.unravel_index(tet, values.shape), axis=-1).astype(float)
    tris_a, tris_b = [], []                                          # edge endpoint pairs
    ref_in, ref_out = [], []

    # One corner alone on its side: triangle on its three edges.
    for lone_inside in (True, False):
        sel = np.flatnonzero(n_in == (1 if lone_inside else 3))
        if sel.size:
            t4, i4 = tet[sel], tin[sel]
            lone = np.argmax(i4 if lone_inside else ~i4, axis=1)
            others = np.array([[k for k in range(4) if k != m] for m in range(4)])[lone]
            a = t4[np.arange(len(sel)), lone]
            b = np.take_along_axis(t4, others, axis=1)
            tris_a.append(np.repeat(a[:, None], 3, axis=1))
            tris_b.append(b)
            c4 = coords[sel]
            pa = c4[np.arange(len(sel)), lone]
            pb = np.take_along_axis(c4, others[:, :, None], axis=1).mean(1)
            ref_in.append(pa if lone_inside else pb)
            ref_out.append(pb if lone_inside else pa)
    # Two and two: a quad on the four crossing edges, cycle (ac, ad, bd, bc).
    sel = np.flatnonzero(n_in == 2)
    if sel.size:
        t4, i4, c4 = tet[sel], tin[sel], coords[sel]
        order = np.argsort(~i4, axis=1, kind='stable')               # inside first
        v = np.take_along_axis(t4, order, axis=1)
        pc = np.take_along_axis(c4, order[:, :, None], axis=1)
        a, b, c, d = v.T
        quad_a = np.stack([a, a, b, b], axis=1)
        quad_b = np.stack([c, d, d, c], axis=1)
        for tri in ((0, 1, 2), (0, 2, 3)):
            tris_a.append(quad_a[:, tri])
            tris_b.append(quad_b[:, tri])
            ref_in.append(pc[:, :2].mean(1))
            ref_out.append(pc[:, 2:].mean(1))
    if not tris_a:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=int)
    ea = np.concatenate(tris_a)
    eb = np.concatenate(tris_b)
    p_in = np.concatenate(ref_in)
    p_out = np.concatenate(ref_out)
    # Orientation from the grid geometry of the edge midpoints (never degenerate).
    lo_e, hi_e = np.minimum(ea, eb), np.maximum(ea, eb)
    mid = 0.5 * (np.stack(np.unravel_index(lo_e, values.shape), -1)
                 + np.stack(np.unravel_index(hi_e, values.shape), -1))
    normal = np.cross(mid[:, 1] - mid[:, 0], mid[:, 2] - mid[:, 0])
    flip = np.einsum('ti,ti->t', normal, p_out - p_in) < 0
    ea[flip] = ea[flip][:, ::-1]
    eb[flip] = eb[flip][:, ::-1]
    lo_e, hi_e = np.minimum(ea, eb), np.maximum(ea, eb)
    keys = lo_e.astype(np.int64) * flat_v.size + hi_e
    uniq, faces = np.unique(keys.reshape(-1), return_inverse=True)
    faces = faces.reshape(-1, 3)
    e0, e1 = uniq // flat_v.size, uniq % flat_v.size
    v0, v1 = flat_v[e0], flat_v[e1]
    s = np.clip((level - v0) / (v1 - v0), 0.0, 1.0)
    p0 = np.stack(np.unravel_index(e0, values.shape), -1)
    p1 = np.stack(np.unravel_index(e1, values.shape), -1)
    vertices = p0 + s[:, None] * (p1 - p0)
    return vertices, faces


def skin_mesh(body, shape=None, pose=None, spacing_m: float = 0.01,
              chunk: int = 50000):
    """Triangle mesh of the skin ``F = T``.

    Parameters
    ----------
    body : BodyModel
    shape : ndarray, shape (n_shape,), optional
        Default: all 1.
    pose : ndarray, shape (n_dof,), optional
        World pose. Omitted: the rest pose, with the vertices in the body (pelvis) frame
        (x forward, y left, z up), which is what ``body.ply`` holds.
    spacing_m : float
        Grid spacing in metres (> 0).

    Returns
    -------
    vertices : ndarray, shape (V, 3)
        Metres.
    faces : ndarray of int, shape (T, 3)
        Counter-clockwise seen from outside.
    """
    shape = body.default_shape() if shape is None else body.check_shape(shape)
    in_body_frame = pose is None
    pose = body.rest_pose() if pose is None else body.check_pose(pose)
    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise InputError(f'spacing_m must be > 0, got {spacing_m!r}')
    ell = body.metaball_ellipsoids(pose, shape)
    # On the skin sum f_i = T, so some f_i >= T / M (M balls): the skin lies inside the
    # union of the ellipsoids d_i <= ln(M / T) / 2, the iso-T radii grown by ``grow``.
    grow = np.sqrt(np.log(len(ell.centres) / body.threshold) / np.log(1.0 / body.threshold))
    half = np.abs(ell.rotations) @ (ell.radii[..., None] * grow)
    lo = (ell.centres - half[..., 0]).min(0) - 2 * spacing_m
    hi = (ell.centres + half[..., 0]).max(0) + 2 * spacing_m
    n = np.ceil((hi - lo) / spacing_m).astype(int) + 1
    if np.prod(n) > 3e7:
        raise InputError(f'grid of {n.tolist()} samples is too fine; raise spacing_m')
    axes = [lo[i] + spacing_m * np.arange(n[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
    values = np.concatenate([body.field(grid[i:i + chunk], pose, shape)
                             for i in range(0, len(grid), chunk)]).reshape(tuple(n))
    border = np.concatenate([values[[0, -1]].ravel(), values[:, [0, -1]].ravel(),
                             values[:, :, [0, -1]].ravel()])
    if np.any(border > body.threshold):
        raise ModelError('skin reaches the sampling grid border; mesh would be open')
    verts, faces = _marching_tetrahedra(values, body.threshold)
    verts = lo + verts * spacing_m
    if in_body_frame:
        frames = body.joint_frames(pose, shape)
        b = body.root_part
        verts = (verts - frames.part_t[b]) @ frames.part_R[b]
    return verts, faces


def mesh_report(faces: np.ndarray, n_vertices: int) -> dict:
    """Topology of a triangle mesh.

    Returns
    -------
    dict
        ``closed`` (every edge in exactly two faces), ``oriented`` (every directed edge
        once), ``euler`` (V - E + F), ``components`` (connected pieces), ``edges``.
    """
    faces = np.asarray(faces, dtype=np.int64)
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = directed[:, 0] * n_vertices + directed[:, 1]
    und = np.sort(directed, axis=1)
    ukey, counts = np.unique(und[:, 0] * n_vertices + und[:, 1], return_counts=True)
    closed = bool(np.all(counts == 2))
    oriented = bool(np.unique(key).size == key.size)
    used = np.unique(faces)
    graph = coo_matrix((np.ones(len(und)), (und[:, 0], und[:, 1])),
                       shape=(n_vertices, n_vertices))
    _, labels = connected_components(graph, directed=False)
    comps = int(np.unique(labels[used]).size)
    return {'closed': closed, 'oriented': oriented, 'edges': int(ukey.size),
            'euler': int(used.size - ukey.size + len(faces)), 'components': comps}


def write_ply(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write a binary little-endian PLY (float32 x, y, z; uint8 + int32 face lists)."""
    v = np.asarray(vertices, dtype='<f4')
    f = np.asarray(faces, dtype='<i4')
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f'vertices (V, 3) and faces (T, 3) expected, got {v.shape}, '
                         f'{f.shape}')
    header = ('ply\nformat binary_little_endian 1.0\ncomment bodyfit_ros skin F = T\n'
              f'element vertex {len(v)}\nproperty float x\nproperty float y\n'
              f'property float z\nelement face {len(f)}\n'
              'property list uchar int vertex_indices\nend_header\n').encode('ascii')
    rec = np.empty(len(f), dtype=[('n', 'u1'), ('i', '<i4', (3,))])
    rec['n'] = 3
    rec['i'] = f
    return write_bytes_atomic(path, header + v.tobytes() + rec.tobytes())


def read_ply(path: str | os.PathLike):
    """Read a PLY written by :func:`write_ply`; returns ``(vertices, faces)``."""
    data = Path(path).read_bytes()
    end = data.find(b'end_header\n')
    if not data.startswith(b'ply\n') or end < 0:
        raise ModelError(f'{path}: not a PLY file')
    header = data[:end].decode('ascii').splitlines()
    counts = {ln.split()[1]: int(ln.split()[2]) for ln in header if ln.startswith('element')}
    if 'format binary_little_endian 1.0' not in header:
        raise ModelError(f'{path}: only binary little-endian PLY is supported')
    body = data[end + len(b'end_header\n'):]
    nv, nf = counts.get('vertex', 0), counts.get('face', 0)
    v = np.frombuffer(body, dtype='<f4', count=3 * nv).reshape(nv, 3)
    rec = np.frombuffer(body, dtype=[('n', 'u1'), ('i', '<i4', (3,))], count=nf,
                        offset=12 * nv)
    if np.any(rec['n'] != 3):
        raise ModelError(f'{path}: only triangle faces are supported')
    return v.astype(float), rec['i'].astype(np.int64)
