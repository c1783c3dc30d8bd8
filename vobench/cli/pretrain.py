"""``vobench pretrain``: pretrain the FlowNet-like encoder on OpenCV DIS optical flow.

The weights it writes (``OUT/encoder.pt``) initialise DeepVO (``--set flownet_weights=...``) and
MC-Fusion (``--set pretrained_encoder=...``); see :mod:`vobench.learning.flow_pretrain`.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["add_parser", "run"]


def add_parser(parser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (nuScenes layout, synthetic, or KITTI)")
    parser.add_argument("--out", default="runs/encoder", help="folder for encoder.pt and encoder.json")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override one FlowPretrainConfig field (VALUE parsed as JSON); repeatable")
    parser.add_argument("--epochs", type=int, default=None, help="override the epoch count")
    parser.add_argument("--train-split", default="train", help="split whose frames train the encoder")
    parser.add_argument("--val-split", default="val", help="split to report the validation EPE on (empty: none)")
    parser.add_argument("--force", action="store_true", help="retrain even when OUT holds a run of the same config")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args) -> int:
    from vobench.cli.train import _overrides
    from vobench.configs import config_from_dict
    from vobench.data import open_dataset
    from vobench.errors import ConfigError, DataError
    from vobench.learning.flow_pretrain import FlowPretrainConfig, pretrain_encoder

    config = config_from_dict(FlowPretrainConfig, _overrides(args), "--set")
    for option, split in (("--train-split", args.train_split), ("--val-split", args.val_split)):
        if split == "test":
            raise ConfigError(f"{option} test: the encoder is pretrained on train/val only "
                              "(the test split is for the tables)")
    from vobench.data.splits import empty_split_message

    dataset = open_dataset(args.data)
    if not dataset.sequence_names(args.train_split):
        raise DataError(empty_split_message(dataset, args.train_split, "--train-split", suggest=("train",)))
    train = list(dataset.sequences(args.train_split))
    if not train:
        raise DataError(f"{args.data}: every sequence of split {args.train_split!r} is static (path < 10 m, dropped)")
    val = list(dataset.sequences(args.val_split)) if args.val_split else []
    from vobench.cli.train import _say_static

    _say_static(dataset, {args.train_split: train, args.val_split: val}, "pretrain")
    record = pretrain_encoder(train, val, Path(args.out), config, progress=not args.no_progress, resume=not args.force)
    last = record["history"][-1] if record["history"] else {}
    val_part = (f", validation EPE {last['val_epe_conv6']:.3f} px at conv6 "
                f"(zero flow {last['val_zero_flow_epe_conv6']:.3f})"
                if "val_epe_conv6" in last else "")
    print(f"vobench pretrain: {record['train_pairs']} pairs, {len(record['history'])} epochs{val_part} "
          f"-> {record['encoder']}")
    return 0
