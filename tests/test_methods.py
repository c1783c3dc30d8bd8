"""The method contract and registry: the README's worked plugin example installed as a user would
(an entry point of a distribution on sys.path, and the package.module:Class form) and run through
`vobench run`, `vobench table` and `vobench plot`; registration errors; the built-ins use the
same contract."""

from __future__ import annotations

import copy
import importlib
import inspect
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from vobench import methods  # noqa: E402
from vobench.cli import main  # noqa: E402
from vobench.errors import ConfigError  # noqa: E402
from vobench.method_api import Alignment, Method, MethodResult  # noqa: E402

README = Path(__file__).resolve().parents[1] / "README.md"
MOVING = ("scene-0061", "scene-0103")  # the fixture's static scene-0553 is dropped by the protocol


def example_source() -> str:
    """The README's plugin example (the python block after ``<!-- plugin-example -->``)."""
    text = README.read_text()
    match = re.search(r"<!-- plugin-example -->\s*```python\n(.*?)```", text, re.S)
    assert match, "README.md lost its plugin example"
    return match.group(1)


@pytest.fixture
def clean_registry(monkeypatch):
    """A private copy of the registry, with plugins not yet loaded (restored afterwards)."""
    monkeypatch.setattr(methods, "REGISTRY", dict(methods.REGISTRY))
    monkeypatch.setattr(methods, "_plugins_loaded", False)
    for name in [m for m in sys.modules if m == "my_vo"]:
        monkeypatch.delitem(sys.modules, name)
    return methods.REGISTRY


def install(site: Path, entry_point: bool) -> None:
    """Put the README's my_vo.py on ``site``, optionally with an installed distribution's metadata
    declaring it in the ``vobench.methods`` entry-point group (what `pip install` of a package
    with the README's pyproject snippet writes)."""
    site.mkdir(parents=True, exist_ok=True)
    (site / "my_vo.py").write_text(example_source())
    if entry_point:
        dist = site / "my_vo_plugin-0.1.dist-info"
        dist.mkdir()
        (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-vo-plugin\nVersion: 0.1\n")
        (dist / "entry_points.txt").write_text("[vobench.methods]\nstraight = my_vo:StraightAhead\n")
    importlib.invalidate_caches()


def cli(args, capsys):
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def evo_rpe(seq_dir) -> float:
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(seq_dir / "groundtruth.tum"))
    est = file_interface.read_tum_trajectory_file(str(seq_dir / "estimate.tum"))
    ref, est = sync.associate_trajectories(ref, est, max_diff=1e-4)  # alignment none: RPE unaligned
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1.0, metrics.Unit.frames)
    rpe.process_data((copy.deepcopy(ref), copy.deepcopy(est)))
    return rpe.get_statistic(metrics.StatisticsType.rmse)


def check_results(out: Path, capsys) -> None:
    """The plugin's results: scored as evo scores the saved files, and in `vobench table`."""
    run = json.loads((out / "straight" / "run.json").read_text())
    assert run["method_class"] == "my_vo:StraightAhead" and run["alignment"] == "none"
    assert run["config"] == {"speed": 10.0} and sorted(run["sequences"]) == sorted(MOVING)
    rmses = []
    for name in MOVING:
        d = out / "straight" / name
        status = json.loads((d / "status.json").read_text())
        assert status["status"] == "complete" and status["frames_matched"] == status["frames_expected"] == 13
        stored = json.loads((d / "metrics.json").read_text())
        assert stored["schema_version"] == 2
        assert stored["rpe"]["rmse"] == pytest.approx(evo_rpe(d), rel=1e-9)
        rmses.append(stored["rpe"]["rmse"])
    rc, text, err = cli(["table", "--results", out], capsys)
    assert rc == 0, err
    row = next(line for line in text.splitlines() if line.startswith("| straight |"))
    assert f"{np.mean(rmses):.3f}" in row.split("|")[-2] and "(n=2)" in row  # the "all" cell
    assert "straight: metric scale predicted by the method" in text and "every frame: straight (26)" in text


def test_readme_example_installed_as_an_entry_point_runs_through_run_table_and_plot(
        dataset, tmp_path, monkeypatch, clean_registry, capsys):
    site = tmp_path / "site"
    install(site, entry_point=True)
    monkeypatch.syspath_prepend(str(site))
    out = tmp_path / "results"
    rc, text, err = cli(["run", "--method", "straight", "--data", dataset, "--split", "all", "--out", out,
                         "--no-progress"], capsys)
    assert rc == 0, err
    assert "straight: 2 sequences (2 complete" in text
    assert type(methods.get_method("straight")).__module__ == "my_vo"  # found through the entry point
    check_results(out, capsys)
    rc, text, err = cli(["plot", "--results", out, "--out", tmp_path / "plots"], capsys)
    assert rc == 0, err
    assert (tmp_path / "plots" / "trajectory_scene-0061.png").stat().st_size > 0


def test_readme_example_by_module_path_without_installing(dataset, tmp_path, monkeypatch, clean_registry, capsys):
    site = tmp_path / "site"
    install(site, entry_point=False)
    monkeypatch.syspath_prepend(str(site))
    rc, _, err = cli(["run", "--method", "straight", "--data", dataset, "--split", "all", "--out", tmp_path / "x",
                      "--no-progress"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "unknown method 'straight'" in err  # not installed: no entry point
    out = tmp_path / "results"
    rc, _, err = cli(["run", "--method", "my_vo:StraightAhead", "--data", dataset, "--split", "all", "--out", out,
                      "--no-progress", "--workers", "2"], capsys)
    assert rc == 0, err
    check_results(out, capsys)


def test_bad_plugins_are_refused_in_one_line(tmp_path, monkeypatch, clean_registry, capsys):
    site = tmp_path / "site"
    install(site, entry_point=False)
    monkeypatch.syspath_prepend(str(site))
    (site / "bad_vo.py").write_text(
        "from dataclasses import dataclass\nfrom vobench.method_api import Method\n"
        "@dataclass\nclass C:\n    x: int = 1\n"
        "class NoRun(Method):\n    name = 'norun'\n    config_class = C\n"
        "class NoConfig(Method):\n    name = 'noconfig'\n    def run(self, s, c, ctx): pass\n"
        "class Clash(Method):\n    name = 'orb'\n    config_class = C\n    def run(self, s, c, ctx): pass\n"
        "class BadAlign(Method):\n    name = 'badalign'\n    config_class = C\n    alignment = 'scale'\n"
        "    def run(self, s, c, ctx): pass\n"
        "class NotAMethod:\n    name = 'x'\n")
    importlib.invalidate_caches()
    for target, message in (("bad_vo:NoRun", "does not implement run"), ("bad_vo:NoConfig", "no config_class"),
                            ("bad_vo:Clash", "is taken by vobench.builtin_methods.Orb"),
                            ("bad_vo:BadAlign", "alignment must be one of sim3, se3, none"),
                            ("bad_vo:NotAMethod", "is not a vobench.method_api.Method"),
                            ("bad_vo:Missing", "bad_vo has no 'Missing'"), ("no_such_module:X", "not found")):
        rc, _, err = cli(["run", "--method", target, "--data", tmp_path, "--out", tmp_path / "r"], capsys)
        assert rc == 2 and err.count("\n") == 1 and message in err and "Traceback" not in err, (target, err)
    # an entry point whose name is not the method's name
    dist = site / "bad_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: bad-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[vobench.methods]\nstraight-ahead = my_vo:StraightAhead\n")
    importlib.invalidate_caches()
    monkeypatch.setattr(methods, "_plugins_loaded", False)  # `vobench run --help` text loaded them already
    with pytest.raises(ConfigError, match="entry point's name must be the method's name"):
        methods.get_method("anything")


def test_every_builtin_method_is_registered_through_the_contract():
    from vobench import runner
    from vobench.builtin_methods import BUILTIN_METHODS

    names = [cls.name for cls in BUILTIN_METHODS]
    assert methods.available_methods()[: len(names)] == names
    for cls in BUILTIN_METHODS:
        method = methods.get_method(cls.name)
        assert type(method) is cls and isinstance(method, Method) and type(method).run is not Method.run
        assert Alignment(method.alignment) in Alignment
    # the runner knows no method: no signature inspection, no attribute probing of method modules
    source = inspect.getsource(runner)
    assert "inspect" not in source and "presets" not in source and "getattr(mod" not in source
    ekf = methods.get_method("ekf")
    assert ekf.depends_on == "mcfusion" and [a.path for a in ekf.artifacts] == ["mcfusion/fusion/best.pt",
                                                                                "ekf/config.json"]
    assert methods.get_method("orb").alignment == Alignment.SIM3 and not methods.get_method("orb").needs_checkpoint


def test_method_result_validates_its_counts():
    with pytest.raises(ValueError, match="exceeds frames_total"):
        MethodResult(None, "complete", frames_total=29, frames_tracked=177)
    with pytest.raises(ValueError, match="status must be one of complete, NR, failed"):
        MethodResult(None, "done")
    with pytest.raises(ValueError, match=">= 0"):
        MethodResult(None, "NR", frames_total=-1)
    assert MethodResult(None, "NR", frames_total=3).status == "NR"


def test_readme_example_by_module_path_runs_through_benchmark(tiny_benchmark, tmp_path, monkeypatch,
                                                              clean_registry, capsys):
    """`vobench benchmark --methods package.module:Class` on the tiny benchmark's data: the plugin
    is run on the test split, scored as evo scores its saved files, and in the written tables."""
    config, _ = tiny_benchmark
    site = tmp_path / "site"
    install(site, entry_point=False)
    monkeypatch.syspath_prepend(str(site))
    out, runs = tmp_path / "results", tmp_path / "runs"
    rc, _, err = cli(["benchmark", "--data", config.data, "--results", out, "--runs", runs, "--methods", "strait",
                      "--no-progress"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "unknown method 'strait'" in err  # a typo is refused, not skipped
    rc, text, err = cli(["benchmark", "--data", config.data, "--results", out, "--runs", runs,
                         "--methods", "my_vo:StraightAhead", "--no-progress"], capsys)
    assert rc == 0, err
    record = json.loads((out / "benchmark.json").read_text())
    assert "run straight" in record["stages"] and not any(s.startswith(("fit", "pretrain")) for s in record["stages"])
    run = json.loads((out / "straight" / "run.json").read_text())
    assert run["method_class"] == "my_vo:StraightAhead" and run["split"] == "test" and run["sequences"]
    rmses = []
    for name in run["sequences"]:
        stored = json.loads((out / "straight" / name / "metrics.json").read_text())
        assert stored["rpe"]["rmse"] == pytest.approx(evo_rpe(out / "straight" / name), rel=1e-9)
        rmses.append(stored["rpe"]["rmse"])
    row = next(line for line in (out / "tables" / "table2_rpe.md").read_text().splitlines()
               if line.startswith("| straight |"))
    assert f"{np.mean(rmses):.3f}" in row.split("|")[-2] and f"(n={len(rmses)})" in row
    assert (out / "plots" / "rpe_by_condition.png").stat().st_size > 0
