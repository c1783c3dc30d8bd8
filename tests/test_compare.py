"""`vobench compare` and vobench.comparison on a hand-built results folder: the numbers equal scipy
on the same per-sequence vectors, unpaired sequences are listed, condition effects, bad input."""

from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from vobench import comparison
from vobench.cli import main


def _write(root, method, name, condition, status, rmse=None, rot=None, flags=None):
    d = root / method / name
    d.mkdir(parents=True)
    (d / "status.json").write_text(json.dumps({"method": method, "sequence": name, "condition": condition,
                                               "status": status, "flags": flags or {}}))
    if status == "complete":
        def block(v):
            return {"rmse": v, "max": 2 * v, "mean": 0.8 * v, "std": 0.3 * v, "errors": [v] * 4}
        (d / "metrics.json").write_text(json.dumps({"rpe": block(rmse), "rpe_rot": block(rot if rot else rmse / 10),
                                                    "ape": block(3 * rmse)}))


@pytest.fixture
def results(tmp_path):
    rng = np.random.default_rng(0)
    vals = {}
    for k in range(12):
        name, cond = f"scene-{k:04d}", ("day", "rain", "night")[k % 3]
        b = rng.uniform(0.1, 0.3)
        a = b - 0.05 + rng.normal(0, 0.01)
        vals[name] = (a, b, cond)
        _write(tmp_path, "mcfusion", name, cond, "complete", a, flags={"route": f"route-{k // 3}"})
        if k == 4:
            _write(tmp_path, "orb", name, cond, "NR")  # NR on one side
        elif k != 7:  # scene-0007: orb never ran it
            _write(tmp_path, "orb", name, cond, "complete", b, flags={"route": f"route-{k // 3}"})
    return tmp_path, vals


def test_compare_numbers_equal_scipy_and_unpaired_sequences_are_listed(results, capsys):
    root, vals = results
    found = {c.condition: c for c in comparison.compare(root, "mcfusion", "orb", seed=5)}
    assert list(found) == ["day", "rain", "night", "all"]
    paired = [n for n in sorted(vals) if n not in ("scene-0004", "scene-0007")]
    a = np.array([vals[n][0] for n in paired])
    b = np.array([vals[n][1] for n in paired])
    res = found["all"].result
    assert res.sequences == tuple(paired) and res.n == 10
    assert res.difference.estimate == pytest.approx(np.mean(a - b))
    assert res.p_wilcoxon == pytest.approx(sps.wilcoxon(a, b).pvalue)
    ci = sps.bootstrap((a - b,), np.mean, n_resamples=10_000, method="percentile",
                       random_state=np.random.default_rng(5)).confidence_interval
    assert (res.difference.low, res.difference.high) == pytest.approx((ci.low, ci.high))
    assert res.verdict == "mcfusion ahead" and res.wins == 10
    assert found["all"].missing == {"scene-0004": "orb: NR", "scene-0007": "orb: not run"}
    assert found["rain"].missing == {"scene-0004": "orb: NR", "scene-0007": "orb: not run"}
    assert found["day"].missing == {}
    # the CLI says the same, and lists them
    assert main(["compare", "mcfusion", "orb", "--results", str(root), "--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert "| mcfusion | orb | all | 10 |" in out and "mcfusion ahead" in out
    assert "scene-0004 (orb: NR)" in out and "scene-0007 (orb: not run)" in out
    assert main(["compare", "mcfusion", "orb", "--results", str(root), "--format", "csv", "--seed", "5"]) == 0
    frame = pd.read_csv(io.StringIO(capsys.readouterr().out))
    row = frame[frame.condition == "all"].iloc[0]
    assert row.ci_low == pytest.approx(ci.low, rel=1e-5) and row.p_wilcoxon == pytest.approx(res.p_wilcoxon, rel=1e-5)
    assert "scene-0007 (orb: not run)" in row.unpaired
    assert main(["compare", "mcfusion", "orb", "--results", str(root), "--format", "latex"]) == 0
    assert r"\begin{tabular}" in capsys.readouterr().out


def test_compare_all_and_rotation(results, capsys):
    root, _ = results
    assert main(["compare", "--all", "--results", str(root), "--part", "rot"]) == 0
    out = capsys.readouterr().out
    assert "RPE rotation" in out and out.count("| orb | mcfusion |") == 4  # table order: orb first
    rot = {c.condition: c for c in comparison.compare(root, "mcfusion", "orb", part="rot")}["all"].result
    trans = {c.condition: c for c in comparison.compare(root, "mcfusion", "orb")}["all"].result
    assert rot.difference.estimate == pytest.approx(trans.difference.estimate / 10)


def test_condition_effects_pair_over_routes_when_the_data_have_them(results, capsys):
    root, vals = results
    effects = {(e.a, e.b): e for e in comparison.condition_effects(root, "mcfusion")}
    e = effects[("day", "rain")]
    assert e.paired and e.keys == tuple(f"route-{i}" for i in range(4)) and e.test == "wilcoxon signed-rank"
    day = {f"route-{int(n[-4:]) // 3}": v[0] for n, v in vals.items() if v[2] == "day"}
    rain = {f"route-{int(n[-4:]) // 3}": v[0] for n, v in vals.items() if v[2] == "rain"}
    assert e.difference.estimate == pytest.approx(np.mean([rain[k] - day[k] for k in day]))
    unpaired = comparison.condition_effects(tables_frame(root), "mcfusion")  # a frame has no keys
    assert not any(u.paired for u in unpaired) and {u.test for u in unpaired} == {"mann-whitney u"}
    assert main(["compare", "--conditions", "mcfusion", "--results", str(root)]) == 0
    assert "rain - day" in capsys.readouterr().out


def tables_frame(root):
    from vobench import tables

    return tables.load_results(root)


def test_bad_input_is_one_line_and_exit_2(results, capsys):
    root, _ = results
    for argv in (["compare", "mcfusion", "--results", str(root)],
                 ["compare", "mcfusion", "nope", "--results", str(root)],
                 ["compare", "mcfusion", "mcfusion", "--results", str(root)],
                 ["compare", "mcfusion", "orb", "--all", "--results", str(root)],
                 ["compare", "mcfusion", "orb", "--metric", "ape", "--part", "rot", "--results", str(root)],
                 ["compare", "mcfusion", "orb", "--results", str(root / "missing")]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("vobench compare: error:"), (argv, err)
