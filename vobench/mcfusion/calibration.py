"""Uncertainty quality of each camera's MDN: NLL of the ground truth and interval coverage.

For every camera, over its own frame pairs (its own clock, scored against the vehicle motion
between its own frame timestamps), where it has an output:

* ``nll_mixture``: mean ``-log p(y)`` under the full mixture (the training objective), physical units.
* ``nll_gaussian``: mean ``-log N(y | mean, Sigma)`` of the moment-matched Gaussian (what an EKF
  consumes).
* ``coverage_1sigma`` / ``coverage_2sigma``: per dimension, the fraction of steps with
  ``|y_d - mean_d| <= k sqrt(Sigma_dd)`` (a calibrated Gaussian gives 0.6827 / 0.9545).
* ``mahalanobis_1sigma`` / ``mahalanobis_2sigma``: the 6-D version: the fraction with
  ``(y - mean)^T Sigma^-1 (y - mean) <= chi2_6.ppf(p)`` at the same two probabilities.

Units: pose vectors ``(x, y, z, roll, pitch, yaw)`` in m and rad (NLL values depend on the units).
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp
from scipy.stats import chi2, norm

from vobench.errors import MetricError

__all__ = ["P_1SIGMA", "P_2SIGMA", "gaussian_log_density", "mixture_log_density", "camera_calibration",
           "calibration_report", "calibration_frame", "summarise_calibration"]

#: probability mass within 1 and 2 standard deviations of a 1-D Gaussian
P_1SIGMA = float(norm.cdf(1) - norm.cdf(-1))
P_2SIGMA = float(norm.cdf(2) - norm.cdf(-2))


def gaussian_log_density(mean, cov, y) -> np.ndarray:
    """``log N(y | mean, cov)`` for ``(N, D)``, ``(N, D, D)``, ``(N, D)`` (vectorised Cholesky)."""
    mean, cov, y = (np.asarray(a, dtype=np.float64) for a in (mean, cov, y))
    chol = np.linalg.cholesky(cov)
    diff = (y - mean)[..., None]
    z = np.linalg.solve(chol, diff)[..., 0]
    logdet = 2.0 * np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(-1)
    d = mean.shape[-1]
    return -0.5 * (np.sum(z * z, -1) + logdet + d * np.log(2 * np.pi))


def mixture_log_density(log_alpha, mu, sigma, y) -> np.ndarray:
    """``log sum_m alpha_m prod_d N(y_d | mu_md, sigma_md)`` for ``(N, M)``, ``(N, M, D)`` x2, ``(N, D)``."""
    log_alpha, mu, sigma, y = (np.asarray(a, dtype=np.float64) for a in (log_alpha, mu, sigma, y))
    z = (y[:, None, :] - mu) / sigma
    log_comp = -0.5 * np.sum(z * z, -1) - np.log(sigma).sum(-1) - 0.5 * mu.shape[-1] * np.log(2 * np.pi)
    return logsumexp(log_alpha + log_comp, axis=-1)


def camera_calibration(mean, cov, target, mixture=None) -> dict:
    """Calibration numbers of one camera; rows with a NaN mean/covariance/target are skipped.

    Args:
        mean: ``(N, 6)`` moment-matched means; cov: ``(N, 6, 6)``; target: ``(N, 6)`` ground truth.
        mixture: optional ``(log_alpha (N, M), mu (N, M, 6), sigma (N, M, 6))`` in physical units.

    Returns:
        dict with ``n``, ``nll_gaussian``, ``nll_mixture`` (None without ``mixture``),
        ``coverage_1sigma`` / ``coverage_2sigma`` (6 floats), ``mahalanobis_1sigma`` /
        ``mahalanobis_2sigma`` and ``expected`` (the calibrated values).
    """
    mean, cov, target = (np.asarray(a, dtype=np.float64) for a in (mean, cov, target))
    ok = np.isfinite(mean).all(-1) & np.isfinite(cov).all((-1, -2)) & np.isfinite(target).all(-1)
    n = int(ok.sum())
    expected = {"coverage_1sigma": P_1SIGMA, "coverage_2sigma": P_2SIGMA}
    if n == 0:
        return {"n": 0, "nll_gaussian": None, "nll_mixture": None, "coverage_1sigma": None,
                "coverage_2sigma": None, "mahalanobis_1sigma": None, "mahalanobis_2sigma": None,
                "expected": expected}
    m, c, y = mean[ok], cov[ok], target[ok]
    d = m.shape[-1]
    try:
        nll_gauss = float(-gaussian_log_density(m, c, y).mean())
    except np.linalg.LinAlgError as exc:
        raise MetricError(f"calibration: a covariance is not positive definite ({exc})") from None
    std = np.sqrt(np.diagonal(c, axis1=-2, axis2=-1))
    abs_z = np.abs(y - m) / std
    maha = np.einsum("ni,ni->n", y - m, np.linalg.solve(c, (y - m)[..., None])[..., 0])
    nll_mix = None
    if mixture is not None:
        la, mu, sg = (np.asarray(a, dtype=np.float64)[ok] for a in mixture)
        nll_mix = float(-mixture_log_density(la, mu, sg, y).mean())
    return {
        "n": n,
        "nll_gaussian": nll_gauss,
        "nll_mixture": nll_mix,
        "coverage_1sigma": (abs_z <= 1.0).mean(0).tolist(),
        "coverage_2sigma": (abs_z <= 2.0).mean(0).tolist(),
        "mahalanobis_1sigma": float((maha <= chi2.ppf(P_1SIGMA, d)).mean()),
        "mahalanobis_2sigma": float((maha <= chi2.ppf(P_2SIGMA, d)).mean()),
        "expected": expected,
    }


def calibration_report(mean, cov, target, cameras, mixture=None) -> dict:
    """Per-camera :func:`camera_calibration`, each camera on its own clock.

    ``(C, P, 6)`` means, ``(C, P, 6, 6)`` covariances and ``(C, P, 6)`` targets (each camera's own
    pairs against its own true motion; NaN rows = missing), camera names ``cameras`` (C), optional
    physical mixture ``(log_alpha (C, P, M), mu (C, P, M, 6), sigma (C, P, M, 6))``.
    """
    mean, cov, target = (np.asarray(a, dtype=np.float64) for a in (mean, cov, target))
    if mean.ndim != 3 or mean.shape[0] != len(cameras) or target.shape != mean.shape:
        raise MetricError(f"calibration_report: shapes mean {mean.shape}, target {target.shape} do not match "
                          f"{len(cameras)} cameras (C, P, 6)")
    return {name: camera_calibration(mean[c], cov[c], target[c],
                                     None if mixture is None else tuple(np.asarray(a)[c] for a in mixture))
            for c, name in enumerate(cameras)}


def calibration_frame(results_dir, method: str = "mcfusion"):
    """Per-sequence, per-camera calibration figures stored by ``vobench run --method mcfusion``.

    Returns a pandas DataFrame with columns sequence, condition, camera, n, nll_gaussian,
    nll_mixture, coverage_1sigma / coverage_2sigma (mean over the 6 dimensions),
    mahalanobis_1sigma / mahalanobis_2sigma (6-D). Empty when no sequence has them; a camera with
    no own pairs in a sequence (``n`` 0, e.g. missing under a fault) has no row for it.
    """
    from pathlib import Path

    import pandas as pd

    from vobench.records import read_status_file

    rows = []
    for status_path in sorted(Path(results_dir).glob(f"{method}/*/status.json")):
        status = read_status_file(status_path)
        for camera, cal in ((status.get("info") or {}).get("calibration") or {}).items():
            if not cal.get("n"):  # no own pairs (the camera missing under a fault): nothing to calibrate
                continue
            rows.append({"sequence": status.get("sequence"), "condition": status.get("condition"), "camera": camera,
                         "n": cal["n"], "nll_gaussian": cal["nll_gaussian"], "nll_mixture": cal["nll_mixture"],
                         "coverage_1sigma": float(np.mean(cal["coverage_1sigma"])),
                         "coverage_2sigma": float(np.mean(cal["coverage_2sigma"])),
                         "mahalanobis_1sigma": cal["mahalanobis_1sigma"],
                         "mahalanobis_2sigma": cal["mahalanobis_2sigma"]})
    return pd.DataFrame(rows)


def summarise_calibration(frame, by=("camera",)):
    """Step-weighted means of :func:`calibration_frame` per group (``by`` columns), plus the
    nominal coverages for comparison (0.683 / 0.954 for a calibrated Gaussian)."""
    if frame.empty:
        return frame
    cols = ["nll_gaussian", "nll_mixture", "coverage_1sigma", "coverage_2sigma", "mahalanobis_1sigma",
            "mahalanobis_2sigma"]
    weighted = frame[cols].multiply(frame["n"], axis=0)
    weighted[list(by)] = frame[list(by)]
    weighted["n"] = frame["n"]
    grouped = weighted.groupby(list(by), sort=False).sum(numeric_only=True)
    out = grouped[cols].divide(grouped["n"], axis=0)
    out.insert(0, "n", grouped["n"].astype(int))
    out["nominal_1sigma"], out["nominal_2sigma"] = P_1SIGMA, P_2SIGMA
    return out.reset_index()
