"""How a method's per-step rotation changes under a fault: clean against under the fault, the RMS
of the per-step rotation error about each vehicle axis (x forward, y left, z up; deg per frame),
and, on turning steps (true yaw over 0.5 deg per frame), the RMS yaw error and the median
estimated / true yaw.

    python benchmarks/fault_rotation_steps.py --results results [--fault front-occluder] [--methods deepvo ...]

Reads ``estimate_aligned.tum`` and ``groundtruth.tum`` (the ground truth at the estimate's frames)
of ``<method>/`` and ``faults/<fault>/<method>/`` as ``vobench benchmark --faults`` writes them (the
committed ``results/`` keep no fault ground truth, README 'Camera faults'). A step is a pair of
consecutive estimate poses; its error is ``log(R_true^-1 R_est)`` as a rotation vector, the
quantity whose norm is RPE's rotation part (delta 1 frame).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

METHODS = ("orb", "deepvo", "mcfusion", "ekf")
#: a step turns when its true yaw exceeds this (deg per frame)
TURN_DEG = 0.5


def step_rotations(estimate, groundtruth) -> tuple:
    """``(errors, true)``: ``(N-1, 3)`` per-step rotation vectors (deg) of the error and of the true
    step, for one sequence's estimate and ground truth at the same frames."""
    if len(estimate) != len(groundtruth) or not np.array_equal(estimate.timestamps, groundtruth.timestamps):
        raise ValueError("estimate and ground truth are not at the same frames")
    est, true = (Rotation.from_matrix(t.poses[:, :3, :3]) for t in (estimate, groundtruth))
    step_est, step_true = est[:-1].inv() * est[1:], true[:-1].inv() * true[1:]
    return np.degrees((step_true.inv() * step_est).as_rotvec()), np.degrees(step_true.as_rotvec())


def summary(errors, true) -> str:
    """The table cells of :func:`step_rotations` summed over sequences."""
    rms = np.sqrt(np.mean(errors ** 2, axis=0))
    turn = np.abs(true[:, 2]) > TURN_DEG
    yaw_rms = np.sqrt(np.mean(errors[turn, 2] ** 2)) if turn.any() else np.nan
    yaw_ratio = np.median((true[turn, 2] + errors[turn, 2]) / true[turn, 2]) if turn.any() else np.nan
    return f"{rms[0]:.3f} / {rms[1]:.3f} / {rms[2]:.3f} | {yaw_rms:.3f} | {yaw_ratio:.2f} ({int(turn.sum())})"


def _read(folder: Path):
    from vobench import formats

    errors, true = [], []
    for d in sorted(p for p in folder.glob("*") if (p / "estimate_aligned.tum").is_file()):
        e, t = step_rotations(formats.read_tum(d / "estimate_aligned.tum"), formats.read_tum(d / "groundtruth.tum"))
        errors.append(e)
        true.append(t)
    if not errors:
        raise ValueError("no aligned estimates (committed results keep none; run `vobench benchmark --faults`)")
    return np.concatenate(errors), np.concatenate(true), len(errors)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--fault", default="front-occluder")
    p.add_argument("--methods", nargs="+", default=list(METHODS))
    args = p.parse_args(argv)
    from vobench.errors import VobenchError

    root = args.results / "faults" / args.fault
    if not root.is_dir():
        print(f"fault_rotation_steps: {root}: no such fault run", file=sys.stderr)
        return 2
    print(f"fault {args.fault}: per-step rotation error (deg per frame), clean and under the fault")
    print("| method | run | sequences | RMS error x / y / z | turns: RMS yaw error | turns: median est / true yaw "
          "(steps) |")
    print("|---|---|---|---|---|---|")
    for method in args.methods:
        for label, folder in (("clean", args.results / method), ("fault", root / method)):
            try:
                errors, true, n = _read(folder)
            except (OSError, ValueError, VobenchError) as exc:
                print(f"fault_rotation_steps: {folder}: {exc}", file=sys.stderr)
                return 2
            print(f"| {method} | {label} | {n} | {summary(errors, true)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
