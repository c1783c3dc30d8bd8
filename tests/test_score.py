"""`vobench score`: estimates written by evo's own TUM writer scored into the results layout exactly
as evo scores them, treated by the tables as any method, keyed by the files, every problem with
the files listed one line each, and millisecond-rounded stamps never scored on a subset."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from vobench import formats, geometry  # noqa: E402
from vobench.cli import main  # noqa: E402
from vobench.data import open_dataset  # noqa: E402

MOVING = ("scene-0061", "scene-0103")  # scene-0553 is static: dropped by the protocol, needs no file


def cli(args, capsys):
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def estimate_of(dataset, name, seed=0, decimals=None):
    """A noisy estimate of ``name``'s CAM_FRONT ground truth: (N, 4, 4) poses, (N,) stamps (s)."""
    gt = open_dataset(dataset).sequence(name).camera("CAM_FRONT").ego_poses
    rng = np.random.default_rng(seed)
    rel = geometry.compose(gt.relative_poses(), geometry.se3_exp(rng.normal(scale=0.03, size=(len(gt) - 1, 6))))
    poses = [np.eye(4)]
    for r in rel:
        poses.append(poses[-1] @ r)
    stamps = gt.timestamps if decimals is None else np.round(gt.timestamps, decimals)
    return np.asarray(poses), stamps


def write_with_evo(folder: Path, dataset, names=MOVING, decimals=None, seed=0) -> Path:
    from evo.core.trajectory import PoseTrajectory3D
    from evo.tools import file_interface

    folder.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(names):
        poses, stamps = estimate_of(dataset, name, seed + k, decimals)
        file_interface.write_tum_trajectory_file(str(folder / f"{name}.tum"),
                                                 PoseTrajectory3D(poses_se3=list(poses), timestamps=stamps))
    return folder


def evo_rpe(seq_dir, align: bool):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(seq_dir / "groundtruth.tum"))
    est = file_interface.read_tum_trajectory_file(str(seq_dir / "estimate.tum"))
    ref, est = sync.associate_trajectories(ref, est, max_diff=1e-4)
    if align:
        est.align(ref, correct_scale=False)
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1.0, metrics.Unit.frames)
    rpe.process_data((copy.deepcopy(ref), copy.deepcopy(est)))
    return rpe.get_statistic(metrics.StatisticsType.rmse)


def score_args(dataset, estimates, out, *extra):
    return ["score", "--method", "external", "--estimates", estimates, "--data", dataset, "--split", "all",
            "--out", out, "--no-progress", *extra]


def test_evo_written_files_score_as_evo_scores_them_and_table_like_any_method(dataset, tmp_path, capsys):
    estimates = write_with_evo(tmp_path / "est", dataset)
    out = tmp_path / "results"
    rc, text, err = cli(score_args(dataset, estimates, out, "--align", "se3"), capsys)
    assert rc == 0, err
    assert "external: 2 sequences (2 complete" in text
    rmses = []
    for name in MOVING:
        d = out / "external" / name
        status = json.loads((d / "status.json").read_text())
        assert status["status"] == "complete" and status["alignment"] == "se3"
        assert status["frames_matched"] == status["frames_expected"] == status["frames_total"] == 13
        stored = json.loads((d / "metrics.json").read_text())
        # the estimate file vobench stored is the submitted one, pose for pose
        np.testing.assert_allclose(formats.read_tum(d / "estimate.tum").poses,
                                   formats.read_tum(estimates / f"{name}.tum").poses, atol=1e-12)
        assert stored["rpe"]["rmse"] == pytest.approx(evo_rpe(d, align=True), rel=1e-9)
        rmses.append(stored["rpe"]["rmse"])
    run = json.loads((out / "external" / "run.json").read_text())
    assert run["config"]["estimates"] == str(estimates.resolve()) and run["config"]["format"] == "tum"
    assert run["method_class"] == "vobench.score:ExternalEstimates"
    rc, text, _ = cli(["table", "--results", out], capsys)
    row = next(line for line in text.splitlines() if line.startswith("| external |"))
    assert rc == 0 and f"{np.mean(rmses):.3f}" in row.split("|")[-2] and "external: SE(3) alignment" in text
    # compared like any method, pair by pair with a method run by vobench on the same sequences
    assert cli(["run", "--method", "zero-motion", "--data", dataset, "--split", "all", "--out", out,
                "--no-progress", "--workers", "2"], capsys)[0] == 0
    rc, text, err = cli(["compare", "external", "zero-motion", "--results", out], capsys)
    assert rc == 0, err
    assert "external" in text and "zero-motion" in text and "2/0/0" in text.replace(" ", "")
    # keyed by the files: the same files are skipped, a changed file is another key
    rc, text, _ = cli(score_args(dataset, estimates, out, "--align", "se3"), capsys)
    assert rc == 0 and "2 already finished, skipped" in text
    write_with_evo(estimates, dataset, seed=5)
    rc, _, err = cli(score_args(dataset, estimates, out, "--align", "se3"), capsys)
    assert rc == 2 and err.count("\n") == 1 and "another key" in err and "--rerun" in err


def test_kitti_files_take_the_reference_camera_frames(dataset, tmp_path, capsys):
    estimates = write_with_evo(tmp_path / "tum", dataset)
    kitti = tmp_path / "kitti"
    kitti.mkdir()
    for name in MOVING:
        formats.write_kitti(kitti / f"{name}.txt", formats.read_tum(estimates / f"{name}.tum"))
    for fmt, folder in (("tum", estimates), ("kitti", kitti)):
        assert cli(score_args(dataset, folder, tmp_path / fmt / "r", "--format", fmt), capsys)[0] == 0
    for name in MOVING:
        a, b = (json.loads((tmp_path / f / "r" / "external" / name / "metrics.json").read_text())
                for f in ("tum", "kitti"))
        assert a["rpe"]["rmse"] == pytest.approx(b["rpe"]["rmse"], rel=1e-9)
        assert a["rpe"]["rmse"] == pytest.approx(evo_rpe(tmp_path / "kitti" / "r" / "external" / name, False), rel=1e-9)


def test_wrong_names_missing_sequences_and_unreadable_files_listed_one_line_each(dataset, tmp_path, capsys):
    estimates = write_with_evo(tmp_path / "est", dataset, names=("scene-0061",))
    (estimates / "scene-9999.tum").write_text((estimates / "scene-0061.tum").read_text())
    (estimates / "scene_0103.tum").write_text("1 2 3\n")
    out = tmp_path / "results"
    rc, _, err = cli(score_args(dataset, estimates, out), capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and "3 problem(s)" in lines[0] and "nothing was scored" in lines[0]
    assert any("scene-9999.tum: named after no sequence" in line for line in lines[1:])
    assert any("scene_0103.tum: named after no sequence" in line for line in lines[1:])
    assert any("no estimate file for sequence scene-0103" in line for line in lines[1:])
    assert len(lines) == 4 and not out.exists()
    (estimates / "scene-9999.tum").unlink()
    (estimates / "scene_0103.tum").rename(estimates / "scene-0103.tum")  # now named right, but not TUM
    rc, _, err = cli(score_args(dataset, estimates, out), capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 2 and "unreadable as tum" in lines[1] and "scene-0103.tum" in lines[1]
    args = score_args(dataset, estimates, out)
    rc, _, err = cli(args[:2] + ["orb"] + args[3:], capsys)
    assert rc == 2 and "names a registered method" in err


def test_millisecond_rounded_stamps_score_the_same_or_fail_with_the_count(dataset, tmp_path, capsys):
    full = write_with_evo(tmp_path / "full", dataset)
    assert cli(score_args(dataset, full, tmp_path / "r_full"), capsys)[0] == 0
    for decimals in (3, 2):
        folder = write_with_evo(tmp_path / f"d{decimals}", dataset, decimals=decimals)
        out = tmp_path / f"r{decimals}"
        rc, _, err = cli(score_args(dataset, folder, out), capsys)
        for name in MOVING:
            status = json.loads((out / "external" / name / "status.json").read_text())
            if status["status"] == "complete":  # every frame still matched: the same scores
                assert status["frames_matched"] == 13
                a, b = (json.loads((o / "external" / name / "metrics.json").read_text())
                        for o in (tmp_path / "r_full", out))
                assert a["rpe"]["rmse"] == b["rpe"]["rmse"]
            else:  # refused with the count, never complete on the frames that happened to match
                assert rc == 1 and status["status"] == "failed" and "of 13 ground-truth frames" in status["reason"]
                assert not (out / "external" / name / "metrics.json").exists()
    # rounding to 1 ms or 10 ms moves a stamp by at most 5 ms, inside the 10 ms association tolerance
    for decimals in (3, 2):
        status = json.loads((tmp_path / f"r{decimals}" / "external" / "scene-0061" / "status.json").read_text())
        assert status["status"] == "complete"


def test_rerun_with_another_alignment_is_another_result_never_a_stale_one(dataset, tmp_path, capsys):
    estimates = write_with_evo(tmp_path / "est", dataset)
    out = tmp_path / "r"
    assert cli(score_args(dataset, estimates, out, "--align", "none"), capsys)[0] == 0
    rpe = lambda: json.loads((out / "external" / MOVING[0] / "metrics.json").read_text())["rpe"]["rmse"]  # noqa: E731
    before = rpe()
    rc, _, err = cli(score_args(dataset, estimates, out, "--align", "sim3"), capsys)
    assert rc == 2 and "another key" in err and "--rerun" in err and rpe() == before
    assert cli(score_args(dataset, estimates, out, "--align", "sim3", "--rerun"), capsys)[0] == 0
    status = json.loads((out / "external" / MOVING[0] / "status.json").read_text())
    assert status["alignment"] == "sim3" and rpe() != before
