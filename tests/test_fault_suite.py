"""`vobench benchmark --faults` on the tiny benchmark: every method rerun under each fault set of a
(reduced) suite, each method's defined behaviour when the front camera is missing or blacked out,
the robustness tables and figure, and `vobench table --by fault`."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import pytest

#: one fault keeps the added test time small (each method and fault starts a worker per sequence);
#: the table's arithmetic under several faults is tested on cheap runs in tests/test_faults.py
SUITE = {"front-missing": "missing:cams=CAM_FRONT"}
#: DeepVO left out to keep the added test time small (~50 s on 2 busy cores): it takes the same
#: missing-camera path as ORB and zero-motion (CameraMissingError -> NR, tests/test_faults.py)
METHODS = ("zero-motion", "orb", "mcfusion", "ekf")


@pytest.fixture(scope="module")
def fault_run(tiny_benchmark, tmp_path_factory):
    """The tiny benchmark's results copied, then the benchmark again with ``faults=SUITE`` (the
    clean runs are all skipped as finished; the fault sets run)."""
    from vobench.benchmark import run_benchmark

    config, _ = tiny_benchmark
    results = tmp_path_factory.mktemp("fault_suite") / "results"
    shutil.copytree(config.results, results)
    before = {p: p.read_bytes() for p in results.glob("*/*/status.json")}
    cfg = dataclasses.replace(config, results=results, faults=SUITE, methods=METHODS)
    record = run_benchmark(cfg, progress=False, log=lambda *_: None)
    return cfg, record, before


def _statuses(results, fault, method):
    return {p.parent.name: json.loads(p.read_text())
            for p in (results / "faults" / fault / method).glob("*/status.json")}


def test_every_method_ran_under_every_fault_and_clean_results_were_untouched(fault_run):
    cfg, record, before = fault_run
    clean = json.loads((cfg.results / "orb" / "run.json").read_text())["sequences"]
    for fault, spec in SUITE.items():
        for method in METHODS:
            run = json.loads((cfg.results / "faults" / fault / method / "run.json").read_text())
            assert run["fault"]["spec"] == spec and run["fault"]["name"] == fault and run["sequences"] == clean
            sts = _statuses(cfg.results, fault, method)
            assert set(sts) == set(clean) and all(s["key"]["fault"] == f"{spec};seed=0" for s in sts.values())
            assert record["stages"][f"fault {fault} {method}"]["seconds"] >= 0
    assert {p: p.read_bytes() for p in cfg.results.glob("*/*/status.json")} == before


def test_defined_behaviour_when_the_front_camera_is_missing(fault_run):
    cfg, _, _ = fault_run
    for method in ("zero-motion", "orb"):  # single-camera: their camera is gone
        for st in _statuses(cfg.results, "front-missing", method).values():
            assert st["status"] == "NR" and "CAM_FRONT is missing" in st["reason"], (method, st["reason"])
    for method in ("mcfusion", "ekf"):  # masked; the fusion runs on the first present camera's clock
        for name, st in _statuses(cfg.results, "front-missing", method).items():
            assert st["status"] == "complete", (method, st.get("reason"))
            assert st["reference_camera"] != "CAM_FRONT" and st["fault_effects"]["CAM_FRONT"] == {"missing": True}
            if method == "mcfusion":
                assert "CAM_FRONT" not in st["info"]["own_pairs"] or st["info"]["own_pairs"]["CAM_FRONT"] == 0


def test_robustness_tables_and_figure(fault_run, capsys):
    from vobench import robustness
    from vobench.cli import main

    cfg, _, _ = fault_run
    for name in ("robustness_rpe.md", "robustness_rpe_rot.md", "robustness.csv", "robustness_overview_rpe.md",
                 "robustness_overview_rpe_rot.md"):
        assert "front-missing" in (cfg.results / "tables" / name).read_text()
    assert (cfg.results / "plots" / "degradation.png").is_file()
    summary = robustness.summarise_faults(cfg.results, resamples=200)
    every = summary[summary["condition"] == "all"].set_index(["method", "part"])
    n = len(json.loads((cfg.results / "mcfusion" / "run.json").read_text())["sequences"])
    for method in ("mcfusion", "ekf"):  # masked, so every sequence has a ratio
        assert every.loc[(method, "trans"), "n_sequences"] == n and every.loc[(method, "trans"), "n_lost"] == 0
        assert 0 < every.loc[(method, "trans"), "ratio"] < 10
    assert every.loc[("zero-motion", "trans"), "n_lost"] == n and math.isnan(every.loc[("zero-motion", "rot"), "ratio"])
    rc = main(["table", "--by", "fault", "--results", str(cfg.results), "--resamples", "200"])
    out = capsys.readouterr().out
    assert rc == 0 and "| fault | method | condition |" in out and "| front-missing | zero-motion | all | 0 |" in out
    rc = main(["table", "--by", "fault", "--results", str(cfg.results), "--metric", "ape"])
    assert rc == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1


def test_cli_benchmark_faults_runs_the_standard_suite(monkeypatch):
    from vobench import benchmark
    from vobench.cli import main
    from vobench.faults import STANDARD_SUITE, standard_suite

    seen = {}
    monkeypatch.setattr(benchmark, "run_benchmark", lambda cfg, progress=True: seen.setdefault("cfg", cfg))
    assert main(["benchmark", "--quick", "--faults", "--fault-seed", "4", "--no-progress"]) == 0
    assert seen["cfg"].faults == STANDARD_SUITE and seen["cfg"].fault_seed == 4
    suite = {f.name: f for f in standard_suite()}
    assert set(suite) >= {"front-blackout-half", "random-camera-missing", "noise-all", "front-occluder", "drop-20pct"}
    assert suite["front-blackout-half"].spec == "blackout:cams=CAM_FRONT:t=0.5-1"
    assert suite["drop-20pct"].faults[0].params["rate"] == 0.2
