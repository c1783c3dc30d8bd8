"""How each method measures a step across a dropped frame: estimated / true step length, for steps
between consecutive frames and for steps across a gap, under a frame-drop fault.

    python benchmarks/fault_step_lengths.py --results results [--fault drop-20pct] [--methods ...]

Reads each method's ``estimate_aligned.tum`` and ``groundtruth.tum`` (the ground truth at the
estimate's frames) under ``faults/<fault>/`` as ``vobench benchmark --faults`` writes them (the
committed ``results/`` keep neither, README 'Camera faults'). A step is a pair of consecutive
estimate poses; it crosses a gap when its time span exceeds 1.5x the sequence's median span. Per
method: the median over steps of |estimated translation| / |true translation| (steps whose true
length is under 5 cm left out), consecutive and across a gap, with the step counts.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

METHODS = ("orb", "deepvo", "mcfusion", "ekf", "constant-velocity", "zero-motion")
#: steps shorter than this (m) are left out of the ratios (a ratio of two near-zero lengths says nothing)
MIN_STEP_M = 0.05


def step_ratios(estimate, groundtruth) -> tuple:
    """``(consecutive ratios, ratios across a gap)`` of one sequence (arrays)."""
    if len(estimate) != len(groundtruth) or not np.array_equal(estimate.timestamps, groundtruth.timestamps):
        raise ValueError("estimate and ground truth are not at the same frames")
    if len(estimate) < 3:
        return np.empty(0), np.empty(0)
    span = np.diff(groundtruth.timestamps)
    est = np.linalg.norm(np.diff(estimate.positions, axis=0), axis=1)
    true = np.linalg.norm(np.diff(groundtruth.positions, axis=0), axis=1)
    keep = true >= MIN_STEP_M
    gap = span > 1.5 * np.median(span)
    ratio = est[keep] / true[keep]
    return ratio[~gap[keep]], ratio[gap[keep]]


def _median_cell(ratios) -> str:
    return f"{np.median(ratios):.2f} ({len(ratios)})" if len(ratios) else "– (0)"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--fault", default="drop-20pct")
    p.add_argument("--methods", nargs="+", default=list(METHODS))
    args = p.parse_args(argv)
    from vobench import formats
    from vobench.errors import VobenchError

    root = args.results / "faults" / args.fault
    if not root.is_dir():
        print(f"fault_step_lengths: {root}: no such fault run", file=sys.stderr)
        return 2
    print(f"fault {args.fault}: median estimated / true step length (steps >= {MIN_STEP_M} m)")
    print("| method | sequences | consecutive frames (steps) | across a gap (steps) |")
    print("|---|---|---|---|")
    shown = 0
    for method in args.methods:
        folders = sorted(d for d in (root / method).glob("*") if (d / "estimate_aligned.tum").is_file())
        if not folders:
            continue
        cons, gaps = [], []
        for d in folders:
            try:
                c, g = step_ratios(formats.read_tum(d / "estimate_aligned.tum"),
                                   formats.read_tum(d / "groundtruth.tum"))
            except (OSError, ValueError, VobenchError) as exc:
                print(f"fault_step_lengths: {d}: {exc}", file=sys.stderr)
                return 2
            cons.append(c)
            gaps.append(g)
        c, g = np.concatenate(cons), np.concatenate(gaps)
        print(f"| {method} | {len(folders)} | {_median_cell(c)} | {_median_cell(g)} |")
        shown += 1
    if not shown:
        print(f"fault_step_lengths: {root}: no method with aligned estimates (committed results keep none; "
              "run `vobench benchmark --faults`)", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
