"""MC-Fusion inference over one sequence: fused pose, each camera's mixture and moment-matched
Gaussian, and the :class:`vobench.methods.MethodResult` the runner scores.

Two clocks (:mod:`vobench.clocks`). Each camera's arm runs over *its own* consecutive frame pairs
(:func:`vobench.clocks.own_pairs`, the rule training uses), so its outputs are at its own frame
times. The fused pose is on the reference camera's (``config.reference_camera``) frame intervals:
every camera's mixtures are re-expressed over each reference interval
(:meth:`McFusionNet.align_to_reference`) and a camera whose own pairs do not cover an interval is
missing there; a camera the sequence lacks is missing throughout.

Saved outputs (``.npz``, :meth:`McFusionPrediction.save`), ``C`` cameras, ``M`` components,
``P`` own pairs (the longest camera's, NaN padding), ``T`` reference steps, pose vectors ``(x,
y, z, roll, pitch, yaw)`` in m / rad of the vehicle's relative motion ``T_vehicle(k-1) <-
vehicle(k)`` over the interval they belong to (``R = Rz Ry Rx``), every array NaN where missing::

    cameras (C,) str | sequence str | vo_estimate str (mixture_mean | mode_component)
    camera_timestamps (C, P+1) s           each camera's own frame times (NaN padding), column k =
                                           own frame k
    available (C, P) bool                  own pairs
    log_alpha (C, P, M) | mu (C, P, M, 6) | sigma (C, P, M, 6)   own-pair mixtures, physical
    mean (C, P, 6) | cov (C, P, 6, 6)      own-pair moment-matched Gaussians, physical
    vo (C, P, 6)                           each camera's VO estimate over its own pairs
    timestamps (T+1,) s                    the reference camera's frame times
    reference_available (T, C) bool        camera covers the reference step (fusion input)
    reference_share (T, C)                 its interpolation share (:mod:`vobench.clocks`)
    fused (T, 6)                           the fusion module's pose

Each camera's VO estimate is, by default, the mixture mean (= the moment-matched mean), which is
what the paper compares ("the mean of the estimated Gaussians"). The EKF consumes ``mean`` and
``cov`` with their own time spans.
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
from vobench.errors import CheckpointError, DataError
from vobench.formats import atomic_write_bytes
from vobench.learning.checkpoint import load_model_cached
from vobench.learning.labels import relative_pose_labels, trajectory_from_labels
from vobench.learning.windows import normalise_images
from vobench.mcfusion.calibration import calibration_report
from vobench.mcfusion.config import McFusionConfig
from vobench.mcfusion.mdn import MixtureParams
from vobench.mcfusion.model import McFusionNet
from vobench.measurements import CameraMeasurements
from vobench.method_api import MethodResult

__all__ = ["METHOD", "McFusionPrediction", "reference_camera_of", "sequence_clocks", "predict", "load_model",
           "run_sequence", "own_clock_labels"]

METHOD = "mcfusion"

_ARRAYS = ("camera_timestamps", "available", "log_alpha", "mu", "sigma", "mean", "cov", "vo",
           "reference_available", "reference_share", "fused")


@dataclass
class McFusionPrediction:
    """Per-step outputs of one sequence (see the module doc for shapes and units)."""

    sequence: str
    cameras: tuple
    timestamps: np.ndarray
    camera_timestamps: np.ndarray
    available: np.ndarray
    log_alpha: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    vo: np.ndarray
    reference_available: np.ndarray
    reference_share: np.ndarray
    fused: np.ndarray
    vo_estimate: str = "mixture_mean"

    def __len__(self) -> int:
        return int(self.fused.shape[0])

    def camera_index(self, camera: str) -> int:
        if camera not in self.cameras:
            raise DataError(f"MC-Fusion prediction of {self.sequence}: no camera {camera!r}; "
                            f"has {', '.join(self.cameras)}")
        return self.cameras.index(camera)

    def fused_trajectory(self):
        """world <- vehicle trajectory chained from the fused relative poses (identity start)."""
        return trajectory_from_labels(self.fused, self.timestamps, name=self.sequence)

    def camera_run(self, camera: str) -> tuple[int, int] | None:
        """``(first, last)`` own frame indices of the camera's longest run of consecutive available
        pairs (the first of equal runs), or None when it has no pair. A gap longer than
        ``max_pair_dt`` carries no motion estimate, so a camera trajectory never spans one."""
        avail = np.r_[False, self.available[self.camera_index(camera)], False].astype(np.int8)
        edges = np.flatnonzero(np.diff(avail))
        if len(edges) == 0:
            return None
        starts, ends = edges[::2], edges[1::2]                 # runs of pairs [start, end)
        best = int(np.argmax(ends - starts))
        return int(starts[best]), int(ends[best])

    def camera_trajectory(self, camera: str):
        """One camera's VO trajectory on its own frame times (world <- vehicle, identity start),
        chained over the own pairs of :meth:`camera_run` (never filled); None when it has no pair."""
        run = self.camera_run(camera)
        if run is None:
            return None
        c, (lo, hi) = self.camera_index(camera), run
        return trajectory_from_labels(self.vo[c, lo:hi], self.camera_timestamps[c, lo:hi + 1],
                                      name=f"{self.sequence} {camera}")

    def to_ekf_measurements(self, split: str | None = None):
        """The moment-matched Gaussians as :class:`vobench.measurements.CameraMeasurements` (the EKF
        baseline's input), each with its own camera's time span; the EKF outputs on the reference
        frame times."""
        return CameraMeasurements(self.timestamps, self.mean.swapaxes(0, 1), self.cov.swapaxes(0, 1),
                                  tuple(self.cameras), self.sequence, split,
                                  camera_timestamps=self.camera_timestamps.T)

    def save(self, path) -> Path:
        """Write all arrays to ``path`` (``.npz``, atomically)."""
        buf = io.BytesIO()
        np.savez(buf, sequence=np.array(self.sequence), cameras=np.array(self.cameras),
                 timestamps=self.timestamps, vo_estimate=np.array(self.vo_estimate),
                 **{k: getattr(self, k) for k in _ARRAYS})
        return atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path) -> McFusionPrediction:
        """Read :meth:`save`'s file; one written before the per-camera clocks is refused by name."""
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("sequence", "cameras", "timestamps", "vo_estimate", *_ARRAYS) if k not in z.files]
            if missing:
                raise DataError(f"{path}: not an MC-Fusion output of this vobench (no {', '.join(missing)}); "
                                "rerun `vobench run --method mcfusion` to rewrite it")
            return cls(sequence=str(z["sequence"]), cameras=tuple(str(c) for c in z["cameras"]),
                       timestamps=z["timestamps"], vo_estimate=str(z["vo_estimate"]),
                       **{k: z[k] for k in _ARRAYS})


def reference_camera_of(sequence, config: McFusionConfig) -> str:
    """The camera whose frame intervals the fused pose is on: ``config.reference_camera``, or,
    when the sequence lacks it (a camera-missing fault, :mod:`vobench.faults`), the first of
    ``config.cameras`` it has (the fusion then runs on that camera's clock and is scored against
    the vehicle's ground truth at that camera's frame times).

    Raises:
        DataError: the sequence has none of the trained cameras.
    """
    if config.reference_camera in sequence.cameras:
        return config.reference_camera
    for channel in config.cameras:
        if channel in sequence.cameras and len(sequence.cameras[channel]):
            return channel
    raise DataError(f"sequence {sequence.name}: none of MC-Fusion's cameras ({', '.join(config.cameras)}) is present")


def sequence_clocks(sequence, config: McFusionConfig):
    """``(reference times (T+1,) s, own clocks, origin s)`` of a whole sequence
    (:func:`vobench.clocks.camera_clocks`; times relative to ``origin``, the first reference frame,
    which keeps float64 resolution on Unix times)."""
    from vobench.clocks import camera_clocks

    ref = sequence.camera(reference_camera_of(sequence, config))
    origin = float(ref.timestamps[0]) if len(ref) else 0.0
    return ref.timestamps - origin, camera_clocks(sequence, config.cameras, config.max_pair_dt, origin=origin), origin


@torch.no_grad()
def predict(net: McFusionNet, config: McFusionConfig, sequence, device=None) -> McFusionPrediction:
    """Run the network (eval mode: the caller's job) over ``sequence``.

    Each camera's own pairs are decoded and encoded ``config.inference_chunk`` own steps at a time;
    its BiLSTM windows then run over its whole own stream; the mixtures are re-expressed over the
    reference steps and the fusion LSTM runs either over sliding windows of the training clip's
    length (``config.fusion_inference = "window"``) or once over the whole sequence
    (``"sequence"``: the state carries across it).
    """
    device = torch.device(device or next(net.parameters()).device)
    ref_times, clocks, origin = sequence_clocks(sequence, config)
    if len(ref_times) < 2:
        raise DataError(f"sequence {sequence.name}: {len(ref_times)} reference frame(s); MC-Fusion needs at least 2")
    n_pairs = clocks.n_pairs
    available = clocks.available.T.copy()                                         # (P, C)
    h, w = config.image_size
    feats = []
    for lo in range(0, n_pairs, config.inference_chunk):
        hi = min(n_pairs, lo + config.inference_chunk)
        avail = torch.from_numpy(available[lo:hi])                               # (p, C)
        pairs = torch.zeros(hi - lo, len(config.cameras), 6, h, w)
        for c, channel in enumerate(config.cameras):
            steps = np.flatnonzero(available[lo:hi, c])
            if len(steps) == 0:
                continue
            stream = sequence.cameras[channel]
            first_frames = clocks.frames[c, lo + steps]
            second_frames = clocks.frames[c, lo + steps + 1]
            # each needed frame decoded once per chunk
            needed = np.unique(np.concatenate([first_frames, second_frames]))
            imgs = normalise_images(np.stack([stream.image(int(k), size=config.image_size) for k in needed]),
                                    config.image_mean, config.image_std)
            pos = {int(k): i for i, k in enumerate(needed)}
            first = torch.tensor([pos[int(k)] for k in first_frames])
            second = torch.tensor([pos[int(k)] for k in second_frames])
            pairs[steps, c] = torch.cat([imgs[first], imgs[second]], dim=1)
        feats.append(net.encode_features(pairs[None].to(device), avail[None].to(device))[0].cpu())
    if n_pairs:
        feats = torch.cat(feats)[None].to(device)                                # (1, P, C, F)
    else:
        feats = torch.zeros(1, 0, len(config.cameras), net.arms[0].lstm.input_size, device=device)
    avail_t = torch.from_numpy(available)[None].to(device)
    mix = net.mixtures_from_features(feats, avail_t)
    ref_mix, ref_avail, share = net.align_to_reference(mix, avail_t, clocks.times[None], ref_times[None])
    if config.fusion_inference == "window":
        fused = net.fuse_windowed(ref_mix, ref_avail, share, config.window - 1)
    else:
        fused, _ = net.fuse(ref_mix, ref_avail, share)
    mean, cov = net.physical_moments(mix, avail_t)
    vo = net.vo_estimates(mix, avail_t)
    phys = net.scaler.mixture_to_physical(mix.map(lambda x: x.double()))
    nan = torch.tensor(float("nan"), dtype=torch.float64, device=device)
    a = avail_t[..., None]
    phys = MixtureParams(torch.where(a, phys.log_alpha, nan), torch.where(a[..., None], phys.mu, nan),
                         torch.where(a[..., None], phys.sigma, nan))

    def own(x):  # (1, P, C, ...) -> (C, P, ...) float64
        return x[0].double().cpu().numpy().swapaxes(0, 1)

    return McFusionPrediction(
        sequence=sequence.name, cameras=tuple(config.cameras), timestamps=ref_times + origin,
        camera_timestamps=clocks.times + origin, available=clocks.available,
        log_alpha=own(phys.log_alpha), mu=own(phys.mu),
        sigma=own(phys.sigma), mean=own(mean), cov=own(cov), vo=own(vo),
        reference_available=ref_avail[0].cpu().numpy(), reference_share=share[0].double().cpu().numpy(),
        fused=fused[0].double().cpu().numpy(), vo_estimate=config.vo_estimate)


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
            raise CheckpointError(f"{path}: parameters do not fit its MC-Fusion config "
                                  f"({str(exc).splitlines()[0]})") from None
        summary = {"epoch": blob.get("epoch"), "best_metric": blob.get("best_metric"), "stage": config.stage}
        return net.to(dev).eval(), config, summary

    return load_model_cached(checkpoint, METHOD, build, device)


#: fields a run may change without retraining
RUNTIME_FIELDS = ("vo_estimate", "inference_chunk", "fusion_inference")


def run_sequence(sequence, config: McFusionConfig | None = None, camera=None, checkpoint=None, device=None,
                 output_dir=None) -> MethodResult:
    """Run a trained MC-Fusion checkpoint over one sequence.

    Args:
        sequence: a :class:`vobench.data.Sequence`.
        config: optional config; its architecture fields must match the checkpoint's, and its
            :data:`RUNTIME_FIELDS` override the stored ones.
        camera: None: the estimate is the fused pose (reference camera's frame times); a camera
            name: that camera's MDN mean on its own frame times (the paper's Table I rows). Every
            camera's own-clock trajectory is returned in ``camera_estimates``.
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
    per_camera = {c: traj for c in pred.cameras if (traj := pred.camera_trajectory(c)) is not None}
    if camera is None:
        estimate, reference_camera = pred.fused_trajectory(), reference_camera_of(sequence, saved)
    else:
        estimate, reference_camera = per_camera.get(camera), camera
        if estimate is None:
            return MethodResult(None, "NR", f"camera {camera} has no frame pair in this sequence",
                                len(sequence.camera(reference_camera_of(sequence, saved))), 0)
    info = {"camera": camera or "fusion", "checkpoint": os.fspath(checkpoint), "config": saved.name,
            "stage": saved.stage, "vo_estimate": saved.vo_estimate,
            "ms_per_frame": 1000.0 * seconds / max(len(pred), 1),
            "own_pairs": {c: int(pred.available[i].sum()) for i, c in enumerate(pred.cameras)},
            "missing_reference_steps": {c: int((~pred.reference_available[:, i]).sum())
                                        for i, c in enumerate(pred.cameras)}}
    targets = own_clock_labels(sequence, pred)
    if targets is not None:
        info["calibration"] = calibration_report(pred.mean, pred.cov, targets, pred.cameras,
                                                 (pred.log_alpha, pred.mu, pred.sigma))
    if output_dir is not None:
        path = pred.save(Path(output_dir) / "mcfusion_outputs.npz")
        info["outputs"] = os.fspath(path)
    frames = len(estimate)
    return MethodResult(estimate, "complete", "", len(sequence.camera(reference_camera)), frames, info,
                        camera_estimates=per_camera, reference_camera=reference_camera)


def own_clock_labels(sequence, pred: McFusionPrediction) -> np.ndarray | None:
    """``(C, P, 6)`` each camera's true own-pair motion (its own ego poses; NaN where the pair is
    missing or the camera has no ground truth), or None when no camera has ground truth."""
    out = np.full(pred.mean.shape, np.nan)
    found = False
    for c, channel in enumerate(pred.cameras):
        stream = sequence.cameras.get(channel)
        if stream is None or stream.ego_poses is None or len(stream) < 2:
            continue
        labels = relative_pose_labels(stream.ego_poses.poses)
        n = min(len(labels), out.shape[1])
        out[c, :n] = np.where(pred.available[c, :n, None], labels[:n], np.nan)
        found = True
    return out if found else None
