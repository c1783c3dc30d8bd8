"""Optical-flow pretraining of the FlowNet-like encoder: vobench's substitute for FlowNet weights.

DeepVO and MC-Fusion start their encoder from FlowNet, trained on FlyingChairs to predict optical
flow. vobench cannot download those weights, and trained from scratch on a few dozen driving
scenes the encoder memorises the scenes instead of reading the motion (measured on the default
benchmark: DeepVO's training loss fell to the loss of always predicting the mean motion while its
validation error grew above it). This module trains the *same* encoder to predict dense optical
flow computed by OpenCV's DIS flow (Kroeger et al., ECCV 2016) between frames of the training
split. DIS needs no labels, so every camera of every training sequence serves, and the
supervision is dense (two numbers per output cell instead of six per frame pair).

Network: the encoder (:class:`vobench.learning.encoder.FlowNetEncoder`, no dropout) with a 1x1
convolution on the outputs of ``conv3_1``, ``conv4_1``, ``conv5_1`` and ``conv6`` predicting the
flow averaged over each output cell (FlowNet's multi-scale supervision, without its decoder).
Flow is in pixels of the network input. Loss: the mean over levels of the average endpoint error
(EPE). Only the encoder is kept: ``encoder.pt`` is a bare ``state_dict`` under FlowNet's key
names, which :func:`vobench.learning.encoder.load_flownet_weights` reads strictly (DeepVO's
``flownet_weights``, MC-Fusion's ``pretrained_encoder``); ``encoder.json`` holds the config,
the per-epoch train / validation EPE next to the zero-flow EPE, and the run's provenance.

Pairs: for every camera stream and every frame skip ``s`` in ``frame_skips``, the frames
``(k, k + s)`` for ``k`` every ``stride`` frames (their flows are computed once, before training,
at the stream's native resolution and area-averaged to a quarter of the network input).
"""

from __future__ import annotations

import functools
import io
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from vobench.configs import config_to_dict
from vobench.errors import ConfigError, DataError
from vobench.formats import atomic_write_bytes, atomic_write_text
from vobench.learning.encoder import LAYERS, FlowNetEncoder, conv_output_size
from vobench.learning.windows import image_statistics, normalise_images
from vobench.provenance import run_record

__all__ = ["FlowPretrainConfig", "FlowPairs", "FlowPretrainNet", "dis_flow", "pretrain_encoder", "TAPS"]

#: encoder layers whose outputs predict flow
TAPS = ("conv3_1", "conv4_1", "conv5_1", "conv6")


@dataclass(frozen=True)
class FlowPretrainConfig:
    """Flow pretraining settings.

    Attributes:
        image_size: network input ``(H, W)``; must be the downstream method's.
        encoder_width: channel multiplier; must be the downstream method's.
        batch_norm: BatchNorm in the encoder (DeepVO / MC-Fusion: True).
        cameras: camera channels to draw pairs from; None: every camera of every sequence.
        frame_skips: frame gaps of the pairs (``(1, 2)``: consecutive frames and every other).
        stride: frames between pair starts in a stream.
        epochs, batch_size, lr, seed: Adam training.
        dis_preset: OpenCV DIS preset (``ultrafast`` | ``fast`` | ``medium``).
    """

    image_size: tuple = (64, 192)
    encoder_width: float = 0.25
    batch_norm: bool = True
    cameras: tuple | None = None
    frame_skips: tuple = (1, 2)
    stride: int = 2
    epochs: int = 4
    batch_size: int = 32
    lr: float = 1e-3
    seed: int = 0
    dis_preset: str = "medium"

    def __post_init__(self):
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        object.__setattr__(self, "frame_skips", tuple(int(v) for v in self.frame_skips))
        if self.cameras is not None:
            object.__setattr__(self, "cameras", tuple(self.cameras))
        if self.dis_preset not in _DIS_PRESETS:
            raise ConfigError(f"FlowPretrainConfig.dis_preset must be one of {', '.join(_DIS_PRESETS)}, "
                              f"got {self.dis_preset!r}")
        if (not self.frame_skips or min(self.frame_skips) < 1 or self.stride < 1 or self.batch_size < 1
                or self.epochs < 0):
            raise ConfigError("FlowPretrainConfig: frame_skips and stride must be >= 1, batch_size >= 1, epochs >= 0")


#: DIS presets by name -> OpenCV constant name
_DIS_PRESETS = {"ultrafast": "DISOPTICAL_FLOW_PRESET_ULTRAFAST", "fast": "DISOPTICAL_FLOW_PRESET_FAST",
                "medium": "DISOPTICAL_FLOW_PRESET_MEDIUM"}


@functools.cache
def _dis(preset: str):
    import cv2

    return cv2.DISOpticalFlow_create(getattr(cv2, _DIS_PRESETS[preset]))


def dis_flow(first: np.ndarray, second: np.ndarray, preset: str = "medium") -> np.ndarray:
    """Dense flow ``(H, W, 2)`` float32 (x, y pixels) from grey uint8 ``first`` to ``second``
    (OpenCV DIS): ``first[y, x]`` moves to ``second[y + f_y, x + f_x]``. One DIS object per
    preset is reused (each call is independent: no flow is carried between calls)."""
    return _dis(preset).calc(first, second, None)


def _grid(size) -> tuple:
    """Stored target grid: the output size of ``conv2`` (a quarter of the input)."""
    h, w = size
    for _, _, k, s in LAYERS[:2]:
        h, w = conv_output_size(h, k, s), conv_output_size(w, k, s)
    return h, w


class FlowPairs(torch.utils.data.Dataset):
    """Frame pairs of camera streams with their DIS flow.

    Items: ``images`` float32 ``(6, H, W)`` (the two frames stacked, normalised), ``flow`` float32
    ``(2, h, w)`` in network-input pixels on the quarter-size grid :func:`_grid`.

    Raises:
        DataError: no stream has two frames.
    """

    def __init__(self, sequences, config: FlowPretrainConfig, mean, std, progress: bool = False):
        import cv2
        from tqdm import tqdm

        self.config, self.mean, self.std = config, mean, std
        h, w = config.image_size
        gh, gw = _grid(config.image_size)
        self.pairs = []  # (CameraStream, k1, k2)
        for seq in sequences:
            for channel in (config.cameras or tuple(seq.cameras)):
                if channel not in seq.cameras:
                    continue
                stream = seq.cameras[channel]
                for skip in config.frame_skips:
                    for k in range(0, len(stream) - skip, config.stride):
                        self.pairs.append((stream, k, k + skip))
        if not self.pairs:
            raise DataError("flow pretraining: no camera stream with two frames")
        self.flows = np.zeros((len(self.pairs), 2, gh, gw), dtype=np.float32)
        for i, (stream, k1, k2) in enumerate(tqdm(self.pairs, desc="DIS flow", unit="pair", disable=not progress)):
            a, b = stream.image(k1, gray=True), stream.image(k2, gray=True)
            flow = dis_flow(a, b, config.dis_preset)
            nh, nw = a.shape[:2]
            flow = cv2.resize(flow, (gw, gh), interpolation=cv2.INTER_AREA)  # area mean per cell
            self.flows[i, 0] = flow[..., 0] * (w / nw)
            self.flows[i, 1] = flow[..., 1] * (h / nh)

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> dict:
        stream, k1, k2 = self.pairs[i]
        size = self.config.image_size
        frames = np.stack([stream.image(k1, size=size, cache=True), stream.image(k2, size=size, cache=True)])
        images = normalise_images(frames, self.mean, self.std).flatten(0, 1)
        return {"images": images, "flow": torch.from_numpy(self.flows[i])}


class FlowPretrainNet(nn.Module):
    """Encoder + 1x1 flow heads on :data:`TAPS`; ``forward`` returns ``{tap: (B, 2, h, w)}``."""

    def __init__(self, config: FlowPretrainConfig):
        super().__init__()
        self.encoder = FlowNetEncoder(6, config.encoder_width, dropout=(0.0,) * len(LAYERS),
                                      batch_norm=config.batch_norm)
        channels = dict(zip((name for name, *_ in LAYERS), self.encoder.channels))
        self.heads = nn.ModuleDict({tap: nn.Conv2d(channels[tap], 2, 1) for tap in TAPS})

    def forward(self, x: torch.Tensor) -> dict:
        out = {}
        for name, *_ in LAYERS:
            x = getattr(self.encoder, name)(x)
            if name in self.heads:
                out[name] = self.heads[name](x)
        return out


def _epe(pred: dict, flow: torch.Tensor) -> dict:
    """Average endpoint error per tap (pixels), targets area-averaged to each tap's grid."""
    return {tap: torch.linalg.vector_norm(p - F.adaptive_avg_pool2d(flow, p.shape[-2:]), dim=1).mean()
            for tap, p in pred.items()}


@torch.no_grad()
def _evaluate(net, loader) -> dict:
    net.eval()
    sums, zero, n = {tap: 0.0 for tap in TAPS}, 0.0, 0
    for batch in loader:
        pred = net(batch["images"])
        for tap, v in _epe(pred, batch["flow"]).items():
            sums[tap] += float(v) * len(batch["flow"])
        coarse = F.adaptive_avg_pool2d(batch["flow"], pred["conv6"].shape[-2:])
        zero += float(torch.linalg.vector_norm(coarse, dim=1).mean()) * len(batch["flow"])
        n += len(batch["flow"])
    return {**{f"epe_{t}": s / n for t, s in sums.items()}, "zero_flow_epe_conv6": zero / n}


def pretrain_encoder(train_sequences, val_sequences, out_dir, config: FlowPretrainConfig | None = None,
                     progress: bool = True, resume: bool = True) -> dict:
    """Pretrain the encoder on DIS flow; writes ``out_dir/encoder.pt`` and ``out_dir/encoder.json``.

    With ``resume`` an ``encoder.json`` of the same config makes it return at once (its record).
    Returns the record (``encoder``: path of the weights, ``history``: per-epoch EPEs).

    Raises:
        ConfigError: a training or validation sequence belongs to the test split (its frames
            would shape the encoder every learned method starts from); nothing is written.
    """
    from tqdm import tqdm

    train_sequences, val_sequences = list(train_sequences), list(val_sequences)
    for role, seqs in (("training", train_sequences), ("validation", val_sequences)):
        on_test = [s.name for s in seqs if getattr(s, "split", None) == "test"]
        if on_test:
            raise ConfigError(f"flow pretraining: {role} sequence(s) {', '.join(on_test)} belong to the test "
                              "split; the encoder is pretrained on train/val only")
    config = config or FlowPretrainConfig()
    out_dir = Path(out_dir)
    record_path, weights_path = out_dir / "encoder.json", out_dir / "encoder.pt"
    if resume and record_path.is_file() and weights_path.is_file():
        done = json.loads(record_path.read_text())
        if done.get("config") == config_to_dict(config):
            return done
    if not train_sequences:
        raise DataError("flow pretraining: no training sequence")
    torch.manual_seed(config.seed)
    mean, std = image_statistics(train_sequences, config.image_size)
    tick = time.perf_counter()
    train = FlowPairs(train_sequences, config, mean, std, progress)
    val = FlowPairs(val_sequences, config, mean, std, progress) if val_sequences else None
    flow_seconds = time.perf_counter() - tick
    gen = torch.Generator().manual_seed(config.seed)
    loader = torch.utils.data.DataLoader(train, batch_size=config.batch_size, shuffle=True, generator=gen,
                                         drop_last=True)
    val_loader = torch.utils.data.DataLoader(val, batch_size=64) if val is not None else None
    net = FlowPretrainNet(config)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    history = []
    for epoch in range(1, config.epochs + 1):
        net.train()
        start, total, count = time.perf_counter(), 0.0, 0
        with tqdm(loader, desc=f"flow pretrain epoch {epoch}/{config.epochs}", unit="batch",
                  disable=not progress) as bar:
            for batch in bar:
                epe = _epe(net(batch["images"]), batch["flow"])
                loss = torch.stack(list(epe.values())).mean()
                if not torch.isfinite(loss):
                    raise DataError(f"flow pretraining: non-finite loss at epoch {epoch}, step {count + 1}")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total, count = total + float(loss.detach()), count + 1
                bar.set_postfix(epe=f"{total / count:.3f}")
        row = {"epoch": epoch, "train_epe": total / max(count, 1), "seconds": time.perf_counter() - start,
               "pairs_per_s": count * config.batch_size / (time.perf_counter() - start)}
        if val_loader is not None:
            row.update({f"val_{k}": v for k, v in _evaluate(net, val_loader).items()})
        history.append(row)
    buffer = io.BytesIO()
    torch.save(net.encoder.state_dict(), buffer)
    atomic_write_bytes(weights_path, buffer.getvalue())
    record = run_record(kind="flow-pretrain", config=config_to_dict(config), image_mean=list(mean), image_std=list(std),
                        train_pairs=len(train), val_pairs=len(val) if val is not None else 0,
                        flow_seconds=flow_seconds, history=history, encoder=str(weights_path))
    atomic_write_text(record_path, json.dumps(record, indent=2) + "\n")
    return record
