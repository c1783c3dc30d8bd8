"""`vobench run` finds the learned methods' artifacts that `vobench benchmark` made under runs/
(the EKF: MC-Fusion's checkpoint and its own tuned config), says which it used, records them, names
the producing command when they are missing, and refuses a checkpoint of the wrong kind before any
worker starts (issue 20)."""

from __future__ import annotations

import json

import pytest

from vobench.cli import main

ARTIFACTS = {
    "deepvo": {"checkpoint": "runs/deepvo/best.pt"},
    "mcfusion": {"checkpoint": "runs/mcfusion/fusion/best.pt"},
    "ekf": {"checkpoint": "runs/mcfusion/fusion/best.pt", "config": "runs/ekf/config.json"},
}


def cli(args, capsys):
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture
def bench(tiny_benchmark, monkeypatch):
    config, _ = tiny_benchmark
    assert config.runs == config.data.parent / "runs"  # the benchmark's runs/ beside its data
    monkeypatch.delenv("VOBENCH_RUNS", raising=False)
    return config


def test_learned_methods_run_with_only_data_and_out_on_the_benchmarks_artifacts(bench, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(bench.runs.parent)  # where the README's commands run: runs/ under the current folder
    for method, files in ARTIFACTS.items():
        out = tmp_path / method
        rc, text, err = cli(["run", "--method", method, "--data", bench.data, "--out", out, "--no-progress",
                             "--workers", "2"], capsys)
        assert rc == 0, err
        run = json.loads((out / method / "run.json").read_text())
        for kind, path in files.items():
            assert f"vobench run: using {kind}: {path} (found under the runs folder)" in text
            assert run["artifacts"][kind] == {"path": path, "found": True}
        assert set(run["artifacts"]) == set(files)
        if method == "ekf":  # the tuned config, not the untuned default
            assert run["config"] == json.loads((bench.runs / "ekf" / "config.json").read_text())
        # the same results as the benchmark's run, which was handed these files explicitly
        for name in run["sequences"]:
            mine = json.loads((out / method / name / "metrics.json").read_text())
            theirs = json.loads((bench.results / method / name / "metrics.json").read_text())
            assert mine["rpe"]["rmse"] == pytest.approx(theirs["rpe"]["rmse"], rel=1e-6)


def test_missing_artifacts_name_the_command_that_makes_them(bench, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # no runs/ here
    expected = {"deepvo": "`vobench train --method deepvo --data DATA --out runs/deepvo`",
                "mcfusion": "`vobench train --method mcfusion --data DATA --out runs/mcfusion`",
                "ekf": "`vobench train --method mcfusion --data DATA --out runs/mcfusion`"}
    for method, command in expected.items():
        rc, _, err = cli(["run", "--method", method, "--data", bench.data, "--out", tmp_path / "r", "--no-progress"],
                         capsys)
        assert rc == 2 and err.count("\n") == 1 and command in err and "(not found)" in err, err
        assert ARTIFACTS[method]["checkpoint"] in err
    # MC-Fusion there, the EKF's tuning not yet: the error names the tuning command with its checkpoint
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "mcfusion").symlink_to(bench.runs / "mcfusion")
    rc, _, err = cli(["run", "--method", "ekf", "--data", bench.data, "--out", tmp_path / "r", "--no-progress"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "runs/ekf/config.json (not found)" in err
    assert "`vobench train --method ekf --data DATA --checkpoint runs/mcfusion/fusion/best.pt --out runs/ekf`" in err
    assert "--config default" in err
    assert not (tmp_path / "r").exists()


def test_a_checkpoint_of_the_wrong_kind_is_refused_before_any_worker(bench, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(bench.runs.parent)
    deepvo = bench.runs / "deepvo" / "best.pt"
    for method in ("ekf", "mcfusion"):
        out = tmp_path / method
        rc, _, err = cli(["run", "--method", method, "--data", bench.data, "--out", out, "--checkpoint", deepvo,
                          "--no-progress"], capsys)
        assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
        assert str(deepvo) in err and "checkpoint of method 'deepvo', expected 'mcfusion'" in err
        assert f"method {method} takes the MC-Fusion checkpoint" in err
        assert not out.exists()  # refused before the results folder, its lock or any worker
    rc, _, err = cli(["run", "--method", "deepvo", "--data", bench.data, "--out", tmp_path / "d", "--checkpoint",
                      bench.runs / "mcfusion" / "fusion" / "best.pt", "--no-progress"], capsys)
    assert rc == 2 and "expected 'deepvo'" in err and not (tmp_path / "d").exists()
