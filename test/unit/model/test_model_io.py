"""Body model files: YAML round trip and validation, URDF export, skin mesh and PLY."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml
from model_helpers import near_skin_points, random_pose, random_shape

from bodyfit_ros.errors import InputError, ModelError
from bodyfit_ros.model import (
    body_to_dict,
    load_body,
    mesh_report,
    read_ply,
    save_body,
    skin_mesh,
    to_urdf,
    write_ply,
    write_urdf,
)
from bodyfit_ros.model.rotations import axis_angle_matrix, rpy_to_matrix


def test_yaml_round_trip(body, tmp_path):
    rng = np.random.default_rng(0)
    shape = random_shape(body, rng)
    path = save_body(tmp_path / 'model.yaml', body, shape)
    loaded, loaded_shape = load_body(path)
    np.testing.assert_array_equal(loaded_shape, shape)
    assert loaded.dof_names == body.dof_names and loaded.part_names == body.part_names
    np.testing.assert_array_equal(loaded.lower, body.lower)
    np.testing.assert_array_equal(loaded.skeleton.rest_rpy, body.skeleton.rest_rpy)
    assert loaded.threshold == body.threshold and loaded.cutoff_d == body.cutoff_d
    pose = random_pose(body, rng)
    pts = near_skin_points(body, pose, shape, 300, rng)
    np.testing.assert_array_equal(loaded.field(pts, pose, shape), body.field(pts, pose, shape))
    np.testing.assert_array_equal(loaded.keypoints(pose, shape).positions,
                                  body.keypoints(pose, shape).positions)
    data = yaml.safe_load(path.read_text())
    assert data['segment_lengths_m']['l_thigh'] == pytest.approx(
        body.segment_lengths(shape)['l_thigh'])
    # without a shape
    _, none = load_body(save_body(tmp_path / 'plain.yaml', body))
    assert none is None


def _bad(body, tmp_path, edit):
    data = body_to_dict(body, body.default_shape())
    edit(data)
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize('edit, message', [
    (lambda d: d.update(format='other'), 'format'),
    (lambda d: d.update(version=7), 'version'),
    (lambda d: d['joints'][7].update(axis=[1, 1, 0]), r'joints\[7\] \(r_waist\)\.axis'),
    (lambda d: d['joints'][8].update(axis='up'), r'joints\[8\].*axis'),
    (lambda d: d['joints'][9].update(parent='nowhere'), r'joints\[9\].*parent'),
    (lambda d: d['joints'][10].update(type='ball'), r'joints\[10\].*type'),
    (lambda d: d['joints'][11].update(lower=0.5), r'joints\[11\]'),
    (lambda d: d['joints'][6].pop('offset'), r'joints\[6\].*offset: missing'),
    (lambda d: d['parts'][2]['metaballs'][1].update(radii=[0.1, -0.1, 0.1]),
     r'parts\[2\] \(head\)\.metaballs\[1\]\.radii'),
    (lambda d: d['parts'][0].update(joint='nope'), r'parts\[0\].*joint'),
    (lambda d: d['parts'][1].update(segment_axis='w'), 'segment_axis'),
    (lambda d: d.update(threshold=1.5), 'threshold'),
    (lambda d: d['keypoints'].pop('neck'), 'keypoints'),
    (lambda d: d['shape']['width'].update(torso=-1.0), r'shape\.width\.torso'),
    (lambda d: d['shape']['length'].pop('head'), r'shape\.length'),
])
def test_invalid_files_name_the_field(body, tmp_path, edit, message):
    with pytest.raises(ModelError, match=message):
        load_body(_bad(body, tmp_path, edit))


def test_unreadable_files(tmp_path):
    (tmp_path / 'a.yaml').write_text('joints: [unclosed')
    with pytest.raises(ModelError, match='not valid YAML'):
        load_body(tmp_path / 'a.yaml')
    (tmp_path / 'b.yaml').write_text('- 1\n- 2\n')
    with pytest.raises(ModelError, match='mapping'):
        load_body(tmp_path / 'b.yaml')
    with pytest.raises(ModelError, match='cannot read'):
        load_body(tmp_path / 'missing.yaml')


def _urdf_fk(root, pose_by_name):
    """World transform of every URDF link, composing origins and joint motions."""
    joints = {j.get('name'): j for j in root.iter('joint')}
    by_child = {j.find('child').get('link'): j for j in joints.values()}
    cache = {}

    def link_tf(link):
        if link in cache:
            return cache[link]
        if link not in by_child:
            cache[link] = (np.eye(3), np.zeros(3))
            return cache[link]
        j = by_child[link]
        Rp, tp = link_tf(j.find('parent').get('link'))
        org = j.find('origin')
        xyz = np.array(org.get('xyz').split(), float)
        rpy = np.array(org.get('rpy').split(), float)
        axis = np.array(j.find('axis').get('xyz').split(), float)
        q = pose_by_name[j.get('name')]
        R0 = Rp @ rpy_to_matrix(rpy)
        t0 = tp + Rp @ xyz
        if j.get('type') == 'revolute':
            cache[link] = (R0 @ axis_angle_matrix(axis, q), t0)
        else:
            cache[link] = (R0, t0 + R0 @ axis * q)
        return cache[link]

    return {j.get('name'): link_tf(j.find('child').get('link')) for j in joints.values()}


def test_urdf_joints_limits_and_kinematics(body, tmp_path):
    rng = np.random.default_rng(1)
    shape = random_shape(body, rng)
    path = write_urdf(tmp_path / 'body.urdf', body, shape, root_link='camera_optical')
    root = ET.parse(path).getroot()
    assert root.tag == 'robot'
    joints = root.findall('joint')
    assert [j.get('name') for j in joints] == list(body.dof_names)
    for j, lo, hi in zip(joints, body.lower, body.upper, strict=True):
        limit = j.find('limit')
        assert float(limit.get('lower')) == pytest.approx(lo, abs=1e-8)
        assert float(limit.get('upper')) == pytest.approx(hi, abs=1e-8)
        assert j.get('type') in ('revolute', 'prismatic')
    assert [j.get('type') for j in joints[:6]] == ['prismatic'] * 3 + ['revolute'] * 3
    links = [lk.get('name') for lk in root.findall('link')]
    assert len(links) == len(set(links)) == body.n_dof + 1
    children = [j.find('child').get('link') for j in joints]
    assert len(set(children)) == len(children) and 'camera_optical' not in children
    assert set(body.part_names) <= set(links)
    n_visuals = sum(len(lk.findall('visual')) for lk in root.findall('link'))
    assert n_visuals == body.n_metaballs
    # the URDF's kinematics are the model's
    pose = random_pose(body, rng)
    tf = _urdf_fk(root, dict(zip(body.dof_names, pose, strict=True)))
    R, t = body.forward_kinematics(pose, shape)
    for k, name in enumerate(body.dof_names):
        np.testing.assert_allclose(tf[name][0], R[k], atol=1e-7)
        np.testing.assert_allclose(tf[name][1], t[k], atol=1e-7)


def test_urdf_rejects_bad_names(body):
    with pytest.raises(InputError, match='root_link'):
        to_urdf(body, root_link='')


def test_skin_mesh_is_closed_and_on_the_skin(body, tmp_path):
    verts, faces = skin_mesh(body, spacing_m=0.025)
    report = mesh_report(faces, len(verts))
    assert report['closed'] and report['oriented'], report
    assert report['components'] == 1 and report['euler'] == 2, report  # a sphere's topology
    # vertices lie on F = T (linear interpolation on a 2.5 cm grid: a few % off)
    pose = body.rest_pose()
    frames = body.joint_frames(pose, body.default_shape())
    world = verts @ frames.part_R[body.root_part].T + frames.part_t[body.root_part]
    F = body.field(world, pose, body.default_shape())
    assert np.median(np.abs(F - body.threshold)) < 0.02
    # outward orientation: the normals point to decreasing F
    tri = world[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(1)
    grad = body.evaluate(centre, pose, body.default_shape(), True, False, False).dF_dx
    assert np.mean(np.einsum('ti,ti->t', normal, grad) < 0) > 0.99
    # height of a 1.75 m person in the body frame (z up)
    assert 1.70 < np.ptp(verts[:, 2]) < 1.82
    path = write_ply(tmp_path / 'body.ply', verts, faces)
    v2, f2 = read_ply(path)
    np.testing.assert_allclose(v2, verts, atol=1e-6)
    np.testing.assert_array_equal(f2, faces)


def test_posed_mesh_and_bad_spacing(body):
    rng = np.random.default_rng(2)
    pose = random_pose(body, rng, scale=0.3)
    verts, faces = skin_mesh(body, pose=pose, spacing_m=0.04)
    report = mesh_report(faces, len(verts))
    assert report['closed'] and report['oriented']
    assert np.linalg.norm(verts.mean(0) - pose[:3]) < 0.5      # around the root, in world
    with pytest.raises(InputError, match='spacing_m'):
        skin_mesh(body, spacing_m=0.0)


def test_mesh_report_detects_holes():
    # a tetrahedron is closed; removing a face opens it
    faces = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    assert mesh_report(faces, 4) == {'closed': True, 'oriented': True, 'edges': 6,
                                     'euler': 2, 'components': 1}
    assert not mesh_report(faces[:3], 4)['closed']
    flipped = faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert not mesh_report(flipped, 4)['oriented']


def test_read_ply_rejects_other_files(tmp_path):
    (tmp_path / 'x.ply').write_bytes(b'not a ply')
    with pytest.raises(ModelError, match='PLY'):
        read_ply(tmp_path / 'x.ply')
