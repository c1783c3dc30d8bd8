"""``vobench benchmark``: the README's main job (see :mod:`vobench.benchmark`)."""

from __future__ import annotations


def add_parser(p):
    p.add_argument("--quick", action="store_true",
                   help="a few-minute smoke version on a tiny dataset (data/quick, results in runs/quick/results)")
    p.add_argument("--data", default=None, help="dataset folder (rendered there when empty)")
    p.add_argument("--results", default=None, help="results root")
    p.add_argument("--runs", default=None, help="training runs root")
    p.add_argument("--workers", type=int, default=2, help="parallel processes (rendering, runner)")
    p.add_argument("--methods", nargs="+", default=None,
                   help="subset of methods to run: registered names (built-ins, installed plugins) or "
                        "package.module:Class")
    p.add_argument("--faults", action="store_true",
                   help="after the clean benchmark, run every method on the test split under each camera fault of the "
                        "standard suite (README 'Camera faults'; results/faults/<name>/) and write the robustness "
                        "tables (tables/robustness_rpe*.md) and plots/degradation.png")
    p.add_argument("--fault-seed", type=int, default=0, help="seed of the fault suite's random draws")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args) -> int:
    import dataclasses
    from pathlib import Path

    from vobench.benchmark import FULL, QUICK, run_benchmark
    from vobench.methods import get_method

    cfg = dataclasses.replace(QUICK if args.quick else FULL, workers=args.workers)
    for name in ("data", "results", "runs"):
        if getattr(args, name):
            cfg = dataclasses.replace(cfg, **{name: Path(getattr(args, name))})
    if args.data:
        cfg = dataclasses.replace(cfg, verify_synth=False)  # the user's own folder is taken as it is
    if args.methods:
        for name in args.methods:
            # a name the user typed is refused before anything runs (the default list skips, with a log
            # line, what this build lacks); a plugin module that fails to import is named here too
            get_method(name)
        cfg = dataclasses.replace(cfg, methods=tuple(args.methods))
    if args.faults:
        from vobench.faults import STANDARD_SUITE

        cfg = dataclasses.replace(cfg, faults=dict(STANDARD_SUITE), fault_seed=args.fault_seed)
    run_benchmark(cfg, progress=not args.no_progress)
    return 0
