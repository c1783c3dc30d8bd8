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

Correlated cameras (``EkfConfig.correlation_model``). The six cameras' MDN errors are strongly
correlated (translation-error correlation 0.57-0.89 between cameras on the default data: they
see the same motion through the same kind of network, and share blur, lighting and dynamic
scenes), so sequential independent updates count the shared error six times and the filter is
overconfident (train/val NEES 41 for a 6-D state). Three models:

* ``independent``: the sequential updates above (the paper's / robot_localization's EKF).
* ``joint`` (the correlation-aware model): all measurements assigned to an output step form
  one stacked measurement ``Z = H x + e``, ``H = [I; ...; I]``, with
  ``Cov(e_i, e_j) = rho_ij R_i^1/2 R_j^1/2`` (``R^1/2`` the *symmetric* square root of each
  measurement's twist-space covariance, so ``R_ii = R_i``; the symmetric root is basis
  invariant, unlike a Cholesky factor, and two cameras with equal covariances get
  ``rho R``), i.e. ``R = D (C kron I_6) D`` with ``D = blockdiag(R_i^1/2)``, PSD for every PSD
  correlation matrix ``C``. Its update is computed exactly in information form as one 6-D
  update: ``Lambda = H^T R^-1 H = sum_ij W_ij A_i A_j``, ``z = Lambda^-1 sum_ij W_ij A_i A_j z_j``,
  ``R_eq = Lambda^-1`` with ``A_i = R_i^-1/2`` (vectorised before the loop) and ``W = C^-1``
  (cached per camera set). ``rho_ij`` is ``pair_correlations`` (per camera pair) or the scalar
  ``correlation``, estimated by :func:`estimate_camera_correlation` from normalised train/val
  residuals ``u_i = R_i^-1/2 (z_i - x_true)``, for which the model gives
  ``E[u_i u_j^T] = rho_ij I``. Two slots of one camera in one step (own clocks faster than the
  reference's) are taken as uncorrelated (different frame pairs); ``C`` is then floored to stay
  positive definite. With ``rho = 0`` this equals the sequential updates (tested).
* ``covariance_intersection``: the step's measurements are fused by fast covariance intersection
  (Niehsen 2002: ``Lambda = sum w_i R_i^-1``, ``w_i ~ 1 / tr R_i``), consistent for *any*
  unknown correlation but conservative when the errors are partly independent (an option; it
  needs no estimated parameter).

Under ``joint`` and ``covariance_intersection`` each measurement is gated on its own against the
predicted state of the step (status and ``mahalanobis_sq`` stay per measurement slot); the
accepted ones are combined. ``joint`` is the model to use when train/val residuals are
available: it keeps the independent part of each camera's error (covariance intersection
throws it away) and is consistent when the correlation is right (Monte-Carlo test).

Tuning (:func:`tune`) follows the paper (noise settings picked by a search) but on
training/validation streams only: streams marked ``split="test"`` are refused. A coordinate
search over the correlation treatment, the per-camera covariance scales, process noise, initial
covariance and gate, ranked by translation RMSE [m] + 10 x rotation RMSE [rad] of the per-frame
RPE (10 = sqrt of MC-Fusion's lambda = 100 on squared angles); a range whose edge wins is
widened. The global measurement-noise scale is then set by consistency, not RPE: scaling
``R``, ``Q``, ``P0`` (and the gate threshold) by one factor changes no estimate, so the factor is
chosen to make the train/val NEES equal to 6 (:class:`TuneSpec`, ``calibrate_nees``).

Consistency afterwards: :func:`run_sequence` stores the posterior twists, covariances and every
measurement's status (``ekf_outputs.npz``, no ground truth involved); :func:`consistency_frame`
and :func:`summarise_consistency` compute the NEES against the ground truth from the results
folder (``results/tables/ekf_consistency.md``).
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
    "CORRELATION_MODELS",
    "CORRELATION_OPTIONS",
    "estimate_camera_correlation",
    "evaluate_config",
    "save_outputs",
    "consistency_frame",
    "summarise_consistency",
    "rpe_per_frame",
    "simulate_stream",
]

STATE_MODELS = ("constant_velocity", "constant_acceleration")
CORRELATION_MODELS = ("independent", "joint", "covariance_intersection")

#: robot_localization's default process noise (per second) for vx vy vz, vroll vpitch vyaw.
ROBOT_LOCALIZATION_PROCESS_NOISE = (0.025, 0.025, 0.04, 0.01, 0.01, 0.02)
#: ... and for ax ay az.
ROBOT_LOCALIZATION_ACCEL_PROCESS_NOISE = (0.01, 0.01, 0.015)

_SMALL_ANGLE = 1e-3  # below this (rad) the Jacobian coefficients use their Taylor series
_COEFF_SERIES_ANGLE = 0.05


# ====================================================================== configuration
def _pair_key(a: str, b: str) -> str:
    """Key of a camera pair in :attr:`EkfConfig.pair_correlations` (names sorted, ``|``-joined)."""
    a, b = sorted((str(a), str(b)))
    return f"{a}|{b}"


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
        correlation_model: one of :data:`CORRELATION_MODELS` (module docstring, *Correlated
            cameras*): ``independent`` (sequential updates, the paper's EKF), ``joint`` (one update
            per output step with cross-covariances ``rho_ij R_i^1/2 R_j^1/2``) or
            ``covariance_intersection``.
        correlation: ``rho`` of every pair of different cameras under ``joint`` that
            ``pair_correlations`` does not list, in ``[0, 1)``.
        pair_correlations: ``{"CAM_A|CAM_B": rho}`` per camera pair (names sorted, ``|``-joined),
            estimated by :func:`estimate_camera_correlation` on train/val residuals.
        camera_covariance_scales: ``{channel: scale}`` per-camera multiplier of the camera's
            covariance on top of ``measurement_covariance_scale`` (missing channels: 1).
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
    correlation_model: str = "independent"
    correlation: float = 0.0
    pair_correlations: dict = field(default_factory=dict)
    camera_covariance_scales: dict = field(default_factory=dict)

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
        if self.correlation_model not in CORRELATION_MODELS:
            raise ConfigError(f"EkfConfig.correlation_model: {self.correlation_model!r} is not one of "
                              f"{CORRELATION_MODELS}")
        rho = float(self.correlation)
        if not (np.isfinite(rho) and 0.0 <= rho < 1.0):
            raise ConfigError(f"EkfConfig.correlation: expected a number in [0, 1), got {self.correlation!r}")
        self.correlation = rho
        pairs = {}
        for key, value in dict(self.pair_correlations or {}).items():
            names = str(key).split("|")
            v = float(value)
            if len(names) != 2 or names[0] == names[1] or not (np.isfinite(v) and 0.0 <= v < 1.0):
                raise ConfigError(f"EkfConfig.pair_correlations: expected 'CAM_A|CAM_B': rho in [0, 1), "
                                  f"got {key!r}: {value!r}")
            pairs[_pair_key(*names)] = v
        self.pair_correlations = pairs
        scales = {}
        for key, value in dict(self.camera_covariance_scales or {}).items():
            v = float(value)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"EkfConfig.camera_covariance_scales: expected positive numbers, got {key!r}: {value!r}")
            scales[str(key)] = v
        self.camera_covariance_scales = scales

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

    def camera_scales(self, channels) -> np.ndarray:
        """``(C,)`` total covariance multiplier of each channel (global x per camera)."""
        return np.array([self.measurement_covariance_scale * self.camera_covariance_scales.get(c, 1.0)
                         for c in channels], dtype=np.float64)

    def correlation_matrix(self, channels) -> np.ndarray:
        """``(C, C)`` camera-to-camera error correlation used by ``joint`` (unit diagonal)."""
        n = len(channels)
        out = np.full((n, n), self.correlation)
        for i, a in enumerate(channels):
            for j, b in enumerate(channels):
                if i != j:
                    out[i, j] = self.pair_correlations.get(_pair_key(a, b), self.correlation)
        np.fill_diagonal(out, 1.0)
        return out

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


@dataclass(eq=False)
class _Prepared:
    """What :func:`fuse` computes from the measurements alone (reused by :func:`tune` across configs).

    ``z (P, C, 6)`` twist measurements, ``r (P, C, 6, 6)`` their twist-space covariances *before*
    any covariance scale (symmetrised ``J C J^T``), ``status`` the initial status (OUTSIDE marked),
    ``events`` per output step the ``(ks, cs)`` index arrays of its measurements in midpoint order.
    """

    measurements: CameraMeasurements
    z: np.ndarray
    r: np.ndarray
    status: np.ndarray
    events: list


def _prepare(measurements: CameraMeasurements) -> _Prepared:
    m = measurements
    n_steps, n_slots, n_cams = m.n_steps, m.n_slots, m.n_cameras
    present = m.present
    spans = m.spans()                                                           # (P, C, 2)
    z = np.zeros((n_slots, n_cams, 6))
    r = np.zeros((n_slots, n_cams, 6, 6))
    status = np.zeros((n_slots, n_cams), dtype=np.int8)
    events: list = [(np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)) for _ in range(n_steps)]
    if present.any():
        dt_tc = (spans[..., 1] - spans[..., 0])[present]
        y = m.means[present]
        jac = relative_pose_to_twist_jacobian(y, dt_tc)
        z[present] = relative_pose_to_twist(y, dt_tc)
        rz = jac @ m.covariances[present] @ np.swapaxes(jac, -1, -2)
        r[present] = 0.5 * (rz + np.swapaxes(rz, -1, -2))
        # each measurement in the output step holding its interval's midpoint, in midpoint order
        ks, cs = np.nonzero(present)
        mid = spans[ks, cs].mean(axis=-1)
        step = np.searchsorted(m.timestamps, mid, side="right") - 1
        inside = (step >= 0) & (step < n_steps)
        status[ks[~inside], cs[~inside]] = FusedResult.OUTSIDE
        order = np.lexsort((cs, mid))
        order = order[inside[order]]
        bounds = np.searchsorted(step[order], np.arange(n_steps + 1), side="left")
        for t in range(n_steps):
            sel = order[bounds[t]:bounds[t + 1]]
            if len(sel):
                events[t] = (ks[sel], cs[sel])
    return _Prepared(m, z, r, status, events)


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


# ====================================================================== cross-camera correlation
def _whitened_residuals(prep: _Prepared, true_twists: np.ndarray) -> np.ndarray:
    """``(T, C, 6)`` residuals ``R_i^-1/2 (z_i - x_true)`` of each camera's first measurement in each
    output step (NaN where the camera has none); ``x_true`` the true twist of that output step."""
    m = prep.measurements
    out = np.full((m.n_steps, m.n_cameras, 6), np.nan)
    for t, (ks, cs) in enumerate(prep.events):
        seen = set()
        for k, c in zip(ks.tolist(), cs.tolist()):
            if c in seen:
                continue
            seen.add(c)
            out[t, c] = _sym_inv_sqrt(prep.r[k, c] + 1e-12 * np.trace(prep.r[k, c]) * np.eye(6)) @ (
                prep.z[k, c] - true_twists[t])
    return out


def estimate_camera_correlation(streams, truths, trim_probability: float = 0.999) -> dict:
    """Cross-camera error correlation of the ``joint`` model, from train/val residuals.

    Each camera's twist residual against the truth is whitened by the symmetric inverse square
    root of its own covariance, ``u_i = R_i^-1/2 (z_i - x)``; under the model
    ``Cov(e_i, e_j) = rho_ij R_i^1/2 R_j^1/2`` (module docstring) ``E[u_i u_j^T] = rho_ij I``, so
    ``rho_ij = sum u_i . u_j / sqrt(sum |u_i|^2 sum |u_j|^2)`` over the output steps where both
    cameras measured (the normalisation makes it independent of each camera's covariance scale,
    which :func:`tune` searches separately). Outliers are trimmed first: a residual whose
    ``|u_i|^2`` exceeds the ``trim_probability`` chi-square(6) quantile times that camera's
    robust scale (median ``|u_i|^2`` / chi-square(6) median) is left out of every pair. Estimates
    are clipped to ``[0, 0.95]`` (a negative estimate would let the filter claim more information
    than the cameras carry), the pair matrix is floored to be positive definite, and the scalar
    ``correlation`` is the pair-count-weighted mean of the pairs.

    Args:
        streams: :class:`CameraMeasurements` of train/val sequences (``split="test"`` refused).
        truths: their ground truths (world <- vehicle poses at the stream timestamps).

    Returns:
        ``{"correlation": rho, "pair_correlations": {"A|B": rho}, "pair_counts": {"A|B": n},
        "raw_pair_correlations": {...}}``.
    """
    streams, truths = list(streams), list(truths)
    for s in streams:
        meas = s.measurements if isinstance(s, _Prepared) else s
        if meas.split is not None and meas.split.lower() == "test":
            raise ConfigError(f"estimate_camera_correlation: stream {meas.name!r} is in the test split")
    preps = [s if isinstance(s, _Prepared) else _prepare(s) for s in streams]
    channels = sorted({c for p in preps for c in p.measurements.channels})
    resid = []
    for prep, truth in zip(preps, truths):
        m = prep.measurements
        tw = relative_poses_to_twists(_true_relative(truth, m.n_steps, m.name), m.dt)
        u = _whitened_residuals(prep, tw)
        full = np.full((m.n_steps, len(channels), 6), np.nan)
        full[:, [channels.index(c) for c in m.channels]] = u
        resid.append(full)
    if not resid:
        raise ConfigError("estimate_camera_correlation: no streams")
    u = np.concatenate(resid, axis=0)                                             # (N, C, 6)
    sq = np.einsum("nci,nci->nc", u, u)
    import warnings

    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a camera without any residual: all-NaN
        robust = np.nanmedian(np.where(np.isfinite(sq), sq, np.nan), axis=0) / chi2.median(6)
        keep = np.isfinite(sq) & (sq <= chi2.ppf(trim_probability, 6) * robust[None, :])
    n_cam = len(channels)
    raw = np.zeros((n_cam, n_cam))
    counts = np.zeros((n_cam, n_cam), dtype=int)
    for i in range(n_cam):
        for j in range(i + 1, n_cam):
            both = keep[:, i] & keep[:, j]
            counts[i, j] = counts[j, i] = int(both.sum())
            if both.sum() < 2:
                continue
            ui, uj = u[both, i], u[both, j]
            raw[i, j] = raw[j, i] = float(np.sum(ui * uj) / np.sqrt(np.sum(ui * ui) * np.sum(uj * uj)))
    rho = np.clip(raw, 0.0, 0.95)
    np.fill_diagonal(rho, 1.0)
    w, v = np.linalg.eigh(rho)
    if w[0] < 0.05:
        rho = (v * np.maximum(w, 0.05)) @ v.T
        d = np.sqrt(np.diag(rho))
        rho = np.clip(rho / d[:, None] / d[None, :], 0.0, 0.95)
    iu = np.triu_indices(n_cam, 1)
    total = counts[iu].sum()
    scalar = float(np.sum(rho[iu] * counts[iu]) / total) if total else 0.0
    name = lambda i, j: _pair_key(channels[i], channels[j])  # noqa: E731
    return {"correlation": min(max(scalar, 0.0), 0.95),
            "pair_correlations": {name(i, j): float(rho[i, j]) for i, j in zip(*iu) if counts[i, j] >= 2},
            "pair_counts": {name(i, j): int(counts[i, j]) for i, j in zip(*iu)},
            "raw_pair_correlations": {name(i, j): float(raw[i, j]) for i, j in zip(*iu)},
            "trim_probability": trim_probability}


# ====================================================================== tuning
#: options of :attr:`TuneSpec.correlation_options`: how each maps onto the config
CORRELATION_OPTIONS = ("independent", "joint", "joint_pairs", "covariance_intersection", "base")

#: hard limits of the widening of each searched scale (a range is never widened past them)
_SEARCH_LIMITS = {"measurement_covariance_scale": (1e-4, 1e4), "process_noise_scale": (1e-4, 1e9),
                  "initial_covariance_scale": (1e-6, 1e6), "camera": (1e-3, 1e3), "gate_tail": (1e-12, 0.5)}


@dataclass
class TuneSpec:
    """What :func:`tune` searches: the starting value lists of a coordinate search.

    Every numeric list is a log-spaced grid (the gate's as ``1 - p``); a list of one value fixes
    that setting. The search (see :func:`tune`) sweeps one setting at a time over its list with
    the others held, widens a list by one log step past an edge whose value wins (up to
    ``max_widen`` times, never past the hard limits), repeats rounds until nothing changes, then
    ``refine`` times inserts the geometric midpoints next to the chosen value and sweeps again.
    The first round tries every value of each list; later sweeps are line searches that try the
    neighbours of the current value and walk while one of them is better.

    Attributes:
        base: config whose other fields are kept.
        correlation_options: of :data:`CORRELATION_OPTIONS`: ``independent``; ``joint`` with one
            scalar ``rho`` and ``joint_pairs`` with a ``rho`` per camera pair, both estimated by
            :func:`estimate_camera_correlation` on the tuning streams; ``covariance_intersection``;
            ``base`` keeps the base config's correlation fields.
        measurement_covariance_scales: global multiplier of every camera's covariance.
        camera_covariance_scales: per-camera multiplier (one coordinate per camera); ``(1.0,)``
            disables the per-camera search.
        process_noise_scales, initial_covariance_scales: as the config fields.
        gate_probabilities: chi-square gate probabilities (searched on ``1 - p``).
        state_models: of :data:`STATE_MODELS`.
        objective: ``rpe_combined`` (default): per stream ``trans RMSE [m] + rotation_weight x
            rotation RMSE [rad]`` of the per-frame RPE, averaged over streams; or
            ``rpe_translation_rmse`` / ``rpe_rotation_rmse_deg`` alone.
        rotation_weight: metres per radian in ``rpe_combined``. 10 = sqrt(100): MC-Fusion's fusion
            loss weights squared angle errors by lambda = 100 against squared translation errors,
            i.e. 10 on RMSE-scale errors; on the default data (~0.15 m, ~0.007 rad per frame) this
            gives rotation about a third of the objective, so neither part can be ignored.
        widen, max_widen, refine, max_rounds, max_evaluations: search control (see above);
            ``max_evaluations`` bounds the configs run (each runs every stream).
        refine_cameras: also refine the per-camera scales (off by default: six more coordinates
            at half steps roughly double the search for little gain).
        tolerance: relative objective difference below which two values of a sweep tie (ties
            keep the current value, else the one nearest the middle of the list, so a flat
            direction, e.g. an ever broader initial covariance, does not walk to an edge).
        calibrate_nees: after the search, scale ``R`` (all cameras), ``Q`` and ``P0`` by one factor
            ``k`` = train/val mean NEES / 6 and the gate threshold by ``k`` (every gate decision, so
            the estimate and its RPE, unchanged) so the train/val NEES is 6. This is how the
            *global* measurement-noise scale is chosen: a Kalman filter's mean depends only on the
            ratios of ``R``, ``Q``, ``P0`` (and the gate decisions), so the RPE cannot identify their
            common factor, and a search of it by RPE only drifts along that flat direction; the
            per-camera scales are renormalised to geometric mean 1 into the global one. The
            global scale list (default ``(1.0,)``) can still be searched by RPE before that.
    """

    base: EkfConfig = field(default_factory=EkfConfig)
    correlation_options: tuple = ("independent", "joint", "joint_pairs", "covariance_intersection")
    measurement_covariance_scales: tuple = (1.0,)
    camera_covariance_scales: tuple = (0.5, 1.0, 2.0)
    process_noise_scales: tuple = (1.0, 10.0, 100.0)
    initial_covariance_scales: tuple = (0.01, 1.0, 100.0)
    gate_probabilities: tuple = (0.99, 0.999, 0.9999)
    state_models: tuple = ("constant_velocity",)
    objective: str = "rpe_combined"
    rotation_weight: float = 10.0
    widen: bool = True
    max_widen: int = 6
    refine: int = 1
    max_rounds: int = 4
    max_evaluations: int = 200
    tolerance: float = 1e-4
    refine_cameras: bool = False
    calibrate_nees: bool = True

    OBJECTIVES = ("rpe_combined", "rpe_translation_rmse", "rpe_rotation_rmse_deg")

    def __post_init__(self):
        if self.objective not in self.OBJECTIVES:
            raise ConfigError(f"TuneSpec.objective: {self.objective!r} is not one of {self.OBJECTIVES}")
        for name in ("correlation_options", "measurement_covariance_scales", "camera_covariance_scales",
                     "process_noise_scales", "initial_covariance_scales", "gate_probabilities", "state_models"):
            values = tuple(getattr(self, name))
            if not values:
                raise ConfigError(f"TuneSpec.{name}: needs at least one value")
            if len(set(values)) != len(values):
                raise ConfigError(f"TuneSpec.{name}: duplicate values {values}")
            setattr(self, name, values)
        bad = [o for o in self.correlation_options if o not in CORRELATION_OPTIONS]
        if bad:
            raise ConfigError(f"TuneSpec.correlation_options: {bad[0]!r} is not one of {CORRELATION_OPTIONS}")
        bad = [o for o in self.state_models if o not in STATE_MODELS]
        if bad:
            raise ConfigError(f"TuneSpec.state_models: {bad[0]!r} is not one of {STATE_MODELS}")
        for name in ("measurement_covariance_scales", "camera_covariance_scales", "process_noise_scales",
                     "initial_covariance_scales"):
            values = tuple(float(v) for v in getattr(self, name))
            if not all(np.isfinite(v) and v > 0 for v in values):
                raise ConfigError(f"TuneSpec.{name}: expected positive numbers, got {values}")
            setattr(self, name, values)
        gates = tuple(float(v) for v in self.gate_probabilities)
        if not all(0.0 < g < 1.0 for g in gates):
            raise ConfigError(f"TuneSpec.gate_probabilities: expected probabilities in (0, 1), got {gates}")
        self.gate_probabilities = gates
        if not (np.isfinite(self.rotation_weight) and self.rotation_weight >= 0):
            raise ConfigError(f"TuneSpec.rotation_weight: expected >= 0, got {self.rotation_weight!r}")

    def to_dict(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, EkfConfig) else (list(v) if isinstance(v, tuple) else v)
        return out


@dataclass
class TuneResult:
    """What :func:`tune` found: the chosen config, every config run, what was searched.

    ``search`` holds, per searched setting, its final value list, the chosen value, how often its
    range was widened and whether the choice sits on an edge (``on_edge``; only where a hard limit
    or the evaluation budget stopped the widening, ``stopped_by``). ``correlation`` is the
    :func:`estimate_camera_correlation` result (None when no joint option was searched).
    """

    config: EkfConfig
    table: list
    spec: TuneSpec
    streams: list
    search: dict = field(default_factory=dict)
    correlation: dict | None = None
    best: dict | None = None

    def to_dict(self) -> dict:
        versions = {}
        for pkg in ("numpy", "scipy", "filterpy"):
            try:
                versions[pkg] = importlib.metadata.version(pkg)
            except importlib.metadata.PackageNotFoundError:
                versions[pkg] = None
        return {"method": "ekf", "config": self.config.to_dict(), "spec": self.spec.to_dict(),
                "best": self.best, "search": self.search, "correlation": self.correlation,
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


def evaluate_config(prepared, true_relative, true_twists, config: EkfConfig, rotation_weight: float = 10.0) -> dict:
    """Scores of one config over prepared streams (what :func:`tune` ranks): per-frame RPE RMSE
    (translation m, rotation deg) per stream averaged over streams, ``rpe_combined`` (m + weight x
    rad), mean NEES of the posterior twist, fraction of tested measurements the gate rejected."""
    trans, rot, mean_nees, rejected, tested = [], [], [], 0, 0
    for prep, rel, tw in zip(prepared, true_relative, true_twists):
        res = fuse(None, config, _prepared=prep)
        err = geometry.compose(geometry.inverse(rel), res.relative_poses)   # == rpe_per_frame (tested)
        trans.append(float(np.sqrt(np.mean(np.sum(err[:, :3, 3] ** 2, axis=1)))))
        rot.append(float(np.sqrt(np.mean(geometry.rotation_angle(err[:, :3, :3]) ** 2))))
        mean_nees.append(float(np.mean(res.nees(tw))))
        rejected += int(np.sum(res.status == FusedResult.REJECTED))
        tested += int(np.sum((res.status == FusedResult.ACCEPTED) | (res.status == FusedResult.REJECTED)))
    trans, rot = np.array(trans), np.array(rot)
    return {"rpe_translation_rmse": float(trans.mean()), "rpe_rotation_rmse_deg": float(np.degrees(rot).mean()),
            "rpe_combined": float(np.mean(trans + rotation_weight * rot)), "mean_nees": float(np.mean(mean_nees)),
            "rejected_fraction": rejected / tested if tested else 0.0}


def tune(train_streams, truths, spec: TuneSpec | None = None, progress: bool = True) -> TuneResult:
    """Choose the EKF's noise settings and correlation treatment on train/val streams.

    Searched (:class:`TuneSpec`): the correlation treatment, the global and per-camera measurement
    covariance scales, the process-noise scale, the initial-covariance scale, the gate
    probability (and the state model if several are listed), by coordinate descent: one setting
    at a time is swept over its list with the others held at their current best; a numeric list
    whose edge value wins is widened by one log step past that edge and swept again (so the
    chosen value ends with a tried value on each side, unless a hard limit or the budget stopped
    it, which ``search[...]["on_edge"]`` records); rounds repeat until no setting changes
    (``max_rounds``); then ``refine`` times the geometric midpoints next to each chosen value are
    added and the rounds rerun. Every config is run on every stream once (cached). Ties keep the
    current value (then the first in list order): deterministic, no randomness.

    Args:
        train_streams: :class:`CameraMeasurements` of training/validation sequences only; a stream
            whose ``split`` is ``"test"`` raises :class:`ConfigError` (the paper tuned on its test
            sequences; vobench does not).
        truths: one ground truth per stream: world <- vehicle poses ``(T + 1, 4, 4)`` or a
            :class:`Trajectory` at the stream's timestamps.
        spec: the search (default :class:`TuneSpec`).

    Returns:
        :class:`TuneResult`.
    """
    import time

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
    tick = time.perf_counter()
    true_rel = [_true_relative(tr, s.n_steps, s.name) for s, tr in zip(streams, truths)]
    true_tw = [relative_poses_to_twists(rel, s.dt) for rel, s in zip(true_rel, streams)]
    prepared = [_prepare(s) for s in streams]
    correlation = None
    if {"joint", "joint_pairs"} & set(spec.correlation_options):
        correlation = estimate_camera_correlation(prepared, truths)
    channels = sorted({c for s in streams for c in s.channels})
    base = spec.base

    # ---- the settings searched: (name, kind, values); numeric values are in log space order
    params = [("correlation", "cat", list(spec.correlation_options)),
              ("measurement_covariance_scale", "log", sorted(spec.measurement_covariance_scales)),
              ("process_noise_scale", "log", sorted(spec.process_noise_scales))]
    if len(spec.camera_covariance_scales) > 1:
        params += [(f"camera:{c}", "log", sorted(spec.camera_covariance_scales)) for c in channels]
    params += [("gate_tail", "log", sorted(1.0 - g for g in spec.gate_probabilities)),
               ("initial_covariance_scale", "log", sorted(spec.initial_covariance_scales)),
               ("state_model", "cat", list(spec.state_models))]
    names = [p[0] for p in params]
    kinds = {p[0]: p[1] for p in params}
    grids = {p[0]: list(p[2]) for p in params}

    def start_value(name):
        grid = grids[name]
        if name == "correlation":
            return next((o for o in ("base", "independent") if o in grid), grid[0])
        current = {"measurement_covariance_scale": base.measurement_covariance_scale,
                   "process_noise_scale": base.process_noise_scale,
                   "gate_tail": None if base.gate_probability is None else 1.0 - base.gate_probability,
                   "initial_covariance_scale": base.initial_covariance_scale,
                   "state_model": base.state_model}.get(name)
        if name.startswith("camera:"):
            current = base.camera_covariance_scales.get(name[7:], 1.0)
        for v in grid:
            if current is not None and (v == current or (kinds[name] == "log" and np.isclose(v, current, rtol=1e-9))):
                return v
        return grid[(len(grid) - 1) // 2] if kinds[name] == "log" else grid[0]

    point = {n: start_value(n) for n in names}

    def make_config(pt) -> EkfConfig:
        opt = pt["correlation"]
        changes = {}
        if opt == "independent":
            changes = {"correlation_model": "independent", "correlation": 0.0, "pair_correlations": {}}
        elif opt == "joint":
            changes = {"correlation_model": "joint", "correlation": correlation["correlation"], "pair_correlations": {}}
        elif opt == "joint_pairs":
            changes = {"correlation_model": "joint", "correlation": correlation["correlation"],
                       "pair_correlations": dict(correlation["pair_correlations"])}
        elif opt == "covariance_intersection":
            changes = {"correlation_model": "covariance_intersection"}
        cams = dict(base.camera_covariance_scales)
        cams.update({n[7:]: float(pt[n]) for n in names if n.startswith("camera:")})
        return base.replace(state_model=pt["state_model"], process_noise_scale=float(pt["process_noise_scale"]),
                            initial_covariance_scale=float(pt["initial_covariance_scale"]),
                            measurement_covariance_scale=float(pt["measurement_covariance_scale"]),
                            gate_probability=float(1.0 - pt["gate_tail"]), camera_covariance_scales=cams,
                            **changes)

    cache: dict = {}
    table: list = []
    budget = {"left": int(spec.max_evaluations)}

    def score(pt) -> float:
        key = tuple(pt[n] for n in names)
        if key not in cache:
            if budget["left"] <= 0:
                return np.inf
            budget["left"] -= 1
            cfg = make_config(pt)
            row = {"correlation_option": pt["correlation"], "correlation_model": cfg.correlation_model,
                   "state_model": cfg.state_model, "process_noise_scale": cfg.process_noise_scale,
                   "initial_covariance_scale": cfg.initial_covariance_scale,
                   "measurement_covariance_scale": cfg.measurement_covariance_scale,
                   "gate_probability": cfg.gate_probability,
                   "camera_covariance_scales": {n[7:]: float(pt[n]) for n in names if n.startswith("camera:")}}
            row.update(evaluate_config(prepared, true_rel, true_tw, cfg.replace(fast_update=True),
                                       spec.rotation_weight))
            if not np.isfinite(row[spec.objective]):
                raise ConfigError("tune: a candidate produced a non-finite objective; check the streams")
            table.append(row)
            cache[key] = row
        return cache[key][spec.objective]

    widened = {n: 0 for n in names}
    stopped = {n: None for n in names}

    def limits(name):
        return _SEARCH_LIMITS["camera" if name.startswith("camera:") else name]

    def sweep(name, full: bool) -> bool:
        """Line search along one setting: a categorical one tries every option; a numeric one tries
        its whole list (``full``, the first round) or the neighbours of the current value, and walks
        while one is better, widening the list past an edge that wins. Returns whether the value
        changed."""
        grid = grids[name]
        changed = False
        while True:
            cur = grid.index(point[name])
            window = list(range(len(grid))) if kinds[name] != "log" or full else \
                [j for j in (cur - 1, cur, cur + 1) if 0 <= j < len(grid)]
            vals = {j: score({**point, name: grid[j]}) for j in window}
            best = min(vals.values())
            if not np.isfinite(best):
                stopped[name] = stopped[name] or "budget"
                return changed
            # values within the tolerance of the best tie: keep the current value if it is interior
            # (or categorical), else the tied value nearest the middle of the list
            tied = [j for j in window if vals[j] <= best + spec.tolerance * abs(best)]
            edge = (0, len(grid) - 1)
            if cur in tied and (kinds[name] != "log" or cur not in edge or len(tied) == 1):
                i = cur
            elif kinds[name] != "log":
                i = tied[0]
            else:
                i = min(tied, key=lambda j: (abs(j - 0.5 * (len(grid) - 1)), j))
            if i != cur:
                point[name] = grid[i]
                changed = True
                if kinds[name] == "log":
                    continue  # walk on from the new value
                return changed
            if kinds[name] == "log" and len(grid) > 1 and spec.widen and i in edge:
                j = 1 if i == 0 else len(grid) - 2
                new = grid[i] * (grid[i] / grid[j])  # the edge wins: one log step further
                lo, hi = limits(name)
                if widened[name] >= spec.max_widen:
                    stopped[name] = "max_widen"
                elif not lo <= new <= hi:
                    stopped[name] = "hard limit"
                elif budget["left"] <= 0:
                    stopped[name] = "budget"
                else:
                    widened[name] += 1
                    grid.insert(0, new) if i == 0 else grid.append(new)
                    continue
            return changed

    def rounds(first: bool = False):
        for r in range(spec.max_rounds):
            if not any([sweep(n, first and r == 0) for n in names if len(grids[n]) > 1]):
                break

    rounds(first=True)
    for _ in range(spec.refine):
        for n in names:
            grid = grids[n]
            if kinds[n] != "log" or len(grid) < 2 or (n.startswith("camera:") and not spec.refine_cameras):
                continue
            i = grid.index(point[n])
            extra = [np.sqrt(grid[i] * grid[j]) for j in (i - 1, i + 1) if 0 <= j < len(grid)]
            grids[n] = sorted(set(grid) | set(extra))
        rounds()

    chosen = make_config(point)
    best_row = cache[tuple(point[n] for n in names)]
    calibration = None
    if spec.calibrate_nees and np.isfinite(best_row["mean_nees"]) and best_row["mean_nees"] > 0:
        # the mean of a Kalman filter is unchanged when R, Q and P0 are all scaled by one factor k
        # (and the gate threshold by k, which keeps every gate decision): RPE cannot choose that
        # factor, consistency can. k = train/val mean NEES / 6 makes it 6 (NEES scales as 1/k).
        k = best_row["mean_nees"] / 6.0
        cams = {c: v for c, v in chosen.camera_covariance_scales.items()}
        gm = float(np.exp(np.mean(np.log(list(cams.values()))))) if cams else 1.0
        threshold = chi2.isf(1.0 - chosen.gate_probability, 6)
        tail = max(float(chi2.sf(threshold * 1.0 / k, 6)), 1e-15)
        chosen = chosen.replace(measurement_covariance_scale=chosen.measurement_covariance_scale * gm * k,
                                camera_covariance_scales={c: v / gm for c, v in cams.items()},
                                process_noise_scale=chosen.process_noise_scale * k,
                                initial_covariance_scale=chosen.initial_covariance_scale * k,
                                min_variance=chosen.min_variance * k,  # part of R: scaled with it
                                gate_probability=1.0 - tail)
        row = dict(best_row, measurement_covariance_scale=chosen.measurement_covariance_scale,
                   camera_covariance_scales=dict(chosen.camera_covariance_scales),
                   process_noise_scale=chosen.process_noise_scale,
                   initial_covariance_scale=chosen.initial_covariance_scale,
                   gate_probability=chosen.gate_probability, calibrated=True)
        row.update(evaluate_config(prepared, true_rel, true_tw, chosen.replace(fast_update=True), spec.rotation_weight))
        table.append(row)
        calibration = {"nees_before": best_row["mean_nees"], "factor": k, "camera_geometric_mean": gm,
                       "nees_after": row["mean_nees"], "gate_probability_before": 1.0 - float(point["gate_tail"]),
                       "gate_probability_after": chosen.gate_probability}
        best_row = row
    chosen = chosen.replace(fast_update=base.fast_update)
    search = {}
    for n in names:
        grid = grids[n]
        value = point[n]
        on_edge = kinds[n] == "log" and len(grid) > 1 and value in (grid[0], grid[-1])
        shown = (lambda v: float(1.0 - v)) if n == "gate_tail" else (lambda v: v)
        search["gate_probability" if n == "gate_tail" else n] = {
            "values": [shown(v) for v in grid], "chosen": shown(value), "widened": widened[n],
            "on_edge": bool(on_edge), "stopped_by": stopped[n] if on_edge else None}
    best_row = dict(best_row, calibration=calibration, evaluations=len(table), seconds=round(time.perf_counter() - tick, 2),
                    objective=spec.objective, rotation_weight=spec.rotation_weight)
    result = TuneResult(chosen, table, spec, [{"name": s.name, "split": s.split, "steps": s.n_steps} for s in streams],
                        search=search, correlation=correlation, best=best_row)
    if progress:
        print(f"ekf tune: {len(table)} configs x {len(streams)} streams in {best_row['seconds']:.0f} s; best "
              f"{point['correlation']} meas_scale={chosen.measurement_covariance_scale:.3g} "
              f"process_noise_scale={chosen.process_noise_scale:.3g} gate={chosen.gate_probability:.6g} "
              f"{spec.objective}={best_row[spec.objective]:.4f} (trans {best_row['rpe_translation_rmse']:.4f} m, "
              f"rot {best_row['rpe_rotation_rmse_deg']:.4f} deg, NEES {best_row['mean_nees']:.2f})")
    return result


# ====================================================================== method entry point
def run_sequence(sequence, config: EkfConfig | None = None, camera: str | None = None, checkpoint=None,
                 measurements: CameraMeasurements | None = None, output_dir=None):
    """Run the EKF baseline on one sequence.

    The EKF consumes MC-Fusion's per-camera MDN outputs; until MC-Fusion inference is wired here,
    they must be passed as ``measurements``. ``camera`` restricts the fusion to one channel
    (a single-camera EKF). The trajectory starts at the identity, like DeepVO's and MC-Fusion's:
    a method never reads ground truth (RPE does not depend on the start; APE aligns first).
    With ``output_dir`` (the runner passes the sequence folder) the posterior twists, their
    covariances and every measurement's status go to ``<output_dir>/ekf_outputs.npz``
    (:func:`save_outputs`), from which :func:`consistency_frame` computes the NEES afterwards.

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
    info = {"counts": result.counts(), "config": config.to_dict(), "channels": list(measurements.channels)}
    if output_dir is not None:
        from pathlib import Path

        info["outputs"] = str(save_outputs(result, Path(output_dir) / "ekf_outputs.npz"))
    return MethodResult(result.trajectory(name=name), "complete",
                        frames_total=measurements.n_steps + 1, frames_tracked=measurements.n_steps + 1,
                        reference_camera=getattr(sequence, "default_camera", None) if measurements.camera_timestamps is None
                        else _mcfusion_reference_camera(checkpoint),
                        info=info)


# ====================================================================== stored outputs and consistency
def save_outputs(result: FusedResult, path):
    """Write what the consistency check needs, atomically, as ``.npz``: ``timestamps (T + 1,)``
    (those of the estimate), ``twists (T, 6)``, ``twist_covariances (T, 6, 6)``, ``status (P, C)``,
    ``mahalanobis_sq (P, C)``, ``channels``, ``correlation_model``. No ground truth is involved."""
    import io

    from vobench.formats import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, timestamps=result.timestamps, twists=result.twists, twist_covariances=result.twist_covariances,
             status=result.status, mahalanobis_sq=result.mahalanobis_sq, channels=np.array(result.channels),
             correlation_model=np.array(result.config.correlation_model))
    return atomic_write_bytes(path, buf.getvalue())


def _sequence_consistency(outputs_path, groundtruth_path) -> dict:
    """NEES per output step of one sequence: its stored posterior vs the ground truth's twists."""
    from vobench.formats import read_tum

    with np.load(outputs_path, allow_pickle=False) as z:
        stamps, twists, covs, status = z["timestamps"], z["twists"], z["twist_covariances"], z["status"]
    gt = read_tum(groundtruth_path)
    # groundtruth.tum holds the ground truth at the estimate's frames that had one: match by time
    idx = np.searchsorted(gt.timestamps, stamps)
    idx = np.clip(idx, 0, max(len(gt.timestamps) - 1, 0))
    found = np.abs(gt.timestamps[idx] - stamps) <= 1e-4 if len(gt.timestamps) else np.zeros(len(stamps), bool)
    usable = found[:-1] & found[1:]
    dt = np.diff(stamps)[usable]
    rel = geometry.compose(geometry.inverse(gt.poses[idx[:-1][usable]]), gt.poses[idx[1:][usable]])
    true_tw = relative_poses_to_twists(rel, dt)
    values = nees(twists[usable] - true_tw, covs[usable])
    tested = (status == FusedResult.ACCEPTED) | (status == FusedResult.REJECTED)
    return {"nees": values, "steps": int(usable.sum()), "steps_total": int(len(stamps) - 1),
            "tested": int(tested.sum()), "rejected": int((status == FusedResult.REJECTED).sum()),
            "missing": int((status == FusedResult.MISSING).sum()), "outside": int((status == FusedResult.OUTSIDE).sum())}


def consistency_frame(results_dir, method: str = "ekf"):
    """Per-sequence consistency of the EKF runs stored under ``results_dir/<method>/``.

    Reads each complete sequence's ``ekf_outputs.npz`` (written while the filter ran, without
    ground truth) and ``groundtruth.tum`` (written by the runner when scoring), and computes the
    NEES of the posterior twist at every output step against the ground truth's twist
    ``se3_log(inv(T_(t-1)) T_t) / dt_t``.

    Returns:
        pandas DataFrame, one row per sequence: sequence, condition, steps, nees_sum, mean_nees,
        median_nees, nees_steps (the per-step values), nees_in_step_bounds (steps inside the per-step 95 % chi-square(6) interval), tested,
        rejected, rejected_fraction, missing, outside. Empty when none has outputs.
    """
    from pathlib import Path

    import pandas as pd

    lo1, hi1 = nees_bounds(6, 1)
    rows = []
    for status_path in sorted(Path(results_dir).glob(f"{method}/*/status.json")):
        seq_dir = status_path.parent
        outputs, gt = seq_dir / "ekf_outputs.npz", seq_dir / "groundtruth.tum"
        try:
            status = json.loads(status_path.read_text())
        except json.JSONDecodeError:
            continue
        if status.get("status") != "complete" or not outputs.is_file() or not gt.is_file():
            continue
        c = _sequence_consistency(outputs, gt)
        v = c["nees"]
        rows.append({"sequence": status.get("sequence", seq_dir.name), "condition": status.get("condition"),
                     "steps": c["steps"], "nees_sum": float(v.sum()),
                     "mean_nees": float(v.mean()) if len(v) else float("nan"),
                     "median_nees": float(np.median(v)) if len(v) else float("nan"),
                     "nees_steps": v,
                     "nees_in_step_bounds": int(np.sum((v >= lo1) & (v <= hi1))),
                     "tested": c["tested"], "rejected": c["rejected"],
                     "rejected_fraction": c["rejected"] / c["tested"] if c["tested"] else 0.0,
                     "missing": c["missing"], "outside": c["outside"]})
    return pd.DataFrame(rows)


def summarise_consistency(frame, by=("condition",), probability: float = 0.95, dof: int = 6):
    """Per group (``by`` columns) and over all sequences (``all``): the step-pooled mean NEES,
    its two-sided ``probability`` chi-square bounds for that many steps (:func:`nees_bounds`,
    which assumes independent steps: consecutive posteriors are correlated, so the bounds are
    narrower than the real spread), whether the mean lies inside them and within 3x of ``dof``
    (``dof / 3 <= mean <= 3 dof``), the step-pooled median NEES (a few diverged steps dominate
    the mean; chi-square(6) has median 5.35), the fraction of steps inside the per-step interval,
    and the fraction of tested measurements the gate rejected."""
    import pandas as pd

    if frame.empty:
        return frame
    groups = [(key if isinstance(key, tuple) else (key,), part)
              for key, part in frame.groupby(list(by), sort=False)]
    groups.append((("all",) * len(by), frame))
    lo1, hi1 = nees_bounds(dof, 1, probability)
    rows = []
    for key, part in groups:
        steps = int(part["steps"].sum())
        mean = float(part["nees_sum"].sum() / steps) if steps else float("nan")
        lo, hi = nees_bounds(dof, steps, probability) if steps else (float("nan"), float("nan"))
        tested = int(part["tested"].sum())
        pooled = np.concatenate(list(part["nees_steps"])) if steps else np.zeros(0)
        rows.append({**dict(zip(by, key)), "sequences": len(part), "steps": steps, "mean_nees": mean,
                     "median_nees": float(np.median(pooled)) if len(pooled) else float("nan"),
                     "dof": dof, "bound_low": lo, "bound_high": hi, "inside_bounds": bool(lo <= mean <= hi),
                     "within_3x": bool(dof / 3 <= mean <= 3 * dof),
                     "steps_in_step_bounds": float(part["nees_in_step_bounds"].sum() / steps) if steps else float("nan"),
                     "step_bounds": f"[{lo1:.2f}, {hi1:.2f}]",
                     "rejected_fraction": float(part["rejected"].sum() / tested) if tested else 0.0,
                     "tested": tested})
    return pd.DataFrame(rows)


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
                    sigma_spread=0.5, dts=(0.05, 0.1), channels=None, split=None, name="synthetic",
                    camera_correlation=0.0, covariance_report_scale=1.0):
    """A synthetic measurement stream with known truth and known noise (for tests and benchmarks).

    Truth follows the constant-velocity model exactly: ``x_0 ~ N(initial_twist, diag(initial_covariance))``
    (a car at ~8 m/s by default when no covariance is given), ``x_t = x_(t-1) + N(0, dt diag(q))``,
    ``y_t = T(se3_exp(dt x_t))``, ``dt`` drawn from ``dts`` (nuScenes 50/100 ms sweeps). Each camera's
    measurement is ``y_t + e`` with ``e ~ N(0, C_tc)``, ``C_tc`` a random correlated covariance
    with per-axis std ``translation_sigma`` m / ``rotation_sigma`` rad times a per-frame log-normal
    factor (``sigma_spread``) and camera-specific correlation; the reported covariance is ``C_tc``
    times ``covariance_report_scale`` (1: calibrated).

    ``camera_correlation = rho > 0`` correlates the cameras' errors exactly as the ``joint`` model
    assumes: ``e_tc = C_tc^1/2 (sqrt(rho) g_t + sqrt(1 - rho) n_tc)`` with one shared ``g_t`` per
    frame, so ``Cov(e_ti, e_tj) = rho C_ti^1/2 C_tj^1/2`` (symmetric square roots).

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
    if camera_correlation:
        rho = float(camera_correlation)
        w, v = np.linalg.eigh(cov)
        root = (v * np.sqrt(np.maximum(w, 0.0))[..., None, :]) @ np.swapaxes(v, -1, -2)
        white = np.sqrt(rho) * rng.normal(size=(n_steps, 1, 6)) + np.sqrt(1.0 - rho) * rng.normal(
            size=(n_steps, n_cameras, 6))
        noise = np.einsum("tcij,tcj->tci", root, white)
    else:
        noise = np.einsum("tcij,tcj->tci", chol, rng.normal(size=(n_steps, n_cameras, 6)))
    means = y_true[:, None, :] + noise
    cov = cov * float(covariance_report_scale)
    stamps = np.concatenate([[0.0], np.cumsum(dt)])
    channels = channels or tuple(f"CAM_{i}" for i in range(n_cameras))
    poses = geometry.chain_relative_poses(rel)
    return CameraMeasurements(stamps, means, cov, channels, name=name, split=split), poses, twists
