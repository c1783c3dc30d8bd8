"""The ``vobench`` command: a thin layer over library functions.

Each subcommand lives in its own module ``vobench.cli.<name>`` exposing ``add_parser(subparsers)``
and ``run(args) -> int``; modules are imported lazily so ``vobench --help`` stays fast. Errors
derived from :class:`vobench.errors.VobenchError` become one line on stderr and exit code 2
(``--debug`` shows the traceback).
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "build_parser", "SUBCOMMANDS"]

#: subcommand name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "eval": ("vobench.cli.eval", "score an estimated trajectory against a reference (RPE, APE, KITTI), evo-compatible"),
    "synth": ("vobench.cli.synth", "render the synthetic six-camera driving world in the nuScenes layout"),
    "data": ("vobench.cli.data", "inspect and validate a nuScenes-layout or KITTI dataset folder"),
    "run": ("vobench.cli.run", "run a method over every sequence of a split and store trajectories + metrics"),
    "score": ("vobench.cli.score", "score estimates made elsewhere (one trajectory file per sequence) as a method"),
    "table": ("vobench.cli.table", "print the per-condition / per-camera tables from stored results"),
    "compare": ("vobench.cli.compare", "paired comparison of methods over the same sequences (bootstrap CI, Wilcoxon)"),
    "train": ("vobench.cli.train", "train a learned method (deepvo, mcfusion)"),
    "pretrain": ("vobench.cli.pretrain", "pretrain the learned methods' encoder on OpenCV DIS optical flow"),
    "plot": ("vobench.cli.plot", "draw trajectories, error over time and per-condition box plots"),
    "benchmark": ("vobench.cli.benchmark", "the whole study on the embedded default data: render, train, run, tables, plots"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vobench",
        description="Benchmark classical against learned visual odometry on multi-camera driving data.",
    )
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name, help=help_text, add_help=False)
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue  # subcommand not available in this build
        mod.add_parser(sub.add_parser(name, help=help_text, description=help_text,
                                      formatter_class=argparse.ArgumentDefaultsHelpFormatter))
    return parser


def main(argv: list[str] | None = None) -> int:
    from vobench.errors import VobenchError

    argv = list(sys.argv[1:] if argv is None else argv)
    # Import only the chosen subcommand's module (fast --help, no torch import for `eval`).
    chosen = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(chosen if chosen in SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        module = importlib.import_module(SUBCOMMANDS[args.command][0])
        return int(module.run(args) or 0)
    except VobenchError as exc:
        if args.debug:
            raise
        print(f"vobench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file the user named cannot be read or written
        if args.debug:
            raise
        print(f"vobench {args.command}: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vobench {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
