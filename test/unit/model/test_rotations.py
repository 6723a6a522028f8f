"""Rotation helpers: properties over random inputs (hypothesis)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bodyfit_ros.errors import InputError
from bodyfit_ros.model.rotations import (
    axis_angle_matrix,
    matrix_to_quaternion,
    matrix_to_rpy,
    quaternion_to_matrix,
    rpy_to_matrix,
    skew,
)

angle = st.floats(-np.pi, np.pi, allow_nan=False)
vec = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(
    lambda v: np.linalg.norm(v) > 1e-3)


def _is_rotation(R):
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


@given(vec, angle)
@settings(max_examples=60, deadline=None)
def test_axis_angle_is_a_rotation_about_the_axis(axis, a):
    axis = np.array(axis) / np.linalg.norm(axis)
    R = axis_angle_matrix(axis, a)
    _is_rotation(R)
    np.testing.assert_allclose(R @ axis, axis, atol=1e-12)
    assert np.trace(R) == pytest.approx(1 + 2 * np.cos(a), abs=1e-12)


@given(angle, st.floats(-1.5, 1.5), angle)
@settings(max_examples=60, deadline=None)
def test_rpy_round_trip_and_order(r, p, y):
    R = rpy_to_matrix([r, p, y])
    _is_rotation(R)
    expect = (axis_angle_matrix([0, 0, 1], y) @ axis_angle_matrix([0, 1, 0], p)
              @ axis_angle_matrix([1, 0, 0], r))
    np.testing.assert_allclose(R, expect, atol=1e-12)
    np.testing.assert_allclose(matrix_to_rpy(R), [r, p, y], atol=1e-9)


@given(angle, st.floats(-np.pi / 2, np.pi / 2), angle)
@settings(max_examples=60, deadline=None)
def test_quaternion_round_trip(r, p, y):
    R = rpy_to_matrix([r, p, y])
    q = matrix_to_quaternion(R)
    assert np.linalg.norm(q) == pytest.approx(1.0) and q[3] >= 0
    np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-12)
    np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(R)), R, atol=1e-9)


@given(vec, vec)
def test_skew_is_the_cross_product(a, b):
    np.testing.assert_allclose(skew(np.array(a)) @ np.array(b), np.cross(a, b), atol=1e-15)


def test_zero_axis_is_rejected():
    with pytest.raises(InputError, match='axis'):
        axis_angle_matrix([0, 0, 0], 1.0)


def test_quaternion_edge_cases_and_batches():
    mats = np.stack([np.eye(3)] + [axis_angle_matrix(a, np.pi) for a in np.eye(3)]
                    + [axis_angle_matrix([1, 1, 0], 3.0)])
    q = matrix_to_quaternion(mats)
    assert q.shape == (5, 4)
    np.testing.assert_allclose(q[0], [0, 0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(np.abs(q[1:4, :3]), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(quaternion_to_matrix(q), mats, atol=1e-12)
    assert matrix_to_quaternion(np.eye(3)).shape == (4,)
