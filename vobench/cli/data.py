"""``vobench data``: inspect and validate a nuScenes-layout or KITTI odometry folder.

``vobench data check DIR [--json] [--deep] [--version V]`` lists every scene (frames per camera,
condition) and every problem found (missing tables or files, dangling tokens, corrupt images,
chains leaving their scene, empty scenes); exit 0 without problems, 2 otherwise. ``--json``
prints one object ``{"kind", "version", "scenes": [{"name", "description", "condition",
"cameras"}], "problems"}``.
``vobench data list DIR`` prints every split of the folder and its size (``all``: every
sequence); ``vobench data list DIR --split S`` the sequence names of split S, one per line, and
exits 2 with the reason and the splits that exist when S is empty.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["add_parser", "run"]


def add_parser(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    from vobench.cli import HelpFormatter

    check = sub.add_parser("check", help="validate a dataset folder and list all problems",
                           description="validate a dataset folder and list all problems",
                           epilog="example:\n  vobench data check data/default --deep", formatter_class=HelpFormatter)
    check.add_argument("dir", metavar="DIR", help="nuScenes root (or version folder) or KITTI odometry root")
    check.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    check.add_argument("--deep", action="store_true",
                       help="decode every image with OpenCV (default: header, size and end-marker checks)")
    check.add_argument("--version", default=None, help="nuScenes version folder when DIR holds several")
    check.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    lst = sub.add_parser("list", help="print every split and its size, or the sequence names of one split",
                         description="print every split and its size, or (--split) the sequence names of one "
                                     "split, one per line; an empty split is an error that says why",
                         epilog="example:\n  vobench data list data/default --split test",
                         formatter_class=HelpFormatter)
    lst.add_argument("dir", metavar="DIR")
    lst.add_argument("--split", default=None, help="print the sequence names of this split (train, val, test, "
                                                   "mini_train, ..., a vobench_splits.json split, or all); "
                                                   "without it: every split and its size")
    lst.add_argument("--version", default=None, help="nuScenes version folder when DIR holds several")


def run(args) -> int:
    if args.data_command == "list":
        from vobench.data import open_dataset
        from vobench.data.splits import empty_split_message, split_sizes
        from vobench.errors import DataError

        ds = open_dataset(args.dir, version=args.version)
        if args.split is None:
            for split, size in split_sizes(ds).items():
                print(f"{split}\t{size}")
            return 0
        names = ds.sequence_names(None if args.split == "all" else args.split)
        if not names:
            raise DataError(empty_split_message(ds, args.split))
        for name in names:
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
