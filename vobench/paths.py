"""Default locations: the embedded default dataset and the results folder.

``VOBENCH_DATA`` overrides the default dataset folder (else ``./data/default`` under the current
directory, where ``vobench benchmark`` renders it); ``VOBENCH_RESULTS`` the results folder
(else ``./results``).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["default_data_dir", "default_results_dir"]


def default_data_dir() -> Path:
    return Path(os.environ.get("VOBENCH_DATA", "data/default"))


def default_results_dir() -> Path:
    return Path(os.environ.get("VOBENCH_RESULTS", "results"))
