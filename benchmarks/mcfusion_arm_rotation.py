"""How much of the vehicle's yaw MC-Fusion's per-camera arms predict (what the EKF fuses): per
camera, over its own pairs, the RMS true yaw, the median estimated / true yaw on turning pairs
(true yaw over 0.5 deg), the RMS yaw error and the median predicted yaw std (all deg per own pair).

    python benchmarks/mcfusion_arm_rotation.py --results results --data data/default [--run mcfusion]

Reads the ``mcfusion_outputs.npz`` a run leaves in ``<results>/<run>/<sequence>/`` (the committed
``results/`` keep them for the clean run only) and each camera's true own-pair motion from the
dataset (``vobench.mcfusion.inference.own_clock_labels``: vehicle frame, rotation vector in
entries 3-5, so entry 5 is yaw).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

YAW = 5
#: a pair turns when its true yaw exceeds this (deg)
TURN_DEG = 0.5


def camera_yaw(labels, mean, cov, available) -> tuple:
    """``(true, estimated, predicted std)`` yaw (rad) of one camera's usable own pairs."""
    n = min(labels.shape[0], mean.shape[0])
    ok = available[:n] & np.all(np.isfinite(labels[:n]), axis=1)
    return labels[:n][ok, YAW], mean[:n][ok, YAW], np.sqrt(cov[:n][ok, YAW, YAW])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--data", type=Path, default=Path("data/default"))
    p.add_argument("--run", default="mcfusion", help="the run folder under --results (e.g. faults/NAME/mcfusion)")
    args = p.parse_args(argv)
    from vobench.data import open_dataset
    from vobench.errors import VobenchError
    from vobench.mcfusion.inference import McFusionPrediction, own_clock_labels

    paths = sorted((args.results / args.run).glob("*/mcfusion_outputs.npz"))
    if not paths:
        print(f"mcfusion_arm_rotation: {args.results / args.run}: no mcfusion_outputs.npz", file=sys.stderr)
        return 2
    per_camera = {}
    try:
        dataset = open_dataset(args.data)
        for path in paths:
            pred = McFusionPrediction.load(path)
            labels = own_clock_labels(dataset.sequence(path.parent.name), pred)
            if labels is None:
                raise VobenchError(f"{path.parent.name}: the dataset has no ground truth for it")
            for c, camera in enumerate(pred.cameras):
                per_camera.setdefault(camera, []).append(camera_yaw(labels[c], pred.mean[c], pred.cov[c],
                                                                    pred.available[c]))
    except (OSError, VobenchError) as exc:
        print(f"mcfusion_arm_rotation: {exc}", file=sys.stderr)
        return 2
    print(f"{args.run}, {len(paths)} sequences: each arm's yaw per own pair (deg)")
    print("| camera | pairs | RMS true yaw | turns: median est / true (pairs) | RMS yaw error | median predicted std |")
    print("|---|---|---|---|---|---|")
    for camera, parts in per_camera.items():
        true, est, std = (np.degrees(np.concatenate(a)) for a in zip(*parts))
        turn = np.abs(true) > TURN_DEG
        ratio = f"{np.median(est[turn] / true[turn]):.2f} ({int(turn.sum())})" if turn.any() else "– (0)"
        print(f"| {camera} | {len(true)} | {np.sqrt(np.mean(true ** 2)):.3f} | {ratio} | "
              f"{np.sqrt(np.mean((est - true) ** 2)):.3f} | {np.median(std):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
