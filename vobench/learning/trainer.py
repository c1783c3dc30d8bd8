"""The trainer every learned method shares (DeepVO, MC-Fusion).

``train(method, train_sequences, val_sequences, out_dir, ...)`` runs epochs of shuffled windows
with the configured optimiser (Adam / Adagrad / SGD), gradient-norm clipping and
ReduceLROnPlateau on the validation RPE; after every epoch it validates (translation RPE between
consecutive frames on the validation sequences, see :mod:`vobench.learning.metrics`) and writes
``last.pt`` (and ``best.pt`` when the metric improved) atomically, plus ``history.json`` and the
run record ``run.json`` (config, seed, package versions, git revision). ``resume=True`` continues
from ``last.pt`` exactly: parameters, optimiser, scheduler, RNG states and the position in the
epoch (the data order depends only on seed and epoch). A non-finite loss stops the run with a
:class:`TrainingError` naming the step, leaving the last good checkpoint untouched.

The same code runs under ``torchrun`` with DistributedDataParallel (gloo on CPU, nccl on GPU,
see :mod:`vobench.learning.distributed`); only rank 0 logs and writes files.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from vobench.configs import config_differences, config_from_json, config_to_dict, config_to_json, load_config
from vobench.errors import ConfigChangedError, ConfigError, VobenchError
from vobench.formats import atomic_write_text
from vobench.learning import distributed as ddp_util
from vobench.learning.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from vobench.learning.method import method_module
from vobench.learning.metrics import consecutive_rpe

__all__ = ["TrainingError", "TrainResult", "resolve_config", "make_optimizer", "seed_everything",
           "release_freed_memory", "validate", "train"]


class TrainingError(VobenchError):
    """Training cannot go on (non-finite loss); the message names the epoch and step."""


@dataclass
class TrainResult:
    """Outcome of :func:`train` (on every rank; files exist on rank 0's machine)."""

    out_dir: Path
    epochs_done: int
    global_step: int
    best_metric: float | None
    best_epoch: int | None
    stopped: bool = False  # True when max_steps ended the run before config.epochs
    history: list = field(default_factory=list)
    config: object = None
    model: object = None  # the trained module (unwrapped from DDP), in train mode

    @property
    def last_checkpoint(self) -> Path:
        return self.out_dir / "last.pt"

    @property
    def best_checkpoint(self) -> Path:
        return self.out_dir / "best.pt"


def resolve_config(method, spec=None, overrides: dict | None = None):
    """The config of ``method`` (a learned-method module or its import path,
    :func:`vobench.learning.method.method_module`) from a preset name / JSON path / instance, plus overrides."""
    module = method_module(method)
    cls = type(module.PRESETS["default"])
    return load_config(cls, module.PRESETS, spec, overrides)


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    """glibc's ``malloc_trim`` from the C library already loaded in this process (None where
    there is none: macOS, Windows, musl)."""
    import ctypes

    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None


def release_freed_memory() -> bool:
    """Hand the heap memory freed by the last step back to the OS (glibc ``malloc_trim(0)``).

    Why: glibc keeps freed heap pages, and MC-Fusion's stage 2 (frozen arms encoded under
    ``no_grad``, ~300 MB of transient activations per step at the default size) then grew the
    process by ~280 MB per step, to 17-24 GB resident on the default data; trimming after each
    step kept it at ~1 GB with no slow-down (``python benchmarks/training_memory.py``). Returns
    whether a trim ran.
    """
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


def seed_everything(seed: int) -> None:
    import random

    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


def make_optimizer(config, parameters):
    """The configured optimiser over ``parameters``."""
    if config.optimizer == "adam":
        return torch.optim.Adam(parameters, lr=config.lr, betas=tuple(config.betas), weight_decay=config.weight_decay)
    if config.optimizer == "adagrad":
        return torch.optim.Adagrad(parameters, lr=config.lr, weight_decay=config.weight_decay)
    if config.optimizer == "sgd":
        return torch.optim.SGD(parameters, lr=config.lr, momentum=0.9, weight_decay=config.weight_decay)
    raise ConfigError(f"unknown optimizer {config.optimizer!r}")


def validate(learned, model, sequences, device, camera=None) -> dict:
    """Pooled consecutive-frame RPE of ``learned.predict_sequence`` over ``sequences``.

    Returns ``{"rpe_trans_rmse": m, "rpe_rot_rmse": deg, "zero_motion_trans_rmse": m, "pairs": n,
    "sequences": k}`` (RMSE over all frame pairs of all sequences; the zero-motion figure is the
    RPE of a vehicle that never moves, for scale).
    """
    from vobench.trajectory import Trajectory

    was_training = model.training
    model.eval()
    sq_t = sq_r = sq_zero = 0.0
    n = 0
    try:
        with torch.no_grad():
            for seq in sequences:
                ref = seq.camera(camera).ego_poses
                est = learned.predict_sequence(model, seq, device)
                m = consecutive_rpe(ref, est)
                z = consecutive_rpe(ref, Trajectory(np.broadcast_to(np.eye(4), ref.poses.shape)))
                k = m["pairs"]
                sq_t += m["rpe_trans_rmse"] ** 2 * k
                sq_r += m["rpe_rot_rmse"] ** 2 * k
                sq_zero += z["rpe_trans_rmse"] ** 2 * k
                n += k
    finally:
        model.train(was_training)
    if n == 0:
        return {}
    return {"rpe_trans_rmse": float(np.sqrt(sq_t / n)), "rpe_rot_rmse": float(np.sqrt(sq_r / n)),
            "zero_motion_trans_rmse": float(np.sqrt(sq_zero / n)), "pairs": n, "sequences": len(sequences)}


def _gather_rng(ctx) -> list:
    state = rng_state()
    if not ctx.distributed:
        return [state]
    out = [None] * ctx.world_size
    torch.distributed.all_gather_object(out, state)
    return out


def train(method, train_sequences, val_sequences, out_dir, *, config=None, overrides: dict | None = None,
          resume: bool = False, workers: int = 0, device: str | None = None, max_steps: int | None = None,
          progress: bool = True, data_source: str | None = None) -> TrainResult:
    """Train ``method`` and write checkpoints into ``out_dir``.

    Args:
        method: the learned method's module or its import path (the registered method's
            ``trainer_module``: ``baselines.deepvo``, ``vobench.mcfusion``); its ``METHOD`` name is
            stored in the checkpoints.
        train_sequences, val_sequences: :class:`vobench.data.Sequence` lists (val may be empty:
            then the mean training loss selects the best checkpoint).
        out_dir: run folder (``last.pt``, ``best.pt``, ``history.json``, ``run.json``).
        config: preset name, JSON path or config instance; None: ``default``, or when resuming the
            config stored in ``last.pt``.
        overrides: config fields to change (e.g. ``{"epochs": 30}``); when resuming only
            ``RESUMABLE_FIELDS`` may differ from the stored config.
        resume: continue from ``out_dir/last.pt`` (a fresh start when there is none).
        workers: DataLoader worker processes per rank.
        device: ``cpu`` / ``cuda`` / None (CUDA when available).
        max_steps: stop (with a checkpoint) after this many optimiser steps in total.
        progress: show the tqdm bar (rank 0).

    Raises:
        ConfigError: ``out_dir`` already holds a run and ``resume`` is False, or a training
            sequence's ``split`` is ``"test"`` (names it).
        CheckpointError: ``last.pt`` is of another method or an incompatible config
            (:class:`~vobench.errors.ConfigChangedError` when its config differs; also for
            ``overrides`` of non-resumable fields when resuming with ``config=None``).
        DataError: no training window (every stream shorter than the window).
        TrainingError: non-finite loss (names the step; the last good checkpoint is kept).
    """
    from tqdm import tqdm

    out_dir = Path(out_dir)
    last_path, best_path = out_dir / "last.pt", out_dir / "best.pt"
    ctx = ddp_util.setup_distributed(device)
    log = (lambda msg: tqdm.write(msg)) if (ctx.is_main and progress) else (lambda msg: None)
    try:
        train_sequences = list(train_sequences)
        # Training on a test split would leak it into the scores; validating on one is the caller's call.
        on_test = [s.name for s in train_sequences if getattr(s, "split", None) == "test"]
        if on_test:
            raise ConfigError(f"training sequence(s) {', '.join(on_test)} belong to the test split; "
                              f"train on train (or val) sequences only")
        module = method_module(method)
        method = module.METHOD
        cls = type(module.PRESETS["default"])
        ckpt = None
        if last_path.exists() and not resume:
            raise ConfigError(f"{out_dir} already holds a run (last.pt); pass --resume to continue it "
                              f"or choose another --out")
        if resume and last_path.exists():
            ckpt = load_checkpoint(last_path, method)
            saved = config_from_json(cls, ckpt["config_json"], f"{last_path} config")
            # config=None resumes the stored config; overrides then face the same check as an
            # explicit config: only RESUMABLE_FIELDS may change.
            wanted = load_config(cls, module.PRESETS, saved if config is None else config, overrides)
            diffs = [f for f in config_differences(saved, wanted)
                     if f not in cls.RESUMABLE_FIELDS and f != "name" and getattr(wanted, f) is not None]
            if diffs:
                raise ConfigChangedError(
                    f"{last_path}: cannot resume with another config; differing field(s): "
                    + ", ".join(f"{f} (saved {getattr(saved, f)!r}, requested {getattr(wanted, f)!r})" for f in diffs),
                    out_dir)
            config = dataclasses.replace(saved, **{f: getattr(wanted, f) for f in cls.RESUMABLE_FIELDS})
        else:
            config = load_config(cls, module.PRESETS, config, overrides)
            config = module.prepare_config(config, train_sequences)

        seed_everything(config.seed)  # identical initial parameters on every rank
        learned = module.build_method(config, pretrained=ckpt is None)
        model = learned.model.to(ctx.device)
        if ctx.distributed and ctx.device.type == "cuda" and config.sync_batchnorm:
            model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
            learned.model = model
        optimizer = make_optimizer(config, model.parameters())
        # lr_factor 1.0: constant learning rate (no scheduler); see TrainConfig.schedule_can_act
        scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimizer, mode="min", factor=config.lr_factor, patience=config.lr_patience,
            min_lr=config.lr_min) if config.lr_factor < 1.0 else None
        if scheduler is not None and not config.schedule_can_act and ctx.is_main:
            log(f"warning: lr_patience {config.lr_patience} >= epochs {config.epochs}: the learning-rate "
                "schedule can never act in this run")
        dataset = learned.train_dataset(train_sequences)
        val_sequences = list(val_sequences)
        if config.val_max_sequences:
            val_sequences = val_sequences[: config.val_max_sequences]

        start_epoch = step_in_epoch = global_step = 0
        best_metric = best_epoch = None
        history: list = []
        sums = {}
        if ckpt is not None:
            model.load_state_dict(ckpt["model"])
            if ckpt.get("optimizer") is not None:
                optimizer.load_state_dict(ckpt["optimizer"])
            if ckpt.get("scheduler") is not None and scheduler is not None:
                scheduler.load_state_dict(ckpt["scheduler"])
            start_epoch, step_in_epoch = int(ckpt["epoch"]), int(ckpt["step_in_epoch"])
            global_step = int(ckpt["global_step"])
            best_metric, best_epoch = ckpt.get("best_metric"), ckpt.get("best_epoch")
            history = list(ckpt.get("history", []))
            sums = dict(ckpt.get("epoch_sums", {}))
            states = ckpt.get("rng", [])
            if len(states) == ctx.world_size:
                set_rng_state(states[ctx.rank])
            else:  # another world size: the data order is still exact, dropout masks are re-seeded
                log(f"resume: checkpoint from {len(states)} process(es), now {ctx.world_size}: dropout RNG re-seeded")
                torch.manual_seed(config.seed + 7919 * (global_step + 1) + ctx.rank)
            log(f"resumed {last_path} at epoch {start_epoch + 1}, step {step_in_epoch} (global step {global_step})")
        elif ctx.rank > 0:
            torch.manual_seed(config.seed + ctx.rank)  # distinct dropout masks per rank
        net = model
        if ctx.distributed:
            net = torch.nn.parallel.DistributedDataParallel(
                model, device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None)

        if ctx.is_main:
            from vobench.provenance import run_record

            out_dir.mkdir(parents=True, exist_ok=True)
            record = run_record(
                method=method, config=config_to_dict(config), seed=config.seed, world_size=ctx.world_size,
                backend=ctx.backend, device=str(ctx.device), data=data_source, workers=workers,
                train_sequences=[s.name for s in train_sequences], val_sequences=[s.name for s in val_sequences],
                train_windows=len(dataset), resumed=ckpt is not None,
                parameters=int(sum(p.numel() for p in model.parameters())))
            atomic_write_text(out_dir / ("run.json" if ckpt is None else f"run.resume{global_step}.json"),
                              json.dumps(record, indent=2))

        def payload(epoch, step):
            states = _gather_rng(ctx)
            return {"method": method, "config_json": config_to_json(config), "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "scheduler": None if scheduler is None else scheduler.state_dict(),
                    "epoch": epoch, "step_in_epoch": step, "global_step": global_step,
                    "best_metric": best_metric, "best_epoch": best_epoch, "history": history,
                    "epoch_sums": dict(sums), "rng": states, "world_size": ctx.world_size}

        def checkpoint(epoch, step, best=False):
            blob = payload(epoch, step)  # collective (all ranks gather RNG states)
            if ctx.is_main:
                save_checkpoint(last_path, blob)
                if best:
                    save_checkpoint(best_path, blob)

        batch = config.batch_size
        loader_gen = torch.Generator()  # keeps DataLoader seeding off the global RNG (dropout)
        stopped = False
        for epoch in range(start_epoch, config.epochs):
            sampler = ddp_util.EpochShardSampler(len(dataset), config.seed, epoch, ctx.rank, ctx.world_size,
                                                 skip=step_in_epoch * batch)
            loader = DataLoader(dataset, batch_size=batch, sampler=sampler, num_workers=workers, generator=loader_gen)
            steps_total = step_in_epoch + len(loader)
            if step_in_epoch == 0:
                sums = {"loss": 0.0, "pairs": 0, "steps": 0, "seconds": 0.0}
            net.train()
            bar = tqdm(total=steps_total, initial=step_in_epoch, desc=f"epoch {epoch + 1}/{config.epochs}",
                       disable=not (ctx.is_main and progress), leave=False, dynamic_ncols=True)
            step = step_in_epoch
            tick = time.perf_counter()
            for item in loader:
                loss, metrics = learned.loss(net, item, ctx.device)
                finite = ddp_util.all_min(float(torch.isfinite(loss.detach()).all()), ctx)
                if finite < 1:
                    bar.close()
                    kept = (f"last good checkpoint {last_path} left untouched" if last_path.exists()
                            else "no checkpoint written")
                    raise TrainingError(
                        f"non-finite loss ({float(loss.detach()):.4g} on rank {ctx.rank}) at epoch {epoch + 1}, "
                        f"step {step + 1} (global step {global_step + 1}); stopped, {kept}. "
                        "Lower lr or check the data.")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if config.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
                optimizer.step()
                release_freed_memory()
                step += 1
                global_step += 1
                pairs = int(item["labels"].shape[0] * item["labels"].shape[1]) * ctx.world_size
                now = time.perf_counter()
                sums["loss"] += float(loss.detach())
                sums["pairs"] += pairs
                sums["steps"] += 1
                sums["seconds"] += now - tick
                tick = now
                bar.update(1)
                bar.set_postfix(loss=f"{sums['loss'] / sums['steps']:.4f}",
                                pairs_s=f"{sums['pairs'] / max(sums['seconds'], 1e-9):.1f}")
                if config.checkpoint_every and global_step % config.checkpoint_every == 0:
                    checkpoint(epoch, step)
                if max_steps is not None and global_step >= max_steps:
                    stopped = True
                    break
            bar.close()
            if stopped:
                checkpoint(epoch, step)
                log(f"stopped after {global_step} steps (max_steps); resume with --resume")
                break
            step_in_epoch = 0
            train_loss = sums["loss"] / max(sums["steps"], 1)
            # a method may define its own validation record (MC-Fusion's stage 1 scores every camera)
            run_validation = getattr(learned, "validate", None) or (
                lambda m, seqs, dev: validate(learned, m, seqs, dev, config.camera))
            val = run_validation(model, val_sequences, ctx.device) if (ctx.is_main and val_sequences) else {}
            metric = val.get("rpe_trans_rmse", train_loss) if ctx.is_main else None
            metric = ddp_util.broadcast_float(metric, ctx)
            if scheduler is not None:
                scheduler.step(metric)
            improved = best_metric is None or metric < best_metric
            if improved:
                best_metric, best_epoch = float(metric), epoch + 1
            entry = {"epoch": epoch + 1, "train_loss": train_loss, "lr": optimizer.param_groups[0]["lr"],
                     "pairs_per_s": sums["pairs"] / max(sums["seconds"], 1e-9), "seconds": sums["seconds"],
                     "global_step": global_step, **{f"val_{k}": v for k, v in val.items()}}
            history.append(entry)
            checkpoint(epoch + 1, 0, best=improved)
            if ctx.is_main:
                atomic_write_text(out_dir / "history.json", json.dumps(history, indent=2))
            vtext = (f"val RPE {val['rpe_trans_rmse']:.4f} m / {val['rpe_rot_rmse']:.3f} deg "
                     f"(zero motion {val['zero_motion_trans_rmse']:.4f} m)") if val else "no validation set"
            log(f"epoch {epoch + 1}/{config.epochs}: loss {train_loss:.5f}, {vtext}, "
                f"lr {entry['lr']:.2e}, {entry['pairs_per_s']:.1f} pairs/s{' *best*' if improved else ''}")
        epochs_done = len(history)
        if ctx.is_main and not stopped:
            log(f"done: {epochs_done} epoch(s), {global_step} steps, best metric {best_metric} at epoch {best_epoch}; "
                f"checkpoints in {out_dir}")
        return TrainResult(out_dir, epochs_done, global_step, best_metric, best_epoch, stopped, history, config, model)
    finally:
        ddp_util.teardown_distributed(ctx)
