"""Forward kinematics, keypoints and the default body's geometry."""

import numpy as np
import pytest
from model_helpers import near_skin_points, random_pose, random_shape

from bodyfit_ros.keypoints import KEYPOINT_INDEX, KEYPOINT_NAMES, SEGMENTS
from bodyfit_ros.model import default_body
from bodyfit_ros.model.rotations import rpy_to_matrix

JOINTS = ['waist', 'y_waist', 'r_waist', 'y_head', 'p_head', 'r_head']
for side in 'lr':
    JOINTS += [f'{side}_{j}' for j in ('y_shoulder', 'p_shoulder', 'r_shoulder', 'elbow',
                                       'p_wrist', 'r_wrist', 'y_hip', 'p_hip', 'r_hip',
                                       'knee', 'p_ankle', 'r_ankle')]
PARTS = ['pelvis', 'torso', 'head', 'l_upper_arm', 'l_forearm', 'l_hand', 'r_upper_arm',
         'r_forearm', 'r_hand', 'l_thigh', 'l_shin', 'l_foot', 'r_thigh', 'r_shin', 'r_foot']


def test_names_sizes_and_limits(body):
    assert body.dof_names[:6] == ('root_tx', 'root_ty', 'root_tz', 'root_yaw', 'root_pitch',
                                  'root_roll')
    assert sorted(body.dof_names[6:]) == sorted(JOINTS)
    assert body.part_names == tuple(PARTS)
    assert body.n_shape == 2 * len(PARTS)
    assert 36 <= body.n_metaballs <= 80
    assert np.all(body.lower < 0) and np.all(body.upper > 0)
    sk = body.skeleton
    assert sk.parents[0] == -1 and all(sk.parents[j] < j for j in range(1, sk.n))
    assert not body.lower.flags.writeable and not sk.axes.flags.writeable
    # realistic ranges: nothing beyond a full turn except the root, knees only bend back
    assert np.all(body.upper[6:] - body.lower[6:] < 4.2)
    knee = body.dof_names.index('l_knee')
    assert body.lower[knee] > -0.2 and body.upper[knee] > 2.0


def test_rotations_are_orthonormal(body):
    rng = np.random.default_rng(0)
    poses = np.stack([random_pose(body, rng) for _ in range(5)])
    R, t = body.forward_kinematics(poses, random_shape(body, rng))
    assert R.shape == (5, body.n_dof, 3, 3) and t.shape == (5, body.n_dof, 3)
    np.testing.assert_allclose(R @ R.transpose(0, 1, 3, 2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_batch_fk_equals_single(body):
    rng = np.random.default_rng(1)
    shape = random_shape(body, rng)
    poses = np.stack([random_pose(body, rng) for _ in range(4)])
    R, t = body.forward_kinematics(poses, shape)
    kb = body.keypoints_batch(poses, shape)
    for f in range(4):
        R1, t1 = body.forward_kinematics(poses[f], shape)
        np.testing.assert_allclose(R[f], R1, atol=1e-14)
        np.testing.assert_allclose(t[f], t1, atol=1e-14)
        np.testing.assert_allclose(kb[f], body.keypoints(poses[f], shape).positions,
                                   atol=1e-14)


def test_bone_lengths_do_not_depend_on_pose(body):
    rng = np.random.default_rng(2)
    shape = random_shape(body, rng)
    rest = body.segment_lengths(shape)
    bones = body.bone_lengths(shape)
    for _ in range(3):
        pose = random_pose(body, rng)
        _, t = body.forward_kinematics(pose, shape)
        parents = body.skeleton.parents
        np.testing.assert_allclose(np.linalg.norm(t[6:] - t[parents[6:]], axis=1), bones[6:],
                                   atol=1e-12)
        kp = body.keypoints(pose, shape).positions
        for name, (a, b) in SEGMENTS.items():
            if name == 'spine':                 # crosses the waist joint: pose-dependent
                continue
            length = np.linalg.norm(kp[KEYPOINT_INDEX[a]] - kp[KEYPOINT_INDEX[b]])
            assert length == pytest.approx(rest[name], abs=1e-12), name


def test_root_moves_everything_rigidly(body):
    rng = np.random.default_rng(3)
    shape = random_shape(body, rng)
    pose = random_pose(body, rng)
    moved = pose.copy()
    moved[:6] = [0.3, -0.2, 1.0, 0.7, -0.4, 0.25]
    R0, t0 = body.forward_kinematics(pose, shape)
    R1, t1 = body.forward_kinematics(moved, shape)
    # one rigid transform maps every joint frame of the first pose onto the second
    D = R1[5] @ R0[5].T
    np.testing.assert_allclose(R1[6:], D @ R0[6:], atol=1e-12)
    np.testing.assert_allclose(t1[6:], (t0[6:] - t0[5]) @ D.T + t1[5], atol=1e-12)
    pts = near_skin_points(body, pose, shape, 200, rng)
    np.testing.assert_allclose(body.field(pts, pose, shape),
                               body.field((pts - t0[5]) @ D.T + t1[5], moved, shape),
                               atol=1e-12)


def test_root_convention(body):
    """Trans(t) @ R_UP @ Rz(yaw) Ry(pitch) Rx(roll).

    Zero angles stand upright in an optical frame (up = -y) facing away from the camera
    (+z); yaw = pi faces the camera.
    """
    shape = body.default_shape()
    pose = body.rest_pose()
    pose[:6] = [0.1, 0.2, 3.0, 0.4, -0.3, 0.2]
    frames = body.joint_frames(pose, shape)
    R_up = rpy_to_matrix([0.0, -np.pi / 2, np.pi / 2])
    np.testing.assert_allclose(frames.R[5], R_up @ rpy_to_matrix([0.2, -0.3, 0.4]),
                               atol=1e-12)
    np.testing.assert_allclose(frames.t[5], [0.1, 0.2, 3.0])
    kp = body.keypoints(body.rest_pose(), shape).positions
    up = kp[KEYPOINT_INDEX['head']] - kp[KEYPOINT_INDEX['pelvis']]
    assert up[1] < -0.7 and abs(up[0]) < 1e-9
    left = kp[KEYPOINT_INDEX['l_hip']] - kp[KEYPOINT_INDEX['r_hip']]
    assert left[0] < -0.1                       # facing +z, the person's left is -x
    facing = body.rest_pose()
    facing[3] = np.pi
    kp = body.keypoints(facing, shape).positions
    assert (kp[KEYPOINT_INDEX['l_hip']] - kp[KEYPOINT_INDEX['r_hip']])[0] > 0.1
    # the z-up variant has the body frame equal to the world frame
    zup = default_body(upright_in_optical_frame=False)
    kp = zup.keypoints(zup.rest_pose(), shape).positions
    assert kp[KEYPOINT_INDEX['head'], 2] > 0.7 and kp[KEYPOINT_INDEX['l_hip'], 1] > 0


def test_default_anthropometry(body):
    """A plausible 1.75 m adult: segment lengths, height, keypoints inside the skin."""
    shape = body.default_shape()
    seg = body.segment_lengths(shape)
    assert 0.28 < seg['l_upper_arm'] < 0.36 and 0.22 < seg['l_forearm'] < 0.30
    assert 0.38 < seg['l_thigh'] < 0.46 and 0.38 < seg['l_shin'] < 0.46
    assert 0.32 < seg['shoulder_width'] < 0.42 and 0.14 < seg['hip_width'] < 0.22
    assert seg['l_thigh'] == pytest.approx(seg['r_thigh'])
    assert seg['l_forearm'] == pytest.approx(seg['r_forearm'])
    zup = default_body(upright_in_optical_frame=False)
    ell = zup.metaball_ellipsoids(zup.rest_pose(), shape)
    top = (ell.centres[:, 2] + ell.radii[:, 2]).max()
    bottom = (ell.centres[:, 2] - ell.radii[:, 2]).min()
    assert 1.70 < top - bottom < 1.82
    kp = zup.keypoints(zup.rest_pose(), shape).positions
    inside = zup.field(kp, zup.rest_pose(), shape) > zup.threshold
    assert inside.all(), [n for n, i in zip(KEYPOINT_NAMES, inside, strict=True) if not i]
    # arms apart from the torso at the elbows (the A-pose)
    elbow = kp[KEYPOINT_INDEX['l_elbow']]
    gap = elbow + np.array([0.0, -0.09, 0.0])   # between the elbow and the waist
    assert zup.field(gap[None], zup.rest_pose(), shape)[0] < zup.threshold


def test_length_coefficient_scales_its_segment(body):
    shape = body.default_shape()
    base = body.segment_lengths(shape)
    k = body.part_names.index('l_thigh')
    longer = shape.copy()
    longer[body.n_parts + k] = 1.2
    seg = body.segment_lengths(longer)
    assert seg['l_thigh'] == pytest.approx(1.2 * base['l_thigh'])
    assert seg['r_thigh'] == pytest.approx(base['r_thigh'])
    wider = shape.copy()
    wider[k] = 1.3                            # width does not change the thigh's length
    assert body.segment_lengths(wider)['l_thigh'] == pytest.approx(base['l_thigh'])
    ell0 = body.metaball_ellipsoids(body.rest_pose(), shape)
    ell1 = body.metaball_ellipsoids(body.rest_pose(), wider)
    sel = ell0.part == k
    np.testing.assert_allclose(ell1.radii[sel][:, :2], 1.3 * ell0.radii[sel][:, :2])
    np.testing.assert_allclose(ell1.radii[sel][:, 2], ell0.radii[sel][:, 2])


def test_cached_kinematics_follow_every_pose_and_shape_change(body):
    # The field and the joint frames reuse the kinematics of recent states; any change of
    # the pose or the shape, back and forth beyond the cache's size, must still be seen.
    rng = np.random.default_rng(11)
    states = [(random_pose(body, rng), random_shape(body, rng)) for _ in range(7)]
    points = rng.normal([0.0, 0.0, 1.0], 0.4, (50, 3))
    expected = []
    for pose, shape in states:
        R, t = body.skeleton.forward(pose[None], body._offset_scale(body.part_scales(shape)))
        expected.append((R[0], t[0]))
    fields = [body.field(points, pose, shape) for pose, shape in states]
    for _ in range(2):
        for k in (0, 3, 6, 1, 5, 2, 4, 0):
            pose, shape = states[k]
            frames = body.joint_frames(pose, shape)
            assert np.array_equal(frames.R, expected[k][0])
            assert np.array_equal(frames.t, expected[k][1])
            assert np.array_equal(body.field(points, pose, shape), fields[k])
    # Only the shape changes: same pose, another scale of the skeleton.
    pose, shape = states[0]
    wider = shape.copy()
    wider[body.n_parts:] *= 1.1
    assert not np.allclose(body.joint_frames(pose, wider).t, expected[0][1])
    # Callers get their own arrays: editing them does not corrupt later answers.
    frames = body.joint_frames(pose, shape)
    frames.t[:] = 0.0
    assert np.array_equal(body.joint_frames(pose, shape).t, expected[0][1])


def test_layout_is_typed_read_only_and_consistent(body):
    layout = body.layout
    assert layout.n_parts == body.n_parts and layout.n_metaballs == body.n_metaballs
    assert layout.parent_part[layout.root_part] == -1
    assert layout.ball_start[-1] == layout.n_metaballs
    for b in range(body.n_parts):
        np.testing.assert_array_equal(
            layout.ball_centres[layout.ball_start[b]:layout.ball_start[b + 1]],
            body.parts[b].centres)
    position = {int(b): k for k, b in enumerate(layout.parts_top_down)}
    assert all(position[p] < position[b] for b, p in enumerate(layout.parent_part) if p >= 0)
    for name, value in vars(layout).items():
        if isinstance(value, np.ndarray):
            assert not value.flags.writeable, name
    with pytest.raises(ValueError):
        layout.chain_mask[0, 0] = False
