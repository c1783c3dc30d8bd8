"""``vobench synth``: render the synthetic six-camera world in the nuScenes layout, or report
its realism statistics (``--report DIR``)."""

from __future__ import annotations

import argparse

from vobench.errors import ConfigError

__all__ = ["add_parser", "run"]


def _size(text: str) -> tuple:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW (e.g. 112x352), got {text!r}") from None
    return h, w


def add_parser(parser: argparse.ArgumentParser) -> None:
    from vobench.synth import DEFAULTS

    parser.add_argument("--out", metavar="DIR", help="dataset root to write")
    parser.add_argument("--routes", type=int, default=DEFAULTS["routes"],
                        help="number of routes, each rendered under every condition")
    parser.add_argument("--frames", type=int, default=DEFAULTS["frames"],
                        help="camera frames per camera per scene (12 Hz; keyframe every 6th)")
    parser.add_argument("--size", type=_size, default=DEFAULTS["size"], metavar="HxW", help=f"image size (default: {DEFAULTS['size'][0]}x{DEFAULTS['size'][1]})")
    parser.add_argument("--conditions", default=",".join(DEFAULTS["conditions"]),
                        help="comma-separated conditions, each route rendered under all of them")
    parser.add_argument("--seed", type=int, default=DEFAULTS["seed"], help="dataset seed")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes (output does not depend on it)")
    parser.add_argument("--report", metavar="DIR", help="print realism statistics of a synthetic dataset instead")
    parser.add_argument("--real", metavar="DIR", default=None,
                        help="real nuScenes sample folder for --report (default: the shared scene-0061 excerpt)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    if args.report:
        from vobench.synth.report import print_report, realism_report

        print_report(realism_report(args.report, real_dir=args.real, progress=not args.quiet))
        return 0
    if not args.out:
        raise ConfigError("vobench synth: give --out DIR (or --report DIR)")
    from vobench.synth import generate

    generate(args.out, routes=args.routes, frames=args.frames, size=args.size, conditions=args.conditions,
             seed=args.seed, workers=args.workers, progress=not args.quiet)
    return 0
