"""``vobench compare``: paired comparison of two methods (or every pair) over the same sequences,
and per-method condition effects (see :mod:`vobench.comparison`, :mod:`vobench.stats`)."""

from __future__ import annotations

from vobench.cli.table import add_statistics_options
from vobench.paths import default_results_dir

__all__ = ["add_parser", "run"]


def add_parser(p):
    p.add_argument("methods", nargs="*", metavar="METHOD", help="the two methods A B to compare (A - B)")
    p.add_argument("--all", action="store_true", help="every pair of methods in the results")
    p.add_argument("--conditions", action="store_true",
                   help="instead: each method's condition effects (rain - day, night - day, night - rain)")
    p.add_argument("--results", default=None,
                   help=f"results root written by `vobench run` (default: {default_results_dir()})")
    p.add_argument("--metric", default="rpe", choices=["rpe", "ape", "kitti"],
                   help="per-sequence RMSE of rpe (m per frame) / ape (m), or KITTI t_rel (%%)")
    p.add_argument("--split", default="all", choices=["all", "day", "rain", "night"],
                   help="all: each condition and all together; or one condition")
    add_statistics_options(p, incomplete_help="compare although sequences a run.json expects are unfinished or "
                           "missing (they are listed as unpaired)")


def run(args) -> int:
    from vobench import comparison, tables
    from vobench.errors import ConfigError

    root = args.results or default_results_dir()
    boot = {"seed": args.seed, "resamples": args.resamples}
    if args.conditions:
        if args.all or len(args.methods) > 1:
            raise ConfigError("--conditions takes at most one METHOD (none: every method)")
    elif args.all and args.methods:
        raise ConfigError("give either two METHODs or --all, not both")
    elif not args.all and len(args.methods) != 2:
        raise ConfigError(f"compare needs two METHODs (A B) or --all; got {len(args.methods)}")
    rows = tables.load_results(root, allow_incomplete=args.allow_incomplete)
    if args.conditions:
        methods = args.methods or sorted(rows["method"].unique())
        effects = [e for m in methods
                   for e in comparison.condition_effects(rows, m, args.metric, args.part,
                                                         keys=comparison.pairing_keys(root, m), **boot)]
        print(comparison.format_effects(effects, args.format, args.metric, args.part), end="")
        return 0
    if args.all:
        found = comparison.compare_all(rows, metric=args.metric, part=args.part, split=args.split, **boot)
    else:
        found = comparison.compare(rows, args.methods[0], args.methods[1], metric=args.metric, part=args.part,
                                   split=args.split, **boot)
    print(comparison.format_comparisons(found, args.format), end="")
    return 0
