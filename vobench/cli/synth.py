"""``vobench synth``: render the synthetic six-camera world in the nuScenes layout, or report
its realism statistics (``--report DIR``)."""

from __future__ import annotations

import argparse
from pathlib import Path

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
    parser.add_argument("--size", type=_size, default=DEFAULTS["size"], metavar="HxW",
                        help=f"image size (default: {DEFAULTS['size'][0]}x{DEFAULTS['size'][1]})")
    parser.add_argument("--conditions", default=",".join(DEFAULTS["conditions"]),
                        help="comma-separated conditions, each route rendered under all of them")
    parser.add_argument("--seed", type=int, default=DEFAULTS["seed"], help="dataset seed")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes (output does not depend on it)")
    parser.add_argument("--report", metavar="DIR",
                        help="instead of rendering: the realism report of the synthetic dataset DIR against "
                             "real frames (markdown table on stdout; see vobench/synth/report.py for the metrics)")
    parser.add_argument("--report-out", metavar="FILE", default=None,
                        help="also write the report to FILE: .md (the table) or .json (every row and ratio)")
    parser.add_argument("--report-window", type=int, default=10, metavar="N",
                        help="consecutive frames measured per scene and camera for --report")
    parser.add_argument("--report-scenes", type=int, default=None, metavar="N",
                        help="at most N scenes per condition for --report, drawn with seed 0 (default: all)")
    parser.add_argument("--report-all-cameras", action="store_true",
                        help="--report shows every camera (default: CAM_FRONT and the pooled 'all' rows; "
                             "the JSON of --report-out always holds every camera)")
    parser.add_argument("--real", metavar="DIR", default=None,
                        help="real reference folder for --report, holding nuscenes/, acdc/ and kitti/ "
                             "(default: the shared data folder, $VOBENCH_SHARED_DATA or ../shared/data); "
                             "missing references are skipped with a note")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    if args.report:
        return _report(args)
    if not args.out:
        raise ConfigError("vobench synth: give --out DIR (or --report DIR)")
    from vobench.synth import generate

    generate(args.out, routes=args.routes, frames=args.frames, size=args.size, conditions=args.conditions,
             seed=args.seed, workers=args.workers, progress=not args.quiet)
    return 0


def _report(args) -> int:
    import json

    from vobench.formats import atomic_write_text
    from vobench.synth.report import format_report, realism_report

    out = Path(args.report_out) if args.report_out else None
    if out is not None and out.suffix not in (".md", ".json"):
        raise ConfigError(f"--report-out {out}: expected a .md or .json file")
    if args.report_window < 2:
        raise ConfigError(f"--report-window {args.report_window}: needs at least 2 consecutive frames")
    if args.report_scenes is not None and args.report_scenes < 1:
        raise ConfigError(f"--report-scenes {args.report_scenes}: needs at least 1 scene")
    report = realism_report(args.report, real_dir=args.real, window=args.report_window,
                            max_scenes=args.report_scenes, progress=not args.quiet)
    text = format_report(report, cameras=None if args.report_all_cameras else ("CAM_FRONT", "all"))
    print(text, end="")
    if out is not None:
        atomic_write_text(out, text if out.suffix == ".md" else json.dumps(report.to_dict(), indent=1) + "\n")
    return 0
