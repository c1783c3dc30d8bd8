"""``vobench train``: train a learned method (deepvo, mcfusion) on a dataset folder.

Runs in one process, or under ``torchrun --nproc_per_node N [-m] vobench train ...`` (and
multi-node torchrun) with DistributedDataParallel; see :mod:`vobench.learning.trainer`.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["add_parser", "run"]


def add_parser(parser) -> None:
    parser.add_argument("--method", required=True,
                        help="method to fit: deepvo or mcfusion (training), ekf (tuning on MC-Fusion outputs)")
    parser.add_argument("--checkpoint", default=None,
                        help="ekf only: the MC-Fusion checkpoint whose per-camera outputs the EKF fuses")
    parser.add_argument("--data", required=True, help="dataset folder (nuScenes layout, synthetic, or KITTI)")
    parser.add_argument("--config", default=None,
                        help="preset name (default, paper) or a JSON file of config fields "
                             "(optional 'base' preset); default: 'default', or the stored config with --resume")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override one config field (VALUE parsed as JSON, else a string); repeatable")
    parser.add_argument("--out", default=None, help="run folder (default: runs/<method>-<config>)")
    parser.add_argument("--epochs", type=int, default=None, help="override the config's epoch count")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    parser.add_argument("--workers", type=int, default=0, help="DataLoader worker processes per rank")
    parser.add_argument("--device", default=None, choices=("cpu", "cuda"), help="default: cuda when available")
    parser.add_argument("--train-split", default="train", help="split to train on")
    parser.add_argument("--val-split", default="val", help="split to validate on (empty: none)")
    parser.add_argument("--max-sequences", type=int, default=0, help="use at most this many training sequences (0: all)")
    parser.add_argument("--max-steps", type=int, default=None, help="stop (with a checkpoint) after this many steps")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar / log lines")


def _overrides(args) -> dict:
    from vobench.errors import ConfigError

    out = {}
    for item in args.set:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected FIELD=VALUE")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    if args.epochs is not None:
        out["epochs"] = args.epochs
    return out


def run(args) -> int:
    from vobench.data import open_dataset
    from vobench.errors import ConfigError, DataError
    from vobench.methods import get_method

    dataset = open_dataset(args.data)
    train_seqs = list(dataset.sequences(args.train_split))
    if args.max_sequences:
        train_seqs = train_seqs[: args.max_sequences]
    if not train_seqs:
        raise DataError(f"{args.data}: split {args.train_split!r} holds no sequence")
    val_seqs = list(dataset.sequences(args.val_split)) if args.val_split else []
    _say_static(dataset, {args.train_split: train_seqs, args.val_split: val_seqs}, "train", args.max_sequences)
    config_name = Path(args.config).stem if args.config else "default"
    out = Path(args.out or Path("runs") / f"{args.method}-{config_name}")
    spec = get_method(args.method)
    if not spec.can_fit:
        raise ConfigError(f"method {args.method} has nothing to train or tune")
    out_info = spec.fit(train_seqs, val_seqs, out, config=args.config, overrides=_overrides(args) or None,
                   resume=args.resume, checkpoint=args.checkpoint, progress=not args.no_progress,
                   workers=args.workers, device=args.device, max_steps=args.max_steps, data_source=str(args.data))
    print(f"vobench train: {args.method} -> " + ", ".join(f"{k} {v}" for k, v in out_info.items() if k in ("checkpoint", "config")))
    return 0


def _say_static(dataset, kept: dict, command: str, capped: int = 0) -> None:
    """One stderr line per split that lost static sequences to the paper's rule (Dataset.sequences)."""
    import sys

    for split, seqs in kept.items():
        if not split or capped:
            continue
        dropped = len(dataset.sequence_names(split)) - len(seqs)
        if dropped:
            print(f"vobench {command}: {dropped} static sequence(s) of split {split!r} dropped "
                  "(ground-truth path < 10 m, the paper's protocol)", file=sys.stderr)
