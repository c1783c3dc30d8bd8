"""The ``vobench`` command: a thin layer over library functions.

Each subcommand lives in its own module ``vobench.cli.<name>`` exposing ``add_parser(subparsers)``
and ``run(args) -> int``; modules are imported lazily so ``vobench --help`` stays fast. Errors
derived from :class:`vobench.errors.VobenchError` become one line on stderr and exit code 2
(``--debug`` shows the traceback).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys

__all__ = ["main", "build_parser", "SUBCOMMANDS", "EXAMPLES", "HelpFormatter", "states_default"]

#: subcommand name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "eval": ("vobench.cli.eval", "score an estimated trajectory against a reference (RPE, APE, KITTI), evo-compatible"),
    "synth": ("vobench.cli.synth", "render the synthetic six-camera driving world in the nuScenes layout"),
    "data": ("vobench.cli.data", "inspect and validate a nuScenes-layout or KITTI dataset folder"),
    "run": ("vobench.cli.run", "run a method over every sequence of a split and store trajectories + metrics"),
    "score": ("vobench.cli.score", "score estimates made elsewhere (one trajectory file per sequence) as a method"),
    "table": ("vobench.cli.table", "print the per-condition / per-camera tables from stored results"),
    "compare": ("vobench.cli.compare", "paired comparison of methods over the same sequences (bootstrap CI, Wilcoxon)"),
    "train": ("vobench.cli.train", "train a learned method (deepvo, mcfusion) or tune the EKF (ekf)"),
    "pretrain": ("vobench.cli.pretrain", "pretrain the learned methods' encoder on OpenCV DIS optical flow"),
    "plot": ("vobench.cli.plot", "draw trajectories, error over time and per-condition box plots"),
    "benchmark": ("vobench.cli.benchmark",
                  "the whole study on the embedded default data: render, train, run, tables, plots"),
}


#: subcommand -> one example command line, shown as the subcommand's help epilog
EXAMPLES: dict[str, str] = {
    "eval": "vobench eval results/orb/scene-0055/groundtruth.tum results/orb/scene-0055/estimate.tum --align sim3",
    "synth": "vobench synth --out data/small --routes 4 --frames 40",
    "data": "vobench data list data/default",
    "run": "vobench run --method ekf",
    "table": "vobench table --split night",
    "compare": "vobench compare mcfusion ekf --conditions",
    "train": "vobench train --method mcfusion --data data/default",
    "pretrain": "vobench pretrain --data data/default",
    "plot": "vobench plot --out /tmp/vobench-figures",
    "benchmark": "vobench benchmark --quick",
    "score": "vobench score --method my-vo --estimates my_vo_estimates/ --data data/default --align sim3",
}

# A hand-written statement of an option's default ("default: ...", "defaults to ...").
_STATES_DEFAULT = re.compile(r"\bdefaults?\b\s*(?::|is\b|to\b)", re.IGNORECASE)


def states_default(help_text: str) -> int:
    """How many times ``help_text`` states a default (the check that each is stated once)."""
    return len(_STATES_DEFAULT.findall(help_text or ""))


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Each option's default stated once: ``(default: X)`` is appended unless the help text
    already states it by hand, and never for an unset default (None, False, an empty list),
    which says nothing. Description and epilog keep their line breaks (the example line)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "%(default)" in text or states_default(text) or action.default is argparse.SUPPRESS:
            return text
        if action.default is None or action.default is False or action.default == []:
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return text + " (default: %(default)s)"
        return text


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    from vobench import __version__

    parser = argparse.ArgumentParser(
        prog="vobench",
        description="Benchmark classical against learned visual odometry on multi-camera driving data.",
        epilog="examples:\n" + "\n".join(f"  {line}" for line in EXAMPLES.values()),
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"vobench {__version__}")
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
        epilog = f"example:\n  {EXAMPLES[name]}" if name in EXAMPLES else None
        mod.add_parser(sub.add_parser(name, help=help_text, description=help_text, epilog=epilog,
                                      formatter_class=HelpFormatter))
    return parser


def _show_library_log() -> None:
    """Show vobench's own INFO log lines (EKF tuning, synth summaries) on stderr, once; other
    libraries' loggers keep Python's default (warnings only)."""
    import logging

    class StderrHandler(logging.Handler):
        # looks sys.stderr up at each record, so a redirected stderr (tests, notebooks) gets it
        def emit(self, record):
            print(self.format(record), file=sys.stderr)

    for name in ("vobench", "baselines"):
        logger = logging.getLogger(name)
        logger.setLevel(logging.INFO)
        if not any(type(h).__name__ == "StderrHandler" for h in logger.handlers):
            logger.addHandler(StderrHandler())


def main(argv: list[str] | None = None) -> int:
    from vobench.errors import VobenchError

    argv = list(sys.argv[1:] if argv is None else argv)
    # Import only the chosen subcommand's module (fast --help, no torch import for `eval`).
    chosen = next((a for a in argv if not a.startswith("-")), None)
    if chosen == "eval" and "numpy" not in sys.modules:
        # eval does only small per-pose products: OpenBLAS's thread pool brings no speed there, while
        # starting it costs ~0.07 s CPU at numpy import and its wake-ups more (benchmarks/evaluator.py;
        # 100k poses: 0.81 -> 0.65 s CPU). A value the user set is kept.
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser(chosen if chosen in SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if args.command != "eval":  # eval's modules log nothing: importing logging is 5 ms of its start
        _show_library_log()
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
