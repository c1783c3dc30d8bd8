"""Run-to-run (training seed) noise of the learned methods against the gaps between methods.

Every interval in vobench's tables resamples sequences; it says nothing about how much a method's
number moves when the same recipe is trained again with another seed. This script puts results of
the same methods trained with different seeds side by side (each results folder is one seed; the
method names get a ``-seedN`` suffix) and prints their Table II cells and the paired comparison of
every pair, translation and rotation RPE, on the sequences all of them share.

Reproduce (the default benchmark's seed 0 is the committed ``results/``; seed 1 trained with the
same data, config, epochs and flow-pretrained encoder as ``vobench benchmark``)::

    vobench train --method mcfusion --data data/default --out RUNS/mcfusion --set seed=1 \\
        --set epochs=6 --set epochs_fusion=6 --set pretrained_encoder=runs/encoder/encoder.pt
    vobench run --method mcfusion --checkpoint RUNS/mcfusion/fusion/best.pt --data data/default --out SEED1
    vobench train --method deepvo --data data/default --out RUNS/deepvo --set seed=1 \\
        --set epochs=15 --set flownet_weights=runs/encoder/encoder.pt
    vobench run --method deepvo --checkpoint RUNS/deepvo/best.pt --data data/default --out SEED1
    python benchmarks/seed_noise.py results SEED1 [--csv per_sequence.csv]

Results of these runs: ``benchmarks/seed_noise.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from vobench import comparison, tables


def seed_rows(folders, methods) -> pd.DataFrame:
    """The rows of ``methods`` from each results folder, the i-th folder's methods named ``<m>-seed<i>``."""
    frames = []
    for seed, folder in enumerate(folders):
        rows = tables.load_results(folder)
        rows = rows[rows["method"].isin(methods)].copy()
        rows["method"] = rows["method"] + f"-seed{seed}"
        frames.append(rows)
    return pd.concat(frames, ignore_index=True)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="results folders, the i-th trained with seed i")
    parser.add_argument("--methods", nargs="+", default=["mcfusion", "deepvo"])
    parser.add_argument("--csv", type=Path, help="write the per-sequence RPE RMSE of every method and seed here")
    args = parser.parse_args(argv)
    rows = seed_rows(args.folders, args.methods)
    names = [f"{m}-seed{i}" for m in args.methods for i in range(len(args.folders))]
    names = [n for n in names if n in set(rows["method"])]
    for part in ("trans", "rot"):
        print(f"\n## RPE {part}: cells per seed\n")
        print(tables.format_table(tables.summarise(rows, metric="rpe", by="condition", part=part), "md",
                                  metric="rpe", part=part))
        print(f"\n## RPE {part}: paired comparisons\n")
        print(comparison.format_comparisons(comparison.compare_all(rows, methods=names, metric="rpe", part=part), "md"))
    multi = rows[rows["method"].str.startswith("mcfusion")]
    if len(multi):
        print("\n## MC-Fusion per camera (own clocks), per seed\n")
        print(tables.format_table(tables.summarise(multi, metric="rpe", by="camera"), "md"))
    if args.csv:
        own = rows[rows["camera"] == ""]
        wide = own.pivot_table(index=["sequence", "condition"], columns="method", values="rpe_rmse")
        wide.to_csv(args.csv, float_format="%.6f")


if __name__ == "__main__":
    main()
