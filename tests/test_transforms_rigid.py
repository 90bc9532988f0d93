"""Rigid transforms and rotation conversions: property tests."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from s2r.core.errors import ConfigError
from transforms import rigid, rotations

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
unit = st.floats(-1, 1, allow_nan=False, allow_infinity=False)


@st.composite
def transforms_(draw):
    q = np.array([draw(unit) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0, 0, 0])
    t = [draw(finite) for _ in range(3)]
    return rigid.make_T(Rotation.from_quat(q).as_matrix(), t)


@given(transforms_())
def test_invert_is_inverse(T):
    assert np.allclose(rigid.invert(T) @ T, np.eye(4), atol=1e-12)
    assert np.allclose(T @ rigid.invert(T), np.eye(4), atol=1e-12)
    assert rigid.is_rigid(rigid.invert(T))


@given(transforms_(), transforms_(), transforms_())
def test_compose_is_associative_and_inverts_in_reverse(A, B, C):
    assert np.allclose(rigid.compose(rigid.compose(A, B), C), rigid.compose(A, rigid.compose(B, C)), atol=1e-9)
    assert np.allclose(rigid.invert(rigid.compose(A, B)), rigid.compose(rigid.invert(B), rigid.invert(A)), atol=1e-9)


@given(transforms_(), st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=5))
def test_apply_matches_homogeneous_product(T, pts):
    P = np.array(pts)
    H = np.hstack([P, np.ones((len(P), 1))]) @ T.T
    assert np.allclose(rigid.apply(T, P), H[:, :3], atol=1e-9)
    assert np.allclose(rigid.apply(rigid.invert(T), rigid.apply(T, P)), P, atol=1e-9)


@given(transforms_())
def test_quaternion_round_trip(T):
    R = T[:3, :3]
    q = rotations.matrix_to_quat(R)
    assert q[0] >= 0 and math.isclose(np.linalg.norm(q), 1.0, abs_tol=1e-12)
    assert np.allclose(rotations.quat_to_matrix(q), R, atol=1e-9)


@given(transforms_())
def test_rotvec_round_trip_and_ur_pose(T):
    rv = rotations.matrix_to_rotvec(T[:3, :3])
    assert np.linalg.norm(rv) <= math.pi + 1e-9
    assert np.allclose(rotations.rotvec_to_matrix(rv), T[:3, :3], atol=1e-9)
    assert np.allclose(rotations.T_from_pose6(rotations.pose6_from_T(T)), T, atol=1e-9)


@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_rpy_round_trip_and_convention(r, p, y):
    R = rotations.rpy_to_matrix([r, p, y])
    expected = rigid.rotation_about_z(y) @ Rotation.from_euler("y", p).as_matrix() @ Rotation.from_euler("x", r).as_matrix()
    assert np.allclose(R, expected, atol=1e-12)
    assert np.allclose(rotations.matrix_to_rpy(R), [r, p, y], atol=1e-7)


def test_rotvec_known_value():
    # 90 deg about z: the UR rotation vector is (0, 0, pi/2)
    assert np.allclose(rotations.matrix_to_rotvec(rigid.rotation_about_z(math.pi / 2)), [0, 0, math.pi / 2])


@pytest.mark.parametrize(
    "bad, fragment",
    [
        (np.eye(3), "shape (3, 3)"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "det = -1"),
        (np.diag([1.0, 2.0, 1.0, 1.0]), "not orthonormal"),
        (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
        (np.full((4, 4), np.nan), "NaN"),
    ],
)
def test_validate_rigid_names_the_problem(bad, fragment):
    with pytest.raises(ConfigError, match="T_world_cam0") as exc:
        rigid.validate_rigid(bad, name="T_world_cam0")
    assert fragment in str(exc.value)


def test_validate_rigid_accepts_small_numerical_error():
    T = rigid.make_T(rigid.rotation_about_z(0.3) + 1e-8, [1, 2, 3])
    assert rigid.validate_rigid(T).shape == (4, 4)


def test_rotation_angle_and_distance():
    A = rigid.make_T(rigid.rotation_about_z(0.0), [0, 0, 0])
    B = rigid.make_T(rigid.rotation_about_z(0.25), [0.003, 0.004, 0])
    assert math.isclose(rigid.rotation_angle(A, B), 0.25, abs_tol=1e-12)
    assert math.isclose(rigid.translation_distance(A, B), 0.005, abs_tol=1e-12)
