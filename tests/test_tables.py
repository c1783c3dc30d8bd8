"""Tables from a hand-built results folder: aggregation rules, NR handling, formats."""

import io
import json

import numpy as np
import pandas as pd
import pytest

from vobench import tables
from vobench.cli import main
from vobench.errors import ConfigError


def _write_seq(root, method, name, condition, status, errors=None, cameras=None):
    d = root / method / name
    d.mkdir(parents=True)
    (d / "status.json").write_text(json.dumps({"method": method, "sequence": name, "condition": condition,
                                               "status": status, "reason": "" if status == "complete" else "x"}))
    if status == "complete":
        def block(e):
            e = np.asarray(e, dtype=float)
            return {"rmse": float(np.sqrt(np.mean(e**2))), "max": float(e.max()), "mean": float(e.mean()),
                    "std": float(e.std()), "median": float(np.median(e)), "min": float(e.min()),
                    "sse": float(np.sum(e**2)), "n": len(e), "errors": e.tolist()}
        metrics = {"rpe": block(errors), "ape": block(errors * 2), "kitti": {"t_rel": 1.5, "r_rel": 0.2}}
        if cameras:
            metrics["cameras"] = {c: {"rpe": block(e), "ape": block(e)} for c, e in cameras.items()}
        (d / "metrics.json").write_text(json.dumps(metrics))


@pytest.fixture
def results(tmp_path):
    rng = np.random.default_rng(3)
    errs = {}
    for k, cond in enumerate(["day", "day", "rain", "night"]):
        name = f"scene-{k:04d}"
        errs[("a", name)] = rng.uniform(0, 1, size=10 + 5 * k)
        _write_seq(tmp_path, "a", name, cond, "complete", errs[("a", name)],
                   cameras={"CAM_FRONT": rng.uniform(0, 2, 8), "CAM_BACK": rng.uniform(0, 3, 8)})
        if cond == "night":
            _write_seq(tmp_path, "orb", name, cond, "NR")
        else:
            errs[("orb", name)] = rng.uniform(0, 5, size=12)
            _write_seq(tmp_path, "orb", name, cond, "complete", errs[("orb", name)])
    (tmp_path / "orb" / "run.json").write_text(json.dumps({"alignment": "sim3"}))
    return tmp_path, errs


def test_sequence_aggregation_averages_per_sequence_statistics(results):
    root, errs = results
    s = tables.summarise(root, by="condition")
    day = s[(s.method == "a") & (s.condition == "day")].iloc[0]
    per_seq = [errs[("a", "scene-0000")], errs[("a", "scene-0001")]]
    assert day.n_sequences == 2 and day.n_nr == 0
    assert day.rmse == pytest.approx(np.mean([np.sqrt(np.mean(e**2)) for e in per_seq]), rel=1e-12)
    assert day["max"] == pytest.approx(np.mean([e.max() for e in per_seq]), rel=1e-12)
    assert day["std"] == pytest.approx(np.mean([e.std() for e in per_seq]), rel=1e-12)


def test_pooled_aggregation_uses_all_pairs(results):
    root, errs = results
    s = tables.summarise(root, by="condition", aggregate="pooled")
    row = s[(s.method == "a") & (s.condition == "all")].iloc[0]
    pooled = np.concatenate([v for (m, _), v in errs.items() if m == "a"])
    assert row.rmse == pytest.approx(np.sqrt(np.mean(pooled**2)), rel=1e-12)
    assert row["max"] == pytest.approx(pooled.max(), rel=1e-12)
    assert row["mean"] == pytest.approx(pooled.mean(), rel=1e-12)


def test_nr_sequences_are_excluded_and_counted(results):
    root, errs = results
    s = tables.summarise(root, by="condition")
    night = s[(s.method == "orb") & (s.condition == "night")].iloc[0]
    assert night.n_sequences == 0 and night.n_nr == 1 and np.isnan(night.rmse)
    allrow = s[(s.method == "orb") & (s.condition == "all")].iloc[0]
    assert allrow.n_sequences == 3 and allrow.n_nr == 1
    expected = np.mean([np.sqrt(np.mean(v**2)) for (m, _), v in errs.items() if m == "orb"])
    assert allrow.rmse == pytest.approx(expected, rel=1e-12)
    md = tables.format_table(s, "md", alignments=tables.alignments_of(root))
    assert "NR (1)" in md and "Sim(3)" in md


def test_split_restricts_to_one_condition(results):
    root, _ = results
    s = tables.summarise(root, split="night")
    assert set(s.condition) == {"night"}


def test_camera_table_has_fused_row(results):
    root, _ = results
    s = tables.summarise(root, by="camera")
    assert set(s[s.method == "a"].camera) == {"CAM_FRONT", "CAM_BACK", ""}
    assert "FUSED" in tables.format_table(s, "md")


def test_csv_header_and_roundtrip(results, capsys):
    root, _ = results
    assert main(["table", "--results", str(root), "--format", "csv"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "method,condition,camera,n_sequences,n_nr,rmse,max,mean,std"
    back = pd.read_csv(io.StringIO(out))
    ref = tables.summarise(root)
    assert np.allclose(back.rmse.to_numpy(), ref.rmse.to_numpy(), rtol=1e-5, equal_nan=True)


def test_latex_and_kitti_formats(results):
    root, _ = results
    tex = tables.format_table(tables.summarise(root, metric="kitti"), "latex", metric="kitti")
    assert r"\begin{tabular}" in tex and "1.50" in tex


def test_bad_options(results, capsys):
    root, _ = results
    with pytest.raises(ConfigError):
        tables.summarise(root, metric="nope")
    assert main(["table", "--results", str(root / "missing")]) == 2
    assert "results folder not found" in capsys.readouterr().err
