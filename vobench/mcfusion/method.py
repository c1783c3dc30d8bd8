"""MC-Fusion as a :class:`vobench.learning.method.LearnedMethod` for the shared trainer, and the
two-stage training built from two trainer runs.

Stage 1 (``config.stage = "arms"``): every camera's arm (encoder + BiLSTM + MDN) is trained by the
NLL of the vehicle's relative pose over *its own* frame pairs (its own clock, its own ego poses:
:class:`vobench.learning.windows.MultiCameraWindowDataset`); the loss is the sum of the cameras'
independent NLLs. The stage-1 checkpoint is chosen by the mean over cameras of each camera's
validation RPE on its own frames (:meth:`McFusionMethod.validate`).
Stage 2 (``"fusion"``): the fusion module is trained by the paper's weighted MSE on the reference
camera's steps, the frozen arms' mixtures re-expressed over them (:mod:`vobench.clocks`), starting
from the stage-1 checkpoint (``arms_checkpoint``), with random camera dropout; its checkpoint is
chosen by the fused pose's validation RPE. Parameters a stage does not train have
``requires_grad = False``, so DistributedDataParallel sees only the trained ones.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from vobench.configs import config_differences, config_from_json
from vobench.errors import CheckpointError, ConfigError
from vobench.learning.checkpoint import load_checkpoint
from vobench.learning.labels import relative_pose_labels
from vobench.learning.windows import MultiCameraWindowDataset, image_statistics
from vobench.mcfusion.config import McFusionConfig
from vobench.mcfusion.inference import METHOD, predict
from vobench.mcfusion.model import McFusionNet

__all__ = ["PRESETS", "McFusionMethod", "batch_to_pairs", "prepare_config", "build_method", "train_two_stage"]

PRESETS: dict = McFusionConfig.presets()


def batch_to_pairs(batch: dict, device=None):
    """Own-clock ``(pairs (B, P, C, 6, H, W), available (B, P, C), camera_labels (B, P, C, 6))``
    from a collated :class:`vobench.learning.windows.MultiCameraWindowDataset` batch (``images
    (B, C, P + 1, 3, H, W)``, ``pair_available (B, C, P)``, ``camera_labels (B, C, P, 6)``)."""
    images = batch["images"].to(device)
    pairs = torch.cat([images[:, :, :-1], images[:, :, 1:]], dim=3).transpose(1, 2)
    available = batch["pair_available"].to(device).transpose(1, 2)
    return pairs, available, batch["camera_labels"].to(device).transpose(1, 2)


class McFusionMethod:
    """:class:`vobench.learning.method.LearnedMethod` of MC-Fusion (one stage per instance)."""

    name = METHOD

    def __init__(self, config: McFusionConfig, model: McFusionNet | None = None):
        self.config = config
        self.model = model if model is not None else McFusionNet(config)

    def train_dataset(self, sequences):
        c = self.config
        return MultiCameraWindowDataset(sequences, c.cameras, c.window, c.stride, c.image_size,
                                        reference=c.reference_camera, mean=c.image_mean, std=c.image_std,
                                        max_pair_dt=c.max_pair_dt)

    def loss(self, model, batch: dict, device):
        pairs, available, camera_labels = batch_to_pairs(batch, device)
        if self.config.stage == "arms":
            losses = model(pairs, available, targets=camera_labels, mode="arm_losses")
            return losses.sum(), {f"nll_{c}": float(v) for c, v in zip(self.config.cameras, losses.detach())}
        loss = model(pairs, available, targets=batch["labels"].to(device), mode="fusion_loss",
                     camera_times=batch["camera_times"], reference_times=batch["reference_times"])
        return loss, {"fusion_mse": float(loss.detach())}

    def predict_sequence(self, model, sequence, device):
        """The fused pose's trajectory (reference camera's frame times)."""
        return predict(model, self.config, sequence, device).fused_trajectory()

    def validate(self, model, sequences, device) -> dict:
        """Validation record the trainer selects checkpoints by (``rpe_trans_rmse``).

        Stage 2: the fused pose against the reference camera's ground truth. Stage 1: each
        camera's MDN-mean trajectory on its own frames against its own ground truth; the metric
        is the mean over cameras of their pooled RPEs (every arm counts, not only the reference
        camera's), each camera's figure kept as ``rpe_trans_rmse_<CAM>``.
        """
        from vobench.learning.metrics import consecutive_rpe
        from vobench.trajectory import Trajectory

        if self.config.stage == "fusion":
            from vobench.learning.trainer import validate

            return validate(self, model, sequences, device, camera=self.config.reference_camera)
        sq = {c: [0.0, 0.0, 0, 0.0] for c in self.config.cameras}
        for seq in sequences:
            pred = predict(model, self.config, seq, device)
            for c in pred.cameras:
                if c not in seq.cameras or seq.cameras[c].ego_poses is None:
                    continue
                est = pred.camera_trajectory(c)
                if est is None or len(est) < 2:
                    continue
                lo, hi = pred.camera_run(c)
                truth = Trajectory(seq.cameras[c].ego_poses.poses[lo:hi + 1])
                m = consecutive_rpe(truth, est)
                zero = consecutive_rpe(truth, Trajectory(np.broadcast_to(np.eye(4), truth.poses.shape)))
                sq[c][0] += m["rpe_trans_rmse"] ** 2 * m["pairs"]
                sq[c][1] += m["rpe_rot_rmse"] ** 2 * m["pairs"]
                sq[c][2] += m["pairs"]
                sq[c][3] += zero["rpe_trans_rmse"] ** 2 * m["pairs"]
        per_cam = {c: tuple(float(np.sqrt(v / n)) for v in (t, r, z)) for c, (t, r, n, z) in sq.items() if n}
        if not per_cam:
            return {}
        return {"rpe_trans_rmse": float(np.mean([v[0] for v in per_cam.values()])),
                "rpe_rot_rmse": float(np.mean([v[1] for v in per_cam.values()])),
                "zero_motion_trans_rmse": float(np.mean([v[2] for v in per_cam.values()])),
                **{f"rpe_trans_rmse_{c}": v[0] for c, v in per_cam.items()},
                "pairs": int(sum(v[2] for v in sq.values())), "sequences": len(sequences)}


def prepare_config(config: McFusionConfig, train_sequences) -> McFusionConfig:
    """Fill the image statistics (reference camera's training frames) and the label
    standardisation (every camera's own-pair training labels) when the config leaves them None."""
    changes = {}
    if config.image_mean is None or config.image_std is None:
        mean, std = image_statistics(train_sequences, config.image_size, config.reference_camera)
        changes.update(image_mean=config.image_mean or mean, image_std=config.image_std or std)
    if config.target_mean is None or config.target_std is None:
        labels = np.concatenate([relative_pose_labels(s.cameras[c].ego_poses.poses)
                                 for s in train_sequences for c in config.cameras
                                 if c in s.cameras and s.cameras[c].ego_poses is not None and len(s.cameras[c]) > 1])
        if len(labels) < 2:
            raise ConfigError("MC-Fusion prepare_config: fewer than 2 training labels")
        std = np.maximum(labels.std(axis=0), 1e-6)  # floor: a dimension that never moves
        changes.update(target_mean=tuple(float(v) for v in labels.mean(axis=0)),
                       target_std=tuple(float(v) for v in std))
    return dataclasses.replace(config, **changes) if changes else config


def _load_arms(net: McFusionNet, config: McFusionConfig) -> None:
    path = Path(config.arms_checkpoint)
    blob = load_checkpoint(path, METHOD)
    saved = config_from_json(McFusionConfig, blob["config_json"], f"{path} config")
    diffs = config_differences(saved, config, McFusionConfig.ARCHITECTURE_FIELDS)
    if diffs:
        raise CheckpointError(f"{path}: stage-1 checkpoint of another architecture; differing: {', '.join(diffs)}")
    state = {k: v for k, v in blob["model"].items() if k.startswith(("arms.", "scaler."))}
    if not state:
        raise CheckpointError(f"{path}: holds no arm parameters")
    missing = [k for k in net.state_dict() if k.startswith(("arms.", "scaler.")) and k not in state]
    if missing:
        raise CheckpointError(f"{path}: lacks {len(missing)} arm tensor(s), e.g. {missing[0]}")
    net.load_state_dict(state, strict=False)


def build_method(config: McFusionConfig, pretrained: bool = True) -> McFusionMethod:
    """Network + loss of one stage. With ``pretrained``: FlowNet weights (stage 1, when configured)
    or the stage-1 arms (stage 2, ``config.arms_checkpoint`` required)."""
    if config.stage == "fusion" and pretrained and not config.arms_checkpoint:
        raise ConfigError("MC-Fusion stage 'fusion' needs arms_checkpoint (the stage-1 checkpoint)")
    net = McFusionNet(config, pretrained=pretrained and config.stage == "arms")
    if config.stage == "fusion" and pretrained:
        _load_arms(net, config)
    train_arms = config.stage == "arms" or config.finetune_arms
    for name, p in net.named_parameters():
        p.requires_grad_(train_arms if name.startswith("arms.") else config.stage == "fusion")
    return McFusionMethod(config, net)


def train_two_stage(train_sequences, val_sequences, out_dir, config=None, overrides: dict | None = None,
                    resume: bool = False, **train_kwargs):
    """Stage 1 into ``out_dir/arms``, then stage 2 into ``out_dir/fusion`` from stage 1's best
    checkpoint; both through :func:`vobench.learning.trainer.train` (checkpoints, resume, DDP).

    ``train_kwargs`` go to the trainer (``workers``, ``device``, ``max_steps``, ``progress``, ...);
    ``max_steps`` applies to each stage. Returns ``(stage1 TrainResult, stage2 TrainResult | None)``
    (None when stage 1 stopped early on ``max_steps``).
    """
    from vobench.learning.trainer import train

    out_dir = Path(out_dir)
    first = train("vobench.mcfusion", train_sequences, val_sequences, out_dir / "arms", config=config,
                  overrides={**(overrides or {}), "stage": "arms"}, resume=resume, **train_kwargs)
    if first.stopped:
        return first, None
    stage1 = first.config
    second = train("vobench.mcfusion", train_sequences, val_sequences, out_dir / "fusion", config=stage1,
                   overrides={"stage": "fusion", "epochs": stage1.epochs_fusion,
                              "arms_checkpoint": str(first.best_checkpoint)},
                   resume=resume, **train_kwargs)
    return first, second


def fit(train_sequences, val_sequences, out_dir, *, config=None, overrides=None, resume=False, checkpoint=None,
        progress=True, **train_kwargs) -> dict:
    """What the built-in method's :meth:`vobench.method_api.Method.fit` calls: both training stages.

    Returns ``{"checkpoint": out_dir/fusion/best.pt, ...}`` (the stage-2 checkpoint ``vobench run``
    takes); raises :class:`vobench.errors.ConfigError` when ``max_steps`` stopped stage 1 early.
    """
    from vobench.errors import ConfigError

    first, second = train_two_stage(train_sequences, val_sequences, out_dir, config=config, overrides=overrides,
                                    resume=resume, progress=progress, **train_kwargs)
    if second is None:
        raise ConfigError(f"{out_dir}: stage 1 stopped early (max_steps); rerun with --resume to finish both stages")
    return {"checkpoint": str(second.best_checkpoint), "arms_checkpoint": str(first.best_checkpoint),
            "epochs": [first.epochs_done, second.epochs_done],
            "best_metric": [first.best_metric, second.best_metric]}
