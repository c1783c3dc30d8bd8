"""The measurement scripts behind the README's fault-study explanations (``benchmarks/fault_*.py``,
``mcfusion_arm_rotation.py``):
their numbers against an independent route (the committed robustness table, a trajectory with a
known rotation error) and their one-line refusals."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from vobench.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _committed_faults():
    if not (RESULTS / "faults").is_dir() or not (RESULTS / "tables" / "robustness.csv").is_file():
        pytest.skip("no committed fault results in this checkout")
    return pd.read_csv(RESULTS / "tables" / "robustness.csv")


def _turning_drive(n: int = 40) -> Trajectory:
    rel = np.tile(np.eye(4), (n - 1, 1, 1))
    yaw = np.where(np.arange(n - 1) % 4 == 0, 2.0, 0.1)  # deg per frame: a turn every fourth step
    rel[:, :3, :3] = Rotation.from_euler("z", yaw[:, None], degrees=True).as_matrix()
    rel[:, 0, 3] = 1.0
    return Trajectory.from_relative(rel, 0.1 * np.arange(n))


def test_rotation_steps_of_a_half_yaw_estimate():
    script = _script("fault_rotation_steps")
    truth = _turning_drive()
    rel = truth.relative_poses()
    half_yaw = Rotation.from_matrix(rel[:, :3, :3]).as_euler("xyz")[:, 2:] / 2
    rel[:, :3, :3] = Rotation.from_euler("z", half_yaw).as_matrix()
    estimate = Trajectory.from_relative(rel, truth.timestamps)
    errors, true = script.step_rotations(estimate, truth)
    np.testing.assert_allclose(true[:, 2], np.where(np.arange(39) % 4 == 0, 2.0, 0.1), atol=1e-9)
    np.testing.assert_allclose(errors[:, :2], 0.0, atol=1e-9)
    np.testing.assert_allclose(errors[:, 2], -true[:, 2] / 2, atol=1e-9)  # the estimate turns half as far
    cells = script.summary(errors, true).split(" | ")
    assert cells[0] == "0.000 / 0.000 / " + f"{np.sqrt(np.mean((true[:, 2] / 2) ** 2)):.3f}"
    assert cells[1] == "1.000" and cells[2] == "0.50 (10)"  # turning steps: 2 deg true, 1 deg error each
    with pytest.raises(ValueError, match="same frames"):
        script.step_rotations(estimate.subset(np.arange(10)), truth)


def test_degradation_difference_is_the_robustness_tables_increase(capsys):
    table = _committed_faults()
    script = _script("fault_degradation_difference")
    assert script.main(["--results", str(RESULTS), "--faults", "front-blackout-half", "--a", "mcfusion",
                        "--b", "deepvo"]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1].split(" | ")
    rows = table[(table["fault"] == "front-blackout-half") & (table["condition"] == "all") & (table["part"] == "trans")]
    for method, cell in (("mcfusion", row[2]), ("deepvo", row[3])):
        r = rows[rows["method"] == method].iloc[0]
        assert int(row[1]) == r.n_sequences
        assert float(cell) == pytest.approx(r.faulted - r.clean, abs=5e-4)


def test_orb_tracking_ratios_cover_the_sequences_orb_kept():
    table = _committed_faults()
    script = _script("fault_orb_tracking")
    clean = script.read_run(RESULTS / "orb")
    for name in ("random-camera-missing", "front-blackout-half"):
        row = script.compare(clean, script.read_run(RESULTS / "faults" / name / "orb"))
        r = table[(table["fault"] == name) & (table["method"] == "orb") & (table["condition"] == "all")
                  & (table["part"] == "trans")].iloc[0]
        assert len(row["ratios"]) == r.n_sequences
    # with its camera still there, a missing other camera leaves ORB's input and score unchanged
    np.testing.assert_allclose(script.compare(clean, script.read_run(RESULTS / "faults" / "random-camera-missing"
                                                                     / "orb"))["ratios"], 1.0)


def test_arm_yaw_keeps_usable_pairs_and_reads_entry_5():
    script = _script("mcfusion_arm_rotation")
    labels = np.zeros((5, 6))
    labels[:, 5] = [0.01, 0.02, np.nan, 0.04, 0.05]
    mean = np.zeros((6, 6))  # one pair more than the labels: the last has no label
    mean[:, 5] = [0.005, 0.01, 0.0, 0.02, 9.0, 1.0]
    cov = np.tile(np.diag([1, 1, 1, 1, 1, 4e-4]), (6, 1, 1))
    available = np.array([True, True, True, True, False, True])
    true, est, std = script.camera_yaw(labels, mean, cov, available)
    np.testing.assert_array_equal(true, [0.01, 0.02, 0.04])  # NaN label and unavailable pair left out
    np.testing.assert_array_equal(est / true, 0.5)
    np.testing.assert_allclose(std, 0.02)


@pytest.mark.parametrize("name", ["fault_rotation_steps", "fault_degradation_difference", "fault_orb_tracking",
                                  "fault_step_lengths", "fault_uncertainty", "mcfusion_arm_rotation"])
def test_a_missing_results_folder_is_one_line_and_exit_2(name, tmp_path, capsys):
    assert _script(name).main(["--results", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"{name}: ")


def test_degradation_difference_refuses_a_method_without_results(capsys):
    _committed_faults()
    script = _script("fault_degradation_difference")
    assert script.main(["--results", str(RESULTS), "--a", "nosuch", "--faults", "noise-all"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no clean results of nosuch" in err


def test_orb_tracking_refuses_a_fault_without_an_orb_run(capsys):
    _committed_faults()
    assert _script("fault_orb_tracking").main(["--results", str(RESULTS), "--faults", "nosuch"]) == 2
    assert "nosuch" in capsys.readouterr().err
