"""The plotting notebooks execute against a tiny run, so they never rot, and write their figures
where VOBENCH_FIGURES says, never into the results tree."""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tiny_benchmark, monkeypatch, tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    config, _ = tiny_benchmark
    monkeypatch.setenv("VOBENCH_RESULTS", str(config.results))
    monkeypatch.setenv("VOBENCH_DATA", str(config.data))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("VOBENCH_FIGURES", str(tmp_path / "figures"))
    nb = nbformat.read(path, as_version=4)
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    written = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    assert written, "the notebook drew no figure"
    assert not (config.results / "plots" / "notebook").exists()
