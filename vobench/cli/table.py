"""``vobench table``: the paper's tables from stored results (see :mod:`vobench.tables`)."""

from __future__ import annotations

from vobench.paths import default_results_dir


def add_parser(p):
    p.add_argument("--results", default=None,
                   help=f"results root written by `vobench run` (default: {default_results_dir()})")
    p.add_argument("--split", default="all", choices=["all", "day", "rain", "night"],
                   help="restrict to sequences of one condition")
    p.add_argument("--by", default="condition", choices=["condition", "camera", "fault"],
                   help="condition: methods x conditions (paper Table II); camera: each camera vs fusion (Table I); "
                        "fault: each method's RPE under each camera fault (OUT/faults/<name>/) next to its clean "
                        "value, per condition, with the ratio to clean and its interval")
    p.add_argument("--metric", default="rpe", choices=["rpe", "ape", "kitti"],
                   help="rpe: translation RPE, delta 1 frame (m); ape: translation APE (m); kitti: t_rel / r_rel")
    p.add_argument("--aggregate", default="sequence", choices=["sequence", "pooled"],
                   help="sequence: per-sequence statistics averaged (paper); pooled: over all frame pairs")
    add_statistics_options(p, incomplete_help="print the table although sequences expected by a run.json are "
                           "unfinished, missing or of another key (refused by default); each counts as NR in its "
                           "cells and is listed on stderr")


def add_statistics_options(p, incomplete_help: str) -> None:
    """The options ``vobench table`` and ``vobench compare`` share: part, format, bootstrap, incomplete results."""
    p.add_argument("--part", default="trans", choices=["trans", "rot"],
                   help="trans: translation; rot: rotation RPE in deg per frame (evo's angle_deg; --metric rpe only)")
    p.add_argument("--format", default="md", choices=["md", "latex", "csv"], help="output format")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap confidence intervals")
    p.add_argument("--resamples", type=int, default=10_000, help="bootstrap resamples of the confidence intervals")
    p.add_argument("--allow-incomplete", action="store_true", help=incomplete_help)


def run(args) -> int:
    from vobench import tables

    root = args.results or default_results_dir()
    if args.by == "fault":
        return _fault_table(root, args)
    results = tables.load_results(root, allow_incomplete=args.allow_incomplete)
    summary = tables.summarise(results, metric=args.metric, by=args.by, split=args.split, aggregate=args.aggregate,
                               part=args.part, seed=args.seed, resamples=args.resamples)
    if summary.empty:
        from vobench.errors import DataError

        found = ", ".join(sorted(results["method"].unique())) if not results.empty else "none"
        if args.by == "camera":
            raise DataError(f"{root}: no per-camera results for --by camera (methods here: {found}); only "
                            f"multi-camera methods (mcfusion) store each camera's estimate")
        raise DataError(f"{root}: no {args.split} sequences in these results (methods here: {found})")
    if not results.empty and (results["status"] == "incomplete").any():
        import sys

        todo = results[(results["status"] == "incomplete") & (results["camera"] == "")]
        print(f"vobench table: {len(todo)} incomplete sequence(s), counted as NR in their cells: "
              + ", ".join(f"{m}/{n}" for m, n in zip(todo["method"], todo["sequence"])), file=sys.stderr)
    print(tables.format_table(summary, fmt=args.format, metric=args.metric,
                              alignments=tables.alignments_of(root), aggregate=args.aggregate, part=args.part,
                              static_dropped=tables.static_dropped_of(root),
                              matching=None if args.by == "camera" else tables.matching_note(
                                  results if args.split == "all" else results[results["condition"] == args.split])),
          end="")
    return 0


def _fault_table(root, args) -> int:
    """``--by fault``: the robustness table (:mod:`vobench.robustness`) of ``--part`` (md) or every row (csv)."""
    from vobench import robustness
    from vobench.errors import ConfigError

    if args.metric != "rpe" or args.aggregate != "sequence" or args.split != "all" or args.format == "latex":
        raise ConfigError("--by fault reports the RPE (--metric rpe), aggregated per sequence, over every condition "
                          "(its rows are per condition), as md or csv")
    rows = robustness.load_fault_results(root, allow_incomplete=args.allow_incomplete)
    summary = robustness.summarise_faults(rows, seed=args.seed, resamples=args.resamples)
    print(robustness.format_fault_table(summary, fmt=args.format, part=args.part), end="")
    return 0
