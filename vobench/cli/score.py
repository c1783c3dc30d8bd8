"""``vobench score``: score estimates made outside vobench, one trajectory file per sequence,
into the results layout of ``vobench run`` (see :mod:`vobench.score`)."""

from __future__ import annotations

import sys

from vobench.formats import TrajectoryFormat
from vobench.method_api import Alignment
from vobench.paths import default_results_dir

__all__ = ["add_parser", "run"]


def add_parser(p):
    p.add_argument("--method", required=True,
                   help="name the results are stored under (OUT/NAME/); not a registered method's name")
    p.add_argument("--estimates", required=True, metavar="DIR",
                   help="folder with one trajectory file per sequence, named by the sequence (scene-0061.tum)")
    p.add_argument("--data", required=True, help="dataset folder the estimates are of (nuScenes layout or KITTI)")
    p.add_argument("--split", default="test", help="split scored ('all' for every sequence)")
    p.add_argument("--align", default=Alignment.NONE.value, choices=[a.value for a in Alignment],
                   help="alignment before scoring: sim3 for monocular (up-to-scale) estimates, se3, none for metric "
                        "estimates starting at the identity")
    p.add_argument("--format", default=TrajectoryFormat.TUM.value, choices=[f.value for f in TrajectoryFormat],
                   help="tum 'stamp tx ty tz qx qy qz qw' (stamps = the sequence's frame times, s); kitti 12 values of "
                        "[R|t] per frame of the reference camera, one to one; euroc csv (t[ns], p, q w,x,y,z)")
    p.add_argument("--camera", default=None, help="reference camera the estimates' frames are of (default: CAM_FRONT / "
                                                  "image_0)")
    p.add_argument("--out", default=None, help=f"results root (default: {default_results_dir()})")
    p.add_argument("--rerun", action="store_true", help="replace earlier scores of this name made from other files")
    p.add_argument("--keep-static", action="store_true",
                   help="also score static sequences (ground-truth path < 10 m), which the paper's protocol drops")
    p.add_argument("--workers", type=int, default=1, help="sequences scored in parallel")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from vobench.score import score_estimates

    summary = score_estimates(args.method, args.estimates, args.data, args.out or default_results_dir(),
                              split=None if args.split == "all" else args.split, alignment=args.align, fmt=args.format,
                              camera=args.camera, rerun=args.rerun, drop_static=not args.keep_static,
                              workers=args.workers, progress=not args.no_progress)
    print(summary.line())
    for line in summary.failure_lines():
        print(f"vobench score: {line}", file=sys.stderr)
    return 0 if summary.counts.get("failed", 0) == 0 else 1
