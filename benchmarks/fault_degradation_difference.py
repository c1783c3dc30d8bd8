"""Does one method degrade less than another under a fault? Per sequence, each method's increase of
RPE RMSE under the fault (fault - clean); then the paired difference of those increases between two
methods over the sequences both finished clean and under the fault, with its 95 % bootstrap interval
and the verdict rule of ``vobench compare`` ("A ahead": A's increase is smaller, interval below 0).

    python benchmarks/fault_degradation_difference.py --results results --a mcfusion --b deepvo \
        [--faults front-blackout-half front-occluder] [--part trans|rot]

Reads the committed ``results/`` (``metrics.json`` of ``<method>/`` and ``faults/<name>/<method>/``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

_COLUMN = {"trans": "rpe_rmse", "rot": "rpe_rot_rmse"}


def increases(clean, faulted, method: str, column: str) -> dict:
    """``sequence -> RMSE under the fault - clean`` of ``method`` (rows of ``tables.load_results``)."""
    def values(df):
        rows = df[(df["method"] == method) & (df["camera"] == "") & (df["status"] == "complete")]
        return {r.sequence: getattr(r, column) for r in rows.itertuples()}

    c, f = values(clean), values(faulted)
    return {s: f[s] - c[s] for s in c if s in f and np.isfinite(c[s]) and np.isfinite(f[s])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--a", default="mcfusion")
    p.add_argument("--b", default="deepvo")
    p.add_argument("--faults", nargs="+")
    p.add_argument("--part", choices=sorted(_COLUMN), default="trans")
    args = p.parse_args(argv)
    from vobench import stats, tables
    from vobench.errors import VobenchError
    from vobench.robustness import fault_names

    try:
        names = args.faults or [name for name, _ in fault_names(args.results)]
        clean = tables.load_results(args.results)
        unknown = [m for m in (args.a, args.b) if m not in set(clean["method"])]
        if unknown:
            raise VobenchError(f"{args.results}: no clean results of {', '.join(unknown)} (methods there: "
                               f"{', '.join(sorted(set(clean['method'])))})")
        rows = []
        for name in names:
            faulted = tables.load_results(args.results / "faults" / name)
            da, db = (increases(clean, faulted, m, _COLUMN[args.part]) for m in (args.a, args.b))
            if not set(da) & set(db):
                raise VobenchError(f"{args.results / 'faults' / name}: no sequence that both {args.a} and {args.b} "
                                   "finished clean and under the fault")
            rows.append((name, stats.paired_comparison(da, db, args.a, args.b)))
    except (OSError, VobenchError) as exc:
        print(f"fault_degradation_difference: {exc}", file=sys.stderr)
        return 2
    unit = "m per frame" if args.part == "trans" else "deg per frame"
    print(f"RPE {args.part} ({unit}): increase under the fault (fault - clean), {args.a} - {args.b}, paired over "
          "sequences; 95 % percentile bootstrap")
    print(f"| fault | n | mean increase {args.a} | mean increase {args.b} | difference [95 % CI] | W/T/L | verdict |")
    print("|---|---|---|---|---|---|---|")
    for name, c in rows:
        d = c.difference
        print(f"| {name} | {d.n} | {c.mean_a:+.3f} | {c.mean_b:+.3f} | {d.estimate:+.3f} [{d.low:+.3f}, {d.high:+.3f}] "
              f"| {c.wins}/{c.ties}/{c.losses} | {c.verdict} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
