"""What each fault does to ORB's tracking: per fault, clean -> under the fault, ORB's tracking
counters summed over the test sequences (losses, re-initialisations, frames held static,
keyframes), the median over sequences of its mean RANSAC inliers per frame, and the spread of the
per-sequence RPE ratio (fault / clean: quartiles and extremes), which the mean ratio of the
robustness table hides.

    python benchmarks/fault_orb_tracking.py --results results [--faults NAME ...]

Reads ORB's ``status.json`` (``info``) and ``metrics.json`` under ``orb/`` and
``faults/<name>/orb/``; the committed ``results/`` keep both.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

COUNTERS = ("losses", "reinitialisations", "frames_static_or_held", "keyframes")


def read_run(folder: Path) -> dict:
    """``sequence -> (info, rpe rmse or None)`` of one ORB results folder."""
    from vobench.records import read_metrics, read_status_file

    out = {}
    for status_path in sorted(folder.glob("*/status.json")):
        metrics_path = status_path.parent / "metrics.json"
        rmse = read_metrics(metrics_path).rpe.rmse if metrics_path.is_file() else None
        out[status_path.parent.name] = (read_status_file(status_path).get("info") or {}, rmse)
    return out


def compare(clean: dict, faulted: dict) -> dict:
    """Counter sums, median inliers and per-sequence ratios, clean and under the fault."""
    row = {k: (sum(int(c[0].get(k) or 0) for c in clean.values()),
               sum(int(f[0].get(k) or 0) for f in faulted.values())) for k in COUNTERS}
    row["inliers"] = tuple(float(np.median([r[0]["mean_inliers"] for r in run.values() if r[0].get("mean_inliers")]))
                           for run in (clean, faulted))
    row["ratios"] = np.array([faulted[s][1] / clean[s][1] for s in clean
                              if clean[s][1] and s in faulted and faulted[s][1]])
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--faults", nargs="+")
    args = p.parse_args(argv)
    from vobench.errors import VobenchError

    if not (args.results / "orb").is_dir():
        print(f"fault_orb_tracking: {args.results / 'orb'}: no clean ORB run", file=sys.stderr)
        return 2
    names = args.faults or sorted(d.parent.name for d in (args.results / "faults").glob("*/orb"))
    if not names:
        print(f"fault_orb_tracking: {args.results / 'faults'}: no ORB fault runs", file=sys.stderr)
        return 2
    missing = [n for n in names if not (args.results / "faults" / n / "orb").is_dir()]
    if missing:
        print(f"fault_orb_tracking: no ORB run under {args.results / 'faults'} for {', '.join(missing)}",
              file=sys.stderr)
        return 2
    try:
        clean = read_run(args.results / "orb")
        rows = {name: compare(clean, read_run(args.results / "faults" / name / "orb")) for name in names}
    except (OSError, VobenchError) as exc:
        print(f"fault_orb_tracking: {exc}", file=sys.stderr)
        return 2
    print("ORB, clean -> under the fault: counters summed over sequences; inliers: median over sequences of "
          "the mean per frame; per-sequence RPE ratio fault / clean: min, quartiles, max (sequences scored both)")
    print("| fault | " + " | ".join(COUNTERS) + " | inliers | per-sequence ratio min / q1 / median / q3 / max (n) |")
    print("|---" * (len(COUNTERS) + 3) + "|")
    for name, row in rows.items():
        cells = [f"{row[k][0]} -> {row[k][1]}" for k in COUNTERS]
        q = np.quantile(row["ratios"], [0, 0.25, 0.5, 0.75, 1]) if len(row["ratios"]) else [np.nan] * 5
        print(f"| {name} | " + " | ".join(cells) + f" | {row['inliers'][0]:.0f} -> {row['inliers'][1]:.0f} | "
              + " / ".join(f"{v:.2f}" for v in q) + f" ({len(row['ratios'])}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
