"""``vobench data``: inspect and validate a nuScenes-layout or KITTI odometry folder.

``vobench data check DIR [--json] [--deep] [--version V]`` lists every scene (frames per camera,
condition) and every problem found (missing tables or files, dangling tokens, corrupt images,
chains leaving their scene, empty scenes); exit 0 without problems, 2 otherwise. ``--json``
prints one object ``{"kind", "version", "scenes": [{"name", "description", "condition",
"cameras"}], "problems"}``.
``vobench data list DIR [--split S]`` prints the sequence names of a split.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["add_parser", "run"]


def add_parser(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    check = sub.add_parser("check", help="validate a dataset folder and list all problems",
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    check.add_argument("dir", metavar="DIR", help="nuScenes root (or version folder) or KITTI odometry root")
    check.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    check.add_argument("--deep", action="store_true",
                       help="decode every image with OpenCV (default: header, size and end-marker checks)")
    check.add_argument("--version", default=None, help="nuScenes version folder when DIR holds several")
    check.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    lst = sub.add_parser("list", help="print the sequence names of a split, one per line",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    lst.add_argument("dir", metavar="DIR")
    lst.add_argument("--split", default=None, help="split name (train, val, test, mini_train, ... or a "
                                                   "vobench_splits.json split); all sequences when omitted")
    lst.add_argument("--version", default=None, help="nuScenes version folder when DIR holds several")


def run(args) -> int:
    if args.data_command == "list":
        from vobench.data import open_dataset

        ds = open_dataset(args.dir, version=args.version)
        for name in ds.sequence_names(args.split):
            print(name)
        return 0
    from vobench.data.check import check_dataset

    report = check_dataset(args.dir, version=args.version, deep=args.deep,
                           progress=not args.json and not args.no_progress and sys.stderr.isatty())
    if args.json:
        print(json.dumps(report.to_json(), indent=1))
    else:
        print(report.summary())
    return 0 if report.ok else 2
