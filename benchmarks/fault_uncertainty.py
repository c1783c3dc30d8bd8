"""Does MC-Fusion's learned uncertainty notice a faulted camera? Per sequence, in the fault's time
window, the faulted camera's predicted standard deviation of the forward motion and its actual
forward error, clean against under the fault; and the EKF's chi-square gate counts for that camera.

    python benchmarks/fault_uncertainty.py --results results --data data/default \
        [--fault front-blackout-half] [--camera CAM_FRONT] [--window 0.5-1]

Reads the full outputs of ``vobench benchmark --faults`` (``mcfusion_outputs.npz`` of the clean
run and of ``faults/<fault>/mcfusion``; the committed ``results/`` keep no such files, README
'Camera faults'), the EKF's ``status.json`` counts, and the dataset for each camera's true
own-pair motion. ``--window`` is in fractions of the sequence (the fault grammar's ``t=A-B``).
Prints, per condition and over all sequences, the medians over own pairs in the window: predicted
forward std (m per own pair) and absolute forward error (m), clean -> under the fault, and the
EKF's rejected / missing measurements of that camera summed over sequences, clean -> fault.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


class Refused(Exception):
    """A bad argument or input, reported in one line."""


def _window(text: str) -> tuple:
    try:
        a, b = (float(v) for v in text.split("-"))
    except ValueError:
        raise Refused(f"--window {text!r}: expected A-B in fractions of the sequence, e.g. 0.5-1") from None
    if not 0.0 <= a < b <= 1.0:
        raise Refused(f"--window {text!r}: needs 0 <= A < B <= 1")
    return a, b


def _outputs(path: Path):
    from vobench.mcfusion.inference import McFusionPrediction

    if not path.is_file():
        raise Refused(f"{path}: no MC-Fusion outputs (run `vobench benchmark --faults`; committed results keep none)")
    return McFusionPrediction.load(path)


def camera_window_stats(clean, faulted, labels, camera: str, window: tuple) -> dict:
    """Medians over the camera's own pairs that start in ``window`` (fractions of the reference
    clock) of the predicted forward std and absolute forward error, clean and faulted."""
    if camera not in clean.cameras or camera not in faulted.cameras:
        raise Refused(f"camera {camera} is not one of the outputs' cameras {', '.join(clean.cameras)}")
    out = {}
    t = clean.timestamps
    lo, hi = t[0] + window[0] * (t[-1] - t[0]), t[0] + window[1] * (t[-1] - t[0])
    for label, pred in (("clean", clean), ("fault", faulted)):
        c = pred.cameras.index(camera)
        start = pred.camera_timestamps[c, :-1]
        n = min(len(start), labels.shape[1])
        truth = labels[clean.cameras.index(camera), :n, 0]
        sel = pred.available[c, :n] & (start[:n] >= lo) & (start[:n] <= hi) & np.isfinite(truth)
        std = np.sqrt(pred.cov[c, :n, 0, 0][sel])
        err = np.abs(pred.mean[c, :n, 0][sel] - truth[sel])
        out[label] = (std, err)
    return out


def gate_counts(results: Path, fault: str, camera: str, sequence: str) -> dict:
    """``{clean|fault: (rejected, missing)}`` of the EKF's measurements of ``camera``."""
    out = {}
    for label, folder in (("clean", results / "ekf"), ("fault", results / "faults" / fault / "ekf")):
        path = folder / sequence / "status.json"
        if not path.is_file():
            return {}
        counts = ((json.loads(path.read_text()).get("info") or {}).get("counts") or {}).get(camera)
        if counts is None:
            return {}
        out[label] = (int(counts.get("rejected", 0)), int(counts.get("missing", 0)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--data", type=Path, default=Path("data/default"))
    p.add_argument("--fault", default="front-blackout-half")
    p.add_argument("--camera", default="CAM_FRONT")
    p.add_argument("--window", default="0.5-1")
    args = p.parse_args(argv)
    try:
        return _report(args)
    except Refused as exc:
        print(f"fault_uncertainty: {exc}", file=sys.stderr)
        return 2


def _report(args) -> int:
    from vobench.data import open_dataset
    from vobench.mcfusion.inference import own_clock_labels

    window = _window(args.window)
    fault_dir = args.results / "faults" / args.fault / "mcfusion"
    if not fault_dir.is_dir():
        raise Refused(f"{fault_dir}: no such fault run")
    dataset = open_dataset(args.data)
    rows = []
    for seq_dir in sorted(p for p in fault_dir.iterdir() if p.is_dir()):
        clean_path = args.results / "mcfusion" / seq_dir.name / "mcfusion_outputs.npz"
        if not clean_path.is_file():
            raise Refused(f"{seq_dir.name}: no clean MC-Fusion outputs at {clean_path}")
        clean, faulted = _outputs(clean_path), _outputs(seq_dir / "mcfusion_outputs.npz")
        sequence = dataset.sequence(seq_dir.name)
        labels = own_clock_labels(sequence, clean)
        if labels is None:
            raise Refused(f"{seq_dir.name}: the dataset has no ground truth for it")
        rows.append((sequence.condition, camera_window_stats(clean, faulted, labels, args.camera, window),
                     gate_counts(args.results, args.fault, args.camera, seq_dir.name)))
    if not rows:
        raise Refused(f"{fault_dir}: no sequences")
    print(f"fault {args.fault}, camera {args.camera}, own pairs starting in {window[0]:g}-{window[1]:g} of the "
          f"sequence; medians over pairs (m per own pair); EKF measurements of the camera summed over sequences")
    print("| condition | sequences | predicted forward std clean -> fault | forward error clean -> fault | "
          "EKF rejected clean -> fault | EKF missing clean -> fault |")
    print("|---|---|---|---|---|---|")
    for cond in ("day", "rain", "night", "all"):
        sel = [r for r in rows if cond == "all" or r[0] == cond]
        if not sel:
            continue
        med = {k: [float(np.median(np.concatenate([r[1][k][i] for r in sel]))) for i in (0, 1)]
               for k in ("clean", "fault")}
        gates = [r[2] for r in sel if r[2]]
        rej, mis = (f"{sum(g['clean'][i] for g in gates)} -> {sum(g['fault'][i] for g in gates)}" if gates else "–"
                    for i in (0, 1))
        print(f"| {cond} | {len(sel)} | {med['clean'][0]:.3f} -> {med['fault'][0]:.3f} | "
              f"{med['clean'][1]:.3f} -> {med['fault'][1]:.3f} | {rej} | {mis} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
