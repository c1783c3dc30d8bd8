"""ORB VO quality on a split of a synthetic (or any nuScenes-layout) dataset: Sim(3) translation
RPE per condition and NR counts, for comparing ``OrbConfig`` settings without writing results.

ORB's settings are chosen on the val split (``benchmarks/orb_val_choice.md``); the test split is
for the tables (``vobench run --method orb``) and this script refuses it. Each cell is the RMS over
sequences of the per-sequence RPE RMSE (delta 1 frame); NR or unscorable sequences are counted, not
averaged. Usage::

    python benchmarks/orb_synthetic.py [--data data/default] [--split val] [--orb '{"klt_window": 21}']
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial

import numpy as np


def score_sequence(name: str, data: str, overrides: dict) -> tuple:
    """``(condition, rpe or None, reason)`` of ORB on one sequence."""
    from baselines.orb import OrbConfig, run_sequence
    from vobench.configs import config_from_dict
    from vobench.data import open_dataset
    from vobench.errors import VobenchError
    from vobench.evaluate import evaluate

    sequence = open_dataset(data).sequence(name)
    result = run_sequence(sequence, config_from_dict(OrbConfig, overrides, "--orb"))
    if result.status != "complete":
        return sequence.condition, None, result.reason
    try:
        rpe = evaluate(sequence.groundtruth, result.estimate, metric="rpe", relation="trans_part", delta=1,
                       unit="frames", align="sim3").stats["rmse"]
    except VobenchError as exc:  # e.g. a degenerate estimate the Sim(3) fit rejects
        return sequence.condition, None, str(exc)
    return sequence.condition, float(rpe), ""


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="data/default", help="dataset folder")
    parser.add_argument("--split", default="val", help="split to score (train or val; never test)")
    parser.add_argument("--orb", default="{}", help="OrbConfig overrides as JSON")
    parser.add_argument("--workers", type=int, default=2, help="parallel processes")
    args = parser.parse_args(argv)
    if "test" in args.split:
        parser.error(f"--split {args.split}: ORB settings are chosen on train/val only; "
                     "the test split is for the tables")
    from vobench.data import open_dataset
    from vobench.data.splits import drop_static

    dataset = open_dataset(args.data)
    names, static = drop_static(dataset, dataset.sequence_names(args.split))  # the benchmark's protocol
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(partial(score_sequence, data=args.data, overrides=json.loads(args.orb)), names))
    cells = []
    for condition in ("day", "rain", "night", "all"):
        picked = [r for r in rows if condition in ("all", r[0])]
        values = [r[1] for r in picked if r[1] is not None]
        rms = float(np.sqrt(np.mean(np.square(values)))) if values else float("nan")
        cells.append(f"{condition} {rms:.3f} m (NR {len(picked) - len(values)} of {len(picked)})")
    print(f"orb {args.orb} on {args.data} {args.split}: " + " | ".join(cells)
          + f" | {len(static)} static dropped | {time.perf_counter() - t0:.0f} s")
    for name, (condition, rpe, reason) in zip(names, rows):
        if rpe is None:
            print(f"  {name} ({condition}): {reason}")


if __name__ == "__main__":
    main()
