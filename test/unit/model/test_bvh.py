"""BVH export: the hierarchy parses and its forward kinematics reproduce the model's."""

import numpy as np
import pytest
from model_helpers import random_pose, random_shape

from bodyfit_ros.errors import InputError
from bodyfit_ros.model.bvh import M_BODY_TO_BVH, write_bvh
from bodyfit_ros.model.rotations import axis_angle_matrix


def _parse(text):
    """A small independent BVH reader: joints, offsets, channels, end sites, motion."""
    tokens = text.split()
    i = tokens.index('HIERARCHY') + 1
    joints, stack, ends = [], [], {}
    while tokens[i] != 'MOTION':
        tok = tokens[i]
        if tok in ('ROOT', 'JOINT'):
            joints.append({'name': tokens[i + 1], 'parent': stack[-1] if stack else -1})
            i += 2
        elif tok == 'End':
            assert tokens[i + 1] == 'Site' and tokens[i + 2] == '{' and tokens[i + 3] == 'OFFSET'
            ends[stack[-1]] = np.array(tokens[i + 4:i + 7], float)
            assert tokens[i + 7] == '}'
            i += 8
        elif tok == '{':
            stack.append(len(joints) - 1)
            i += 1
        elif tok == '}':
            stack.pop()
            i += 1
        elif tok == 'OFFSET':
            joints[-1]['offset'] = np.array(tokens[i + 1:i + 4], float)
            i += 4
        elif tok == 'CHANNELS':
            n = int(tokens[i + 1])
            joints[-1]['channels'] = tokens[i + 2:i + 2 + n]
            i += 2 + n
        else:
            raise AssertionError(f'unexpected token {tok!r}')
    assert tokens[i + 1] == 'Frames:' and tokens[i + 3] == 'Frame' and tokens[i + 4] == 'Time:'
    n_frames, frame_time = int(tokens[i + 2]), float(tokens[i + 5])
    values = np.array(tokens[i + 6:], float).reshape(n_frames, -1)
    return joints, ends, values, frame_time


def _bvh_fk(joints, ends, row):
    axes = {'X': [1, 0, 0], 'Y': [0, 1, 0], 'Z': [0, 0, 1]}
    pos, rot, k = [], [], 0
    end_pos = {}
    for j, joint in enumerate(joints):
        R = np.eye(3)
        t = joint['offset'].copy()
        for ch in joint['channels']:
            if ch.endswith('position'):
                t = t + np.array(axes[ch[0]]) * row[k]
            else:
                R = R @ axis_angle_matrix(axes[ch[0]], np.radians(row[k]))
            k += 1
        p = joint['parent']
        if p >= 0:
            t = pos[p] + rot[p] @ joint['offset']
            R = rot[p] @ R
        pos.append(t)
        rot.append(R)
        if j in ends:
            end_pos[j] = t + R @ ends[j]
    assert k == len(row)
    return np.array(pos), end_pos


def test_bvh_reproduces_the_model(body, tmp_path):
    rng = np.random.default_rng(5)
    shape = random_shape(body, rng)
    poses = np.stack([random_pose(body, rng) for _ in range(4)])
    path = write_bvh(tmp_path / 'motion.bvh', body, shape, poses, 1 / 30)
    joints, ends, values, frame_time = _parse(path.read_text())
    assert frame_time == pytest.approx(1 / 30, abs=1e-6)
    assert [j['name'] for j in joints][0] == 'pelvis'
    assert sorted(j['name'] for j in joints) == sorted(body.part_names)
    assert len(ends) == 5                                  # head, two hands, two feet
    assert values.shape == (4, 6 + 3 * (body.n_parts - 1))
    R_up = body.skeleton.rest_rotations[body.skeleton.index('root_yaw')]
    to_world = R_up @ M_BODY_TO_BVH.T                        # BVH world -> fit world
    index = {j['name']: k for k, j in enumerate(joints)}
    for f in range(4):
        pos, end_pos = _bvh_fk(joints, ends, values[f])
        frames = body.joint_frames(poses[f], shape)
        for b, name in enumerate(body.part_names):
            np.testing.assert_allclose(pos[index[name]] @ to_world.T, frames.part_t[b],
                                       atol=2e-5)
        # end sites: the hand tip is below the wrist along the hand, in world
        hand = body.part_names.index('l_hand')
        tip = end_pos[index['l_hand']] @ to_world.T
        expect = frames.part_t[hand] + frames.part_R[hand] @ np.array(
            [0, 0, -0.19 * shape[body.n_parts + hand]])
        np.testing.assert_allclose(tip, expect, atol=2e-5)


def test_bvh_bad_input(body, tmp_path):
    with pytest.raises(InputError, match='frame_time_s'):
        write_bvh(tmp_path / 'a.bvh', body, body.default_shape(),
                  body.rest_pose()[None], 0.0)
    with pytest.raises(InputError, match='at least one frame'):
        write_bvh(tmp_path / 'a.bvh', body, body.default_shape(),
                  np.zeros((0, body.n_dof)), 0.1)
    assert not (tmp_path / 'a.bvh').exists()
