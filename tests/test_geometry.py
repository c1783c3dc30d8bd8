"""vobench.geometry against independent references (scipy expm/logm, scipy Rotation, evo)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation

from vobench import geometry as g
from vobench.errors import GeometryError

RNG = np.random.default_rng(42)


def _twists(n, max_angle=3.0):
    v = RNG.normal(scale=2.0, size=(n, 3))
    axis = RNG.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return np.concatenate([v, axis * RNG.uniform(0, max_angle, (n, 1))], axis=1)


def _hat6(xi):
    m = np.zeros((4, 4))
    m[:3, :3] = g.skew(xi[3:])
    m[:3, 3] = xi[:3]
    return m


def test_se3_exp_matches_expm():
    xi = np.concatenate([_twists(20), [[1.0, 2.0, 3.0, 1e-9, 0, 0], [0.5, 0, 0, 0, 0, 0]]])
    ours = g.se3_exp(xi)
    for k in range(len(xi)):
        np.testing.assert_allclose(ours[k], expm(_hat6(xi[k])), atol=1e-12)


def test_se3_log_matches_logm_and_inverts_exp():
    xi = _twists(20, max_angle=3.0)
    poses = g.se3_exp(xi)
    for k in range(len(xi)):
        ref = np.real(logm(poses[k]))
        np.testing.assert_allclose(_hat6(g.se3_log(poses[k])), ref, atol=1e-8)
    np.testing.assert_allclose(g.se3_log(poses), xi, atol=1e-10)


def test_so3_exp_log_and_angle_near_pi():
    angles = np.array([0.0, 1e-12, 1e-6, 0.5, np.pi - 1e-6, np.pi - 1e-9])
    axis = np.array([0.0, 0.6, 0.8])
    r = g.so3_exp(axis * angles[:, None])
    np.testing.assert_allclose(r, Rotation.from_rotvec(axis * angles[:, None]).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(g.rotation_angle(r), angles, atol=1e-8)


@pytest.mark.parametrize("shape", [(4,), (7, 4), (2, 3, 4)])
def test_quaternion_orders_against_scipy(shape):
    q_xyzw = RNG.normal(size=shape)
    expected = Rotation.from_quat(q_xyzw.reshape(-1, 4)).as_matrix().reshape(shape[:-1] + (3, 3))
    np.testing.assert_allclose(g.quat_xyzw_to_matrix(q_xyzw), expected, atol=1e-14)
    q_wxyz = np.roll(q_xyzw, 1, axis=-1)
    np.testing.assert_allclose(g.quat_wxyz_to_matrix(q_wxyz), expected, atol=1e-14)
    back_xyzw = g.matrix_to_quat_xyzw(expected)
    back_wxyz = g.matrix_to_quat_wxyz(expected)
    unit = q_xyzw / np.linalg.norm(q_xyzw, axis=-1, keepdims=True)
    sign = np.sign(unit[..., 3:4])
    np.testing.assert_allclose(back_xyzw, unit * sign, atol=1e-12)
    np.testing.assert_allclose(back_wxyz, np.roll(unit * sign, 1, axis=-1), atol=1e-12)
    assert np.all(back_wxyz[..., 0] >= 0)


def test_quaternion_wxyz_matches_evo_transformations():
    tr = pytest.importorskip("evo.core.transformations")
    q = RNG.normal(size=(10, 4))  # w, x, y, z (evo's order), not normalised
    for k in range(10):
        np.testing.assert_allclose(g.quat_wxyz_to_matrix(q[k]), tr.quaternion_matrix(q[k])[:3, :3], atol=1e-14)


def test_zero_quaternion_rejected():
    with pytest.raises(GeometryError):
        g.quat_xyzw_to_matrix([0.0, 0.0, 0.0, 0.0])


def test_adjoint_identity():
    poses = g.se3_exp(_twists(10))
    xi = _twists(10)
    lhs = g.se3_exp(np.einsum("kij,kj->ki", g.adjoint(poses), xi))
    rhs = poses @ g.se3_exp(xi) @ g.inverse(poses)
    np.testing.assert_allclose(lhs, rhs, atol=1e-10)


def test_euler_convention_is_rz_ry_rx():
    rpy = np.array([0.3, -0.5, 2.0])

    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    expected = rz(rpy[2]) @ ry(rpy[1]) @ rx(rpy[0])
    np.testing.assert_allclose(g.euler_rpy_to_matrix(rpy), expected, atol=1e-15)
    np.testing.assert_allclose(g.matrix_to_euler_rpy(expected), rpy, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_euler("ZYX", rpy[::-1]).as_matrix(), expected, atol=1e-15)


def test_inverse_compose_relative_and_chain():
    poses = g.se3_exp(_twists(30))
    np.testing.assert_allclose(g.compose(poses, g.inverse(poses)), np.tile(np.eye(4), (30, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(g.inverse(poses), np.linalg.inv(poses), atol=1e-12)
    rel = g.consecutive_relative_poses(poses)
    chained = g.chain_relative_poses(rel, poses[0])
    np.testing.assert_allclose(chained, poses, atol=1e-9)
    loop = [poses[0]]
    for r in rel:
        loop.append(loop[-1] @ r)
    np.testing.assert_allclose(chained, np.array(loop), atol=1e-11)
    i, j = np.array([0, 5, 3]), np.array([7, 6, 29])
    np.testing.assert_allclose(g.relative_poses(poses, i, j), np.linalg.inv(poses[i]) @ poses[j], atol=1e-12)


def test_inverse_equals_evo():
    lie = pytest.importorskip("evo.core.lie_algebra")
    poses = g.se3_exp(_twists(50))
    ours = g.inverse(poses)
    for k in range(50):
        np.testing.assert_allclose(ours[k], lie.se3_inverse(poses[k]), rtol=1e-15, atol=1e-15)


def test_is_so3_equals_evo_test():
    lie = pytest.importorskip("evo.core.lie_algebra")
    base = Rotation.random(200, random_state=3).as_matrix()
    scale = 10.0 ** RNG.uniform(-8, -4, size=(200, 1, 1))
    mats = base + scale * RNG.normal(size=(200, 3, 3))
    mats[:5] *= -1.0  # det -1
    ours = g.is_so3(mats)
    assert ours.any() and not ours.all()
    assert ours.tolist() == [lie.is_so3(m) for m in mats]
    with pytest.raises(GeometryError, match="entry 0"):
        g.check_so3(mats[:5])


def test_as_poses_rejects_bad_input():
    with pytest.raises(GeometryError, match="shape"):
        g.as_poses(np.zeros((3, 3)))
    bad = np.tile(np.eye(4), (3, 1, 1))
    bad[1, 0, 3] = np.nan
    with pytest.raises(GeometryError, match="pose 1"):
        g.as_poses(bad)


def test_quaternion_to_matrix_is_bit_identical_to_scipy():
    """quat_xyzw_to_matrix is scipy's from_quat().as_matrix() written out in numpy (so the TUM
    reader needs no scipy.spatial): the same float operations, so the same bits, also for
    quaternions far from unit norm."""
    q = RNG.normal(size=(20_000, 4)) * RNG.uniform(1e-3, 1e3, size=(20_000, 1))
    unit = q / np.linalg.norm(q, axis=-1, keepdims=True)
    np.testing.assert_array_equal(g.quat_xyzw_to_matrix(q), Rotation.from_quat(unit).as_matrix())
