"""Body model files: YAML save/load (with validation) and URDF export.

YAML layout (``format: bodyfit_body_model``, ``version: 1``)::

    threshold: 0.1353            # T of eq. 3
    cutoff_d: 8.0                # metaballs with d > cutoff_d are skipped
    joints:                      # parents before children, the root's six DoF first
      - {name: root_tx, parent: null, type: prismatic, axis: [1, 0, 0],
         offset: [0, 0, 0], rest_rpy: [0, 0, 0], lower: -50.0, upper: 50.0}
      ...
    parts:
      - {name: pelvis, joint: root_roll, segment_axis: z,
         metaballs: [{centre: [x, y, z], radii: [lx, ly, lz]}, ...]}
    keypoints:
      pelvis: [{joint: l_p_hip, point: [0, 0, 0]}, {joint: r_p_hip, point: [0, 0, 0]}]
      ...
    shape:                       # optional: a fitted shape (1.0 = default)
      width: {pelvis: 1.0, ...}
      length: {pelvis: 1.0, ...}
    segment_lengths_m: {...}     # written for people; ignored on load

Every problem in a file raises :class:`~bodyfit_ros.errors.ModelError` naming the field
(``joints[3].axis: ...``).
"""

import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import yaml

from bodyfit_ros.atomic import write_text_atomic
from bodyfit_ros.errors import InputError, ModelError
from bodyfit_ros.keypoints import KEYPOINT_NAMES
from bodyfit_ros.model.body import AXIS_NAMES, BodyModel, KeypointDef, Part
from bodyfit_ros.model.skeleton import AXIS_UNIT_TOLERANCE, Skeleton
from bodyfit_ros.yaml_file import read_yaml

FORMAT = 'bodyfit_body_model'
VERSION = 1

#: URDF ``<limit>`` effort (N·m) and velocity (rad/s) of every joint: placeholders that URDF
#: requires; the body model has no dynamics.
URDF_JOINT_EFFORT_NM = 1000
URDF_JOINT_VELOCITY_RAD_S = 100
#: RGBA of the URDF's skin material (linear 0..1).
URDF_SKIN_RGBA = (0.9, 0.75, 0.65, 1.0)


def _floats(v) -> list:
    return [float(x) for x in np.asarray(v, dtype=float).reshape(-1)]


def body_to_dict(body: BodyModel, shape=None) -> dict:
    """Plain-data description of ``body`` (and optionally a fitted ``shape``)."""
    sk = body.skeleton
    joints = []
    for j, name in enumerate(sk.names):
        p = int(sk.parents[j])
        joints.append({
            'name': name, 'parent': None if p < 0 else sk.names[p],
            'type': 'revolute' if sk.revolute[j] else 'prismatic',
            'axis': _floats(sk.axes[j]), 'offset': _floats(sk.offsets[j]),
            'rest_rpy': _floats(sk.rest_rpy[j]),
            'lower': float(sk.lower[j]), 'upper': float(sk.upper[j])})
    parts = [{'name': p.name, 'joint': p.joint, 'segment_axis': AXIS_NAMES[p.segment_axis],
              'metaballs': [{'centre': _floats(c), 'radii': _floats(r)}
                            for c, r in zip(p.centres, p.radii, strict=True)]}
             for p in body.parts]
    keypoints = {k.name: [{'joint': j, 'point': _floats(pt)} for j, pt in k.sources]
                 for k in body.keypoint_defs}
    out = {'format': FORMAT, 'version': VERSION, 'threshold': body.threshold,
           'cutoff_d': body.cutoff_d, 'joints': joints, 'parts': parts,
           'keypoints': keypoints}
    if shape is not None:
        s = body.check_shape(shape)
        B = body.n_parts
        out['shape'] = {'width': dict(zip(body.part_names, _floats(s[:B]), strict=True)),
                        'length': dict(zip(body.part_names, _floats(s[B:]), strict=True))}
        out['segment_lengths_m'] = body.segment_lengths(s)
    return out


def _get(d: dict, key: str, where: str):
    if not isinstance(d, dict):
        raise ModelError(f'{where}: expected a mapping, got {type(d).__name__}')
    if key not in d:
        raise ModelError(f'{where}.{key}: missing')
    return d[key]


def _vec(value, where: str, n: int = 3) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f'{where}: expected {n} numbers, got {value!r}') from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ModelError(f'{where}: expected {n} finite numbers, got {value!r}')
    return arr


def _num(value, where: str) -> float:
    if isinstance(value, bool):
        raise ModelError(f'{where}: expected a number, got {value!r}')
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ModelError(f'{where}: expected a number, got {value!r}') from None
    if not math.isfinite(out):
        raise ModelError(f'{where}: expected a finite number, got {value!r}')
    return out


def body_from_dict(data: dict):
    """Inverse of :func:`body_to_dict`.

    Returns
    -------
    body : BodyModel
    shape : ndarray, shape (n_shape,) or None
        The stored fitted shape, if any.
    """
    if not isinstance(data, dict):
        raise ModelError('body model file must hold a mapping at the top level')
    if data.get('format') != FORMAT:
        raise ModelError(f'format: expected {FORMAT!r}, got {data.get("format")!r}')
    if data.get('version') != VERSION:
        raise ModelError(f'version: expected {VERSION}, got {data.get("version")!r}')
    rows = _get(data, 'joints', 'model')
    if not isinstance(rows, list) or not rows:
        raise ModelError('joints: expected a non-empty list')
    names, parents, revolute, axes, offsets, rpys, lower, upper = ([] for _ in range(8))
    for j, row in enumerate(rows):
        w = f'joints[{j}]'
        name = _get(row, 'name', w)
        if not isinstance(name, str) or not name:
            raise ModelError(f'{w}.name: expected a non-empty string')
        w = f'joints[{j}] ({name})'
        parent = _get(row, 'parent', w)
        if parent is None:
            parents.append(-1)
        elif parent in names:
            parents.append(names.index(parent))
        else:
            raise ModelError(f'{w}.parent: {parent!r} is not a joint listed before it')
        kind = _get(row, 'type', w)
        if kind not in ('revolute', 'prismatic'):
            raise ModelError(f'{w}.type: expected revolute or prismatic, got {kind!r}')
        axis = _vec(_get(row, 'axis', w), f'{w}.axis')
        if abs(np.linalg.norm(axis) - 1.0) > AXIS_UNIT_TOLERANCE:
            raise ModelError(f'{w}.axis: must be a unit vector, got {axis.tolist()}')
        names.append(name)
        revolute.append(kind == 'revolute')
        axes.append(axis)
        offsets.append(_vec(_get(row, 'offset', w), f'{w}.offset'))
        rpys.append(_vec(row.get('rest_rpy', [0, 0, 0]), f'{w}.rest_rpy'))
        lo, hi = _num(_get(row, 'lower', w), f'{w}.lower'), _num(_get(row, 'upper', w),
                                                                f'{w}.upper')
        if not lo <= 0.0 <= hi:
            raise ModelError(f'{w}: limits must satisfy lower <= 0 <= upper, got '
                             f'[{lo}, {hi}]')
        lower.append(lo)
        upper.append(hi)
    skeleton = Skeleton(names, parents, revolute, axes, offsets, rpys, lower, upper)
    prow = _get(data, 'parts', 'model')
    if not isinstance(prow, list) or not prow:
        raise ModelError('parts: expected a non-empty list')
    parts = []
    for b, row in enumerate(prow):
        w = f'parts[{b}]'
        name = _get(row, 'name', w)
        w = f'parts[{b}] ({name})'
        joint = _get(row, 'joint', w)
        if joint not in names:
            raise ModelError(f'{w}.joint: unknown joint {joint!r}')
        axis = _get(row, 'segment_axis', w)
        if axis not in AXIS_NAMES:
            raise ModelError(f'{w}.segment_axis: expected one of x, y, z, got {axis!r}')
        balls = _get(row, 'metaballs', w)
        if not isinstance(balls, list) or not balls:
            raise ModelError(f'{w}.metaballs: expected a non-empty list')
        cs, rs = [], []
        for i, ball in enumerate(balls):
            cs.append(_vec(_get(ball, 'centre', f'{w}.metaballs[{i}]'),
                           f'{w}.metaballs[{i}].centre'))
            r = _vec(_get(ball, 'radii', f'{w}.metaballs[{i}]'), f'{w}.metaballs[{i}].radii')
            if np.any(r <= 0):
                raise ModelError(f'{w}.metaballs[{i}].radii: must be > 0, got {r.tolist()}')
            rs.append(r)
        parts.append(Part(str(name), joint, AXIS_NAMES.index(axis), np.array(cs),
                          np.array(rs)))
    kps = _get(data, 'keypoints', 'model')
    if not isinstance(kps, dict):
        raise ModelError('keypoints: expected a mapping name -> sources')
    missing = [k for k in KEYPOINT_NAMES if k not in kps]
    unknown = [k for k in kps if k not in KEYPOINT_NAMES]
    if missing or unknown:
        raise ModelError(f'keypoints: missing {missing}, unknown {unknown}')
    defs = []
    for kname in KEYPOINT_NAMES:
        sources = kps[kname]
        w = f'keypoints.{kname}'
        if not isinstance(sources, list) or not sources:
            raise ModelError(f'{w}: expected a non-empty list of {{joint, point}}')
        src = []
        for i, s in enumerate(sources):
            joint = _get(s, 'joint', f'{w}[{i}]')
            if joint not in names:
                raise ModelError(f'{w}[{i}].joint: unknown joint {joint!r}')
            src.append((joint, tuple(_vec(_get(s, 'point', f'{w}[{i}]'), f'{w}[{i}].point'))))
        defs.append(KeypointDef(str(kname), tuple(src)))
    threshold = _num(_get(data, 'threshold', 'model'), 'threshold')
    cutoff = _num(_get(data, 'cutoff_d', 'model'), 'cutoff_d')
    body = BodyModel(skeleton, tuple(parts), tuple(defs), threshold, cutoff)
    shape = None
    if data.get('shape') is not None:
        sd = data['shape']
        vals = []
        for kind in ('width', 'length'):
            block = _get(sd, kind, 'shape')
            if not isinstance(block, dict) or set(block) != set(body.part_names):
                raise ModelError(f'shape.{kind}: expected one value for each part '
                                 f'{list(body.part_names)}')
            for p in body.part_names:
                v = _num(block[p], f'shape.{kind}.{p}')
                if v <= 0:
                    raise ModelError(f'shape.{kind}.{p}: must be > 0, got {v}')
                vals.append(v)
        shape = np.array(vals)
    return body, shape


def save_body(path: str | os.PathLike, body: BodyModel, shape=None) -> Path:
    """Write ``body`` (and a fitted ``shape``) as YAML, atomically."""
    text = yaml.safe_dump(body_to_dict(body, shape), sort_keys=False,
                          default_flow_style=None, width=99)
    return write_text_atomic(path, text)


def load_body(path: str | os.PathLike):
    """Read a body model YAML written by :func:`save_body`.

    Returns
    -------
    body : BodyModel
    shape : ndarray, shape (n_shape,) or None
    """
    data = read_yaml(path, 'body model', ModelError)
    try:
        return body_from_dict(data)
    except ModelError as err:
        raise ModelError(f'{path}: {err}') from None
    except InputError as err:
        raise ModelError(f'{path}: {err}') from None


def link_names(body: BodyModel) -> tuple:
    """URDF child link of every joint: the part name for part frames, else ``<joint>_link``."""
    part_of = {p.joint: p.name for p in body.parts}
    return tuple(part_of.get(n, f'{n}_link') for n in body.dof_names)


def _fmt(v) -> str:
    return ' '.join(f'{float(x):.9g}' for x in np.asarray(v).reshape(-1))


def to_urdf(body: BodyModel, shape=None, robot_name: str = 'bodyfit_person',
            root_link: str = 'body_base') -> str:
    """URDF of the body at ``shape``: one joint per DoF, the six root DoF included.

    The root DoF are a chain ``root_link -> root_tx -> ... -> root_roll`` of prismatic and
    revolute joints through dummy links (``<joint>_link``); every other joint's child link
    is its part (``pelvis``, ``torso``, ...) or a dummy link between the DoF of a 2-/3-DoF
    joint. Joint names equal the JointState names (``dof_names``), limits are the
    anatomical intervals. URDF has no ellipsoid and a scaled ``<mesh>`` would need a mesh
    file, so each metaball is a ``<visual>`` ``<sphere>`` at its centre whose radius is
    the geometric mean of its iso-``T`` semi-axes (same volume); the exact ellipsoids are
    what :meth:`BodyModel.metaball_ellipsoids` gives for RViz markers.

    Parameters
    ----------
    body : BodyModel
    shape : ndarray, shape (n_shape,), optional
        Default: all 1.
    robot_name, root_link : str
        ``<robot name>`` and the fixed link the root chain hangs from (e.g. the camera's
        optical frame, so the person appears in the cloud's frame).

    Returns
    -------
    str
        The URDF XML text.
    """
    shape = body.default_shape() if shape is None else body.check_shape(shape)
    for label, value in (('robot_name', robot_name), ('root_link', root_link)):
        if not isinstance(value, str) or not value:
            raise InputError(f'{label} must be a non-empty string')
    sk = body.skeleton
    scales = body.part_scales(shape)
    links = link_names(body)
    part_of_joint = {p.joint: b for b, p in enumerate(body.parts)}
    k = math.sqrt(-0.5 * math.log(body.threshold))
    robot = ET.Element('robot', name=robot_name)
    ET.SubElement(robot, 'link', name=root_link)
    offsets = body.joint_offsets(shape)
    for j, name in enumerate(sk.names):
        link = ET.SubElement(robot, 'link', name=links[j])
        b = part_of_joint.get(name)
        if b is not None:
            part = body.parts[b]
            for c, r in zip(part.centres, part.radii, strict=True):
                vis = ET.SubElement(link, 'visual')
                ET.SubElement(vis, 'origin', xyz=_fmt(c * scales[b]), rpy='0 0 0')
                geom = ET.SubElement(vis, 'geometry')
                radius = k * float(np.prod(r * scales[b])) ** (1.0 / 3.0)
                ET.SubElement(geom, 'sphere', radius=f'{radius:.6g}')
                ET.SubElement(vis, 'material', name='skin')
        p = int(sk.parents[j])
        joint = ET.SubElement(robot, 'joint', name=name,
                              type='revolute' if sk.revolute[j] else 'prismatic')
        ET.SubElement(joint, 'parent', link=root_link if p < 0 else links[p])
        ET.SubElement(joint, 'child', link=links[j])
        ET.SubElement(joint, 'origin', xyz=_fmt(offsets[j]),
                      rpy=_fmt(sk.rest_rpy[j]))
        ET.SubElement(joint, 'axis', xyz=_fmt(sk.axes[j]))
        ET.SubElement(joint, 'limit', lower=f'{sk.lower[j]:.9g}', upper=f'{sk.upper[j]:.9g}',
                      effort=str(URDF_JOINT_EFFORT_NM),
                      velocity=str(URDF_JOINT_VELOCITY_RAD_S))
    material = ET.SubElement(robot, 'material', name='skin')
    ET.SubElement(material, 'color', rgba=' '.join(f'{c:g}' for c in URDF_SKIN_RGBA))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding='unicode') + '\n'


def write_urdf(path: str | os.PathLike, body: BodyModel, shape=None, **kwargs) -> Path:
    """Write :func:`to_urdf` to ``path`` atomically."""
    return write_text_atomic(path, to_urdf(body, shape, **kwargs))
