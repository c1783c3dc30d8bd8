"""``vobench run``: one method over every sequence of a split (see :mod:`vobench.runner`)."""

from __future__ import annotations

import sys

from vobench.methods import available_methods
from vobench.paths import default_data_dir, default_results_dir, default_runs_dir


def add_parser(p):
    p.add_argument("--method", required=True, metavar="METHOD",
                   help=f"method to run: {', '.join(available_methods())}, or package.module:Class of a method "
                        "outside vobench (see the README's 'Bring your own method')")
    p.add_argument("--data", default=None,
                   help=f"dataset folder, nuScenes layout or KITTI (default: the embedded default dataset, "
                        f"{default_data_dir()})")
    p.add_argument("--split", default="test", help="split to run ('all' for every sequence)")
    p.add_argument("--config", default=None,
                   help="config preset name or JSON file (default: the tuned config under --runs for the EKF, the "
                        "checkpoint's for learned methods, else the method's default config)")
    p.add_argument("--checkpoint", default=None,
                   help="checkpoint file (learned methods; the EKF takes MC-Fusion's); default: the one "
                        "`vobench benchmark` wrote under --runs")
    p.add_argument("--runs", default=None,
                   help=f"where fitted checkpoints and tuned configs are looked up (default: {default_runs_dir()})")
    p.add_argument("--camera", default=None,
                   help="camera to use for single-camera methods (default: CAM_FRONT / image_0)")
    p.add_argument("--out", default=None,
                   help=f"results root (default: {default_results_dir()}); writes OUT/<method>/<sequence>/")
    p.add_argument("--workers", type=int, default=1, help="sequences processed in parallel, each in its own process")
    p.add_argument("--rerun", action="store_true",
                   help="redo sequences that already finished (complete or NR), and replace results made with another "
                        "data/camera/config/checkpoint (refused otherwise); a failed redo keeps the earlier result")
    p.add_argument("--only", nargs="+", metavar="SEQUENCE", default=None, help="run only these sequences")
    p.add_argument("--keep-static", action="store_true",
                   help="also run static sequences (ground-truth path < 10 m), which the paper's protocol drops "
                        "(default: dropped, listed in run.json)")
    p.add_argument("--fault", action="append", default=None, metavar="SPEC",
                   help="inject a camera fault into every sequence's input (repeatable, applied in order; "
                        "KIND[:cams=all|random:K|CAM,...][:t=A-B|As-Bs][:PARAM=VALUE]..., e.g. "
                        "blackout:cams=CAM_FRONT:t=0.5-1; kinds: blackout frozen noise saltpepper occluder flare drop "
                        "jitter missing extrinsic; see the README's 'Camera faults'); results go to "
                        "OUT/faults/<name>/<method>/")
    p.add_argument("--fault-seed", type=int, default=0, help="seed of the faults' random draws (default 0)")
    p.add_argument("--fault-name", default=None,
                   help="results folder name of the fault set (default: its kinds and a hash of the spec)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from vobench.runner import run_method

    summary = run_method(
        args.method, args.data or default_data_dir(), args.out or default_results_dir(),
        split=None if args.split == "all" else args.split, config=args.config, checkpoint=args.checkpoint,
        camera=args.camera, workers=args.workers, rerun=args.rerun, only=args.only, progress=not args.no_progress,
        drop_static=not args.keep_static, runs_dir=args.runs, faults=args.fault, fault_seed=args.fault_seed,
        fault_name=args.fault_name,
    )
    for line in summary.artifact_lines():
        print(f"vobench run: using {line}")
    print(summary.line())
    for line in summary.failure_lines():
        print(f"vobench run: {line}", file=sys.stderr)
    return 0 if summary.counts.get("failed", 0) == 0 else 1
