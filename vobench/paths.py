"""Default locations: the embedded default dataset and the results folder.

``VOBENCH_DATA`` overrides the default dataset folder (else ``./data/default`` under the current
directory, where ``vobench benchmark`` renders it); ``VOBENCH_RESULTS`` the results folder
(else ``./results``); ``VOBENCH_RUNS`` the fitted artifacts (else ``./runs``);
``VOBENCH_SHARED_DATA`` the folder of real data excerpts that tests and benchmarks use when present
(else ``../shared/data`` beside the repository).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["default_data_dir", "default_results_dir", "default_runs_dir", "shared_data_dir"]


def default_data_dir() -> Path:
    return Path(os.environ.get("VOBENCH_DATA", "data/default"))


def default_results_dir() -> Path:
    return Path(os.environ.get("VOBENCH_RESULTS", "results"))


def default_runs_dir() -> Path:
    """Where fitted artifacts (checkpoints, tuned configs) live: ``$VOBENCH_RUNS``, else ``./runs``
    (where ``vobench benchmark`` trains)."""
    return Path(os.environ.get("VOBENCH_RUNS", "runs"))


def shared_data_dir() -> Path:
    """Real data excerpts (KITTI 06, a nuScenes sample, ...); may be absent outside this workplace."""
    base = os.environ.get("VOBENCH_SHARED_DATA")
    return Path(base) if base else Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
