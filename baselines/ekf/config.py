"""The EKF baseline's settings (:class:`EkfConfig`) and their JSON file (:func:`load_config`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from vobench.errors import ConfigError

__all__ = ["STATE_MODELS", "CORRELATION_MODELS", "ROBOT_LOCALIZATION_PROCESS_NOISE",
           "ROBOT_LOCALIZATION_ACCEL_PROCESS_NOISE", "EkfConfig", "load_config"]


STATE_MODELS = ("constant_velocity", "constant_acceleration")

CORRELATION_MODELS = ("independent", "joint", "covariance_intersection")

#: robot_localization's default process noise (per second) for vx vy vz, vroll vpitch vyaw.
ROBOT_LOCALIZATION_PROCESS_NOISE = (0.025, 0.025, 0.04, 0.01, 0.01, 0.02)

#: ... and for ax ay az.
ROBOT_LOCALIZATION_ACCEL_PROCESS_NOISE = (0.01, 0.01, 0.015)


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
            it is faster (``benchmarks/ekf.py``; figures in ``benchmarks/history.md``). filterpy's
            update already meets the 2,000 frames/s target, so it stays the default.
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
                raise ConfigError(f"EkfConfig.camera_covariance_scales: expected positive numbers, "
                                  f"got {key!r}: {value!r}")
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
    def from_dict(cls, values: dict) -> EkfConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        from vobench.configs import config_from_dict

        return config_from_dict(cls, values, "EkfConfig")

    def replace(self, **changes) -> EkfConfig:
        return dataclasses.replace(self, **changes)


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
