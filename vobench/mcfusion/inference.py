"""MC-Fusion inference over one sequence: fused pose, each camera's mixture and moment-matched
Gaussian, and the :class:`vobench.methods.MethodResult` the runner scores.

Time steps are the frame pairs ``(k-1, k)`` of the reference camera (``config.reference_camera``);
the other cameras' frames are matched to its frames by nearest timestamp
(:func:`vobench.data.base.synchronise`, ``-1`` = missing). Camera ``c`` has an output at step
``k`` when it has a matched frame at both ``k-1`` and ``k`` and they are different frames (a
slower camera matched twice to the same frame carries no motion); a camera the sequence lacks is
missing throughout.

Saved outputs (``.npz``, :meth:`McFusionPrediction.save`), ``T`` steps, ``C`` cameras, ``M``
components, pose vectors ``(x, y, z, roll, pitch, yaw)`` in m / rad of the vehicle's relative
motion ``T_vehicle(k-1) <- vehicle(k)`` (``R = Rz Ry Rx``), every array NaN where missing::

    cameras (C,) str | timestamps (T+1,) s | available (T, C) bool
    log_alpha (T, C, M) | mu (T, C, M, 6) | sigma (T, C, M, 6)    mixture, physical units
    mean (T, C, 6) | cov (T, C, 6, 6)                             moment-matched Gaussian, physical
    vo (T, C, 6)                                                   each camera's VO estimate
    fused (T, 6)                                                   the fusion module's pose
    vo_estimate str (mixture_mean | mode_component) | sequence str

Each camera's VO estimate is, by default, the mixture mean (= the moment-matched mean), which is
what the paper compares ("the mean of the estimated Gaussians"). The EKF consumes ``mean`` and
``cov``.
"""

from __future__ import annotations

import dataclasses
import io
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vobench.configs import config_differences, config_from_json
from vobench.data.base import synchronise
from vobench.errors import CheckpointError, DataError
from vobench.formats import atomic_write_bytes
from vobench.learning.checkpoint import load_model_cached
from vobench.learning.labels import relative_pose_labels, trajectory_from_labels
from vobench.learning.windows import normalise_images
from vobench.mcfusion.calibration import calibration_report
from vobench.mcfusion.config import McFusionConfig
from vobench.mcfusion.mdn import MixtureParams
from vobench.mcfusion.model import McFusionNet
from vobench.methods import MethodResult

__all__ = ["METHOD", "McFusionPrediction", "step_availability", "predict", "load_model", "run_sequence"]

METHOD = "mcfusion"

_ARRAYS = ("available", "log_alpha", "mu", "sigma", "mean", "cov", "vo", "fused")


@dataclass
class McFusionPrediction:
    """Per-step outputs of one sequence (see the module doc for shapes and units)."""

    sequence: str
    cameras: tuple
    timestamps: np.ndarray
    available: np.ndarray
    log_alpha: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    vo: np.ndarray
    fused: np.ndarray
    vo_estimate: str = "mixture_mean"

    def __len__(self) -> int:
        return int(self.fused.shape[0])

    def camera_index(self, camera: str) -> int:
        if camera not in self.cameras:
            raise DataError(f"MC-Fusion prediction of {self.sequence}: no camera {camera!r}; has {', '.join(self.cameras)}")
        return self.cameras.index(camera)

    def fused_trajectory(self):
        """world <- vehicle trajectory chained from the fused relative poses (identity start)."""
        return trajectory_from_labels(self.fused, self.timestamps, name=self.sequence)

    def camera_trajectory(self, camera: str):
        """One camera's VO trajectory; steps where it is missing count as zero motion."""
        vo = self.vo[:, self.camera_index(camera)]
        return trajectory_from_labels(np.where(np.isfinite(vo), vo, 0.0), self.timestamps,
                                      name=f"{self.sequence} {camera}")

    def to_ekf_measurements(self, split: str | None = None):
        """The moment-matched Gaussians as :class:`baselines.ekf.CameraMeasurements` (same units)."""
        from baselines.ekf import CameraMeasurements

        return CameraMeasurements(self.timestamps, self.mean, self.cov, tuple(self.cameras), self.sequence, split)

    def save(self, path) -> Path:
        """Write all arrays to ``path`` (``.npz``, atomically)."""
        buf = io.BytesIO()
        np.savez(buf, sequence=np.array(self.sequence), cameras=np.array(self.cameras),
                 timestamps=self.timestamps, vo_estimate=np.array(self.vo_estimate),
                 **{k: getattr(self, k) for k in _ARRAYS})
        return atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path) -> "McFusionPrediction":
        with np.load(path, allow_pickle=False) as z:
            return cls(sequence=str(z["sequence"]), cameras=tuple(str(c) for c in z["cameras"]),
                       timestamps=z["timestamps"], vo_estimate=str(z["vo_estimate"]),
                       **{k: z[k] for k in _ARRAYS})


def step_availability(sequence, config: McFusionConfig):
    """``(reference timestamps (F,), frame indices (C, F) with -1 missing, available (F-1, C))``."""
    ref = sequence.camera(config.reference_camera)
    times, idx = synchronise(sequence, ref.channel, max_diff=config.sync_max_diff)
    frames = np.stack([idx[c] if c in sequence.cameras else np.full(len(times), -1, dtype=np.int64)
                       for c in config.cameras])
    prev, cur = frames[:, :-1], frames[:, 1:]
    available = ((prev >= 0) & (cur >= 0) & (prev != cur)).T
    return times, frames, available


@torch.no_grad()
def predict(net: McFusionNet, config: McFusionConfig, sequence, device=None) -> McFusionPrediction:
    """Run the network (eval mode: the caller's job) over ``sequence``.

    Images are decoded and encoded ``config.inference_chunk`` steps at a time; the BiLSTM windows
    then run over the whole sequence, and the fusion LSTM either over sliding windows of the
    training clip's length (``config.fusion_inference = "window"``) or once over the whole
    sequence (``"sequence"``: the state carries across it).
    """
    device = torch.device(device or next(net.parameters()).device)
    times, frames, available = step_availability(sequence, config)
    n_steps = len(times) - 1
    if n_steps < 1:
        raise DataError(f"sequence {sequence.name}: {len(times)} reference frame(s); MC-Fusion needs at least 2")
    h, w = config.image_size
    feats = []
    for lo in range(0, n_steps, config.inference_chunk):
        hi = min(n_steps, lo + config.inference_chunk)
        avail = torch.from_numpy(available[lo:hi])                               # (t, C)
        pairs = torch.zeros(hi - lo, len(config.cameras), 6, h, w)
        for c, channel in enumerate(config.cameras):
            steps = np.flatnonzero(available[lo:hi, c])
            if len(steps) == 0:
                continue
            stream = sequence.cameras[channel]
            # each needed frame decoded once per chunk
            needed = np.unique(np.concatenate([frames[c, lo + steps], frames[c, lo + steps + 1]]))
            imgs = normalise_images(np.stack([stream.image(int(k), size=config.image_size) for k in needed]),
                                    config.image_mean, config.image_std)
            pos = {int(k): i for i, k in enumerate(needed)}
            first = torch.tensor([pos[int(k)] for k in frames[c, lo + steps]])
            second = torch.tensor([pos[int(k)] for k in frames[c, lo + steps + 1]])
            pairs[steps, c] = torch.cat([imgs[first], imgs[second]], dim=1)
        feats.append(net.encode_features(pairs[None].to(device), avail[None].to(device))[0].cpu())
    feats = torch.cat(feats)[None].to(device)                                    # (1, T, C, F)
    avail_t = torch.from_numpy(available)[None].to(device)
    mix = net.mixtures_from_features(feats, avail_t)
    if config.fusion_inference == "window":
        fused = net.fuse_windowed(mix, avail_t, config.window - 1)
    else:
        fused, _ = net.fuse(mix, avail_t)
    mean, cov = net.physical_moments(mix, avail_t)
    vo = net.vo_estimates(mix, avail_t)
    phys = net.scaler.mixture_to_physical(mix.map(lambda x: x.double()))
    nan = torch.tensor(float("nan"), dtype=torch.float64, device=device)
    a = avail_t[..., None]
    phys = MixtureParams(torch.where(a, phys.log_alpha, nan), torch.where(a[..., None], phys.mu, nan),
                         torch.where(a[..., None], phys.sigma, nan))

    def np64(x):
        return x[0].double().cpu().numpy()

    return McFusionPrediction(
        sequence=sequence.name, cameras=tuple(config.cameras), timestamps=np.asarray(times, dtype=np.float64),
        available=available, log_alpha=np64(phys.log_alpha), mu=np64(phys.mu), sigma=np64(phys.sigma),
        mean=np64(mean), cov=np64(cov), vo=np64(vo), fused=np64(fused), vo_estimate=config.vo_estimate)


def load_model(checkpoint, device=None) -> tuple[McFusionNet, McFusionConfig, dict]:
    """Network (eval mode), config and checkpoint summary of an MC-Fusion checkpoint, cached per
    process by (path, mtime, device).

    Raises:
        CheckpointError: missing/corrupt, another method's, or parameters that do not fit its config.
    """
    def build(path, blob, dev):
        config = config_from_json(McFusionConfig, blob["config_json"], f"{path} config")
        net = McFusionNet(config, pretrained=False)
        try:
            net.load_state_dict(blob["model"])
        except RuntimeError as exc:
            raise CheckpointError(f"{path}: parameters do not fit its MC-Fusion config ({str(exc).splitlines()[0]})") from None
        summary = {"epoch": blob.get("epoch"), "best_metric": blob.get("best_metric"), "stage": config.stage}
        return net.to(dev).eval(), config, summary

    return load_model_cached(checkpoint, METHOD, build, device)


#: fields a run may change without retraining
RUNTIME_FIELDS = ("vo_estimate", "inference_chunk", "sync_max_diff", "fusion_inference")


def run_sequence(sequence, config: McFusionConfig | None = None, camera=None, checkpoint=None, device=None,
                 output_dir=None) -> MethodResult:
    """Run a trained MC-Fusion checkpoint over one sequence.

    Args:
        sequence: a :class:`vobench.data.Sequence`.
        config: optional config; its architecture fields must match the checkpoint's, and its
            :data:`RUNTIME_FIELDS` override the stored ones.
        camera: None: the estimate is the fused pose; a camera name: that camera's MDN mean (the
            paper's Table I rows). Every camera's trajectory is returned in ``camera_estimates``.
        checkpoint: a stage-2 checkpoint (a stage-1 one only serves ``camera=...``).
        output_dir: when given, the per-step outputs go to ``<output_dir>/mcfusion_outputs.npz``.

    Raises:
        CheckpointError: no checkpoint, an unusable one, or a stage-1 checkpoint asked for the fusion.
    """
    if checkpoint is None:
        raise CheckpointError("mcfusion needs a trained checkpoint: train with `vobench train --method mcfusion` "
                              "and pass checkpoint=.../fusion/best.pt")
    net, saved, summary = load_model(checkpoint, device)
    if config is not None:
        diffs = config_differences(saved, config, McFusionConfig.ARCHITECTURE_FIELDS)
        if diffs:
            raise CheckpointError(
                f"{checkpoint}: trained with another MC-Fusion architecture; differing: "
                + ", ".join(f"{f} (checkpoint {getattr(saved, f)!r}, config {getattr(config, f)!r})" for f in diffs))
        saved = dataclasses.replace(saved, **{f: getattr(config, f) for f in RUNTIME_FIELDS})
        net.config = dataclasses.replace(net.config, vo_estimate=saved.vo_estimate)
    if camera is None and saved.stage != "fusion":
        raise CheckpointError(f"{checkpoint}: a stage-1 (arms) checkpoint has no trained fusion module; "
                              "pass camera=<channel> for one camera's estimate or use the stage-2 checkpoint")
    if camera is not None and camera not in saved.cameras:
        raise DataError(f"mcfusion: camera {camera!r} is not one of the trained cameras {', '.join(saved.cameras)}")
    tick = time.perf_counter()
    pred = predict(net, saved, sequence, device=next(net.parameters()).device)
    seconds = time.perf_counter() - tick
    per_camera = {c: pred.camera_trajectory(c) for i, c in enumerate(pred.cameras) if pred.available[:, i].any()}
    estimate = pred.fused_trajectory() if camera is None else pred.camera_trajectory(camera)
    info = {"camera": camera or "fusion", "checkpoint": os.fspath(checkpoint), "config": saved.name,
            "stage": saved.stage, "vo_estimate": saved.vo_estimate,
            "ms_per_frame": 1000.0 * seconds / max(len(pred), 1),
            "missing_steps": {c: int((~pred.available[:, i]).sum()) for i, c in enumerate(pred.cameras)}}
    ref = sequence.camera(saved.reference_camera).ego_poses
    if ref is not None and len(ref) == len(pred) + 1:
        info["calibration"] = calibration_report(pred.mean, pred.cov, relative_pose_labels(ref.poses), pred.cameras,
                                                 (pred.log_alpha, pred.mu, pred.sigma))
    if output_dir is not None:
        path = pred.save(Path(output_dir) / "mcfusion_outputs.npz")
        info["outputs"] = os.fspath(path)
    frames = len(pred) + 1
    return MethodResult(estimate, "complete", "", frames, frames, info, camera_estimates=per_camera,
                        reference_camera=saved.reference_camera)
