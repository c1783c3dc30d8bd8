"""EKF fusion of per-camera MDN pose distributions: the paper's classical fusion baseline.

The paper feeds each camera's Mixture Density Network output (means and covariances) to the ROS
``robot_localization`` EKF (Moore & Stouch 2016). This module rebuilds that filter with filterpy.

Input (:class:`CameraMeasurements`): for every camera ``c`` and each of *its own* frame pairs
``(k-1, k)`` a moment-matched Gaussian over the 6-DoF relative vehicle pose ``y_(k-1,k)`` between
that camera's own frame times, expressed in the vehicle frame of ``k-1``: mean ``(t_x, t_y, t_z
[m], roll, pitch, yaw [rad])`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (:mod:`vobench.geometry`)
and its ``6 x 6`` covariance; NaN/inf rows mark a missing pair. The filter's output steps are
the intervals of ``timestamps`` (the reference camera's frames). Without ``camera_timestamps``
every camera's pairs are those output steps (one shared clock).

State and motion model:

* ``constant_velocity`` (default): the 6-D body twist ``x = (v [m/s], w [rad/s])`` of the vehicle
  (robot_localization's body-frame velocity block), random walk ``x_t = x_(t-1) + q``,
  ``P <- P + dt Q`` (robot_localization's ``P = J P J^T + dt Q`` with ``J = I``). Chosen as the
  default because every measurement is a per-frame *average* twist; car accelerations change the
  twist by only ~0.1-0.3 m/s per 50-100 ms frame, which the process noise absorbs, while an
  acceleration state is observed only through differences of noisy twists (it adds lag/overshoot
  without a direct measurement). This is the design in ``reference/methods.md``.
* ``constant_acceleration``: 9-D state ``(v, w, a)`` with linear acceleration ``a`` [m/s^2] as in
  robot_localization's 15-D state (which has linear acceleration only), ``v <- v + dt a``.

Asynchronous cameras: a body-twist state makes each camera's own time span natural. Measurement
``(k, c)`` is the average twist over camera ``c``'s own interval, ``z = se3_log(T(y)) / dt_c``
with ``dt_c`` *its own* frame gap, and it is fused in the output step that contains its
interval's midpoint (the average twist over an interval equals the twist at its midpoint to
second order), in midpoint order; nothing is resampled onto the reference clock. A measurement
whose midpoint falls outside the output span is not used (status ``OUTSIDE``).

Measurements: the relative pose is converted to twist space exactly,
``z = se3_log(T(y)) / dt`` (the constant twist that moves the vehicle by ``T(y)`` in ``dt``), so
``h(x) = H x`` with ``H = [I_6 | 0]`` is linear and filterpy's ``KalmanFilter`` is the filter
object; the "extended" part is the linearised covariance mapping
``R_z = J R_y J^T`` with ``J = dz/dy = (1/dt) Jr^-1(xi) blockdiag(R^T, E(rpy))``
(:func:`relative_pose_to_twist_jacobian`: ``Jr^-1`` the inverse right Jacobian of SE(3),
``E`` the Euler-rate to body-rate matrix). ``dt`` comes from the real frame timestamps (nuScenes
sweeps are 50 or 100 ms apart). Cameras are fused by sequential filterpy updates (per-update ``R``),
each gated *before* the update by the squared Mahalanobis distance of its innovation against
the 6-dof chi-square quantile of ``gate_probability`` (filterpy computes ``mahalanobis`` only after
updating). filterpy's update is the Joseph form; ``P`` is re-symmetrised after every update.
The fused pose is integrated outside the filter by SE(3) composition:
``T_(t-1,t) = se3_exp(dt x_t)``, chained with :func:`vobench.geometry.chain_relative_poses`.

Tuning (:func:`tune`) follows the paper (process noise and initial covariance picked by a search)
but on training/validation streams only: streams marked ``split="test"`` are refused.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import itertools
import json
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from vobench import geometry
from vobench.errors import ConfigError, DataError, GeometryError, MetricError, TrajectoryError
from vobench.trajectory import Trajectory

__all__ = [
    "STATE_MODELS",
    "ROBOT_LOCALIZATION_PROCESS_NOISE",
    "EkfConfig",
    "CameraMeasurements",
    "FusedResult",
    "fuse",
    "TuneSpec",
    "TuneResult",
    "tune",
    "load_config",
    "run_sequence",
    "mcfusion_measurements",
    "tune_on_sequences",
    "fit",
    "relative_pose_to_twist",
    "twist_to_relative_pose",
    "relative_pose_to_twist_jacobian",
    "relative_pose_cov_to_twist_cov",
    "twist_cov_to_relative_pose_cov",
    "relative_poses_to_twists",
    "nees",
    "nees_bounds",
    "rpe_per_frame",
    "simulate_stream",
]

STATE_MODELS = ("constant_velocity", "constant_acceleration")

#: robot_localization's default process noise (per second) for vx vy vz, vroll vpitch vyaw.
ROBOT_LOCALIZATION_PROCESS_NOISE = (0.025, 0.025, 0.04, 0.01, 0.01, 0.02)
#: ... and for ax ay az.
ROBOT_LOCALIZATION_ACCEL_PROCESS_NOISE = (0.01, 0.01, 0.015)

_SMALL_ANGLE = 1e-3  # below this (rad) the Jacobian coefficients use their Taylor series
_COEFF_SERIES_ANGLE = 0.05


# ====================================================================== configuration
@dataclass
class EkfConfig:
    """Settings of the EKF fusion baseline (saved with every run).

    Attributes:
        state_model: one of :data:`STATE_MODELS` (see the module docstring for the choice).
        process_noise: 6 diagonal process-noise densities for ``(vx, vy, vz, wx, wy, wz)`` in
            ``(m/s)^2/s`` and ``(rad/s)^2/s`` (robot_localization defaults); ``Q_t = dt scale diag``.
        acceleration_process_noise: 3 densities for ``(ax, ay, az)`` (``constant_acceleration``).
        process_noise_scale: multiplier of both process-noise vectors (what :func:`tune` searches).
        initial_twist: 6 initial twist values (m/s, rad/s); the vehicle starts "at rest" by default.
        initial_covariance: 6 initial variances of the twist (a broad prior: a car may start at
            10 m/s, so the first frame's measurements must not be gated away).
        initial_acceleration_covariance: 3 initial variances of ``a`` (``constant_acceleration``).
        initial_covariance_scale: multiplier of the initial variances (searched by :func:`tune`).
        measurement_covariance_scale: multiplier of every camera's covariance (1 = trust the MDN).
        gate_probability: chi-square probability of the 6-dof Mahalanobis gate (0.99 -> 16.81);
            ``None`` disables gating (robot_localization's default threshold is infinite).
        min_variance: added to the diagonal of every twist-space measurement covariance
            (robot_localization floors variances at 1e-9) so a degenerate MDN covariance stays PD.
        fast_update: ``False`` (default): each accepted camera is fused by filterpy's
            ``KalmanFilter.update(z, R)``. ``True``: the same maths (Joseph form, ``H = [I | 0]``)
            done in place with preallocated arrays, reusing the gate's ``S^-1`` (filterpy's update
            allocates ~20 arrays and re-inverts ``S``); the results agree to rounding (tested) and
            it is ~1.4-1.9x faster (``benchmarks/ekf.py``). filterpy's update already meets the
            2,000 frames/s target, so it stays the default.
    """

    state_model: str = "constant_velocity"
    process_noise: tuple = ROBOT_LOCALIZATION_PROCESS_NOISE
    acceleration_process_noise: tuple = ROBOT_LOCALIZATION_ACCEL_PROCESS_NOISE
    process_noise_scale: float = 1.0
    initial_twist: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    initial_covariance: tuple = (100.0, 100.0, 100.0, 1.0, 1.0, 1.0)
    initial_acceleration_covariance: tuple = (4.0, 4.0, 4.0)
    initial_covariance_scale: float = 1.0
    measurement_covariance_scale: float = 1.0
    gate_probability: float | None = 0.99
    min_variance: float = 1e-9
    fast_update: bool = False

    def __post_init__(self):
        if self.state_model not in STATE_MODELS:
            raise ConfigError(f"EkfConfig.state_model: {self.state_model!r} is not one of {STATE_MODELS}")
        for name, n in (("process_noise", 6), ("acceleration_process_noise", 3), ("initial_twist", 6),
                        ("initial_covariance", 6), ("initial_acceleration_covariance", 3)):
            value = tuple(float(v) for v in np.asarray(getattr(self, name), dtype=np.float64).reshape(-1))
            if len(value) != n or not all(np.isfinite(value)):
                raise ConfigError(f"EkfConfig.{name}: expected {n} finite numbers, got {getattr(self, name)!r}")
            if name != "initial_twist" and min(value) < 0:
                raise ConfigError(f"EkfConfig.{name}: variances must be >= 0, got {value}")
            object.__setattr__(self, name, value)
        for name in ("process_noise_scale", "initial_covariance_scale", "measurement_covariance_scale"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"EkfConfig.{name}: expected a positive number, got {getattr(self, name)!r}")
            setattr(self, name, value)
        if min(self.initial_covariance) * self.initial_covariance_scale <= 0:
            raise ConfigError("EkfConfig.initial_covariance: every initial variance must be > 0")
        if self.gate_probability is not None:
            p = float(self.gate_probability)
            if not 0.0 < p < 1.0:
                raise ConfigError(f"EkfConfig.gate_probability: expected a probability in (0, 1) or None, got {p}")
            self.gate_probability = p
        if not (np.isfinite(self.min_variance) and self.min_variance >= 0):
            raise ConfigError(f"EkfConfig.min_variance: expected >= 0, got {self.min_variance!r}")

    @property
    def dim_x(self) -> int:
        """State dimension: 6 (constant velocity) or 9 (constant acceleration)."""
        return 6 if self.state_model == "constant_velocity" else 9

    @property
    def gate_threshold(self) -> float:
        """Squared Mahalanobis distance above which a camera is rejected (inf without gating)."""
        return np.inf if self.gate_probability is None else float(chi2.ppf(self.gate_probability, 6))

    def to_dict(self) -> dict:
        """JSON-serialisable dict (tuples become lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> "EkfConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        from vobench.configs import config_from_dict

        return config_from_dict(cls, values, "EkfConfig")

    def replace(self, **changes) -> "EkfConfig":
        return dataclasses.replace(self, **changes)


# ====================================================================== measurements
@dataclass(frozen=True, eq=False)
class CameraMeasurements:
    """Per-camera Gaussian relative-pose measurements of one sequence (MC-Fusion's MDN output).

    Attributes:
        timestamps: ``(T + 1,)`` output frame times in seconds (the reference camera's), strictly
            increasing; output step ``t`` covers ``timestamps[t] -> timestamps[t + 1]``.
        means: ``(P, C, 6)`` relative pose ``y_(k-1,k)`` of measurement slot ``k`` of camera ``c``
            in the vehicle frame of its start: translation (m), then roll, pitch, yaw (rad),
            ``R = Rz Ry Rx``. NaN/inf row: missing.
        covariances: ``(P, C, 6, 6)`` covariance of ``means`` (same order and units).
        channels: ``C`` camera names.
        name: sequence name (for messages).
        split: the split the sequence belongs to (``train``, ``val``, ``test``...); :func:`tune`
            refuses ``test`` streams.
        camera_timestamps: ``(P + 1, C)`` each camera's own frame times (s, same origin as
            ``timestamps``; NaN padding): slot ``k`` of camera ``c`` spans
            ``camera_timestamps[k, c] -> camera_timestamps[k + 1, c]``. None: every camera's slots
            are the output steps (``P = T``).

    Construction validates shapes, timestamps and that each present covariance is symmetric
    positive semi-definite, naming the frame and the camera of the first bad record.
    """

    timestamps: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    channels: tuple
    name: str = ""
    split: str | None = None
    camera_timestamps: np.ndarray | None = None

    def __post_init__(self):
        who = f"measurements {self.name!r}"
        stamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        means = np.asarray(self.means, dtype=np.float64)
        covs = np.asarray(self.covariances, dtype=np.float64)
        channels = tuple(str(c) for c in self.channels)
        if means.ndim != 3 or means.shape[2] != 6:
            raise DataError(f"{who}: means must have shape (T, C, 6), got {means.shape}")
        n_steps, n_cams = means.shape[:2]
        if covs.shape != (n_steps, n_cams, 6, 6):
            raise DataError(f"{who}: covariances must have shape {(n_steps, n_cams, 6, 6)}, got {covs.shape}")
        if len(channels) != n_cams:
            raise DataError(f"{who}: {len(channels)} channel names for {n_cams} cameras")
        if len(set(channels)) != n_cams:
            raise DataError(f"{who}: duplicate channel names {channels}")
        if self.camera_timestamps is None and stamps.shape[0] != n_steps + 1:
            raise DataError(f"{who}: expected {n_steps + 1} timestamps (T + 1) for {n_steps} steps, got {stamps.shape[0]}")
        if stamps.shape[0] < 1:
            raise DataError(f"{who}: no timestamps")
        if not np.all(np.isfinite(stamps)):
            raise DataError(f"{who}: non-finite timestamp at index {int(np.flatnonzero(~np.isfinite(stamps))[0])}")
        steps = np.diff(stamps)
        if np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0])
            raise DataError(f"{who}: timestamps must be strictly increasing; index {k} ({stamps[k]!r}) "
                            f"-> {k + 1} ({stamps[k + 1]!r})")
        present = np.isfinite(means).all(axis=2) & np.isfinite(covs).all(axis=(2, 3))
        cam_t = None
        if self.camera_timestamps is not None:
            cam_t = np.asarray(self.camera_timestamps, dtype=np.float64)
            if cam_t.shape != (n_steps + 1, n_cams):
                raise DataError(f"{who}: camera_timestamps must have shape {(n_steps + 1, n_cams)} (P + 1, C), "
                                f"got {cam_t.shape}")
            span = cam_t[1:] - cam_t[:-1]
            with np.errstate(invalid="ignore"):
                bad_span = present & ~(np.isfinite(span) & (span > 0))
            if bad_span.any():
                k, c = np.argwhere(bad_span)[0]
                raise DataError(f"{who}: measurement {k} of camera {channels[c]!r} has no increasing finite time span "
                                f"({cam_t[k, c]!r} -> {cam_t[k + 1, c]!r})")
            cam_t = cam_t.copy()
            cam_t.flags.writeable = False
        object.__setattr__(self, "camera_timestamps", cam_t)
        if present.any():
            c_ok = covs[present]
            asym = np.abs(c_ok - np.swapaxes(c_ok, 1, 2)).max(axis=(1, 2))
            scale = np.maximum(np.abs(c_ok).max(axis=(1, 2)), 1e-300)
            min_eig = np.linalg.eigvalsh(0.5 * (c_ok + np.swapaxes(c_ok, 1, 2)))[:, 0]
            bad = (asym > 1e-9 * scale) | (min_eig < -1e-9 * scale)
            if bad.any():
                t, c = np.argwhere(present)[int(np.flatnonzero(bad)[0])]
                what = "not symmetric" if asym[bad][0] > 1e-9 * scale[bad][0] else "not positive semi-definite"
                raise DataError(f"{who}: covariance of frame step {t} camera {channels[c]!r} is {what}")
        for name, value in (("timestamps", stamps), ("means", means), ("covariances", covs)):
            value = value.copy()
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "channels", channels)

    @property
    def n_steps(self) -> int:
        """Output steps ``T`` (the reference camera's frame intervals)."""
        return int(self.timestamps.shape[0]) - 1

    @property
    def n_slots(self) -> int:
        """Measurement slots ``P`` per camera (``T`` on one shared clock)."""
        return int(self.means.shape[0])

    @property
    def n_cameras(self) -> int:
        return int(self.means.shape[1])

    @property
    def dt(self) -> np.ndarray:
        """``(T,)`` output step durations (s)."""
        return np.diff(self.timestamps)

    def spans(self) -> np.ndarray:
        """``(P, C, 2)`` start and end time (s) of every measurement slot."""
        if self.camera_timestamps is None:
            t = np.broadcast_to(self.timestamps[:, None], (self.n_slots + 1, self.n_cameras))
        else:
            t = self.camera_timestamps
        return np.stack([t[:-1], t[1:]], axis=-1)

    @property
    def present(self) -> np.ndarray:
        """``(T, C)`` bool: camera has a finite mean and covariance at that step."""
        return np.isfinite(self.means).all(axis=2) & np.isfinite(self.covariances).all(axis=(2, 3))

    def select(self, channels) -> "CameraMeasurements":
        """The measurements of a subset of cameras, in the given order."""
        channels = [channels] if isinstance(channels, str) else list(channels)
        missing = [c for c in channels if c not in self.channels]
        if missing:
            raise ConfigError(f"measurements {self.name!r}: no camera {missing[0]!r}; cameras are {', '.join(self.channels)}")
        idx = [self.channels.index(c) for c in channels]
        cam_t = None if self.camera_timestamps is None else self.camera_timestamps[:, idx]
        return CameraMeasurements(self.timestamps, self.means[:, idx], self.covariances[:, idx],
                                  tuple(channels), self.name, self.split, camera_timestamps=cam_t)


# ====================================================================== conversions
def _euler_rate_matrix(rpy: np.ndarray) -> np.ndarray:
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


def _series(theta, small, exact, coeffs):
    """``exact(theta)`` away from 0, the even Taylor series ``sum c_k theta^(2k)`` where ``small``."""
    th = np.where(small, 1.0, theta)
    t2 = theta * theta
    approx = np.zeros_like(theta)
    for c in reversed(coeffs):
        approx = approx * t2 + c
    return np.where(small, approx, exact(th))


def _se3_left_jacobian_inverse(twists: np.ndarray) -> np.ndarray:
    """Inverse left Jacobian ``(..., 6, 6)`` of SE(3) for twists ``(v, w)`` (Barfoot, eq. 7.85-7.86).

    ``J^-1 = [[Jl^-1(w), -Jl^-1(w) Q(v, w) Jl^-1(w)], [0, Jl^-1(w)]]``; the coefficients of
    ``Q`` and ``Jl^-1`` switch to their Taylor series near zero rotation, where the closed forms
    lose all precision (rotations are ~1e-3 rad per frame).
    """
    v, w = twists[..., :3], twists[..., 3:]
    theta = np.linalg.norm(w, axis=-1)
    small = theta < _COEFF_SERIES_ANGLE
    c1 = _series(theta, small, lambda t: (t - np.sin(t)) / t**3, (1 / 6, -1 / 120, 1 / 5040, -1 / 362880))
    c2 = _series(theta, small, lambda t: (t * t - 4.0 * np.sin(0.5 * t) ** 2) / (2.0 * t**4),
                 (1 / 24, -1 / 720, 1 / 40320))
    c3 = _series(theta, small, lambda t: (2.0 * t - 3.0 * np.sin(t) + t * np.cos(t)) / (2.0 * t**5),
                 (1 / 120, -1 / 2520, 1 / 120960))
    # Jl^-1(w) = I - W/2 + c W^2, c = (1 - (th/2) cot(th/2)) / th^2
    ci = _series(theta, theta < _SMALL_ANGLE,
                 lambda t: (1.0 - 0.5 * t / np.tan(0.5 * t)) / t**2, (1 / 12, 1 / 720, 1 / 30240))
    W, V = geometry.skew(w), geometry.skew(v)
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


def _pose6_to_matrix(pose6: np.ndarray) -> np.ndarray:
    return geometry.poses_from_translation_euler_rpy(pose6[..., :3], pose6[..., 3:])


def relative_pose_to_twist(pose6, dt) -> np.ndarray:
    """Body twists ``(..., 6)`` ``(v [m/s], w [rad/s])`` of relative poses ``(..., 6)``.

    ``pose6 = (t [m], roll, pitch, yaw [rad])`` over ``dt`` seconds (broadcast ``(...)``):
    ``se3_log(T(pose6)) / dt``, the constant twist that moves the vehicle by that pose in ``dt``.
    """
    pose6 = np.asarray(pose6, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    return geometry.se3_log(_pose6_to_matrix(pose6)) / dt[..., None]


def twist_to_relative_pose(twists, dt) -> np.ndarray:
    """Inverse of :func:`relative_pose_to_twist`: ``(t, rpy)`` ``(..., 6)`` of ``se3_exp(dt twist)``."""
    twists = np.asarray(twists, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    t, rpy = geometry.poses_to_translation_euler_rpy(geometry.se3_exp(twists * dt[..., None]))
    return np.concatenate([t, rpy], axis=-1)


def relative_pose_to_twist_jacobian(pose6, dt) -> np.ndarray:
    """``d twist / d pose6`` ``(..., 6, 6)`` of :func:`relative_pose_to_twist` (analytic).

    With ``T = T(y)`` and the right perturbation ``T(y + dy) = T exp(d)``,
    ``d = (R^T dt, E(rpy) drpy)`` and ``log(T exp(d)) = log(T) + Jr^-1(log T) d``, so
    ``J = (1/dt) Jr^-1(xi) blockdiag(R^T, E)`` with ``Jr^-1(xi) = Jl^-1(-xi)``.
    """
    pose6 = np.asarray(pose6, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    poses = _pose6_to_matrix(pose6)
    xi = geometry.se3_log(poses)
    jr_inv = _se3_left_jacobian_inverse(-xi)
    block = np.zeros(pose6.shape[:-1] + (6, 6))
    block[..., :3, :3] = np.swapaxes(poses[..., :3, :3], -1, -2)
    block[..., 3:, 3:] = _euler_rate_matrix(pose6[..., 3:])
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
    return geometry.se3_log(np.asarray(relative, dtype=np.float64)) / np.asarray(dt, dtype=np.float64)[..., None]


def nees(errors, covariances) -> np.ndarray:
    """Normalised estimation error squared ``e^T P^-1 e`` ``(...)`` of errors ``(..., d)``."""
    errors = np.asarray(errors, dtype=np.float64)
    sol = np.linalg.solve(np.asarray(covariances, dtype=np.float64), errors[..., None])[..., 0]
    return np.einsum("...i,...i->...", errors, sol)


def nees_bounds(dof: int, n_runs: int, probability: float = 0.95):
    """Two-sided ``probability`` bounds of the NEES averaged over ``n_runs`` independent runs:
    ``chi2.ppf((1 -+ p) / 2, n dof) / n`` (Bar-Shalom, Li & Kirubarajan, sec. 5.4.2)."""
    n = int(n_runs) * int(dof)
    return (float(chi2.ppf(0.5 * (1 - probability), n) / n_runs),
            float(chi2.ppf(0.5 * (1 + probability), n) / n_runs))


def rpe_per_frame(estimated_relative, true_relative):
    """Frame-to-frame relative pose errors (delta = 1 frame, as evo's RPE with ``delta=1``).

    Args:
        estimated_relative, true_relative: ``(T, 4, 4)`` motions ``T_(t-1)<-t``.

    Returns:
        ``(translation error (T,) m, rotation error (T,) rad)`` of ``inv(true) @ estimated``,
        computed by :func:`vobench.evaluate.relative_errors` on the chained trajectories.

    Raises:
        MetricError: different step counts, or motions that are not SE(3).
    """
    from vobench.evaluate import relative_errors

    try:
        est = Trajectory.from_relative(estimated_relative)
        ref = Trajectory.from_relative(true_relative)
        n = len(ref)
        pairs = np.c_[0:n - 1, 1:n]
        trans, _ = relative_errors(ref, est, pairs, "trans_part")
        rot, _ = relative_errors(ref, est, pairs, "angle_rad")
    except (ValueError, TrajectoryError, GeometryError) as exc:
        raise MetricError(f"rpe_per_frame: {exc}") from exc
    return trans, rot


# ====================================================================== the filter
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

    MISSING, ACCEPTED, REJECTED, OUTSIDE = 0, 1, 2, 3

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


def fuse(measurements: CameraMeasurements, config: EkfConfig | None = None) -> FusedResult:
    """Fuse all cameras' relative-pose Gaussians of one sequence with the EKF.

    Per output step: filterpy ``predict`` with ``F(dt)``, ``Q = dt scale diag(q)``; then each
    measurement whose own interval's midpoint lies in the step, in midpoint order (ties: channel
    order), is gated on ``y^T S^-1 y`` (``S = H P H^T + R``) and, if it passes, fused by filterpy
    ``update(z, R)`` (Joseph form), after which ``P`` is re-symmetrised. On one shared clock this is
    every present camera of the step in channel order.
    Everything that does not depend on the filter state (twist measurements, their covariances,
    ``F`` and ``Q`` for every step) is computed vectorised before the loop.

    Returns:
        :class:`FusedResult`.
    """
    config = config or EkfConfig()
    m = measurements
    n_steps, n_slots, n_cams = m.n_steps, m.n_slots, m.n_cameras
    n = config.dim_x
    dt = m.dt
    present = m.present
    spans = m.spans()                                                           # (P, C, 2)

    # ---- measurement conversion, vectorised over all (k, c) that are present
    z = np.zeros((n_slots, n_cams, 6))
    r = np.zeros((n_slots, n_cams, 6, 6))
    status = np.zeros((n_slots, n_cams), dtype=np.int8)
    events_by_step: list = [[] for _ in range(n_steps)]
    if present.any():
        dt_tc = (spans[..., 1] - spans[..., 0])[present]
        y = m.means[present]
        cov_y = m.covariances[present] * config.measurement_covariance_scale
        jac = relative_pose_to_twist_jacobian(y, dt_tc)
        z[present] = relative_pose_to_twist(y, dt_tc)
        rz = jac @ cov_y @ np.swapaxes(jac, -1, -2)
        rz = 0.5 * (rz + np.swapaxes(rz, -1, -2)) + config.min_variance * np.eye(6)
        r[present] = rz
        # each measurement in the output step holding its interval's midpoint, in midpoint order
        ks, cs = np.nonzero(present)
        mid = spans[ks, cs].mean(axis=-1)
        step = np.searchsorted(m.timestamps, mid, side="right") - 1
        inside = (step >= 0) & (step < n_steps)
        status[ks[~inside], cs[~inside]] = FusedResult.OUTSIDE
        order = np.lexsort((cs, mid))
        for i in order[inside[order]].tolist():
            events_by_step[step[i]].append((int(ks[i]), int(cs[i])))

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
    for t in range(n_steps):
        if f_all is None:
            kf.predict(Q=q_all[t])
        else:
            kf.predict(F=f_all[t], Q=q_all[t])
        x, p = kf.x, kf.P
        np.add(p, p.T, out=p_new)  # F P F^T + Q is symmetric only up to rounding
        np.multiply(p_new, 0.5, out=p)
        for k, c in events_by_step[t]:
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
            if fast:
                # filterpy's KalmanFilter.update maths (Joseph form) with H = [I | 0], in place:
                # K = P H^T S^-1, x += K y, P = (I - K H) P (I - K H)^T + K R K^T
                np.matmul(p[:, :6], s_inv, out=gain)
                x += gain @ innovation
                i_kh[:] = eye_n
                i_kh[:, :6] -= gain
                np.matmul(i_kh, p, out=tmp_nn)
                np.matmul(tmp_nn, i_kh.T, out=p_new)
                np.matmul(gain, rc, out=tmp_n6)
                np.matmul(tmp_n6, gain.T, out=tmp_nn)
                p_new += tmp_nn
                # re-symmetrise: the Joseph form is symmetric only up to rounding
                np.add(p_new, p_new.T, out=p)
                p *= 0.5
            else:
                kf.update(zc, R=rc)
                x, p = kf.x, kf.P
                np.add(p, p.T, out=p_new)
                np.multiply(p_new, 0.5, out=p)
        twists[t] = kf.x[:6]
        twist_cov[t] = kf.P[:6, :6]
        if n == 9:
            accel[t] = kf.x[6:]
            accel_cov[t] = kf.P[6:, 6:]

    relative = geometry.se3_exp(twists * dt[:, None]) if n_steps else np.zeros((0, 4, 4))
    return FusedResult(m.timestamps, relative, twists, twist_cov, status, d2_all, m.channels, config,
                       accel, accel_cov)


# ====================================================================== tuning
@dataclass
class TuneSpec:
    """Grid searched by :func:`tune` (every combination; ties keep the first in grid order).

    Attributes:
        base: config whose other fields are kept.
        process_noise_scales, initial_covariance_scales, measurement_covariance_scales,
        state_models: the values tried.
        objective: ``rpe_translation_rmse`` (m, the paper's headline RPE) or
            ``rpe_rotation_rmse_deg``; per-frame RPE RMSE of each stream, averaged over streams.
    """

    base: EkfConfig = field(default_factory=EkfConfig)
    process_noise_scales: tuple = (0.1, 1.0, 10.0, 100.0, 1000.0, 10000.0)
    initial_covariance_scales: tuple = (0.01, 1.0, 100.0)
    measurement_covariance_scales: tuple = (1.0,)
    state_models: tuple = ("constant_velocity",)
    objective: str = "rpe_translation_rmse"

    OBJECTIVES = ("rpe_translation_rmse", "rpe_rotation_rmse_deg")

    def __post_init__(self):
        if self.objective not in self.OBJECTIVES:
            raise ConfigError(f"TuneSpec.objective: {self.objective!r} is not one of {self.OBJECTIVES}")
        for name in ("process_noise_scales", "initial_covariance_scales", "measurement_covariance_scales", "state_models"):
            values = tuple(getattr(self, name))
            if not values:
                raise ConfigError(f"TuneSpec.{name}: needs at least one value")
            setattr(self, name, values)

    def candidates(self):
        """The configs of the grid, in search order."""
        for model, pn, ic, mc in itertools.product(self.state_models, self.process_noise_scales,
                                                   self.initial_covariance_scales,
                                                   self.measurement_covariance_scales):
            yield self.base.replace(state_model=model, process_noise_scale=pn, initial_covariance_scale=ic,
                                    measurement_covariance_scale=mc)

    def to_dict(self) -> dict:
        return {"base": self.base.to_dict(), "process_noise_scales": list(self.process_noise_scales),
                "initial_covariance_scales": list(self.initial_covariance_scales),
                "measurement_covariance_scales": list(self.measurement_covariance_scales),
                "state_models": list(self.state_models), "objective": self.objective}


@dataclass
class TuneResult:
    """What :func:`tune` found: the chosen config, the full search table and what was searched."""

    config: EkfConfig
    table: list
    spec: TuneSpec
    streams: list

    def to_dict(self) -> dict:
        versions = {}
        for pkg in ("numpy", "scipy", "filterpy"):
            try:
                versions[pkg] = importlib.metadata.version(pkg)
            except importlib.metadata.PackageNotFoundError:
                versions[pkg] = None
        return {"method": "ekf", "config": self.config.to_dict(), "spec": self.spec.to_dict(),
                "streams": self.streams, "table": self.table, "versions": versions}

    def save(self, path):
        """Write the result as JSON atomically; :func:`load_config` reads the config back."""
        from vobench.formats import atomic_write_text

        return atomic_write_text(path, json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")


def load_config(path) -> EkfConfig:
    """Read an :class:`EkfConfig` from a :meth:`TuneResult.save` file or a plain config JSON."""
    from pathlib import Path

    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: EKF config file not found") from None
    except json.JSONDecodeError as exc:
        from vobench.errors import FileFormatError

        raise FileFormatError(p, exc.lineno, f"not valid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a JSON object holding an EKF config")
    return EkfConfig.from_dict(data["config"] if "config" in data else data)


def _true_relative(truth, n_steps: int, name: str) -> np.ndarray:
    poses = truth.poses if isinstance(truth, Trajectory) else geometry.as_poses(truth, f"truth of {name!r}")
    if poses.shape[0] != n_steps + 1:
        raise DataError(f"truth of {name!r}: expected {n_steps + 1} poses (one per timestamp), got {poses.shape[0]}")
    return geometry.consecutive_relative_poses(poses)


def tune(train_streams, truths, spec: TuneSpec | None = None, progress: bool = True) -> TuneResult:
    """Pick process noise / initial covariance (and whatever else ``spec`` varies) by grid search.

    Args:
        train_streams: :class:`CameraMeasurements` of training/validation sequences only; a stream
            whose ``split`` is ``"test"`` raises :class:`ConfigError` (the paper tuned on its test
            sequences; vobench does not).
        truths: one ground truth per stream: world <- vehicle poses ``(T + 1, 4, 4)`` or a
            :class:`Trajectory` at the stream's timestamps.
        spec: the grid (default :class:`TuneSpec`).

    Returns:
        :class:`TuneResult`; deterministic (no randomness: same inputs, same table and choice).
    """
    from tqdm import tqdm

    spec = spec or TuneSpec()
    streams = list(train_streams)
    truths = list(truths)
    if not streams:
        raise ConfigError("tune: needs at least one training/validation stream")
    if len(truths) != len(streams):
        raise ConfigError(f"tune: {len(truths)} ground truths for {len(streams)} streams")
    for s in streams:
        if not isinstance(s, CameraMeasurements):
            raise ConfigError(f"tune: expected CameraMeasurements, got {type(s).__name__}")
        if s.split is not None and s.split.lower() == "test":
            raise ConfigError(f"tune: stream {s.name!r} is marked split='test'; tune only on train/val data")
    true_rel = [_true_relative(tr, s.n_steps, s.name) for s, tr in zip(streams, truths)]
    true_tw = [relative_poses_to_twists(rel, s.dt) for rel, s in zip(true_rel, streams)]

    table = []
    candidates = list(spec.candidates())
    for cfg in tqdm(candidates, desc="ekf tune", disable=not progress, leave=False):
        trans, rot, mean_nees, rejected, total = [], [], [], 0, 0
        for s, rel, tw in zip(streams, true_rel, true_tw):
            res = fuse(s, cfg)
            et, er = rpe_per_frame(res.relative_poses, rel)
            trans.append(float(np.sqrt(np.mean(et**2))))
            rot.append(float(np.degrees(np.sqrt(np.mean(er**2)))))
            mean_nees.append(float(np.mean(res.nees(tw))))
            rejected += int(res.rejected.sum())
            total += int(np.sum((res.status == FusedResult.ACCEPTED) | (res.status == FusedResult.REJECTED)))
        table.append({"state_model": cfg.state_model, "process_noise_scale": cfg.process_noise_scale,
                      "initial_covariance_scale": cfg.initial_covariance_scale,
                      "measurement_covariance_scale": cfg.measurement_covariance_scale,
                      "rpe_translation_rmse": float(np.mean(trans)), "rpe_rotation_rmse_deg": float(np.mean(rot)),
                      "mean_nees": float(np.mean(mean_nees)),
                      "rejected_fraction": rejected / total if total else 0.0})
    scores = np.array([row[spec.objective] for row in table])
    if not np.all(np.isfinite(scores)):
        raise ConfigError("tune: a candidate produced a non-finite objective; check the streams")
    best = int(np.argmin(scores))  # argmin keeps the first of equal scores: grid order breaks ties
    result = TuneResult(candidates[best], table, spec,
                        [{"name": s.name, "split": s.split, "steps": s.n_steps} for s in streams])
    if progress:
        row = table[best]
        print(f"ekf tune: {len(candidates)} configs x {len(streams)} streams; best process_noise_scale="
              f"{row['process_noise_scale']:g} initial_covariance_scale={row['initial_covariance_scale']:g} "
              f"{spec.objective}={row[spec.objective]:.4f}")
    return result


# ====================================================================== method entry point
def run_sequence(sequence, config: EkfConfig | None = None, camera: str | None = None, checkpoint=None,
                 measurements: CameraMeasurements | None = None):
    """Run the EKF baseline on one sequence.

    The EKF consumes MC-Fusion's per-camera MDN outputs; until MC-Fusion inference is wired here,
    they must be passed as ``measurements``. ``camera`` restricts the fusion to one channel
    (a single-camera EKF). The trajectory starts at the identity, like DeepVO's and MC-Fusion's:
    a method never reads ground truth (RPE does not depend on the start; APE aligns first).

    Returns:
        :class:`vobench.methods.MethodResult` whose ``info`` holds the per-camera
        accepted/rejected/missing counts and the config.

    Raises:
        ConfigError: no ``measurements`` given (MC-Fusion outputs are required), unknown camera.
    """
    from vobench.methods import MethodResult

    config = config or EkfConfig()
    if measurements is None:
        if checkpoint is None:
            raise ConfigError(
                "ekf: the EKF fuses MC-Fusion's per-camera MDN means and covariances; pass "
                "checkpoint=<MC-Fusion checkpoint> (vobench run --method ekf --checkpoint runs/mcfusion/fusion/best.pt) "
                f"or measurements=CameraMeasurements(...) (sequence {getattr(sequence, 'name', sequence)!r})")
        measurements = mcfusion_measurements(sequence, checkpoint)
    if camera is not None:
        measurements = measurements.select([camera])
    result = fuse(measurements, config)
    name = f"ekf:{getattr(sequence, 'name', measurements.name)}"
    return MethodResult(result.trajectory(name=name), "complete",
                        frames_total=measurements.n_steps + 1, frames_tracked=measurements.n_steps + 1,
                        reference_camera=getattr(sequence, "default_camera", None) if measurements.camera_timestamps is None
                        else _mcfusion_reference_camera(checkpoint),
                        info={"counts": result.counts(), "config": config.to_dict(),
                              "channels": list(measurements.channels)})


def mcfusion_measurements(sequence, checkpoint) -> CameraMeasurements:
    """Each camera's moment-matched MDN Gaussian from an MC-Fusion checkpoint, as EKF input.

    Runs the checkpoint's per-camera arms over ``sequence`` (the fusion module's output is not
    used); each camera's measurements are over its own frame pairs (``camera_timestamps``), the
    output steps the reference camera's frame pairs; missing pairs are NaN rows.
    """
    from vobench.mcfusion.inference import load_model, predict

    net, mcf_config, _ = load_model(checkpoint)
    prediction = predict(net, mcf_config, sequence, device=next(net.parameters()).device)
    return prediction.to_ekf_measurements(split=getattr(sequence, "split", None))


def _mcfusion_reference_camera(checkpoint) -> str | None:
    """The camera whose frame times MC-Fusion's (and so the EKF's) output steps are."""
    if checkpoint is None:
        return None
    from vobench.mcfusion.inference import load_model

    return load_model(checkpoint)[1].reference_camera


def tune_on_sequences(sequences, checkpoint, out_dir, spec: TuneSpec | None = None, progress: bool = True):
    """Tune the EKF on training/validation ``sequences`` with MC-Fusion's outputs from ``checkpoint``.

    Writes ``out_dir/config.json`` (the chosen :class:`EkfConfig`, what ``vobench run --method ekf
    --config`` takes) and ``out_dir/tuning.json`` (the whole search table, grid and streams).

    Returns:
        ``(TuneResult, path of config.json)``.

    Raises:
        ConfigError: a test-split sequence among ``sequences``, or none with ground truth.
    """
    from pathlib import Path

    from vobench.formats import atomic_write_text

    streams, truths = [], []
    for seq in sequences:
        if getattr(seq, "split", None) == "test":
            raise ConfigError(f"ekf tuning: sequence {seq.name} is in the test split; tune on train/val only")
        meas = mcfusion_measurements(seq, checkpoint)
        ref = seq.camera(_mcfusion_reference_camera(checkpoint)).ego_poses
        if ref is None or len(ref) != meas.n_steps + 1:
            continue
        streams.append(meas)
        truths.append(ref)
    if not streams:
        raise ConfigError("ekf tuning: no training/validation sequence with ground truth")
    result = tune(streams, truths, spec, progress=progress)
    out_dir = Path(out_dir)
    result.save(out_dir / "tuning.json")
    config_path = atomic_write_text(out_dir / "config.json", json.dumps(result.config.to_dict(), indent=2) + "\n")
    return result, config_path


def fit(train_sequences, val_sequences, out_dir, *, config=None, overrides=None, resume=False, checkpoint=None,
        progress=True, **_unused) -> dict:
    """Registry hook (:attr:`vobench.methods.MethodSpec.fit_function`): tune on train + val.

    ``checkpoint`` is the MC-Fusion checkpoint whose per-camera outputs the EKF fuses. With
    ``resume=True`` an existing ``out_dir/config.json`` is reused. Returns
    ``{"config": out_dir/config.json, "checkpoint": checkpoint}``.
    """
    from pathlib import Path

    if checkpoint is None:
        raise ConfigError("ekf tuning needs the MC-Fusion checkpoint whose outputs it fuses (--checkpoint)")
    config_path = Path(out_dir) / "config.json"
    if not (resume and config_path.is_file()):
        base = load_config(config) if isinstance(config, (str, Path)) else (config or EkfConfig())
        if overrides:
            base = base.replace(**overrides)
        _, config_path = tune_on_sequences(list(train_sequences) + list(val_sequences), checkpoint, out_dir,
                                           TuneSpec(base=base), progress=progress)
    return {"config": str(config_path), "checkpoint": str(checkpoint)}


# ====================================================================== synthetic streams
def simulate_stream(rng: np.random.Generator, n_steps: int, n_cameras: int = 6, *,
                    process_noise=ROBOT_LOCALIZATION_PROCESS_NOISE, initial_twist=None,
                    initial_covariance=None, translation_sigma=0.05, rotation_sigma=2e-3,
                    sigma_spread=0.5, dts=(0.05, 0.1), channels=None, split=None, name="synthetic"):
    """A synthetic measurement stream with known truth and known noise (for tests and benchmarks).

    Truth follows the constant-velocity model exactly: ``x_0 ~ N(initial_twist, diag(initial_covariance))``
    (a car at ~8 m/s by default when no covariance is given), ``x_t = x_(t-1) + N(0, dt diag(q))``,
    ``y_t = T(se3_exp(dt x_t))``, ``dt`` drawn from ``dts`` (nuScenes 50/100 ms sweeps). Each camera's
    measurement is ``y_t + e`` with ``e ~ N(0, C_tc)``, ``C_tc`` a random correlated covariance
    with per-axis std ``translation_sigma`` m / ``rotation_sigma`` rad times a per-frame log-normal
    factor (``sigma_spread``) and camera-specific correlation; the reported covariance is ``C_tc``.

    Returns:
        ``(CameraMeasurements, true_poses (T + 1, 4, 4), true_twists (T, 6))``.
    """
    q = np.asarray(process_noise, dtype=np.float64)
    mean0 = np.array([8.0, 0, 0, 0, 0, 0.02]) if initial_twist is None else np.asarray(initial_twist, float)
    dt = rng.choice(np.asarray(dts, dtype=np.float64), size=n_steps)
    x0 = mean0 if initial_covariance is None else mean0 + rng.normal(size=6) * np.sqrt(initial_covariance)
    steps = rng.normal(size=(n_steps, 6)) * np.sqrt(q * dt[:, None])
    steps[0] = 0.0
    twists = x0 + np.cumsum(steps, axis=0)
    rel = geometry.se3_exp(twists * dt[:, None])
    t, rpy = geometry.poses_to_translation_euler_rpy(rel)
    y_true = np.concatenate([t, rpy], axis=1)
    base_sigma = np.array([translation_sigma] * 3 + [rotation_sigma] * 3)
    # camera-specific correlation: a random orthogonal mixing per camera, fixed over time
    mix = np.linalg.qr(rng.normal(size=(n_cameras, 6, 6)))[0]
    axis_scale = np.exp(rng.normal(scale=0.3, size=(n_cameras, 6)))
    frame_scale = np.exp(rng.normal(scale=sigma_spread, size=(n_steps, n_cameras)))
    d = base_sigma * axis_scale                                                   # (C, 6)
    corr = mix * np.sqrt(np.linspace(0.3, 1.7, 6))                                 # (C, 6, 6)
    chol = d[:, :, None] * corr / np.linalg.norm(corr, axis=2, keepdims=True)      # rows unit-norm
    chol = frame_scale[:, :, None, None] * chol                                    # (T, C, 6, 6)
    cov = chol @ np.swapaxes(chol, -1, -2)
    noise = np.einsum("tcij,tcj->tci", chol, rng.normal(size=(n_steps, n_cameras, 6)))
    means = y_true[:, None, :] + noise
    stamps = np.concatenate([[0.0], np.cumsum(dt)])
    channels = channels or tuple(f"CAM_{i}" for i in range(n_cameras))
    poses = geometry.chain_relative_poses(rel)
    return CameraMeasurements(stamps, means, cov, channels, name=name, split=split), poses, twists
