"""Run records: what produced a result (config, seed, package versions, git revision, command).

Every run writes one of these next to its results so a number can be traced to the code and the
settings that made it.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import platform
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["package_versions", "git_revision", "file_sha256", "run_record"]

_PACKAGES = ("vobench", "numpy", "scipy", "torch", "opencv-python-headless", "filterpy", "pandas", "matplotlib",
             "numba", "evo")


def package_versions(packages=_PACKAGES) -> dict:
    """Installed versions of the packages that can change a result (None when absent)."""
    out = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_revision(path=None) -> dict:
    """``{"commit": sha or None, "dirty": bool or None}`` of the git checkout holding ``path``."""
    where = Path(path or Path(__file__).resolve().parent)
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=where,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip() != ""
        return {"commit": sha, "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def file_sha256(path) -> str | None:
    """SHA-256 of a file (e.g. a checkpoint), or None when there is no file."""
    if path is None or not Path(path).is_file():
        return None
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def run_record(**fields) -> dict:
    """A JSON-serialisable record of a run: ``fields`` plus versions, git revision, host, time, argv."""
    return {
        **fields,
        "versions": package_versions(),
        "git": git_revision(),
        "host": {"platform": platform.platform(), "machine": platform.machine()},
        "argv": list(sys.argv),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
