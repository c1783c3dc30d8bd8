"""Vectorised SE(3) / SO(3) helpers: the single place where vobench does rigid-body maths.

Conventions (used everywhere in vobench):

* A pose is a 4x4 homogeneous matrix ``T_a_b`` mapping points in frame ``b`` to frame ``a``
  (``p_a = T_a_b @ p_b``). Arrays of poses have shape ``(N, 4, 4)``; functions also accept a
  single ``(4, 4)`` pose where noted, and broadcast over leading dimensions.
* All geometry is float64.
* Quaternion order is always in the function name: ``wxyz`` (nuScenes, evo's internal order,
  EuRoC files) or ``xyzw`` (TUM files, scipy).
* Twists ``xi = (v, w)`` have shape ``(..., 6)``: translational part ``v`` (m) first, rotational
  part ``w`` (rad, a rotation vector) second. ``se3_exp``/``se3_log`` are the exact exponential
  map (not the "translation + rotvec" shortcut); ``adjoint`` uses the same ordering.
* Euler angles are ``(roll, pitch, yaw)`` in rad with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``
  (extrinsic x-y-z, scipy ``"xyz"``; equivalently intrinsic Z-Y'-X'').

scipy's ``Rotation`` is imported inside the functions that use it: importing ``scipy.spatial``
costs about as long as ``vobench eval`` on 100k poses takes without it, and that path (reading TUM
quaternions, RPE of the translation part) needs none of it.
"""

from __future__ import annotations

import numpy as np

from vobench.errors import GeometryError

__all__ = [
    "as_poses",
    "make_poses",
    "identity",
    "inverse",
    "compose",
    "relative_poses",
    "consecutive_relative_poses",
    "chain_relative_poses",
    "skew",
    "so3_exp",
    "so3_log",
    "se3_exp",
    "se3_log",
    "adjoint",
    "rotation_angle",
    "is_so3",
    "check_so3",
    "quat_wxyz_to_matrix",
    "quat_xyzw_to_matrix",
    "matrix_to_quat_wxyz",
    "matrix_to_quat_xyzw",
    "euler_rpy_to_matrix",
    "matrix_to_euler_rpy",
    "poses_from_translation_quat_wxyz",
    "poses_to_translation_quat_wxyz",
    "poses_from_translation_euler_rpy",
    "poses_to_translation_euler_rpy",
    "SO3_TOLERANCE",
    "euler_rate_matrix",
    "se3_left_jacobian_inverse",
    "pose6_to_matrix",
    "relative_pose_to_twist",
    "twist_to_relative_pose",
    "relative_pose_to_twist_jacobian",
    "relative_pose_cov_to_twist_cov",
    "twist_cov_to_relative_pose_cov",
    "relative_poses_to_twists",
]

#: Tolerance of :func:`is_so3` (same as evo's ``lie_algebra.is_so3``).
SO3_TOLERANCE = 1e-6

_SMALL_ANGLE = 1e-6
# below these angles (rad) the coefficients of se3_left_jacobian_inverse use their Taylor series
# (kept apart from _SMALL_ANGLE: unchanged from the EKF where they were introduced, so no number moves)
_JL_INV_SERIES_ANGLE = 1e-3
_COEFF_SERIES_ANGLE = 0.05


def as_poses(poses, name: str = "poses") -> np.ndarray:
    """Return ``poses`` as a float64 array of shape ``(N, 4, 4)`` (a single pose becomes N = 1).

    Raises:
        GeometryError: wrong shape, non-finite values, or a last row other than ``[0, 0, 0, 1]``.
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise GeometryError(f"{name}: expected shape (N, 4, 4), got {np.shape(poses)}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=(1, 2)))[0])
        raise GeometryError(f"{name}: pose {bad} has non-finite values")
    if not np.allclose(arr[:, 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-12, rtol=0.0):
        raise GeometryError(f"{name}: last row of every pose must be [0, 0, 0, 1]")
    return arr


def make_poses(rotations, translations) -> np.ndarray:
    """Build poses from rotation matrices ``(..., 3, 3)`` and translations ``(..., 3)`` (m)."""
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.asarray(translations, dtype=np.float64)
    shape = np.broadcast_shapes(rotations.shape[:-2], translations.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rotations
    out[..., :3, 3] = translations
    out[..., 3, 3] = 1.0
    return out


def identity(n: int) -> np.ndarray:
    """``n`` identity poses, shape ``(n, 4, 4)``."""
    return np.tile(np.eye(4), (n, 1, 1))


def inverse(poses) -> np.ndarray:
    """Exact rigid inverse ``[R^T, -R^T t]`` of poses ``(..., 4, 4)`` (no general matrix inverse)."""
    poses = np.asarray(poses, dtype=np.float64)
    rt = np.swapaxes(poses[..., :3, :3], -1, -2)
    return make_poses(rt, -np.matmul(rt, poses[..., :3, 3, None])[..., 0])


def compose(a, b) -> np.ndarray:
    """``a @ b`` for poses ``(..., 4, 4)``, broadcasting leading dimensions."""
    return np.matmul(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))


def relative_poses(poses, i, j) -> np.ndarray:
    """Relative poses ``inv(T_i) @ T_j`` for index arrays ``i``, ``j``: pose of ``j`` in frame ``i``.

    Args:
        poses: ``(N, 4, 4)`` world <- body poses.
        i, j: integer index arrays of equal shape ``(K,)``.

    Returns:
        ``(K, 4, 4)`` poses ``T_(body_i) <- (body_j)``.
    """
    poses = np.asarray(poses, dtype=np.float64)
    return compose(inverse(poses[np.asarray(i)]), poses[np.asarray(j)])


def consecutive_relative_poses(poses) -> np.ndarray:
    """``inv(T_(k-1)) @ T_k`` for k = 1..N-1: ``(N-1, 4, 4)`` motions expressed in the frame of k-1."""
    poses = np.asarray(poses, dtype=np.float64)
    return compose(inverse(poses[:-1]), poses[1:])


def chain_relative_poses(relative, start=None) -> np.ndarray:
    """Compose relative motions ``(K, 4, 4)`` into ``K + 1`` absolute poses.

    ``out[0] = start`` (identity by default) and ``out[k] = out[k-1] @ relative[k-1]``, i.e. the
    inverse of :func:`consecutive_relative_poses`. The running product is sequential by nature;
    it is done in blocks of matrix products (a prefix scan), not a per-frame Python loop.
    """
    relative = np.asarray(relative, dtype=np.float64)
    k = relative.shape[0]
    out = np.empty((k + 1, 4, 4))
    out[0] = np.eye(4) if start is None else np.asarray(start, dtype=np.float64)
    if k == 0:
        return out
    # Hillis-Steele inclusive scan: log2(K) rounds of batched matmuls.
    prefix = relative.copy()
    step = 1
    while step < k:
        prefix[step:] = np.matmul(prefix[:-step], prefix[step:])
        step *= 2
    out[1:] = np.matmul(out[0], prefix)
    return out


def skew(v) -> np.ndarray:
    """Skew-symmetric matrices ``[v]_x`` of shape ``(..., 3, 3)`` from vectors ``(..., 3)``."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def so3_exp(rotvec) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from rotation vectors ``(..., 3)`` (rad)."""
    from scipy.spatial.transform import Rotation

    rotvec = np.asarray(rotvec, dtype=np.float64)
    flat = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix()
    return flat.reshape(rotvec.shape[:-1] + (3, 3))


def so3_log(rotations) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (rad, norm in [0, pi]) of rotation matrices ``(..., 3, 3)``."""
    from scipy.spatial.transform import Rotation

    rotations = np.asarray(rotations, dtype=np.float64)
    flat = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_rotvec()
    return flat.reshape(rotations.shape[:-2] + (3,))


def _left_jacobian_coeffs(theta):
    """Coefficients a = (1 - cos)/th^2, b = (th - sin)/th^3 of the SO(3) left Jacobian (Taylor near 0)."""
    small = theta < _SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (th - np.sin(th)) / th**3)
    return a, b


def se3_exp(twists) -> np.ndarray:
    """Poses ``(..., 4, 4)`` from twists ``(..., 6)`` ordered ``(v, w)`` (exact exponential map)."""
    twists = np.asarray(twists, dtype=np.float64)
    v, w = twists[..., :3], twists[..., 3:]
    theta = np.linalg.norm(w, axis=-1)
    a, b = _left_jacobian_coeffs(theta)
    k = skew(w)
    jac = np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)
    return make_poses(so3_exp(w), np.einsum("...ij,...j->...i", jac, v))


def se3_log(poses) -> np.ndarray:
    """Twists ``(..., 6)`` ``(v, w)`` of poses ``(..., 4, 4)``; inverse of :func:`se3_exp`."""
    poses = np.asarray(poses, dtype=np.float64)
    w = so3_log(poses[..., :3, :3])
    theta = np.linalg.norm(w, axis=-1)
    k = skew(w)
    small = theta < _SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    # V^-1 = I - K/2 + c K^2 with c = (1 - th sin th / (2 (1 - cos th))) / th^2; 1 - cos th is
    # computed as 2 sin^2(th/2): the naive form loses ~1e-8 of V^-1 at th = 1e-4 rad.
    c = np.where(
        small,
        1.0 / 12.0 + theta**2 / 720.0,
        (1.0 - th * np.sin(th) / (4.0 * np.sin(0.5 * th) ** 2)) / th**2,
    )
    jac_inv = np.eye(3) - 0.5 * k + c[..., None, None] * (k @ k)
    v = np.einsum("...ij,...j->...i", jac_inv, poses[..., :3, 3])
    return np.concatenate([v, w], axis=-1)


def adjoint(poses) -> np.ndarray:
    """Adjoint ``(..., 6, 6)`` of poses for twists ordered ``(v, w)``: ``[[R, [t]x R], [0, R]]``.

    ``se3_exp(adjoint(T) @ xi) == T @ se3_exp(xi) @ inverse(T)``; a covariance of a twist in frame
    ``b`` maps to frame ``a`` as ``Ad(T_a_b) @ C @ Ad(T_a_b)^T``.
    """
    poses = np.asarray(poses, dtype=np.float64)
    r, t = poses[..., :3, :3], poses[..., :3, 3]
    out = np.zeros(poses.shape[:-2] + (6, 6))
    out[..., :3, :3] = r
    out[..., :3, 3:] = skew(t) @ r
    out[..., 3:, 3:] = r
    return out


def rotation_angle(rotations) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) of matrices ``(..., 3, 3)``: ``|so3_log(R)|`` as evo computes it."""
    return np.linalg.norm(so3_log(rotations), axis=-1)


def is_so3(rotations, tol: float = SO3_TOLERANCE) -> np.ndarray:
    """Boolean ``(...)``: evo's ``lie_algebra.is_so3`` test, vectorised.

    evo uses ``np.allclose(x, ref, atol=tol)``, whose default relative term ``rtol = 1e-5`` also
    applies: ``|det R - 1| <= tol + 1e-5`` and ``|R^T R - I|_ij <= tol + 1e-5 * |I_ij|``.
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    rtol = 1e-5  # np.allclose's default, part of evo's test
    flat = rotations.reshape(-1, 3, 3)
    # det by the triple product (np.linalg.det's LU is ~10x slower on many 3x3 matrices)
    det = np.einsum("ki,ki->k", flat[:, 0], np.cross(flat[:, 1], flat[:, 2]))
    rtr = np.matmul(np.swapaxes(flat, 1, 2), flat).reshape(-1, 9)
    with np.errstate(invalid="ignore"):
        det_ok = np.abs(det - 1.0) <= tol + rtol
        diag_ok = np.all(np.abs(rtr[:, [0, 4, 8]] - 1.0) <= tol + rtol, axis=1)
        off_ok = np.all(np.abs(rtr[:, [1, 2, 3, 5, 6, 7]]) <= tol, axis=1)
    return (det_ok & diag_ok & off_ok).reshape(rotations.shape[:-2])


def check_so3(rotations, name: str = "rotations", tol: float = SO3_TOLERANCE) -> None:
    """Raise :class:`GeometryError` naming the first index whose matrix is not a rotation."""
    ok = np.atleast_1d(is_so3(rotations, tol))
    if not ok.all():
        bad = int(np.flatnonzero(~ok)[0])
        raise GeometryError(f"{name}: entry {bad} is not a rotation matrix (not orthonormal or det != 1)")


def _normalised_quats(q, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if q.shape[-1] != 4:
        raise GeometryError(f"{name}: expected quaternions of shape (..., 4), got {q.shape}")
    if not np.all(np.isfinite(q)) or np.any(norm < 1e-12):
        raise GeometryError(f"{name}: quaternions must be finite and non-zero")
    return q / norm


#: quaternions converted per block by quat_xyzw_to_matrix: its ~30 temporaries stay in the CPU cache
#: (100k quaternions: 18 -> 10 ms; the same element-wise operations, so the same bits)
_QUAT_BLOCK = 8192


def quat_xyzw_to_matrix(q) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` in x,y,z,w order (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 2 and len(q) > _QUAT_BLOCK:
        out = np.empty((len(q), 3, 3))
        for lo in range(0, len(q), _QUAT_BLOCK):
            out[lo:lo + _QUAT_BLOCK] = quat_xyzw_to_matrix(q[lo:lo + _QUAT_BLOCK])
        return out
    q = _normalised_quats(q, "quaternion (x, y, z, w)")
    # scipy's Rotation.from_quat(q).as_matrix() written out in numpy, the same operations in the
    # same order (bit-identical, tested): no scipy.spatial import on the file-reading path
    x, y, z, w = (q[..., k] for k in range(4))
    norm = np.sqrt(x * x + y * y + z * z + w * w)   # from_quat normalises again
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = x2 - y2 - z2 + w2
    out[..., 1, 0] = 2 * (xy + zw)
    out[..., 2, 0] = 2 * (xz - yw)
    out[..., 0, 1] = 2 * (xy - zw)
    out[..., 1, 1] = - x2 + y2 - z2 + w2
    out[..., 2, 1] = 2 * (yz + xw)
    out[..., 0, 2] = 2 * (xz + yw)
    out[..., 1, 2] = 2 * (yz - xw)
    out[..., 2, 2] = - x2 - y2 + z2 + w2
    return out


def quat_wxyz_to_matrix(q) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` in w,x,y,z order (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    return quat_xyzw_to_matrix(np.roll(q, -1, axis=-1))


def matrix_to_quat_xyzw(rotations) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` in x,y,z,w order with ``w >= 0``, from matrices ``(..., 3, 3)``."""
    from scipy.spatial.transform import Rotation

    rotations = np.asarray(rotations, dtype=np.float64)
    q = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_quat(canonical=True)
    return q.reshape(rotations.shape[:-2] + (4,))


def matrix_to_quat_wxyz(rotations) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` in w,x,y,z order with ``w >= 0``, from matrices ``(..., 3, 3)``."""
    return np.roll(matrix_to_quat_xyzw(rotations), 1, axis=-1)


def euler_rpy_to_matrix(rpy) -> np.ndarray:
    """Matrices ``(..., 3, 3)`` from ``(roll, pitch, yaw)`` (rad): ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    from scipy.spatial.transform import Rotation

    rpy = np.asarray(rpy, dtype=np.float64)
    flat = Rotation.from_euler("xyz", rpy.reshape(-1, 3)).as_matrix()
    return flat.reshape(rpy.shape[:-1] + (3, 3))


def matrix_to_euler_rpy(rotations) -> np.ndarray:
    """``(roll, pitch, yaw)`` (rad, pitch in [-pi/2, pi/2]) of matrices ``(..., 3, 3)``; inverse of
    :func:`euler_rpy_to_matrix` away from the pitch = +-pi/2 singularity."""
    from scipy.spatial.transform import Rotation

    rotations = np.asarray(rotations, dtype=np.float64)
    flat = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_euler("xyz")
    return flat.reshape(rotations.shape[:-2] + (3,))


def poses_from_translation_quat_wxyz(translations, quats_wxyz) -> np.ndarray:
    """Poses ``(..., 4, 4)`` from translations ``(..., 3)`` (m) and quaternions ``(..., 4)`` w,x,y,z."""
    return make_poses(quat_wxyz_to_matrix(quats_wxyz), translations)


def poses_to_translation_quat_wxyz(poses):
    """Split poses ``(..., 4, 4)`` into translations ``(..., 3)`` and quaternions ``(..., 4)`` w,x,y,z."""
    poses = np.asarray(poses, dtype=np.float64)
    return poses[..., :3, 3].copy(), matrix_to_quat_wxyz(poses[..., :3, :3])


def poses_from_translation_euler_rpy(translations, rpy) -> np.ndarray:
    """Poses from translations ``(..., 3)`` (m) and ``(roll, pitch, yaw)`` ``(..., 3)`` (rad)."""
    return make_poses(euler_rpy_to_matrix(rpy), translations)


def poses_to_translation_euler_rpy(poses):
    """Split poses ``(..., 4, 4)`` into translations ``(..., 3)`` and ``(roll, pitch, yaw)`` ``(..., 3)``."""
    poses = np.asarray(poses, dtype=np.float64)
    return poses[..., :3, 3].copy(), matrix_to_euler_rpy(poses[..., :3, :3])


# ---------------------------------------------------------------- Jacobians and relative-pose twists
# A "pose6" is a relative pose as a vector (t_x, t_y, t_z [m], roll, pitch, yaw [rad]) with
# R = Rz(yaw) Ry(pitch) Rx(roll): the parameterisation of MC-Fusion's MDN Gaussians.
def euler_rate_matrix(rpy: np.ndarray) -> np.ndarray:
    """``E (..., 3, 3)`` with ``w_body = E @ d(rpy)/dt`` for ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    roll, pitch = rpy[..., 0], rpy[..., 1]
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    out = np.zeros(rpy.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 0, 2] = -sp
    out[..., 1, 1] = cr
    out[..., 1, 2] = sr * cp
    out[..., 2, 1] = -sr
    out[..., 2, 2] = cr * cp
    return out


def _even_series(theta, small, exact, coeffs):
    """``exact(theta)`` away from 0, the even Taylor series ``sum c_k theta^(2k)`` where ``small``."""
    th = np.where(small, 1.0, theta)
    t2 = theta * theta
    approx = np.zeros_like(theta)
    for c in reversed(coeffs):
        approx = approx * t2 + c
    return np.where(small, approx, exact(th))


def se3_left_jacobian_inverse(twists: np.ndarray) -> np.ndarray:
    """Inverse left Jacobian ``(..., 6, 6)`` of SE(3) for twists ``(v, w)`` (Barfoot, eq. 7.85-7.86).

    ``J^-1 = [[Jl^-1(w), -Jl^-1(w) Q(v, w) Jl^-1(w)], [0, Jl^-1(w)]]``; the coefficients of
    ``Q`` and ``Jl^-1`` switch to their Taylor series near zero rotation, where the closed forms
    lose all precision (rotations are ~1e-3 rad per frame).
    """
    v, w = twists[..., :3], twists[..., 3:]
    theta = np.linalg.norm(w, axis=-1)
    small = theta < _COEFF_SERIES_ANGLE
    c1 = _even_series(theta, small, lambda t: (t - np.sin(t)) / t**3, (1 / 6, -1 / 120, 1 / 5040, -1 / 362880))
    c2 = _even_series(theta, small, lambda t: (t * t - 4.0 * np.sin(0.5 * t) ** 2) / (2.0 * t**4),
                 (1 / 24, -1 / 720, 1 / 40320))
    c3 = _even_series(theta, small, lambda t: (2.0 * t - 3.0 * np.sin(t) + t * np.cos(t)) / (2.0 * t**5),
                 (1 / 120, -1 / 2520, 1 / 120960))
    # Jl^-1(w) = I - W/2 + c W^2, c = (1 - (th/2) cot(th/2)) / th^2
    ci = _even_series(theta, theta < _JL_INV_SERIES_ANGLE,
                 lambda t: (1.0 - 0.5 * t / np.tan(0.5 * t)) / t**2, (1 / 12, 1 / 720, 1 / 30240))
    W, V = skew(w), skew(v)
    WW = W @ W
    WV, VW = W @ V, V @ W
    WVW = WV @ W
    q = (0.5 * V + c1[..., None, None] * (WV + VW + WVW)
         + c2[..., None, None] * (WW @ V + VW @ W - 3.0 * WVW)
         + c3[..., None, None] * (WVW @ W + W @ WVW))
    jl_inv = np.eye(3) - 0.5 * W + ci[..., None, None] * WW
    out = np.zeros(twists.shape[:-1] + (6, 6))
    out[..., :3, :3] = jl_inv
    out[..., 3:, 3:] = jl_inv
    out[..., :3, 3:] = -jl_inv @ q @ jl_inv
    return out


def pose6_to_matrix(pose6: np.ndarray) -> np.ndarray:
    """Poses ``(..., 4, 4)`` of pose6 vectors ``(..., 6)``."""
    return poses_from_translation_euler_rpy(pose6[..., :3], pose6[..., 3:])


def relative_pose_to_twist(pose6, dt) -> np.ndarray:
    """Body twists ``(..., 6)`` ``(v [m/s], w [rad/s])`` of relative poses ``(..., 6)``.

    ``pose6 = (t [m], roll, pitch, yaw [rad])`` over ``dt`` seconds (broadcast ``(...)``):
    ``se3_log(T(pose6)) / dt``, the constant twist that moves the vehicle by that pose in ``dt``.
    """
    pose6 = np.asarray(pose6, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    return se3_log(pose6_to_matrix(pose6)) / dt[..., None]


def twist_to_relative_pose(twists, dt) -> np.ndarray:
    """Inverse of :func:`relative_pose_to_twist`: ``(t, rpy)`` ``(..., 6)`` of ``se3_exp(dt twist)``."""
    twists = np.asarray(twists, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    t, rpy = poses_to_translation_euler_rpy(se3_exp(twists * dt[..., None]))
    return np.concatenate([t, rpy], axis=-1)


def relative_pose_to_twist_jacobian(pose6, dt) -> np.ndarray:
    """``d twist / d pose6`` ``(..., 6, 6)`` of :func:`relative_pose_to_twist` (analytic).

    With ``T = T(y)`` and the right perturbation ``T(y + dy) = T exp(d)``,
    ``d = (R^T dt, E(rpy) drpy)`` and ``log(T exp(d)) = log(T) + Jr^-1(log T) d``, so
    ``J = (1/dt) Jr^-1(xi) blockdiag(R^T, E)`` with ``Jr^-1(xi) = Jl^-1(-xi)``.
    """
    pose6 = np.asarray(pose6, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    poses = pose6_to_matrix(pose6)
    xi = se3_log(poses)
    jr_inv = se3_left_jacobian_inverse(-xi)
    block = np.zeros(pose6.shape[:-1] + (6, 6))
    block[..., :3, :3] = np.swapaxes(poses[..., :3, :3], -1, -2)
    block[..., 3:, 3:] = euler_rate_matrix(pose6[..., 3:])
    return (jr_inv @ block) / dt[..., None, None]


def relative_pose_cov_to_twist_cov(pose6, covariances, dt) -> np.ndarray:
    """Covariances ``(..., 6, 6)`` of relative poses mapped to twist space: ``J C J^T`` (first order)."""
    jac = relative_pose_to_twist_jacobian(pose6, dt)
    return jac @ np.asarray(covariances, dtype=np.float64) @ np.swapaxes(jac, -1, -2)


def twist_cov_to_relative_pose_cov(twists, covariances, dt) -> np.ndarray:
    """Inverse mapping: twist covariances ``(..., 6, 6)`` to ``(t, rpy)`` covariances, ``G C G^T``
    with ``G = J^-1`` evaluated at ``twist_to_relative_pose(twists, dt)``."""
    pose6 = twist_to_relative_pose(twists, dt)
    g = np.linalg.inv(relative_pose_to_twist_jacobian(pose6, dt))
    return g @ np.asarray(covariances, dtype=np.float64) @ np.swapaxes(g, -1, -2)


def relative_poses_to_twists(relative, dt) -> np.ndarray:
    """Twists ``(T, 6)`` of relative poses ``(T, 4, 4)`` (e.g. ground truth) over steps ``dt (T,)``."""
    return se3_log(np.asarray(relative, dtype=np.float64)) / np.asarray(dt, dtype=np.float64)[..., None]
