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
    assert out.splitlines()[0] == "method,condition,camera,n_sequences,n_nr,n_failed,rmse,max,mean,std,ci_low,ci_high"
    back = pd.read_csv(io.StringIO(out))
    ref = tables.summarise(root)
    assert np.allclose(back.rmse.to_numpy(), ref.rmse.to_numpy(), rtol=1e-5, equal_nan=True)
    assert np.allclose(back.ci_low.to_numpy(), ref.ci_low.to_numpy(), rtol=1e-5, equal_nan=True)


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


def test_every_cell_has_its_bootstrap_interval_and_count(results):
    from vobench import stats

    root, _ = results
    rows = tables.load_results(root)
    summary = tables.summarise(rows, seed=7, resamples=2000)
    a_all = summary.query("method == 'a' and condition == 'all'").iloc[0]
    per_seq = rows.query("method == 'a' and camera == '' and status == 'complete'").rpe_rmse.to_numpy()
    iv = stats.bootstrap_mean(per_seq, seed=7, resamples=2000)
    assert (a_all.ci_low, a_all.ci_high, a_all.n_sequences) == (iv.low, iv.high, len(per_seq))
    assert iv.low < a_all.rmse < iv.high
    assert summary.attrs["ci"] == {"level": 0.95, "resamples": 2000, "seed": 7, "over": "sequences",
                                   "aggregate": "sequence", "metric": "rpe", "part": "trans"}
    md = tables.format_table(summary, "md")
    assert f"{a_all.rmse:.3f} [{iv.low:.3f}, {iv.high:.3f}] / " in md and "(n=4)" in md
    assert "seed 7" in md and "2,000 resamples" in md and "Max is the mean of the per-sequence maxima" in md
    # a one-sequence cell has no interval, and says so
    rain = summary.query("method == 'a' and condition == 'rain'").iloc[0]
    assert rain.n_sequences == 1 and np.isnan(rain.ci_low) and "[n/a]" in md
    # pooled: the block bootstrap of the pooled RMSE over whole sequences
    pooled = tables.summarise(rows, aggregate="pooled", seed=7, resamples=2000)
    p_all = pooled.query("method == 'a' and condition == 'all'").iloc[0]
    errs = list(rows.query("method == 'a' and camera == '' and status == 'complete'").rpe_errors)
    block = stats.block_bootstrap_pooled(errs, seed=7, resamples=2000).rmse
    assert (p_all.ci_low, p_all.ci_high) == (block.low, block.high)
    assert "block bootstrap" in tables.format_table(pooled, "md", aggregate="pooled")
    tex = tables.format_table(summary, "latex")
    assert f"[{iv.low:.3f}, {iv.high:.3f}]" in tex and "(n=4)" in tex


def test_static_sequences_dropped_are_stated_in_the_footnote(results):
    root, _ = results
    (root / "a" / "run.json").write_text(json.dumps({"alignment": "none", "static_dropped": ["scene-0099"]}))
    note = tables.format_table(tables.summarise(root), "md", static_dropped=tables.static_dropped_of(root))
    assert "ground-truth path < 10 m" in note and "1 dropped (scene-0099)" in note
    (root / "a" / "run.json").write_text(json.dumps({"alignment": "none", "static_dropped": []}))
    note = tables.format_table(tables.summarise(root), "md", static_dropped=tables.static_dropped_of(root))
    assert ": 0 dropped; not recorded for orb." in note  # orb's run.json predates the rule


def test_rotation_part_and_its_refusals(results, capsys):
    root, _ = results
    assert main(["table", "--results", str(root), "--part", "rot", "--metric", "ape"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    with pytest.raises(ConfigError, match="unknown part"):
        tables.summarise(root, part="yaw")


# ---------------------------------------------------------------------- failed vs NR, digits, Max label
def test_failed_counted_apart_from_nr(tmp_path):
    rng = np.random.default_rng(0)
    _write_seq(tmp_path, "orb", "scene-0000", "day", "complete", rng.uniform(0, 1, 10))
    _write_seq(tmp_path, "orb", "scene-0001", "day", "NR")
    _write_seq(tmp_path, "orb", "scene-0002", "day", "failed")
    _write_seq(tmp_path, "orb", "scene-0003", "night", "failed")
    s = tables.summarise(tmp_path)
    day = s[s.condition == "day"].iloc[0]
    night = s[s.condition == "night"].iloc[0]
    assert (day.n_sequences, day.n_nr, day.n_failed) == (1, 1, 1)
    assert (night.n_sequences, night.n_nr, night.n_failed) == (0, 0, 1)
    md = tables.format_table(s)
    assert "(n=1, 1 NR, 1 failed)" in md and "| failed (1) |" in md
    assert "failed: the run crashed" in md


@pytest.mark.parametrize("value,text", [(0.0084, "0.0084"), (0.077, "0.077"), (0.531, "0.531"),
                                        (0.00061234, "0.00061"), (10.19, "10.190"), (0.0, "0.000"),
                                        (0.0095, "0.0095"), (0.01, "0.010")])
def test_digits_fit_the_magnitude(value, text):
    assert tables.fmt_number(value) == text


def test_kitti_scale_errors_keep_their_digits(tmp_path):
    """Millimetre-per-frame errors (KITTI RPE ~0.0084 m) print with 2 significant digits, not 0.008."""
    e = np.full(20, 0.0084)
    _write_seq(tmp_path, "orb", "00", "day", "complete", e)
    md = tables.format_table(tables.summarise(tmp_path, resamples=200))
    assert "| 0.0084 [n/a] / 0.0084 / 0.0084±0.0000 (n=1) |" in md  # one sequence: no interval


def test_max_aggregation_stated(results):
    root, _ = results
    seq = tables.format_table(tables.summarise(root, resamples=200), aggregate="sequence")
    pooled = tables.format_table(tables.summarise(root, aggregate="pooled", resamples=200), aggregate="pooled")
    assert "mean of per-sequence Max" in seq and "Max over all pairs" in pooled


def test_kitti_statistics_have_their_own_named_columns(tmp_path, capsys):
    """KITTI t_rel (%) / r_rel (deg/100 m), written by the one writer (schema 2) and read by the one
    reader, land in their own CSV columns; the RPE/APE statistic columns stay RPE/APE's."""
    from vobench.records import ErrorStats, KittiScores, SequenceMetrics, write_metrics

    t_rel, r_rel = [2.0, 4.0, 9.0], [0.5, 1.5, 3.0]
    for k, (t, r) in enumerate(zip(t_rel, r_rel)):
        d = tmp_path / "m" / f"scene-{k:04d}"
        d.mkdir(parents=True)
        (d / "status.json").write_text(json.dumps({"method": "m", "sequence": d.name, "condition": "day",
                                                   "status": "complete", "reason": ""}))
        e = np.full(5, 0.1 * (k + 1))
        rpe = ErrorStats(rmse=float(e[0]), mean=float(e[0]), median=float(e[0]), std=0.0, min=float(e[0]),
                         max=float(e[0]), sse=float(np.sum(e**2)), errors=e, unit="m")
        write_metrics(d / "metrics.json", SequenceMetrics(rpe=rpe, ape=rpe, kitti=KittiScores(t_rel=t, r_rel=r)))
        assert json.loads((d / "metrics.json").read_text())["schema_version"] == 2
    assert main(["table", "--results", str(tmp_path), "--metric", "kitti", "--format", "csv",
                 "--resamples", "200"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == ("method,condition,camera,n_sequences,n_nr,n_failed,t_rel_pct,r_rel_deg_per_100m,"
                                   "ci_low,ci_high")
    day = pd.read_csv(io.StringIO(out)).query("condition == 'day'").iloc[0]
    assert day.t_rel_pct == pytest.approx(np.mean(t_rel), rel=1e-5)  # the CSV keeps 6 significant digits
    assert day.r_rel_deg_per_100m == pytest.approx(np.mean(r_rel), rel=1e-5)
    assert min(t_rel) <= day.ci_low <= day.t_rel_pct <= day.ci_high <= max(t_rel)  # the interval bounds t_rel
    kitti = tables.summarise(tmp_path, metric="kitti", resamples=200)
    assert kitti[["rmse", "max", "mean", "std"]].isna().all().all()  # no KITTI number in the RPE columns
    rpe = tables.summarise(tmp_path, metric="rpe", resamples=200)
    assert rpe[list(tables.KITTI_KEYS)].isna().all().all() and rpe.rmse.iloc[0] == pytest.approx(0.2)
    assert tables.format_table(rpe, "csv").splitlines()[0] == ",".join(tables.CSV_COLUMNS)
    md = tables.format_table(kitti, "md", metric="kitti")
    assert "| 5.00 [" in md and "% / 1.67 deg/100m (n=3)" in md and "t_rel (%) [95 % CI] / r_rel (deg/100 m)" in md


# ---------------------------------------------------------------------- records that are JSON but not records
@pytest.mark.parametrize("content, words", [
    ([], "expected a JSON object"), (3, "expected a JSON object"), ("x", "expected a JSON object"),
    ({}, "no 'status' field"), ({"method": "a", "sequence": "scene-0000"}, "no 'status' field"),
    ({"status": "done"}, "unknown status 'done'"), ({"status": ["complete"]}, "unknown status"),
    ({"status": "complete", "key": []}, "'key' is not an object"),
    ({"status": "complete", "condition": 3}, "'condition' is not a string"),
])
def test_a_status_file_that_is_not_a_record_is_one_line_naming_it(results, capsys, content, words):
    root, _ = results
    status = root / "a" / "scene-0000" / "status.json"
    status.write_text(json.dumps(content))
    for argv in (["table"], ["table", "--by", "camera"], ["compare", "a", "orb"], ["plot", "--out", str(root / "p")]):
        assert main([*argv, "--results", str(root)]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(status) in err and words in err, (argv, err)


@pytest.mark.parametrize("content, words", [
    ([], "expected a JSON object"), (3, "expected a JSON object"), ("x", "expected a JSON object"),
    ({"sequences": 3}, "'sequences' is not a list of sequence names"),
    ({"sequences": [1, 2]}, "'sequences' is not a list of sequence names"),
    ({"sequences": ["scene-0000"], "key": ["method"]}, "'key' is not an object"),
    ({"sequences": ["scene-0000"], "conditions": ["day"]}, "'conditions' is not an object"),
    ({"alignment": ["sim3"]}, "'alignment' is not a string"),
    ({"static_dropped": "scene-0009"}, "'static_dropped' is not a list"),
])
def test_a_run_record_that_is_not_a_record_is_one_line_naming_it(results, capsys, content, words):
    root, _ = results
    run = root / "orb" / "run.json"
    run.write_text(json.dumps(content))
    for argv in (["table"], ["compare", "a", "orb"], ["compare", "--conditions"]):
        assert main([*argv, "--results", str(root)]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(run) in err and words in err, (argv, err)


def test_a_metrics_file_without_its_rpe_is_refused_not_a_finished_result(results, capsys):
    root, _ = results
    metrics = root / "a" / "scene-0000" / "metrics.json"
    record = json.loads(metrics.read_text())
    record.pop("rpe")  # a partial file: the other blocks are there
    metrics.write_text(json.dumps(record))
    for argv in (["table"], ["table", "--metric", "ape"], ["compare", "a", "orb"]):
        assert main([*argv, "--results", str(root)]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(metrics) in err and "no 'rpe' entry" in err, (argv, err)


# ---------------------------------------------------------------------- one dataset per table
def test_results_of_different_datasets_are_refused_not_mixed(dataset, tmp_path, capsys):
    import shutil

    from vobench.runner import run_method

    other = tmp_path / "other"  # the same layout with one table changed: another dataset (another data_sha256)
    shutil.copytree(dataset, other)
    scenes = other / "v1.0-mini" / "scene.json"
    scenes.write_text(scenes.read_text().replace('"description": "', '"description": "copy: ', 1))
    same = tmp_path / "same"  # the same content at another path: the same dataset
    shutil.copytree(dataset, same)
    kw = dict(split=None, progress=False)
    out = tmp_path / "out"
    run_method("zero-motion", dataset, out, **kw)
    run_method("constant-velocity", same, out, **kw)
    assert len(tables.load_results(out)) == 4  # one dataset at two paths: one table
    run_method("constant-velocity", other, out, rerun=True, **kw)
    for argv in (["table"], ["compare", "zero-motion", "constant-velocity"], ["compare", "--all"],
                 ["plot", "--out", str(tmp_path / "p")]):
        assert main([*argv, "--results", str(out)]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "different datasets" in err, (argv, err)
        assert f"zero-motion on {dataset}" in err and f"constant-velocity on {other}" in err, err
    # the robustness table: clean results of one dataset, faulted ones of another
    out = tmp_path / "faulted"
    run_method("zero-motion", dataset, out, **kw)
    run_method("zero-motion", other, out, faults="blackout:cams=CAM_FRONT", fault_name="front-blackout", **kw)
    assert main(["table", "--by", "fault", "--results", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "different datasets" in err and str(other) in err, err
