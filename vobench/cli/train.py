"""``vobench train``: train a learned method (deepvo, mcfusion) or tune the EKF on a dataset folder.

The recipe (what ``vobench benchmark`` does): ``vobench pretrain --data D`` writes the
flow-pretrained encoder to ``runs/encoder/encoder.pt``; ``vobench train --method deepvo|mcfusion
--data D`` then starts from it (said in one line on stderr and stored in the run's config: the
method's encoder field, ``flownet_weights`` / ``pretrained_encoder``), unless ``--encoder PATH``
names other weights or ``--no-encoder`` asks for a random start. MC-Fusion trains two stages
(per-camera arms, then fusion): ``--epochs`` sets both, ``--epochs-fusion`` stage 2 alone. An
empty validation split is an error (``best.pt`` would silently be the last epoch) unless
``--val-split ''`` asks for training without validation.

Runs in one process, or under ``torchrun --nproc_per_node N [-m] vobench train ...`` (and
multi-node torchrun) with DistributedDataParallel; see :mod:`vobench.learning.trainer`.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["add_parser", "run"]


#: where ``vobench pretrain`` (and the benchmark) write the flow-pretrained encoder
DEFAULT_ENCODER = Path("runs") / "encoder" / "encoder.pt"  # where `vobench benchmark` pretrains it


def _fittable() -> list:
    from vobench.methods import REGISTRY, available_methods

    return [name for name in available_methods() if REGISTRY[name].can_fit]


def add_parser(parser) -> None:
    parser.add_argument("--method", required=True, choices=_fittable(),
                        help="method to fit: deepvo or mcfusion (training), ekf (tuning its noise scales on "
                             "MC-Fusion's per-camera outputs)")
    parser.add_argument("--checkpoint", default=None,
                        help="ekf only: the MC-Fusion checkpoint whose per-camera outputs the EKF fuses")
    parser.add_argument("--data", required=True, help="dataset folder (nuScenes layout, synthetic, or KITTI)")
    parser.add_argument("--config", default=None,
                        help="preset name (default, paper) or a JSON file of config fields "
                             "(optional 'base' preset); default: 'default', or the stored config with --resume")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override one config field (VALUE parsed as JSON, else a string); repeatable")
    parser.add_argument("--out", default=None,
                        help="run folder (default: runs/<method>, where `vobench run` finds it, for the default "
                             "config; runs/<method>-<config> for another)")
    parser.add_argument("--epochs", type=int, default=None,
                        help="override the config's epoch count; mcfusion: of both stages (arms and fusion) unless "
                             "--epochs-fusion is given")
    parser.add_argument("--epochs-fusion", type=int, default=None,
                        help="mcfusion only: epochs of stage 2 (fusion), overriding --epochs there")
    parser.add_argument("--encoder", default=None, metavar="PATH",
                        help=f"flow-pretrained encoder weights to start from (deepvo, mcfusion); default: "
                             f"{DEFAULT_ENCODER} when it exists (written by `vobench pretrain`), else a random start")
    parser.add_argument("--no-encoder", action="store_true",
                        help="start the encoder from random weights even when a pretrained one exists")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    parser.add_argument("--workers", type=int, default=0, help="DataLoader worker processes per rank")
    parser.add_argument("--device", default=None, choices=("cpu", "cuda"), help="device; default: cuda when available")
    parser.add_argument("--train-split", default="train", help="split to train on")
    parser.add_argument("--val-split", default="val",
                        help="split to validate on and pick best.pt by; an empty split is an error, --val-split '' "
                             "trains without validation (best.pt is then the last epoch)")
    parser.add_argument("--max-sequences", type=int, default=0,
                        help="use at most this many training sequences (0: all)")
    parser.add_argument("--max-steps", type=int, default=None, help="stop (with a checkpoint) after this many steps")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar / log lines")


def _overrides(args) -> dict:
    from vobench.configs import parse_field_values
    from vobench.errors import ConfigError

    out = parse_field_values(args.set)
    if args.epochs is not None:
        out["epochs"] = args.epochs
        if getattr(args, "method", None) == "mcfusion":
            out["epochs_fusion"] = args.epochs  # --epochs covers both stages
    if getattr(args, "epochs_fusion", None) is not None:
        if getattr(args, "method", None) != "mcfusion":
            raise ConfigError(f"--epochs-fusion is for mcfusion's stage 2 only (method {args.method})")
        out["epochs_fusion"] = args.epochs_fusion
    return out


def _encoder_override(args, spec, overrides: dict) -> tuple[dict, str | None]:
    """``overrides`` plus the encoder field set to the pretrained weights to use, and the one line
    that says so (None when nothing changes: no encoder field, resumed, set by --set or config)."""
    import sys

    from vobench.errors import ConfigError

    field = spec.encoder_weights_field
    if field is None:
        if args.encoder:
            raise ConfigError(f"--encoder: method {args.method} has no encoder to initialise")
        return overrides, None
    if args.encoder and args.no_encoder:
        raise ConfigError("--encoder and --no-encoder contradict each other")
    if args.resume or field in overrides:
        return overrides, None  # the stored config (resume) or the user's --set decides
    if args.no_encoder:
        print(f"vobench train: {args.method} starts from a random encoder (--no-encoder)", file=sys.stderr)
        return overrides, None
    if args.encoder:
        path = Path(args.encoder)
        if not path.is_file():
            raise ConfigError(f"--encoder {path}: no such file (write one with `vobench pretrain --data DIR --out "
                              f"{path.parent}`)")
    else:
        from vobench.learning.trainer import resolve_config

        if getattr(resolve_config(spec.trainer_module, args.config, overrides or None), field):
            return overrides, None  # the config file names its own weights
        path = DEFAULT_ENCODER
        if not path.is_file():
            print(f"vobench train: {args.method} starts from a random encoder: no {path} (make it first with "
                  f"`vobench pretrain --data {args.data}`, as the benchmark does)", file=sys.stderr)
            return overrides, None
    print(f"vobench train: {args.method} starts from the flow-pretrained encoder {path} ({field}={path})",
          file=sys.stderr)
    return {**overrides, field: str(path)}, str(path)


def run(args) -> int:
    from vobench.data import open_dataset
    from vobench.data.splits import empty_split_message
    from vobench.errors import ConfigError, DataError
    from vobench.methods import get_method

    overrides = _overrides(args)  # option errors before any data is read
    dataset = open_dataset(args.data)
    for option, split in (("--train-split", args.train_split), ("--val-split", args.val_split)):
        hint = "; pass --val-split '' to train without validation" if option == "--val-split" else ""
        try:
            names = dataset.sequence_names(split) if split else [None]
        except ConfigError as exc:  # a split this folder does not define (KITTI has no val)
            raise ConfigError(f"{option}: {exc}{hint}") from None
        if not names:
            raise DataError(empty_split_message(dataset, split, option, suggest=() if hint else ("train",)) + hint)
    train_seqs = list(dataset.sequences(args.train_split))
    if args.max_sequences:
        train_seqs = train_seqs[: args.max_sequences]
    if not train_seqs:
        raise DataError(f"{args.data}: split {args.train_split!r} holds no sequence that moves (all static)")
    val_seqs = list(dataset.sequences(args.val_split)) if args.val_split else []
    if args.val_split and not val_seqs:
        raise DataError(f"{args.data}: every sequence of --val-split {args.val_split!r} is static (path < 10 m, "
                        f"dropped); choose another split or pass --val-split '' to train without validation")
    if not args.val_split:
        import sys

        print("vobench train: no validation split (--val-split ''): best.pt is the last epoch", file=sys.stderr)
    _say_static(dataset, {args.train_split: train_seqs, args.val_split: val_seqs}, "train", args.max_sequences)
    config_name = Path(args.config).stem if args.config else "default"
    from vobench.paths import default_runs_dir

    # the default config's run lands where `vobench run` looks for the method's artifacts
    out = Path(args.out or default_runs_dir() / (args.method if config_name == "default"
                                                 else f"{args.method}-{config_name}"))
    spec = get_method(args.method)
    if not spec.can_fit:
        raise ConfigError(f"method {args.method} has nothing to train or tune")
    overrides, encoder = _encoder_override(args, spec, overrides)
    out_info = spec.fit(train_seqs, val_seqs, out, config=args.config, overrides=overrides or None,
                   resume=args.resume, checkpoint=args.checkpoint, progress=not args.no_progress,
                   workers=args.workers, device=args.device, max_steps=args.max_steps, data_source=str(args.data))
    print(f"vobench train: {args.method} -> "
          + ", ".join(f"{k} {v}" for k, v in out_info.items() if k in ("checkpoint", "config"))
          + (f" (encoder from {encoder})" if encoder else ""))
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
