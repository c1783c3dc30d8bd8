"""The runner: results layout, scores equal evo on the saved files, isolation, NR, resume after SIGKILL."""

from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent / "data"))

from vobench import tables  # noqa: E402
from vobench.cli import main  # noqa: E402
from vobench.errors import ConfigError  # noqa: E402
from vobench.methods import REGISTRY  # noqa: E402
from vobench.runner import read_status, run_method  # noqa: E402

# A throw-away method module used by these tests: noisy ground truth, NR for the static scene,
# a Python exception or a hard crash on request, and an optional delay (for the SIGKILL test).
TEST_METHOD = '''
import os, time, zlib
from dataclasses import dataclass
import numpy as np
from vobench import geometry
from vobench.methods import MethodResult
from vobench.trajectory import Trajectory

@dataclass(frozen=True)
class NoisyConfig:
    sigma: float = 0.05
    delay: float = 0.0
    crash_on: str = ""
    raise_on: str = ""

def run_sequence(sequence, config, camera=None, output_dir=None):
    time.sleep(config.delay)
    if sequence.name == config.crash_on:
        if output_dir is not None:  # killed mid-write: a writer's temp file and a partial output left behind
            open(os.path.join(output_dir, ".estimate.tum.half.tmp"), "w").write("0.0 1 2")
            open(os.path.join(output_dir, "outputs.npz"), "w").write("partial")
        os.kill(os.getpid(), 9)
    if sequence.name == config.raise_on:
        raise RuntimeError("deliberate failure")
    stream = sequence.camera(camera)
    gt = stream.ego_poses
    if gt.path_length() < 1.0:
        return MethodResult(None, "NR", "static vehicle", len(gt), 0)
    rng = np.random.default_rng(zlib.crc32(sequence.name.encode()))
    noise = geometry.se3_exp(rng.normal(scale=config.sigma, size=(len(gt) - 1, 6)))
    rel = geometry.compose(gt.relative_poses(), noise)
    est = Trajectory.from_relative(rel, gt.timestamps[:], start=gt.poses[0])
    keep = np.arange(len(gt)) != 3  # one dropped frame: pairs then straddle it, as in evo
    return MethodResult(est.subset(keep), "complete", "", len(gt), int(keep.sum()))

from vobench.method_api import Method

class Noisy(Method):
    name = "noisy"
    config_class = NoisyConfig

    def run(self, sequence, config, context):
        return run_sequence(sequence, config, camera=context.camera, output_dir=context.output_dir)
'''


@pytest.fixture
def noisy_method(tmp_path, monkeypatch):
    (tmp_path / "vobench_test_noisy.py").write_text(TEST_METHOD)
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    importlib.invalidate_caches()
    monkeypatch.setitem(REGISTRY, "noisy", importlib.import_module("vobench_test_noisy").Noisy())
    return "noisy"


def test_layout_and_scores_equal_evo(dataset, noisy_method, tmp_path):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    out = tmp_path / "results"
    summary = run_method(noisy_method, dataset, out, split=None, progress=False, drop_static=False)
    assert summary.counts == {"complete": 2, "NR": 1}
    run = json.loads((out / "noisy" / "run.json").read_text())
    assert run["versions"]["numpy"] and "commit" in run["git"] and run["config"]["sigma"] == 0.05
    for name in ("scene-0061", "scene-0103"):
        d = out / "noisy" / name
        st = read_status(d)
        assert st["status"] == "complete" and st["frames_tracked"] == st["frames_total"] - 1
        m = json.loads((d / "metrics.json").read_text())
        ref = file_interface.read_tum_trajectory_file(str(d / "groundtruth.tum"))
        est = file_interface.read_tum_trajectory_file(str(d / "estimate.tum"))
        ref, est = sync.associate_trajectories(ref, est, max_diff=1e-4)
        rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1.0, metrics.Unit.frames, all_pairs=False)
        rpe.process_data((copy.deepcopy(ref), copy.deepcopy(est)))
        for stat in ("rmse", "mean", "median", "std", "min", "max", "sse"):
            assert m["rpe"][stat] == pytest.approx(rpe.get_statistic(metrics.StatisticsType(stat)), rel=1e-9, abs=1e-12)
        est.align_origin(ref)  # methods without Sim(3): APE after evo's --align_origin
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
        assert m["ape"]["rmse"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), rel=1e-9)
    nr = read_status(out / "noisy" / "scene-0553")
    assert nr["status"] == "NR" and nr["reason"] == "static vehicle" and nr["condition"] == "night"
    assert not (out / "noisy" / "scene-0553" / "estimate.tum").exists()

    # the table is computed from what the evaluator stored, and NR is counted, not averaged
    s = tables.summarise(out)
    night = s[(s.condition == "night")].iloc[0]
    assert night.n_sequences == 0 and night.n_nr == 1
    rmses = [json.loads((out / "noisy" / n / "metrics.json").read_text())["rpe"]["rmse"]
             for n in ("scene-0061", "scene-0103")]
    assert s[s.condition == "all"].iloc[0].rmse == pytest.approx(np.mean(rmses), rel=1e-12)


def test_failures_are_isolated(dataset, noisy_method, tmp_path):
    out = tmp_path / "results"
    summary = run_method(noisy_method, dataset, out, split=None, progress=False, workers=2, drop_static=False,
                         config={"crash_on": "scene-0061", "raise_on": "scene-0103"})
    assert summary.counts == {"failed": 2, "NR": 1}
    crashed = read_status(out / "noisy" / "scene-0061")
    assert crashed["status"] == "failed" and "died" in crashed["reason"]
    # what the killed worker left half-written is no result: the failed folder holds its status only
    assert sorted(p.name for p in (out / "noisy" / "scene-0061").iterdir()) == ["status.json"]
    raised = read_status(out / "noisy" / "scene-0103")
    assert "deliberate failure" in raised["reason"]
    assert "Traceback" in (out / "noisy" / "scene-0103" / "error.log").read_text()
    # failed sequences are retried on a rerun (and fail again here); finished ones are skipped
    summary = run_method(noisy_method, dataset, out, split=None, progress=False, workers=2, drop_static=False,
                         config={"crash_on": "scene-0061", "raise_on": "scene-0103"})
    assert summary.skipped == 1 and summary.counts == {"failed": 2, "NR": 1}


def test_killed_run_resumes_to_the_same_table(dataset, noisy_method, tmp_path):
    out_killed, out_clean = tmp_path / "killed", tmp_path / "clean"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        from vobench.runner import run_method
        run_method("vobench_test_noisy:Noisy", {str(dataset)!r}, {str(out_killed)!r}, split=None,
                   config={{"delay": 1.5}}, progress=False, drop_static=False)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], start_new_session=True)
    deadline = time.time() + 60
    while time.time() < deadline and not list(out_killed.glob("noisy/*/status.json")):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the runner and its worker, mid-way
    proc.wait()
    finished = [p.parent.name for p in out_killed.glob("noisy/*/status.json")]
    assert 1 <= len(finished) < 3
    assert not list(out_killed.rglob("*.tmp"))  # atomic writes: no half-written result left behind
    resumed = run_method(noisy_method, dataset, out_killed, split=None, progress=False, config={"delay": 1.5},
                         drop_static=False)
    assert resumed.skipped == len(finished)
    run_method(noisy_method, dataset, out_clean, split=None, progress=False, drop_static=False)
    a = tables.format_table(tables.summarise(out_killed), "csv")
    b = tables.format_table(tables.summarise(out_clean), "csv")
    assert a == b


def test_cli_run_and_errors(dataset, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "--method", "zero-motion", "--data", str(dataset), "--split", "all", "--keep-static",
                 "--out", str(out), "--no-progress"]) == 0
    assert "3 complete" in capsys.readouterr().out
    assert read_status(out / "zero-motion" / "scene-0103")["status"] == "complete"
    assert main(["run", "--method", "zero-motion", "--data", str(tmp_path / "nope"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope" in err
    assert main(["run", "--method", "zero-motion", "--data", str(dataset), "--out", str(out),
                 "--only", "scene-9999"]) == 2
    assert "scene-9999" in capsys.readouterr().err
    # a sequence outside the requested split is refused, not silently scored as "test"
    assert main(["run", "--method", "zero-motion", "--data", str(dataset), "--out", str(out), "--split", "test",
                 "--only", "scene-0061"]) == 2
    assert "not in split" in capsys.readouterr().err


def test_results_of_another_config_are_redone(dataset, noisy_method, tmp_path):
    out = tmp_path / "results"
    run_method(noisy_method, dataset, out, split=None, progress=False, drop_static=False)
    before = json.loads((out / "noisy" / "scene-0061" / "metrics.json").read_text())["rpe"]["rmse"]
    again = run_method(noisy_method, dataset, out, split=None, progress=False, drop_static=False)
    assert again.skipped == 3
    # results of another config are never skipped as finished: refused, then redone under rerun
    with pytest.raises(ConfigError, match="another key .*config"):
        run_method(noisy_method, dataset, out, split=None, progress=False, config={"sigma": 0.2}, drop_static=False)
    assert json.loads((out / "noisy" / "scene-0061" / "metrics.json").read_text())["rpe"]["rmse"] == before
    changed = run_method(noisy_method, dataset, out, split=None, progress=False, config={"sigma": 0.2}, rerun=True,
                         drop_static=False)
    assert changed.skipped == 0
    after = json.loads((out / "noisy" / "scene-0061" / "metrics.json").read_text())["rpe"]["rmse"]
    assert after > before
    assert read_status(out / "noisy" / "scene-0061")["config_sha256"] != ""


def test_reference_methods(dataset, tmp_path):
    from baselines.reference import ConstantVelocityConfig, run_constant_velocity
    from vobench.data import open_dataset

    seq = open_dataset(dataset).sequence("scene-0061")  # constant speed and yaw rate in the fixture
    res = run_constant_velocity(seq, ConstantVelocityConfig())
    gt = seq.camera().ego_poses
    assert np.allclose(res.estimate.timestamps, gt.timestamps)
    # independent reconstruction: mean twist from matrix logarithms, chained with matrix exponentials
    from scipy.linalg import expm, logm

    dts = np.diff(gt.timestamps)
    rel = [np.linalg.inv(a) @ b for a, b in zip(gt.poses[:-1], gt.poses[1:])]
    mean_hat = np.mean([np.real(logm(r)) / dt for r, dt in zip(rel, dts)], axis=0)
    pose, poses = np.eye(4), [np.eye(4)]
    for dt in dts:
        pose = pose @ expm(mean_hat * dt)
        poses.append(pose)
    assert np.abs(res.estimate.poses - np.array(poses)).max() < 1e-9
    # the fixture drives a circular arc with small roll/pitch wobble: the oracle explains most of it
    from vobench.evaluate import evaluate

    cv = evaluate(gt, res.estimate).stats["rmse"]
    assert cv < 0.1 * np.sqrt(np.mean(np.linalg.norm(np.diff(gt.positions, axis=0), axis=1) ** 2))
    out = tmp_path / "r"
    run_method("zero-motion", dataset, out, split=None, progress=False)
    zero = json.loads((out / "zero-motion" / "scene-0061" / "metrics.json").read_text())
    steps = np.linalg.norm(np.diff(gt.positions, axis=0), axis=1)
    assert zero["rpe"]["rmse"] == pytest.approx(np.sqrt(np.mean(steps**2)), rel=1e-9)


def test_static_sequences_are_dropped_by_default_and_recorded(dataset, noisy_method, tmp_path, capsys):
    out = tmp_path / "results"
    summary = run_method(noisy_method, dataset, out, split=None, progress=False)
    assert summary.counts == {"complete": 2}  # scene-0553 (the parked car, < 1 m) is not run
    run = json.loads((out / "noisy" / "run.json").read_text())
    assert run["static_dropped"] == ["scene-0553"] and run["min_path_length"] == 10.0
    assert "scene-0553" not in run["sequences"] and not (out / "noisy" / "scene-0553").exists()
    assert main(["run", "--method", "zero-motion", "--data", str(dataset), "--split", "all", "--out", str(out),
                 "--only", "scene-0553", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "1 static, path < 10 m, dropped" in err


def test_a_corrupted_metrics_file_is_redone_not_skipped(dataset, tmp_path):
    out = tmp_path / "r"
    run_method("zero-motion", dataset, out, split=None, progress=False)
    metrics = out / "zero-motion" / "scene-0061" / "metrics.json"
    good = metrics.read_text()
    metrics.write_text("{bad")  # damaged after the run
    summary = run_method("zero-motion", dataset, out, split=None, progress=False)
    assert summary.counts == {"complete": 2} and metrics.read_text() == good


def test_status_and_run_files_that_are_not_records_are_redone_not_a_traceback(dataset, tmp_path):
    out = tmp_path / "r"
    run_method("zero-motion", dataset, out, split=None, progress=False)
    method_dir = out / "zero-motion"
    status = method_dir / "scene-0061" / "status.json"
    good = json.loads(status.read_text())
    for bad in ([], 3, "x", {}, {"status": "complete", "key": 3}, {**good, "flags": []}):
        status.write_text(json.dumps(bad))
        summary = run_method("zero-motion", dataset, out, split=None, progress=False)
        # that sequence redone (its record could not say it was finished), the other one skipped
        assert summary.counts == {"complete": 2} and summary.skipped == 1, bad
        assert read_status(method_dir / "scene-0061")["key"] == good["key"]
    assert read_status(method_dir / "scene-0061") is not None
    for bad in ([], 3, {"sequences": 3}, {"sequences": ["scene-0061"], "key": 3}, {"kept": []}):
        (method_dir / "run.json").write_text(json.dumps(bad))
        summary = run_method("zero-motion", dataset, out, split=None, progress=False)
        assert summary.skipped == 2, bad  # the results are current; the run record is written anew
        assert json.loads((method_dir / "run.json").read_text())["key"] == good["key"]
    assert main(["table", "--results", str(out)]) == 0


def test_a_metrics_file_without_its_rpe_is_redone_not_skipped(dataset, tmp_path):
    out = tmp_path / "r"
    run_method("zero-motion", dataset, out, split=None, progress=False)
    metrics = out / "zero-motion" / "scene-0061" / "metrics.json"
    good = metrics.read_text()
    metrics.write_text(json.dumps({k: v for k, v in json.loads(good).items() if k != "rpe"}))
    summary = run_method("zero-motion", dataset, out, split=None, progress=False)
    assert summary.counts == {"complete": 2} and summary.skipped == 1 and metrics.read_text() == good
