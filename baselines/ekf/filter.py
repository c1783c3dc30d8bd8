"""The filter: :func:`fuse` one sequence's camera measurements into posterior twists (:class:`FusedResult`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from baselines.ekf.config import EkfConfig
from baselines.ekf.measurements import _prepare
from vobench import geometry
from vobench.consistency import nees
from vobench.geometry import twist_cov_to_relative_pose_cov, twist_to_relative_pose
from vobench.measurements import CameraMeasurements, MeasurementStatus
from vobench.trajectory import Trajectory

__all__ = ["FusedResult", "fuse"]


@dataclass(eq=False)
class FusedResult:
    """Output of :func:`fuse` for one sequence.

    Attributes:
        timestamps: ``(T + 1,)`` s.
        relative_poses: ``(T, 4, 4)`` fused motions ``T_(t-1)<-t = se3_exp(dt_t twist_t)``.
        twists: ``(T, 6)`` posterior body twist after step ``t`` (m/s, rad/s), vehicle frame.
        twist_covariances: ``(T, 6, 6)`` its covariance.
        accelerations / acceleration_covariances: ``(T, 3)`` / ``(T, 3, 3)`` (constant_acceleration
            only, else None).
        status: ``(P, C)`` int8 per measurement slot: 0 missing, 1 accepted, 2 rejected by the
            gate, 3 outside the output span (not used).
        mahalanobis_sq: ``(P, C)`` squared Mahalanobis distance of each measurement's innovation,
            computed before its update (NaN where not tested).
        channels: camera names; config: the :class:`EkfConfig` used.
    """

    timestamps: np.ndarray
    relative_poses: np.ndarray
    twists: np.ndarray
    twist_covariances: np.ndarray
    status: np.ndarray
    mahalanobis_sq: np.ndarray
    channels: tuple
    config: EkfConfig
    accelerations: np.ndarray | None = None
    acceleration_covariances: np.ndarray | None = None

    # plain ints (the :class:`MeasurementStatus` values) so status arrays stay int8 without enum objects
    MISSING, ACCEPTED, REJECTED, OUTSIDE = (int(s) for s in MeasurementStatus)

    @property
    def dt(self) -> np.ndarray:
        return np.diff(self.timestamps)

    def counts(self) -> dict:
        """``{channel: {"accepted": n, "rejected": n, "missing": n, "outside": n}}``."""
        return {ch: {"accepted": int(np.sum(self.status[:, c] == self.ACCEPTED)),
                     "rejected": int(np.sum(self.status[:, c] == self.REJECTED)),
                     "missing": int(np.sum(self.status[:, c] == self.MISSING)),
                     "outside": int(np.sum(self.status[:, c] == self.OUTSIDE))}
                for c, ch in enumerate(self.channels)}

    @property
    def accepted(self) -> np.ndarray:
        """``(C,)`` accepted measurements per camera."""
        return np.sum(self.status == self.ACCEPTED, axis=0)

    @property
    def rejected(self) -> np.ndarray:
        """``(C,)`` measurements rejected by the gate per camera."""
        return np.sum(self.status == self.REJECTED, axis=0)

    def relative_pose_vectors(self) -> np.ndarray:
        """``(T, 6)`` fused relative poses as ``(t [m], roll, pitch, yaw [rad])``."""
        return twist_to_relative_pose(self.twists, self.dt)

    def relative_pose_covariances(self) -> np.ndarray:
        """``(T, 6, 6)`` covariance of :meth:`relative_pose_vectors` (first-order mapping)."""
        return twist_cov_to_relative_pose_cov(self.twists, self.twist_covariances, self.dt)

    def trajectory(self, start=None, name: str = "ekf") -> Trajectory:
        """world <- vehicle poses ``(T + 1)`` chained from ``start`` (identity by default)."""
        return Trajectory.from_relative(self.relative_poses, self.timestamps, start=start,
                                        frame="world<-vehicle", name=name)

    def nees(self, true_twists) -> np.ndarray:
        """``(T,)`` NEES of the posterior twists against true twists ``(T, 6)``."""
        return nees(self.twists - np.asarray(true_twists, dtype=np.float64), self.twist_covariances)


def _make_filter(config: EkfConfig):
    from filterpy.kalman import KalmanFilter

    n = config.dim_x
    kf = KalmanFilter(dim_x=n, dim_z=6)
    x0 = np.zeros(n)
    x0[:6] = config.initial_twist
    p0 = list(config.initial_covariance)
    if n == 9:
        p0 += list(config.initial_acceleration_covariance)
    kf.x = x0
    kf.P = np.diag(np.asarray(p0) * config.initial_covariance_scale)
    kf.H = np.eye(6, n)
    kf.F = np.eye(n)
    return kf


def _sym_inv_sqrt(cov: np.ndarray) -> np.ndarray:
    """``cov^(-1/2)`` (symmetric) of SPD matrices ``(..., 6, 6)``."""
    w, v = np.linalg.eigh(cov)
    return (v / np.sqrt(np.maximum(w, 1e-300))[..., None, :]) @ np.swapaxes(v, -1, -2)


def _step_correlation(rho: np.ndarray, cams: np.ndarray) -> np.ndarray:
    """Correlation matrix ``(m, m)`` of one step's measurements of cameras ``cams``: ``rho`` between
    different cameras, 0 between two slots of one camera (different frame pairs), floored to be
    positive definite when a camera appears twice (``[[1, 0, r], [0, 1, r], [r, r, 1]]`` is not PD
    for ``r > 0.71``)."""
    c = rho[np.ix_(cams, cams)].copy()
    same = cams[:, None] == cams[None, :]
    c[same] = 0.0
    np.fill_diagonal(c, 1.0)
    if same.sum() > len(cams):
        w, v = np.linalg.eigh(c)
        c = (v * np.maximum(w, 0.05)) @ v.T
        d = np.sqrt(np.diag(c))
        c = c / d[:, None] / d[None, :]
    return c


def fuse(measurements: CameraMeasurements, config: EkfConfig | None = None, *, _prepared=None) -> FusedResult:
    """Fuse all cameras' relative-pose Gaussians of one sequence with the EKF.

    Per output step: filterpy ``predict`` with ``F(dt)``, ``Q = dt scale diag(q)``; then the
    measurements whose own interval's midpoint lies in the step, in midpoint order (ties: channel
    order). ``correlation_model="independent"``: each is gated on ``y^T S^-1 y``
    (``S = H P H^T + R``) and, if it passes, fused by filterpy ``update(z, R)`` (Joseph form), one
    after the other. ``joint`` / ``covariance_intersection``: each is gated against the predicted
    state, the accepted ones are combined into one 6-D measurement (exactly the joint update with
    the stacked ``H``, see the module docstring) fused by one update. ``P`` is re-symmetrised after
    every update. On one shared clock the measurements of a step are its present cameras.
    Everything that does not depend on the filter state (twist measurements, their covariances and
    inverse square roots, ``F`` and ``Q`` for every step) is computed vectorised before the loop.

    Returns:
        :class:`FusedResult`.
    """
    config = config or EkfConfig()
    prep = _prepared if _prepared is not None else _prepare(measurements)
    m = prep.measurements
    n_steps, n_slots, n_cams = m.n_steps, m.n_slots, m.n_cameras
    n = config.dim_x
    dt = m.dt
    status = prep.status.copy()
    events = prep.events
    present = m.present

    # ---- covariance scales (global x per camera) and what the combined updates need, vectorised
    scale = config.camera_scales(m.channels)                                   # (C,)
    r = prep.r * scale[None, :, None, None] + config.min_variance * np.eye(6)
    z = prep.z
    mode = config.correlation_model
    a_half = az = r_inv = r_inv_z = w_ci = rho = None
    if mode != "independent" and present.any():
        if mode == "joint":
            a_half = np.zeros_like(r)
            a_half[present] = _sym_inv_sqrt(r[present])                         # R^-1/2
            az = np.einsum("kcij,kcj->kci", a_half, z)
            rho = config.correlation_matrix(m.channels)
        else:
            r_inv = np.zeros_like(r)
            r_inv[present] = np.linalg.inv(r[present])
            r_inv = 0.5 * (r_inv + np.swapaxes(r_inv, -1, -2))
            r_inv_z = np.einsum("kcij,kcj->kci", r_inv, z)
            w_ci = np.zeros((n_slots, n_cams))
            w_ci[present] = 1.0 / np.trace(r[present], axis1=-2, axis2=-1)

    def combine(ka, ca):
        """The accepted measurements ``(ka, ca)`` of a step as one 6-D ``(z, R)``, batched over
        leading axes of ``ka`` (steps x measurements; ``ca`` one step's camera order)."""
        if mode == "joint":
            # information of the stacked measurement with R = D (C kron I) D, D = blockdiag R_i^1/2:
            # H^T R^-1 H = sum_ij W_ij A_i A_j, H^T R^-1 z = sum_ij W_ij A_i A_j z_j, W = C^-1, A = R^-1/2
            key = ca.tobytes()
            w = w_cache.get(key)
            if w is None:
                w = w_cache[key] = np.linalg.inv(_step_correlation(rho, ca)) if len(ca) > 1 else np.ones((1, 1))
            a = a_half[ka, ca]                                                   # (..., m, 6, 6)
            aw = np.einsum("ij,...jbc->...ibc", w, a)                            # sum_j W_ij A_j
            info = np.einsum("...iab,...ibc->...ac", a, aw)
            vec = np.einsum("...iab,...ib->...a", a, np.einsum("ij,...jb->...ib", w, az[ka, ca]))
        else:
            # covariance intersection, weights ~ 1 / trace(R_i) (Niehsen's fast CI)
            wt = w_ci[ka, ca]
            wt = wt / wt.sum(axis=-1, keepdims=True)
            info = np.einsum("...i,...iab->...ab", wt, r_inv[ka, ca])
            vec = np.einsum("...i,...ia->...a", wt, r_inv_z[ka, ca])
        info = 0.5 * (info + np.swapaxes(info, -1, -2))
        r_eq = np.linalg.inv(info)
        r_eq = 0.5 * (r_eq + np.swapaxes(r_eq, -1, -2))
        return np.einsum("...ab,...b->...a", r_eq, vec), r_eq

    # ---- the combined measurement of every step with all its measurements accepted (the usual
    # case), batched over the steps that share one camera order; recomputed in the loop after a rejection
    w_cache: dict = {}
    all_z = np.zeros((n_steps, 6))
    all_r = np.zeros((n_steps, 6, 6))
    if mode != "independent":
        groups: dict = {}
        for t, (ks, cs) in enumerate(events):
            if len(ks):
                groups.setdefault(cs.tobytes(), []).append(t)
        for steps in groups.values():
            ka = np.stack([events[t][0] for t in steps])
            all_z[steps], all_r[steps] = combine(ka, events[steps[0]][1])

    # ---- process model for every step
    q = np.asarray(config.process_noise, dtype=np.float64)
    if n == 9:
        q = np.concatenate([q, config.acceleration_process_noise])
    q_all = (dt * config.process_noise_scale)[:, None, None] * np.diag(q)
    if n == 9:
        f_all = np.broadcast_to(np.eye(9), (n_steps, 9, 9)).copy()
        f_all[:, 0, 6] = f_all[:, 1, 7] = f_all[:, 2, 8] = dt
    else:
        f_all = None

    twists = np.empty((n_steps, 6))
    twist_cov = np.empty((n_steps, 6, 6))
    accel = np.empty((n_steps, 3)) if n == 9 else None
    accel_cov = np.empty((n_steps, 3, 3)) if n == 9 else None
    d2_all = np.full((n_slots, n_cams), np.nan)
    gate = config.gate_threshold

    kf = _make_filter(config)
    # work arrays of the in-place update, allocated once per sequence
    innovation = np.empty(6)
    s = np.empty((6, 6))
    s_inv = np.empty((6, 6))
    si_y = np.empty(6)
    gain = np.empty((n, 6))
    i_kh = np.empty((n, n))
    tmp_nn = np.empty((n, n))
    p_new = np.empty((n, n))
    tmp_n6 = np.empty((n, 6))
    eye_n = np.eye(n)
    inv = np.linalg.inv
    fast = config.fast_update

    def update(zc, rc, s_inverse):
        """One 6-D update of (kf.x, kf.P) with measurement zc, covariance rc."""
        nonlocal x, p
        if fast:
            # filterpy's KalmanFilter.update maths (Joseph form) with H = [I | 0], in place:
            # K = P H^T S^-1, x += K y, P = (I - K H) P (I - K H)^T + K R K^T
            np.subtract(zc, x[:6], out=innovation)
            np.matmul(p[:, :6], s_inverse, out=gain)
            x += gain @ innovation
            i_kh[:] = eye_n
            i_kh[:, :6] -= gain
            np.matmul(i_kh, p, out=tmp_nn)
            np.matmul(tmp_nn, i_kh.T, out=p_new)
            np.matmul(gain, rc, out=tmp_n6)
            np.matmul(tmp_n6, gain.T, out=tmp_nn)
            np.add(p_new, tmp_nn, out=p_new)
            # re-symmetrise: the Joseph form is symmetric only up to rounding
            np.add(p_new, p_new.T, out=p)
            p *= 0.5
        else:
            kf.update(zc, R=rc)
            x, p = kf.x, kf.P
            np.add(p, p.T, out=p_new)
            np.multiply(p_new, 0.5, out=p)

    x, p = kf.x, kf.P
    for t in range(n_steps):
        if fast:
            # filterpy's predict maths in place: x = F x, P = F P F^T + Q
            if f_all is not None:
                x[:] = f_all[t] @ x
                p[:] = f_all[t] @ p @ f_all[t].T
            p += q_all[t]
        elif f_all is None:
            kf.predict(Q=q_all[t])
        else:
            kf.predict(F=f_all[t], Q=q_all[t])
        x, p = kf.x, kf.P
        np.add(p, p.T, out=p_new)  # F P F^T + Q is symmetric only up to rounding
        np.multiply(p_new, 0.5, out=p)
        ks, cs = events[t]
        if mode == "independent":
            for k, c in zip(ks.tolist(), cs.tolist()):
                zc, rc = z[k, c], r[k, c]
                # gate BEFORE the update: filterpy only offers mahalanobis after it
                np.subtract(zc, x[:6], out=innovation)
                np.add(p[:6, :6], rc, out=s)
                s_inv[:] = inv(s)
                np.matmul(s_inv, innovation, out=si_y)
                d2 = float(innovation @ si_y)
                d2_all[k, c] = d2
                if d2 > gate:
                    status[k, c] = FusedResult.REJECTED
                    continue
                status[k, c] = FusedResult.ACCEPTED
                update(zc, rc, s_inv)
        elif len(ks):
            # every measurement of the step gated against the predicted state (batched)
            innov = z[ks, cs] - x[:6]
            d2 = np.einsum("mi,mi->m", innov, np.linalg.solve(p[:6, :6] + r[ks, cs], innov[..., None])[..., 0])
            d2_all[ks, cs] = d2
            ok = d2 <= gate
            status[ks, cs] = np.where(ok, FusedResult.ACCEPTED, FusedResult.REJECTED)
            if ok.all():
                z_eq, r_eq = all_z[t], all_r[t]
            elif ok.any():
                z_eq, r_eq = combine(ks[ok], cs[ok])
            if ok.any():
                np.add(p[:6, :6], r_eq, out=s)
                s_inv[:] = inv(s)
                update(z_eq, r_eq, s_inv)
        twists[t] = x[:6]
        twist_cov[t] = p[:6, :6]
        if n == 9:
            accel[t] = x[6:]
            accel_cov[t] = p[6:, 6:]

    relative = geometry.se3_exp(twists * dt[:, None]) if n_steps else np.zeros((0, 4, 4))
    return FusedResult(m.timestamps, relative, twists, twist_cov, status, d2_all, m.channels, config,
                       accel, accel_cov)
