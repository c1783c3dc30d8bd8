"""The learned methods' val-split search (``benchmarks/learned_val_choice.md``): MC-Fusion's fusion
stage on fixed arms, and the table of every searched point's validation curve.

DeepVO's points are ordinary ``vobench train --method deepvo --set ... --out DIR`` runs; MC-Fusion's
are its stage 2 alone, trained on the arms of an existing run (stage 1 takes 5 min an epoch on 2
cores, and the search is about the fusion module), which ``vobench train`` cannot do::

    # from the folder the committed run's relative paths (runs/...) resolve in
    python benchmarks/learned_val_search.py fusion --data data/default --stage2 runs/mcfusion/fusion \
        --out /tmp/search/mcfusion-lr1e-3 --set lr=0.001
    python benchmarks/learned_val_search.py fusion --data data/default --out /tmp/search/mcfusion-ep10 \
        --resume --epochs 10          # a copy of runs/mcfusion/fusion, continued
    python benchmarks/learned_val_search.py report --run default=runs/deepvo --run lr1e-4=/tmp/search/deepvo-lr1e-4

``report`` reads each run folder's ``history.json`` (``--max-epochs`` counts only the first epochs)
and prints one Markdown row per run: the best epoch by ``val_rpe_trans_rmse`` (the criterion
``best.pt`` is chosen by), its translation and rotation RMSE, the last epoch's, and the seconds.
The script never reads a test split: training validates on ``--val-split`` (default ``val``) and
refuses ``test``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vobench.errors import VobenchError


def _parse_set(items) -> dict:
    from vobench.configs import parse_field_values
    from vobench.errors import ConfigError

    try:
        return parse_field_values(items)
    except ConfigError as exc:
        raise SystemExit(f"learned_val_search: {exc}") from None


def train_fusion(data: str, out: Path, *, stage2: Path | None, overrides: dict, epochs: int | None,
                 resume: bool, val_split: str = "val", progress: bool = False):
    """Train MC-Fusion's stage 2 into ``out`` from the stage-2 config stored in ``stage2/run.json``
    (its ``arms_checkpoint`` and target scaling included) with ``overrides``; or, with ``resume``,
    continue the run in ``out`` (a copy of such a folder) to ``epochs``."""
    from vobench.configs import config_from_dict
    from vobench.data import open_dataset
    from vobench.errors import ConfigError
    from vobench.learning.trainer import train
    from vobench.mcfusion.config import McFusionConfig

    if val_split == "test":
        raise SystemExit("learned_val_search: the search validates on train/val splits only, not on test")
    dataset = open_dataset(data)
    train_seqs = list(dataset.sequences("train"))
    val_seqs = list(dataset.sequences(val_split))
    if resume:
        config, overrides = None, {**overrides, **({"epochs": epochs} if epochs else {})}
    else:
        record = Path(stage2) / "run.json"
        try:
            stored = json.loads(record.read_text())["config"]
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ConfigError(f"{record}: not a run record with a config ({exc!r})") from None
        if stored.get("stage") != "fusion":
            raise SystemExit(f"learned_val_search: {record} is not a stage-2 (fusion) run")
        config = config_from_dict(McFusionConfig, stored, str(record))
        overrides = {**overrides, **({"epochs": epochs} if epochs else {})}
    result = train("vobench.mcfusion", train_seqs, val_seqs, out, config=config, overrides=overrides or None,
                   resume=resume, progress=progress, data_source=str(data))
    print(f"learned_val_search: {out}: {result.epochs_done} epochs, best epoch {result.best_epoch} "
          f"val_rpe_trans_rmse {result.best_metric:.4f}")


def report_rows(runs: list[tuple[str, Path]], max_epochs: int | None = None) -> list[str]:
    """One Markdown table row per ``(label, run folder)``."""
    rows = ["| point | epochs | best epoch | val RPE trans (m) | val RPE rot (deg) | last epoch trans / rot | s |",
            "|---|---|---|---|---|---|---|"]
    for label, folder in runs:
        path = Path(folder) / "history.json"
        try:
            history = json.loads(path.read_text())[: max_epochs or None]
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(f"learned_val_search: {path}: {exc}") from None
        scored = [h for h in history if h.get("val_rpe_trans_rmse") is not None]
        if not scored:
            raise SystemExit(f"learned_val_search: {path}: no epoch has val_rpe_trans_rmse")
        best = min(scored, key=lambda h: h["val_rpe_trans_rmse"])
        last = history[-1]
        seconds = sum(h.get("seconds", 0.0) for h in history)
        rows.append(f"| {label} | {len(history)} | {best['epoch']} | {best['val_rpe_trans_rmse']:.4f} | "
                    f"{best['val_rpe_rot_rmse']:.4f} | {last['val_rpe_trans_rmse']:.4f} / "
                    f"{last['val_rpe_rot_rmse']:.4f} | {seconds:.0f} |")
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    fusion = sub.add_parser("fusion", help="train MC-Fusion's stage 2 on fixed arms")
    fusion.add_argument("--data", required=True)
    fusion.add_argument("--out", required=True, type=Path)
    fusion.add_argument("--stage2", type=Path, help="stage-2 run folder whose run.json config is the start")
    fusion.add_argument("--set", action="append", metavar="FIELD=VALUE")
    fusion.add_argument("--epochs", type=int)
    fusion.add_argument("--resume", action="store_true", help="continue the run in --out")
    fusion.add_argument("--val-split", default="val")
    report = sub.add_parser("report", help="Markdown table of run folders' validation curves")
    report.add_argument("--run", action="append", required=True, metavar="LABEL=DIR")
    report.add_argument("--max-epochs", type=int)
    args = parser.parse_args(argv)
    try:
        return _command(parser, args)
    except (VobenchError, OSError) as exc:  # a wrong path, an --out that already holds a run
        print(f"learned_val_search: {exc}", file=sys.stderr)
        return 2


def _command(parser, args) -> int:
    if args.command == "fusion":
        if not args.resume and args.stage2 is None:
            parser.error("fusion: give --stage2 (a fresh run) or --resume")
        train_fusion(args.data, args.out, stage2=args.stage2, overrides=_parse_set(args.set), epochs=args.epochs,
                     resume=args.resume, val_split=args.val_split)
    else:
        runs = []
        for item in args.run:
            label, sep, folder = item.partition("=")
            if not sep:
                parser.error(f"--run {item!r}: expected LABEL=DIR")
            runs.append((label, Path(folder)))
        print("\n".join(report_rows(runs, args.max_epochs)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
