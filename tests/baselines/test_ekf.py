"""Tests of the EKF fusion baseline (baselines/ekf.py) on synthetic streams with known truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import chi2

from baselines import ekf
from baselines.ekf.filter import _sym_inv_sqrt
from baselines.ekf.measurements import _prepare
from vobench import geometry
from vobench.errors import ConfigError, DataError, MetricError
from vobench.learning.metrics import consecutive_rpe
from vobench.trajectory import Trajectory

P0 = np.array([1.0, 0.25, 0.25, 0.01, 0.01, 0.04])
MEAN0 = np.array([8.0, 0.0, 0.0, 0.0, 0.0, 0.02])


def _stream(seed, n_steps=200, **kw):
    return ekf.simulate_stream(np.random.default_rng(seed), n_steps, **kw)


def _random_pose6(rng, n, rot_scale):
    """Relative poses (t, rpy) with translations ~1 m and rotations of about ``rot_scale`` rad
    (clipped to +-1.4 rad so that (roll, pitch, yaw) stay the principal Euler angles)."""
    rpy = np.clip(rng.normal(scale=rot_scale, size=(n, 3)), -1.4, 1.4)
    return np.concatenate([rng.normal(scale=1.0, size=(n, 3)), rpy], axis=1)


# ---------------------------------------------------------------- conversions
class TestConversions:
    @pytest.mark.parametrize("rot_scale", [1e-7, 1e-5, 1e-3, 2e-2, 0.3, 1.0])
    def test_pose_twist_round_trip(self, rot_scale):
        rng = np.random.default_rng(1)
        y = _random_pose6(rng, 200, rot_scale)
        dt = rng.choice([0.05, 0.1], size=200)
        tw = ekf.relative_pose_to_twist(y, dt)
        np.testing.assert_allclose(ekf.twist_to_relative_pose(tw, dt), y, rtol=0, atol=1e-9)
        # the twist really is the constant velocity that produces the pose in dt
        np.testing.assert_allclose(geometry.se3_exp(tw * dt[:, None]),
                                   geometry.poses_from_translation_euler_rpy(y[:, :3], y[:, 3:]), atol=1e-12)

    @pytest.mark.parametrize("rot_scale", [1e-7, 1e-4, 3e-2, 0.5])
    def test_jacobian_matches_finite_differences(self, rot_scale):
        rng = np.random.default_rng(2)
        y = _random_pose6(rng, 20, rot_scale)
        dt = rng.choice([0.05, 0.1], size=20)
        jac = ekf.relative_pose_to_twist_jacobian(y, dt)
        h = 1e-6
        fd = np.empty_like(jac)
        for i in range(6):
            e = np.zeros(6)
            e[i] = h
            fd[..., i] = (ekf.relative_pose_to_twist(y + e, dt) - ekf.relative_pose_to_twist(y - e, dt)) / (2 * h)
        np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-7 * np.abs(jac).max())

    def test_covariance_mapping_matches_sampling(self):
        rng = np.random.default_rng(3)
        y = np.array([1.2, -0.1, 0.05, 0.01, -0.02, 0.08])
        # translation std ~2 cm, rotation std ~1 mrad (per-frame MDN scales); rows scale the axes
        a = np.array([0.02] * 3 + [1e-3] * 3)[:, None] * rng.normal(size=(6, 6)) / np.sqrt(6)
        cov_y = a @ a.T
        dt = 0.1
        samples = rng.multivariate_normal(y, cov_y, size=200_000)
        empirical = np.cov(ekf.relative_pose_to_twist(samples, np.full(len(samples), dt)), rowvar=False)
        predicted = ekf.relative_pose_cov_to_twist_cov(y, cov_y, dt)
        # sampling error of a covariance entry with 2e5 samples: ~ sqrt(2 / n) ~ 0.3 % of the scale
        scale = np.sqrt(np.outer(np.diag(predicted), np.diag(predicted)))
        assert np.max(np.abs(empirical - predicted) / scale) < 0.02

    def test_covariance_round_trip(self):
        rng = np.random.default_rng(4)
        y = _random_pose6(rng, 50, 0.05)
        dt = rng.choice([0.05, 0.1], size=50)
        a = rng.normal(size=(50, 6, 6)) * 0.1
        cov = a @ np.swapaxes(a, 1, 2) + 1e-3 * np.eye(6)
        tw_cov = ekf.relative_pose_cov_to_twist_cov(y, cov, dt)
        back = ekf.twist_cov_to_relative_pose_cov(ekf.relative_pose_to_twist(y, dt), tw_cov, dt)
        np.testing.assert_allclose(back, cov, rtol=1e-9, atol=1e-12)

    def test_euler_rate_matrix_against_rotation_derivative(self):
        # independent check of E: R^T dR/dt = [w_body]x for R = Rz Ry Rx, by differencing rotations
        rpy = np.array([0.3, -0.4, 1.1])
        rate = np.array([0.2, -0.5, 0.7])
        h = 1e-6
        r0 = geometry.euler_rpy_to_matrix(rpy)
        r1 = geometry.euler_rpy_to_matrix(rpy + h * rate)
        w_body = geometry.so3_log(r0.T @ r1) / h
        np.testing.assert_allclose(geometry.euler_rate_matrix(rpy) @ rate, w_body, atol=1e-6)


# ---------------------------------------------------------------- helpers
def test_nees_and_bounds():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(10, 6, 6))
    cov = a @ np.swapaxes(a, 1, 2) + np.eye(6)
    e = rng.normal(size=(10, 6))
    expected = [ei @ np.linalg.inv(ci) @ ei for ei, ci in zip(e, cov)]
    np.testing.assert_allclose(ekf.nees(e, cov), expected, rtol=1e-10)
    lo, hi = ekf.nees_bounds(6, 1)
    assert lo == pytest.approx(1.2373, abs=1e-4) and hi == pytest.approx(14.449, abs=1e-3)
    lo, hi = ekf.nees_bounds(6, 50)
    assert lo == pytest.approx(chi2.ppf(0.025, 300) / 50) and hi == pytest.approx(chi2.ppf(0.975, 300) / 50)


def test_config_validation_and_json_round_trip():
    with pytest.raises(ConfigError, match="state_model"):
        ekf.EkfConfig(state_model="constant_jerk")
    with pytest.raises(ConfigError, match="process_noise"):
        ekf.EkfConfig(process_noise=(1.0, 2.0))
    with pytest.raises(ConfigError, match="gate_probability"):
        ekf.EkfConfig(gate_probability=1.5)
    cfg = ekf.EkfConfig(process_noise_scale=30.0, state_model="constant_acceleration", gate_probability=None)
    assert ekf.EkfConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert ekf.EkfConfig().gate_threshold == pytest.approx(16.8119, abs=1e-4)
    with pytest.raises(ConfigError, match="unknown field"):
        ekf.EkfConfig.from_dict({"nonsense": 1})


def test_measurement_validation():
    m, _, _ = _stream(6, 10)
    with pytest.raises(DataError, match="timestamps"):
        ekf.CameraMeasurements(m.timestamps[:-1], m.means, m.covariances, m.channels)
    stamps = m.timestamps.copy()
    stamps[4] = stamps[3]
    with pytest.raises(DataError, match="strictly increasing; index 3"):
        ekf.CameraMeasurements(stamps, m.means, m.covariances, m.channels)
    with pytest.raises(DataError, match=r"shape \(T, C, 6\)"):
        ekf.CameraMeasurements(m.timestamps, m.means[..., :5], m.covariances, m.channels)
    cov = m.covariances.copy()
    cov[7, 2] = -np.eye(6)
    with pytest.raises(DataError, match="frame step 7 camera 'CAM_2' is not positive semi-definite"):
        ekf.CameraMeasurements(m.timestamps, m.means, cov, m.channels)


# ---------------------------------------------------------------- the filter
def test_noise_free_measurements_reproduce_truth_with_uneven_dt():
    # 50/100 ms steps: a filter that ignored the real dt would be off by 2x on half the frames
    m, poses, tw = _stream(7, 100, translation_sigma=1e-8, rotation_sigma=1e-10, sigma_spread=0.0)
    assert set(np.round(m.dt, 3)) == {0.05, 0.1}
    res = ekf.fuse(m, ekf.EkfConfig(process_noise_scale=1e6, min_variance=0.0))
    np.testing.assert_allclose(res.relative_poses, geometry.consecutive_relative_poses(poses), atol=1e-6)
    traj = res.trajectory()
    np.testing.assert_allclose(traj.poses[:, :3, 3], poses[:, :3, 3], atol=1e-4)
    assert np.mean(res.status == res.REJECTED) < 0.03  # the 99 % gate drops ~1 % of good data


def test_consistency_nees_within_chi2_bounds():
    """Average NEES over N Monte-Carlo runs lies within the 95 % chi-square bounds (6 dof); a filter
    that is told wrong measurement noise fails the same check (the test can fail)."""
    n_runs, n_steps = 40, 100
    lo, hi = ekf.nees_bounds(6, n_runs)

    def average_nees(**changes):
        out = np.empty((n_runs, n_steps))
        for i in range(n_runs):
            m, _, tw = _stream(100 + i, n_steps, initial_twist=MEAN0, initial_covariance=P0)
            cfg = ekf.EkfConfig(initial_twist=tuple(MEAN0), initial_covariance=tuple(P0), **changes)
            out[i] = ekf.fuse(m, cfg).nees(tw)
        return out.mean(axis=0)

    good = average_nees()
    assert lo < good.mean() < hi
    assert np.mean((good > lo) & (good < hi)) >= 0.85  # 95 % expected; steps are correlated
    overconfident = average_nees(measurement_covariance_scale=0.25)
    assert overconfident.mean() > hi and np.mean(overconfident > hi) > 0.9


@pytest.mark.parametrize("model", ekf.STATE_MODELS)
def test_gross_outlier_rejected_and_counted(model):
    m, poses, tw = _stream(8, 150)
    means = m.means.copy()
    means[60, 2, :3] += (5.0, -3.0, 1.0)  # a 6 m jump on one camera at one frame
    bad = ekf.CameraMeasurements(m.timestamps, means, m.covariances, m.channels)
    cfg = ekf.EkfConfig(state_model=model)
    res = ekf.fuse(bad, cfg)
    assert res.status[60, 2] == res.REJECTED
    assert res.mahalanobis_sq[60, 2] > 1e3
    assert res.counts()["CAM_2"]["rejected"] >= 1
    assert res.rejected[2] == res.counts()["CAM_2"]["rejected"]
    # rejection == the measurement never arrived
    means[60, 2] = np.nan
    dropped = ekf.fuse(ekf.CameraMeasurements(m.timestamps, means, m.covariances, m.channels), cfg)
    np.testing.assert_array_equal(res.twists, dropped.twists)
    # ... and without the gate it corrupts the estimate
    ungated = ekf.fuse(bad, cfg.replace(gate_probability=None))
    assert np.all(ungated.status[m.present] == ungated.ACCEPTED)
    err = lambda r: np.linalg.norm(r.twists[60] - tw[60])  # noqa: E731
    assert err(ungated) > 4 * err(res)


def test_missing_cameras_tolerated():
    m, poses, tw = _stream(9, 150)
    means = m.means.copy()
    means[20:80, 3] = np.nan            # one camera drops out for 60 frames
    means[100:106] = np.nan             # every camera missing for 6 frames
    covs = m.covariances.copy()
    covs[30, 1, 0, 0] = np.inf          # a non-finite covariance is a missing measurement too
    holed = ekf.CameraMeasurements(m.timestamps, means, covs, m.channels)
    res = ekf.fuse(holed)
    assert np.all(np.isfinite(res.twists)) and np.all(np.isfinite(res.relative_poses))
    assert res.counts()["CAM_3"]["missing"] == 66
    assert res.counts()["CAM_1"]["missing"] == 7
    assert np.all(res.status[100:106] == res.MISSING) and np.all(np.isnan(res.mahalanobis_sq[100:106]))
    # with nothing to fuse the constant-velocity prediction holds the twist and P grows by dt Q
    np.testing.assert_array_equal(res.twists[100:106], np.repeat(res.twists[99:100], 6, axis=0))
    q = np.diag(ekf.ROBOT_LOCALIZATION_PROCESS_NOISE)
    np.testing.assert_allclose(res.twist_covariances[100], res.twist_covariances[99] + m.dt[100] * q, atol=1e-15)
    # a camera that is missing throughout is the same as not having it
    means_all = m.means.copy()
    means_all[:, 4] = np.nan
    without = ekf.fuse(ekf.CameraMeasurements(m.timestamps, means_all, m.covariances, m.channels))
    others = [c for c in m.channels if c != "CAM_4"]
    np.testing.assert_array_equal(without.twists, ekf.fuse(m.select(others)).twists)


def test_fusion_beats_best_single_camera():
    m, poses, tw = _stream(10, 400)
    rel = geometry.consecutive_relative_poses(poses)
    rmse = lambda r: consecutive_rpe(Trajectory.from_relative(rel), Trajectory.from_relative(r))["rpe_trans_rmse"]  # noqa: E731
    fused = rmse(ekf.fuse(m).relative_poses)
    single_ekf = [rmse(ekf.fuse(m.select([c])).relative_poses) for c in m.channels]
    raw = [rmse(geometry.poses_from_translation_euler_rpy(m.means[:, c, :3], m.means[:, c, 3:]))
           for c in range(m.n_cameras)]
    assert fused < min(single_ekf) < min(raw)
    # six independent cameras of similar quality: roughly sqrt(6) better than one
    assert fused < 0.7 * min(single_ekf)


@pytest.mark.parametrize("model", ekf.STATE_MODELS)
def test_covariance_stays_symmetric_positive_definite(model):
    # long run, noise scales varying over ~4 orders of magnitude per frame, tiny process noise
    m, _, _ = _stream(11, 3000, sigma_spread=2.0)
    res = ekf.fuse(m, ekf.EkfConfig(state_model=model, process_noise_scale=1e-3))
    cov = res.twist_covariances
    np.testing.assert_array_equal(cov, np.swapaxes(cov, 1, 2))
    assert np.linalg.eigvalsh(cov)[:, 0].min() > 0
    if model == "constant_acceleration":
        assert np.linalg.eigvalsh(res.acceleration_covariances)[:, 0].min() > 0


@pytest.mark.parametrize("model", ekf.STATE_MODELS)
def test_in_place_update_matches_filterpy_update(model):
    m, _, _ = _stream(12, 300)
    a = ekf.fuse(m, ekf.EkfConfig(state_model=model, fast_update=True))
    b = ekf.fuse(m, ekf.EkfConfig(state_model=model, fast_update=False))
    np.testing.assert_allclose(a.twists, b.twists, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.twist_covariances, b.twist_covariances, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.status, b.status)


def test_relative_pose_covariance_output_is_consistent():
    m, poses, tw = _stream(13, 200, initial_twist=MEAN0, initial_covariance=P0)
    res = ekf.fuse(m, ekf.EkfConfig(initial_twist=tuple(MEAN0), initial_covariance=tuple(P0)))
    t, rpy = geometry.poses_to_translation_euler_rpy(geometry.consecutive_relative_poses(poses))
    err = res.relative_pose_vectors() - np.concatenate([t, rpy], axis=1)
    # pose-space NEES equals twist-space NEES (same Gaussian, linear map between the spaces)
    # (to first order: the map is linearised at the estimate, so they agree to ~1e-3)
    np.testing.assert_allclose(ekf.nees(err, res.relative_pose_covariances()), res.nees(tw), rtol=5e-3)


# ---------------------------------------------------------------- tuning
def _tune_data(q_scale, seeds):
    q = np.asarray(ekf.ROBOT_LOCALIZATION_PROCESS_NOISE) * q_scale
    out = [_stream(s, 200, process_noise=q, split="train", name=f"train{s}") for s in seeds]
    return [o[0] for o in out], [o[1] for o in out]


def test_tune_refuses_test_split():
    streams, truths = _tune_data(1.0, [20])
    test_stream = ekf.CameraMeasurements(streams[0].timestamps, streams[0].means, streams[0].covariances,
                                         streams[0].channels, name="held-out", split="test")
    with pytest.raises(ConfigError, match="held-out.*test"):
        ekf.tune([streams[0], test_stream], truths * 2, progress=False)


def _pn_spec(values, **kw):
    """A search of the process-noise scale alone (everything else fixed)."""
    fixed = dict(correlation_options=("independent",), camera_covariance_scales=(1.0,), gate_probabilities=(0.99,),
                 initial_covariance_scales=(1.0,), process_noise_scales=values)
    fixed.update(kw)
    return ekf.TuneSpec(**fixed)


def test_tune_is_reproducible_and_follows_the_dynamics(tmp_path):
    spec = _pn_spec((1.0, 10.0, 100.0))
    calm = ekf.tune(*_tune_data(1.0, [21, 22]), spec, progress=False)
    again = ekf.tune(*_tune_data(1.0, [21, 22]), spec, progress=False)
    assert calm.table == again.table and calm.config == again.config
    scores = {row["process_noise_scale"]: row["rpe_combined"] for row in calm.table if not row.get("calibrated")}
    assert calm.search["process_noise_scale"]["chosen"] == min(scores, key=scores.get)
    # a truth whose twist wanders 1e3 x faster must select a larger process noise
    lively = ekf.tune(*_tune_data(1000.0, [21, 22]), spec, progress=False)
    assert lively.search["process_noise_scale"]["chosen"] > 10 * calm.search["process_noise_scale"]["chosen"]
    path = lively.save(tmp_path / "ekf_tune.json")
    stored = json.loads(path.read_text())
    assert stored["streams"][0]["split"] == "train" and stored["best"]["objective"] == "rpe_combined"
    assert ekf.load_config(path) == lively.config


def test_tuner_finds_a_known_optimum_inside_its_range():
    """Truth with 300 x the default process noise and calibrated cameras: the search puts the
    process-noise scale near 300, inside its range. The same truth seen by cameras that report
    a quarter of their real covariance: the NEES calibration sets the global measurement scale to
    the real factor 4, and changes no estimate."""
    q = np.asarray(ekf.ROBOT_LOCALIZATION_PROCESS_NOISE) * 300.0
    spec = _pn_spec((1.0, 10.0, 100.0, 1000.0, 10000.0))
    out = [_stream(s, 150, process_noise=q, split="train") for s in (40, 41, 42)]
    res = ekf.tune([o[0] for o in out], [o[1] for o in out], spec, progress=False)
    pn = res.search["process_noise_scale"]
    assert not pn["on_edge"] and pn["values"][0] < pn["chosen"] < pn["values"][-1]
    assert 100.0 <= pn["chosen"] <= 1000.0
    assert res.config.measurement_covariance_scale == pytest.approx(1.0, rel=0.2)
    out = [_stream(s, 150, process_noise=q, covariance_report_scale=0.25, split="train") for s in (40, 41, 42)]
    # (gate at 1 - 1e-12: with reports 4x too small a 99 % gate would drop most good measurements)
    res = ekf.tune([o[0] for o in out], [o[1] for o in out], _pn_spec(spec.process_noise_scales,
                                                                      gate_probabilities=(1 - 1e-12,)), progress=False)
    assert res.config.measurement_covariance_scale == pytest.approx(4.0, rel=0.3)
    assert res.best["mean_nees"] == pytest.approx(6.0, rel=0.02) and res.best["calibrated"]
    searched = min((r for r in res.table if not r.get("calibrated")), key=lambda r: r["rpe_combined"])
    assert res.best["rpe_combined"] == pytest.approx(searched["rpe_combined"], rel=1e-6)


def test_tuner_widens_a_range_whose_edge_wins():
    """Truth at the default process noise, a search range 100-10,000 x above it: the lower edge wins,
    the range is widened downwards until the choice has a tried value on each side."""
    out = [_stream(s, 150, split="train") for s in (43, 44)]
    res = ekf.tune([o[0] for o in out], [o[1] for o in out], _pn_spec((100.0, 1000.0, 10000.0)), progress=False)
    pn = res.search["process_noise_scale"]
    assert pn["widened"] >= 2 and min(pn["values"]) < 100.0
    assert not pn["on_edge"] and pn["values"][0] < pn["chosen"] < pn["values"][-1]
    assert 0.1 <= pn["chosen"] <= 10.0
    # a capped widening leaves the choice on the edge, and the result says why
    stuck = ekf.tune([o[0] for o in out], [o[1] for o in out], _pn_spec((100.0, 1000.0, 10000.0), max_widen=1),
                     progress=False)
    assert stuck.search["process_noise_scale"]["on_edge"]
    assert stuck.search["process_noise_scale"]["stopped_by"] == "max_widen"


def test_tuner_trusts_an_overconfident_camera_less():
    """One camera reports a tenth of its real covariance: its per-camera scale goes up."""
    out = []
    for s in (45, 46):
        m, poses, _ = _stream(s, 100, split="train")
        noise = np.random.default_rng(s).normal(size=(m.n_steps, 6)) * np.array([0.15] * 3 + [6e-3] * 3)
        means = m.means.copy()
        means[:, 0] += noise  # CAM_0 gets extra noise its covariance does not report
        out.append((ekf.CameraMeasurements(m.timestamps, means, m.covariances, m.channels, split="train"), poses))
    spec = ekf.TuneSpec(correlation_options=("independent",), process_noise_scales=(1.0,),
                        initial_covariance_scales=(1.0,), gate_probabilities=(0.999,), refine=0)
    res = ekf.tune([o[0] for o in out], [o[1] for o in out], spec, progress=False)
    scales = res.config.camera_covariance_scales
    assert scales["CAM_0"] > 2 * max(v for c, v in scales.items() if c != "CAM_0")


# ---------------------------------------------------------------- method entry point
def test_run_sequence_needs_measurements():
    with pytest.raises(ConfigError, match="MC-Fusion"):
        ekf.run_sequence(None, ekf.EkfConfig())
    m, poses, _ = _stream(30, 50)
    result = ekf.run_sequence(None, ekf.EkfConfig(), measurements=m)
    assert result.status == "complete" and len(result.estimate) == 51
    assert set(result.info["counts"]) == set(m.channels)
    single = ekf.run_sequence(None, ekf.EkfConfig(), camera="CAM_1", measurements=m)
    assert list(single.info["counts"]) == ["CAM_1"]
    with pytest.raises(ConfigError, match="no camera 'CAM_9'"):
        ekf.run_sequence(None, ekf.EkfConfig(), camera="CAM_9", measurements=m)


def test_run_sequence_starts_at_identity_without_reading_ground_truth():
    class Sequence:  # a sequence whose ground truth must stay unread by a method
        name = "seq"

        @property
        def groundtruth(self):
            raise AssertionError("run_sequence read the ground truth")

    m, _, _ = _stream(31, 40)
    result = ekf.run_sequence(Sequence(), ekf.EkfConfig(), measurements=m)
    np.testing.assert_array_equal(result.estimate.poses[0], np.eye(4))
    np.testing.assert_allclose(result.estimate.poses, ekf.fuse(m).trajectory().poses, rtol=0, atol=0)
    assert result.estimate.name == "ekf:seq"


def test_consecutive_rpe_of_fused_motions_equals_direct_composition():
    """The frame-to-frame RPE the EKF is judged by (consecutive_rpe, which replaced the EKF's own
    rpe_per_frame) against an independent reference: inv(true) @ estimated per step."""
    m, poses, _ = _stream(32, 120)
    rel = geometry.consecutive_relative_poses(poses)
    est = ekf.fuse(m).relative_poses
    got = consecutive_rpe(Trajectory.from_relative(rel), Trajectory.from_relative(est))
    err = geometry.compose(geometry.inverse(rel), est)
    assert got["pairs"] == 120
    assert got["rpe_trans_rmse"] == pytest.approx(np.sqrt(np.mean(np.sum(err[:, :3, 3] ** 2, axis=1))), rel=1e-9)
    assert got["rpe_rot_rmse"] == pytest.approx(
        np.degrees(np.sqrt(np.mean(geometry.rotation_angle(err[:, :3, :3]) ** 2))), rel=1e-9)
    # the deprecated per-frame function kept for old imports gives the same numbers
    with pytest.warns(DeprecationWarning):
        trans, rot = ekf.rpe_per_frame(est, rel)
    assert np.sqrt(np.mean(trans ** 2)) == pytest.approx(got["rpe_trans_rmse"], rel=1e-12)
    assert np.degrees(np.sqrt(np.mean(rot ** 2))) == pytest.approx(got["rpe_rot_rmse"], rel=1e-12)
    with pytest.raises(MetricError, match="differ in length"):
        consecutive_rpe(Trajectory.from_relative(rel), Trajectory.from_relative(est[:-1]))


# ---------------------------------------------------------------- cameras on their own clocks
GRID_S = np.array([0, 100, 200, 250, 350, 450, 500, 600, 700, 750, 850, 950, 1000]) * 1e-3  # nuScenes 100/100/50 ms


def _own_clock_stream(twist, offsets, drop=None, sigma=1e-4):
    """Measurements of a constant body ``twist`` by cameras firing ``offsets`` s after the grid
    (the reference = the first), each over its own frame gaps; ``drop`` = {camera: frame index}."""
    ref = GRID_S + offsets[0]
    cams = []
    for c, off in enumerate(offsets):
        t = GRID_S + off
        if drop and c in drop:
            t = np.delete(t, drop[c])
        cams.append(t)
    p = max(len(t) for t in cams) - 1
    cam_t = np.full((p + 1, len(offsets)), np.nan)
    means = np.full((p, len(offsets), 6), np.nan)
    covs = np.full((p, len(offsets), 6, 6), np.nan)
    for c, t in enumerate(cams):
        cam_t[:len(t), c] = t
        rel = geometry.se3_exp(np.outer(np.diff(t), twist))
        tr, rpy = geometry.poses_to_translation_euler_rpy(rel)
        means[:len(t) - 1, c] = np.concatenate([tr, rpy], axis=1)
        covs[:len(t) - 1, c] = np.eye(6) * sigma**2
    channels = tuple(f"CAM_{c}" for c in range(len(offsets)))
    return ekf.CameraMeasurements(ref, means, covs, channels, camera_timestamps=cam_t), ref


def test_asynchronous_cameras_are_fused_with_their_own_time_spans():
    """A constant twist seen by cameras firing 11, 35 and 46 ms after the grid (own gaps of 50 and
    100 ms that straddle the reference's): the fused motion over every reference interval is exact,
    which it is only if each measurement is divided by its own camera's frame gap."""
    twist = np.array([8.0, 0.2, 0.0, 0.01, 0.0, 0.3])
    m, ref = _own_clock_stream(twist, [0.011, 0.035, 0.046], drop={1: [5]})
    cfg = ekf.EkfConfig(initial_twist=tuple(twist), process_noise_scale=1.0, min_variance=0.0)
    res = ekf.fuse(m, cfg)
    assert res.relative_poses.shape == (len(ref) - 1, 4, 4)
    np.testing.assert_allclose(res.relative_poses, geometry.se3_exp(np.outer(np.diff(ref), twist)), atol=1e-6)
    counts = res.counts()
    assert counts["CAM_0"]["accepted"] == len(ref) - 1
    # CAM_1 lost frame 5: 11 pairs, one of them 150 ms long, all used; the last midpoint of CAM_2 falls
    # after the last reference frame and is not used
    assert counts["CAM_1"]["accepted"] + counts["CAM_1"]["outside"] == 11
    assert counts["CAM_2"]["outside"] >= 1 and counts["CAM_2"]["rejected"] == 0
    # without the reference camera, the other clocks alone give the reference intervals' motion
    others = ekf.fuse(m.select(["CAM_1", "CAM_2"]), cfg)
    np.testing.assert_allclose(others.relative_poses, res.relative_poses, atol=1e-6)
    # the same measurements taken as spanning the reference steps (the front-clock mistake) are wrong
    lossy = m.select(["CAM_1"])
    wrong = ekf.CameraMeasurements(ref, lossy.means[:len(ref) - 1], lossy.covariances[:len(ref) - 1], lossy.channels)
    err = np.abs(ekf.fuse(wrong, cfg.replace(gate_probability=None)).relative_poses - res.relative_poses).max()
    assert err > 1e-2


def test_measurement_time_spans_are_validated():
    m, ref = _own_clock_stream(np.array([8.0, 0, 0, 0, 0, 0.1]), [0.011, 0.035])
    bad = m.camera_timestamps.copy()
    bad[3, 1] = bad[2, 1]
    with pytest.raises(DataError, match="time span"):
        ekf.CameraMeasurements(ref, m.means, m.covariances, m.channels, camera_timestamps=bad)
    with pytest.raises(DataError, match=r"\(P \+ 1, C\)"):
        ekf.CameraMeasurements(ref, m.means, m.covariances, m.channels, camera_timestamps=bad[:-1])
    one = m.select(["CAM_1"])
    assert one.camera_timestamps.shape == (m.n_slots + 1, 1) and one.n_steps == m.n_steps


# ---------------------------------------------------------------- correlated cameras
def _mc_nees(n_runs, n_steps, rho_true, **changes):
    out = np.empty((n_runs, n_steps))
    for i in range(n_runs):
        m, _, tw = _stream(200 + i, n_steps, initial_twist=MEAN0, initial_covariance=P0, camera_correlation=rho_true)
        cfg = ekf.EkfConfig(initial_twist=tuple(MEAN0), initial_covariance=tuple(P0), **changes)
        out[i] = ekf.fuse(m, cfg).nees(tw)
    return out.mean(axis=0)


def test_correlation_aware_filter_is_consistent_where_the_independent_one_is_not():
    """Six cameras whose errors share 70 % of their variance (Cov(e_i, e_j) = 0.7 C_i^1/2 C_j^1/2):
    the joint update with the correlation estimated from separate training streams keeps the
    Monte-Carlo average NEES inside its 95 % chi-square bounds; the independent sequential update
    (the paper's EKF) is overconfident; covariance intersection is conservative (NEES below 6)."""
    n_runs, n_steps, rho = 25, 60, 0.7
    lo, hi = ekf.nees_bounds(6, n_runs)
    train = [_stream(300 + s, 150, camera_correlation=rho, split="train") for s in range(3)]
    est = ekf.estimate_camera_correlation([t[0] for t in train], [t[1] for t in train])
    assert est["correlation"] == pytest.approx(rho, abs=0.05)
    assert len(est["pair_correlations"]) == 15
    assert all(abs(v - rho) < 0.1 for v in est["pair_correlations"].values())
    joint = _mc_nees(n_runs, n_steps, rho, correlation_model="joint", pair_correlations=est["pair_correlations"])
    assert lo < joint.mean() < hi
    assert np.mean((joint > lo) & (joint < hi)) >= 0.85
    independent = _mc_nees(n_runs, n_steps, rho)
    assert independent.mean() > 2 * hi and np.mean(independent > hi) > 0.9
    ci = _mc_nees(n_runs, n_steps, rho, correlation_model="covariance_intersection")
    assert ci.mean() < hi


def test_joint_update_without_correlation_equals_sequential_updates():
    m, _, _ = _stream(50, 120)
    cfg = ekf.EkfConfig(gate_probability=None)
    seq = ekf.fuse(m, cfg)
    joint = ekf.fuse(m, cfg.replace(correlation_model="joint", correlation=0.0))
    np.testing.assert_allclose(joint.twists, seq.twists, rtol=0, atol=1e-8)
    np.testing.assert_allclose(joint.twist_covariances, seq.twist_covariances, rtol=1e-8, atol=1e-14)
    # one camera: every model is the plain update
    one = m.select(["CAM_2"])
    for model in ("joint", "covariance_intersection"):
        other = ekf.fuse(one, ekf.EkfConfig(correlation_model=model, correlation=0.5))
        np.testing.assert_allclose(other.twists, ekf.fuse(one).twists, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(other.status, ekf.fuse(one).status)


def test_joint_update_equals_the_stacked_measurement_update():
    """The 6-D information form used in fuse() is the full 36-D update with R_ij = rho R_i^1/2 R_j^1/2."""
    m, _, _ = _stream(51, 3, camera_correlation=0.5)
    cfg = ekf.EkfConfig(correlation_model="joint", correlation=0.5, gate_probability=None, process_noise_scale=1.0)
    res = ekf.fuse(m, cfg)
    prep = _prepare(m)
    # step 0 by hand: prior N(0, P0) + Q dt, the stacked H = [I; ...; I]
    p = np.diag(np.asarray(cfg.initial_covariance)) + m.dt[0] * np.diag(cfg.process_noise)
    r = prep.r[0] + cfg.min_variance * np.eye(6)
    roots = [np.linalg.inv(_sym_inv_sqrt(ri)) for ri in r]
    big = np.block([[(1.0 if i == j else 0.5) * roots[i] @ roots[j] for j in range(6)] for i in range(6)])
    h = np.tile(np.eye(6), (6, 1))
    s = h @ p @ h.T + big
    k = p @ h.T @ np.linalg.inv(s)
    x = k @ prep.z[0].reshape(-1)
    np.testing.assert_allclose(res.twists[0], x, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(res.twist_covariances[0], (np.eye(6) - k @ h) @ p, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("model", ["joint", "covariance_intersection"])
def test_combined_updates_match_filterpy_and_gate_each_camera(model):
    m, _, _ = _stream(52, 200)
    means = m.means.copy()
    means[60, 2, :3] += (5.0, -3.0, 1.0)
    bad = ekf.CameraMeasurements(m.timestamps, means, m.covariances, m.channels)
    cfg = ekf.EkfConfig(correlation_model=model, correlation=0.6)
    a, b = ekf.fuse(bad, cfg.replace(fast_update=True)), ekf.fuse(bad, cfg)
    np.testing.assert_allclose(a.twists, b.twists, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.status, b.status)
    assert a.status[60, 2] == a.REJECTED and np.sum(a.status[60] == a.ACCEPTED) == 5


def test_correlated_asynchronous_cameras_still_fused_with_their_own_time_spans():
    twist = np.array([8.0, 0.2, 0.0, 0.01, 0.0, 0.3])
    m, ref = _own_clock_stream(twist, [0.011, 0.035, 0.046], drop={1: [5]})
    for model in ("joint", "covariance_intersection"):
        cfg = ekf.EkfConfig(initial_twist=tuple(twist), min_variance=0.0, correlation_model=model, correlation=0.8)
        res = ekf.fuse(m, cfg)
        np.testing.assert_allclose(res.relative_poses, geometry.se3_exp(np.outer(np.diff(ref), twist)), atol=1e-6)


def test_correlation_config_validation_and_round_trip():
    with pytest.raises(ConfigError, match="correlation_model"):
        ekf.EkfConfig(correlation_model="magic")
    with pytest.raises(ConfigError, match="correlation"):
        ekf.EkfConfig(correlation=1.0)
    with pytest.raises(ConfigError, match="pair_correlations"):
        ekf.EkfConfig(pair_correlations={"CAM_A": 0.5})
    with pytest.raises(ConfigError, match="camera_covariance_scales"):
        ekf.EkfConfig(camera_covariance_scales={"CAM_A": 0.0})
    cfg = ekf.EkfConfig(correlation_model="joint", correlation=0.3, pair_correlations={"B|A": 0.6},
                        camera_covariance_scales={"A": 2.0})
    assert cfg.pair_correlations == {"A|B": 0.6}
    assert ekf.EkfConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    np.testing.assert_allclose(cfg.correlation_matrix(["A", "B", "C"]), [[1, 0.6, 0.3], [0.6, 1, 0.3], [0.3, 0.3, 1]])
    np.testing.assert_allclose(cfg.camera_scales(["A", "C"]), [2.0, 1.0])
    with pytest.raises(ConfigError, match="test"):
        m, poses, _ = _stream(53, 20, split="test")
        ekf.estimate_camera_correlation([m], [poses])


# ---------------------------------------------------------------- stored outputs and consistency table
def test_consistency_table_nees_equals_direct_computation(tmp_path):
    from vobench import formats
    from vobench.trajectory import Trajectory

    direct = {"day": [], "night": []}
    rejected = tested = 0
    cfg = ekf.EkfConfig(correlation_model="joint", correlation=0.5)
    for i, cond in enumerate(["day", "day", "night"]):
        m, poses, tw = _stream(60 + i, 80 + 10 * i, camera_correlation=0.5)
        stamps = m.timestamps + 1.6e9  # Unix times as in the results
        m = ekf.CameraMeasurements(stamps, m.means, m.covariances, m.channels, name=f"seq{i}")
        seq_dir = tmp_path / "ekf" / f"seq{i}"
        result = ekf.run_sequence(None, cfg, measurements=m, output_dir=seq_dir)
        assert (seq_dir / "ekf_outputs.npz").is_file() and result.info["outputs"].endswith("ekf_outputs.npz")
        formats.write_tum(seq_dir / "groundtruth.tum", Trajectory(poses, stamps))
        (seq_dir / "status.json").write_text(json.dumps({"sequence": f"seq{i}", "condition": cond,
                                                          "status": "complete"}))
        fused = ekf.fuse(m, cfg)
        direct[cond].append(fused.nees(tw))
        rejected += int(np.sum(fused.status == fused.REJECTED))
        tested += int(np.sum((fused.status == fused.ACCEPTED) | (fused.status == fused.REJECTED)))
    frame = ekf.consistency_frame(tmp_path)
    assert list(frame["sequence"]) == ["seq0", "seq1", "seq2"]
    table = ekf.summarise_consistency(frame).set_index("condition")
    for cond, values in direct.items():
        v = np.concatenate(values)
        assert table.loc[cond, "mean_nees"] == pytest.approx(v.mean(), rel=1e-6)
        assert table.loc[cond, "steps"] == len(v)
        assert table.loc[cond, "median_nees"] == pytest.approx(np.median(v), rel=1e-4)
        lo, hi = ekf.nees_bounds(6, len(v))
        assert table.loc[cond, "bound_low"] == pytest.approx(lo) and table.loc[cond, "bound_high"] == pytest.approx(hi)
    everything = np.concatenate([np.concatenate(v) for v in direct.values()])
    assert table.loc["all", "mean_nees"] == pytest.approx(everything.mean(), rel=1e-6)
    assert table.loc["all", "rejected_fraction"] == pytest.approx(rejected / tested)
    assert table.loc["all", "within_3x"] == bool(2 <= everything.mean() <= 18)


def test_resumed_tuning_is_redone_when_the_mcfusion_checkpoint_changed(tiny_benchmark, tmp_path, monkeypatch, capsys):
    """``fit(resume=True)`` reuses config.json only when upstream.json names the same checkpoint
    (by SHA-256) and base config; a retrained MC-Fusion, or a folder tuned before the record
    existed, is tuned again."""
    import shutil

    from baselines.ekf import method as ekf_method

    config, _ = tiny_benchmark
    out = tmp_path / "ekf"
    shutil.copytree(config.runs / "ekf", out)
    checkpoint = config.runs / "mcfusion" / "fusion" / "best.pt"
    assert json.loads((out / "upstream.json").read_text())["checkpoint_sha256"]
    calls = []

    def fake_tune(sequences, ckpt, out_dir, spec, progress=True):
        calls.append(str(ckpt))
        (out_dir / "config.json").write_text(json.dumps(spec.base.to_dict()))
        return None, out_dir / "config.json"

    monkeypatch.setattr(ekf_method, "tune_on_sequences", fake_tune)
    ekf_method.fit([], [], out, resume=True, checkpoint=checkpoint, progress=False)
    assert calls == []  # the benchmark's own checkpoint: reused
    retrained = tmp_path / "retrained.pt"
    retrained.write_bytes(checkpoint.read_bytes() + b"\0")
    ekf_method.fit([], [], out, resume=True, checkpoint=retrained, progress=False)
    assert calls == [str(retrained)] and "tuned on another MC-Fusion checkpoint" in capsys.readouterr().err
    ekf_method.fit([], [], out, resume=True, checkpoint=retrained, progress=False)
    assert len(calls) == 1  # recorded now
    ekf_method.fit([], [], out, resume=True, checkpoint=retrained, overrides={"gate_probability": 0.9}, progress=False)
    assert len(calls) == 2 and "another base config" in capsys.readouterr().err
    (out / "upstream.json").unlink()
    ekf_method.fit([], [], out, resume=True, checkpoint=retrained, progress=False)
    assert len(calls) == 3 and "has no record" in capsys.readouterr().err
