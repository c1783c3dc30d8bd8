"""Synthetic measurement streams with known truth and noise, for tests and benchmarks."""

from __future__ import annotations

import numpy as np

from baselines.ekf.config import ROBOT_LOCALIZATION_PROCESS_NOISE
from vobench import geometry
from vobench.measurements import CameraMeasurements

__all__ = ["simulate_stream"]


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
