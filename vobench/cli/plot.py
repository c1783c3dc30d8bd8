"""``vobench plot``: trajectories, error over time (per sequence and per condition) and
per-condition box plots (PNG and PDF), in :mod:`vobench.style`'s method order and colours."""

from __future__ import annotations

from vobench.paths import default_results_dir


def add_parser(p):
    p.add_argument("--results", default=None, help=f"results root (default: {default_results_dir()})")
    p.add_argument("--out", default=None, help="figure folder (default: RESULTS/plots)")
    p.add_argument("--data", default=None, help="dataset folder, to show a sample frame beside each trajectory")
    p.add_argument("--only", nargs="+", metavar="SEQUENCE", default=None, help="plot only these sequences")
    p.add_argument("--references", action="store_true",
                   help="also draw the reference rows (zero-motion, constant-velocity oracle); results holding "
                        "nothing else draw them anyway")


def run(args) -> int:
    from pathlib import Path

    from vobench.plots import plot_all

    root = Path(args.results or default_results_dir())
    written = plot_all(root, Path(args.out) if args.out else root / "plots", data=args.data, sequences=args.only,
                       references=args.references)
    print(f"wrote {len(written)} figure files to {Path(args.out) if args.out else root / 'plots'}")
    return 0
