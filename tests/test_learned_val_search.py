"""``benchmarks/learned_val_search.py``: MC-Fusion's stage 2 trained alone on fixed arms (fresh and
resumed), the report's best epochs against the histories, and its refusals."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("learned_val_search", ROOT / "benchmarks" / "learned_val_search.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _history(path: Path, trans: list[float]) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    rows = [{"epoch": i + 1, "seconds": 10.0, "val_rpe_trans_rmse": t, "val_rpe_rot_rmse": 1.0 + i}
            for i, t in enumerate(trans)]
    (path / "history.json").write_text(json.dumps(rows))
    return path


def test_report_takes_the_best_epoch_within_max_epochs(tmp_path):
    search = _script()
    run = _history(tmp_path / "a", [0.5, 0.3, 0.4, 0.2])
    rows = search.report_rows([("a", run)])
    assert rows[2] == "| a | 4 | 4 | 0.2000 | 4.0000 | 0.2000 / 4.0000 | 40 |"
    rows = search.report_rows([("a", run)], max_epochs=3)  # epoch 4 not counted
    assert rows[2] == "| a | 3 | 2 | 0.3000 | 2.0000 | 0.4000 / 3.0000 | 30 |"


def test_report_on_the_committed_deepvo_history_matches_its_minimum():
    path = ROOT / "results" / "training" / "deepvo"
    if not (path / "history.json").is_file():
        pytest.skip("no committed training history in this checkout")
    history = json.loads((path / "history.json").read_text())
    best = min(history, key=lambda h: h["val_rpe_trans_rmse"])
    row = _script().report_rows([("default", path)])[2].split(" | ")
    assert int(row[2]) == best["epoch"] and float(row[3]) == pytest.approx(best["val_rpe_trans_rmse"], abs=5e-5)


def test_refusals(tmp_path, capsys):
    search = _script()
    with pytest.raises(SystemExit, match="history.json"):
        search.report_rows([("missing", tmp_path / "none")])
    with pytest.raises(SystemExit, match="no epoch has val_rpe_trans_rmse"):
        (tmp_path / "b").mkdir()
        (tmp_path / "b" / "history.json").write_text(json.dumps([{"epoch": 1}]))
        search.report_rows([("b", tmp_path / "b")])
    with pytest.raises(SystemExit, match="not on test"):
        search.train_fusion("d", tmp_path / "o", stage2=None, overrides={}, epochs=1, resume=True, val_split="test")
    with pytest.raises(SystemExit):
        search.main(["fusion", "--data", "d", "--out", str(tmp_path / "o")])  # neither --stage2 nor --resume
    assert "--stage2" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="expected FIELD=VALUE"):
        search._parse_set(["lr"])
    assert search._parse_set(["lr=0.001", "name=x"]) == {"lr": 0.001, "name": "x"}


def _arms_state(checkpoint: Path) -> dict:
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)["model"]
    return {k: v for k, v in state.items() if k.startswith("arms.")}


def test_stage_two_alone_keeps_the_arms_and_resumes_the_same_run(tiny_benchmark, tmp_path):
    """A fresh stage 2 from the stored config trains the fusion only (the arms' weights stay those
    of the stage-1 checkpoint) with the override applied; a copied run resumed to one more epoch
    repeats its first epoch exactly."""
    config, _ = tiny_benchmark
    search = _script()
    stage2 = config.runs / "mcfusion" / "fusion"
    stored = json.loads((stage2 / "run.json").read_text())["config"]
    fresh = tmp_path / "lr"
    search.train_fusion(str(config.data), fresh, stage2=stage2, overrides={"lr": 1e-3}, epochs=1, resume=False)
    record = json.loads((fresh / "run.json").read_text())["config"]
    assert record["lr"] == 1e-3 and record["stage"] == "fusion"
    assert record["arms_checkpoint"] == stored["arms_checkpoint"]
    arms, trained = _arms_state(Path(stored["arms_checkpoint"])), _arms_state(fresh / "best.pt")
    assert arms.keys() == trained.keys() and arms
    assert all(torch.equal(arms[k], trained[k]) for k in arms)
    assert len(json.loads((fresh / "history.json").read_text())) == 1

    resumed = tmp_path / "resumed"
    shutil.copytree(stage2, resumed)
    before = json.loads((stage2 / "history.json").read_text())
    search.train_fusion(str(config.data), resumed, stage2=None, overrides={}, epochs=len(before) + 1, resume=True)
    after = json.loads((resumed / "history.json").read_text())
    assert len(after) == len(before) + 1 and after[: len(before)] == before
