"""The committed ``results/`` as a user gets them: the fault runs hold what re-scores and
tabulates them, and ``vobench table --by fault`` on them reproduces the committed robustness
tables."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from vobench import robustness

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
#: what a committed fault run keeps per sequence (the rest is ignored by .gitignore)
KEPT = {"estimate.tum", "metrics.json", "status.json"}


def _committed(under: str) -> list:
    try:
        out = subprocess.run(["git", "ls-files", under], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [Path(line) for line in out.splitlines()]


def test_committed_fault_runs_keep_estimates_metrics_and_status_only():
    files = _committed("results/faults")
    if not files:
        pytest.skip("no committed fault results in this checkout")
    per_method = {}
    for path in files:
        parts = path.relative_to("results/faults").parts  # <fault>/<method>/run.json | <fault>/<method>/<seq>/<file>
        assert len(parts) in (3, 4), path
        if len(parts) == 3:
            assert parts[2] == "run.json", path
            continue
        per_method.setdefault(parts[:2], {}).setdefault(parts[2], set()).add(parts[3])
    for (fault, method), sequences in per_method.items():
        assert (RESULTS / "faults" / fault / method / "run.json").is_file()
        for name, kept in sequences.items():
            # NR / failed sequences have no estimate
            assert {"metrics.json", "status.json"} <= kept <= KEPT or kept == {"status.json"}, (fault, method, name)


def test_table_by_fault_reproduces_the_committed_robustness_tables():
    if not (RESULTS / "tables" / "robustness_rpe.md").is_file() or not robustness.fault_names(RESULTS):
        pytest.skip("no committed fault results in this checkout")
    summary = robustness.summarise_faults(RESULTS)
    for part, stem in (("trans", "rpe"), ("rot", "rpe_rot")):
        committed = (RESULTS / "tables" / f"robustness_{stem}.md").read_text()
        assert robustness.format_fault_table(summary, "md", part) == committed
    assert robustness.format_fault_table(summary, "csv") == (RESULTS / "tables" / "robustness.csv").read_text()
    for part, stem in (("trans", "rpe"), ("rot", "rpe_rot")):
        committed = (RESULTS / "tables" / f"robustness_overview_{stem}.md").read_text()
        assert robustness.format_fault_overview(summary, part) == committed
