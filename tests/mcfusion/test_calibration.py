"""Calibration metrics against scipy and against samples drawn from known Gaussians."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from vobench.errors import MetricError
from vobench.mcfusion.calibration import (
    P_1SIGMA,
    P_2SIGMA,
    calibration_report,
    camera_calibration,
    gaussian_log_density,
    mixture_log_density,
)


def random_spd(rng, n, d=6):
    a = rng.normal(size=(n, d, d))
    return a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(d)


def test_gaussian_log_density_matches_scipy():
    rng = np.random.default_rng(0)
    mean, cov, y = rng.normal(size=(5, 6)), random_spd(rng, 5), rng.normal(size=(5, 6))
    ref = [multivariate_normal(mean[i], cov[i]).logpdf(y[i]) for i in range(5)]
    np.testing.assert_allclose(gaussian_log_density(mean, cov, y), ref, rtol=1e-10)


def test_single_component_mixture_equals_diagonal_gaussian():
    rng = np.random.default_rng(1)
    mu, sigma, y = rng.normal(size=(4, 1, 6)), rng.uniform(0.1, 2, size=(4, 1, 6)), rng.normal(size=(4, 6))
    np.testing.assert_allclose(mixture_log_density(np.zeros((4, 1)), mu, sigma, y),
                               gaussian_log_density(mu[:, 0], np.stack([np.diag(s**2) for s in sigma[:, 0]]), y))


def test_calibrated_gaussian_gives_nominal_coverage():
    rng = np.random.default_rng(2)
    n = 20000
    cov = random_spd(rng, 1)[0]
    mean = rng.normal(size=(n, 6))
    target = mean + rng.multivariate_normal(np.zeros(6), cov, size=n)
    rep = camera_calibration(mean, np.broadcast_to(cov, (n, 6, 6)), target)
    assert rep["n"] == n
    np.testing.assert_allclose(rep["coverage_1sigma"], P_1SIGMA, atol=0.015)
    np.testing.assert_allclose(rep["coverage_2sigma"], P_2SIGMA, atol=0.008)
    assert rep["mahalanobis_1sigma"] == pytest.approx(P_1SIGMA, abs=0.015)
    assert rep["mahalanobis_2sigma"] == pytest.approx(P_2SIGMA, abs=0.008)
    # overconfident by 2x in std: coverage drops well below nominal
    over = camera_calibration(mean, np.broadcast_to(cov / 4, (n, 6, 6)), target)
    assert over["mahalanobis_1sigma"] < 0.2 and max(over["coverage_1sigma"]) < 0.45


def test_report_skips_missing_cameras():
    rng = np.random.default_rng(3)
    t = 50
    mean = rng.normal(size=(2, t, 6))  # (C, P, 6): each camera on its own clock
    cov = np.broadcast_to(np.eye(6), (2, t, 6, 6)).copy()
    mean[1, :10] = np.nan
    cov[1, :10] = np.nan
    target = rng.normal(size=(2, t, 6))
    target[0, -5:] = np.nan  # camera A's last pairs have no ground truth
    rep = calibration_report(mean, cov, target, ["A", "B"])
    assert rep["A"]["n"] == t - 5 and rep["B"]["n"] == t - 10
    mean[1] = np.nan
    assert calibration_report(mean, cov, np.zeros((2, t, 6)), ["A", "B"])["B"]["n"] == 0
    with pytest.raises(MetricError, match="cameras"):
        calibration_report(mean, cov, np.zeros((t, 6)), ["A", "B"])


def test_calibration_frame_leaves_out_a_camera_without_pairs(tmp_path):
    """A camera missing under a fault has an n = 0 report with no figures: no row, and the
    others are read as stored (``vobench plot`` on a fault folder)."""
    import json

    from vobench.mcfusion.calibration import calibration_frame

    rng = np.random.default_rng(4)
    mean, target = rng.normal(size=(2, 40, 6)), rng.normal(size=(2, 40, 6))
    mean[1] = np.nan
    rep = calibration_report(mean, np.broadcast_to(np.eye(6), (2, 40, 6, 6)).copy(), target, ["A", "B"])
    seq = tmp_path / "mcfusion" / "scene-0001"
    seq.mkdir(parents=True)
    (seq / "status.json").write_text(json.dumps({"status": "complete", "sequence": "scene-0001", "condition": "day",
                                                 "info": {"calibration": rep}}))
    frame = calibration_frame(tmp_path)
    assert list(frame["camera"]) == ["A"] and frame["n"].iloc[0] == 40
    assert frame["coverage_1sigma"].iloc[0] == pytest.approx(np.mean(rep["A"]["coverage_1sigma"]))
