"""DeepVO (Wang et al. 2017) as in ChiWeiHsiao/DeepVO-pytorch, the MC-Fusion paper's baseline.

Network: two consecutive RGB frames stacked on channels (6, H, W) -> the 9-layer FlowNet-like
encoder (:mod:`vobench.learning.encoder`) -> flatten -> LSTM (``lstm_layers`` x ``lstm_hidden``,
unidirectional) -> Dropout -> Linear -> 6-DoF relative pose per frame pair (translation m, then
roll, pitch, yaw rad; :mod:`vobench.learning.labels`). Loss
``rotation_weight * MSE(angles) + MSE(translation)`` (weight 100).

Presets: ``paper`` (184x608 input, full-width encoder, LSTM 2x1000, Adagrad 5e-4, batch 8,
windows of 7 frames: DeepVO-pytorch) and the CPU-sized ``default`` (64x192, encoder width 0.25,
LSTM 2x256, Adam 1e-3, light dropout, zero-initialised output layer; meant to start from the
flow-pretrained encoder of ``vobench pretrain``, as the benchmark does). Every size is a
:class:`DeepVOConfig` field.

Inference contract (what ``vobench run`` calls for methods with ``needs_checkpoint=True``)::

    run_sequence(sequence, config=None, camera=None, checkpoint=PATH, device=None) -> MethodResult

* ``checkpoint`` (required): a ``vobench train --method deepvo`` checkpoint (``best.pt``). The
  network is built from the config stored in it and cached per process (keyed by resolved path,
  mtime and device), so a run over 100 sequences loads it once.
* ``config``: None or the bare class default ``DeepVOConfig()`` (what a runner passes when no
  config was chosen): the checkpoint's own config is used. Any other config must have the
  checkpoint's architecture fields (:attr:`DeepVOConfig.ARCHITECTURE_FIELDS`), else
  CheckpointError; its inference fields (``inference_batch``, ``camera``) are then used.
* ``camera``: channel to run on; None: ``config.camera`` of the checkpoint, else the sequence's
  default camera.
* Result: one :class:`vobench.trajectory.Trajectory` world <- vehicle at the camera's frame
  timestamps, **starting at the identity** (RPE is invariant to the start pose), built by
  composing the predicted SE(3) increments. Pair k is predicted by the causal window that ends
  with it (the first ``window - 1`` pairs by the first window), as in training.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn

from vobench.configs import config_differences, config_from_json
from vobench.errors import CheckpointError, ConfigError, DataError
from vobench.learning.checkpoint import load_model_cached
from vobench.learning.config import TrainConfig
from vobench.learning.encoder import DEFAULT_DROPOUT, FlowNetEncoder, load_flownet_weights
from vobench.learning.labels import ROTATION, TRANSLATION, trajectory_from_labels
from vobench.learning.windows import WindowDataset, image_statistics, normalise_images
from vobench.method_api import MethodResult

__all__ = ["DeepVOConfig", "PRESETS", "DeepVONet", "DeepVOMethod", "build_method", "prepare_config",
           "load_model", "predict_sequence", "run_sequence", "deepvo_loss"]

METHOD = "deepvo"


@dataclass(frozen=True)
class DeepVOConfig(TrainConfig):
    """DeepVO configuration (training fields: :class:`vobench.learning.config.TrainConfig`).

    Attributes:
        encoder_width: channel multiplier of the FlowNet encoder (1 = DeepVO's 64..1024).
        conv_dropout: 9 dropout probabilities of the encoder layers.
        batch_norm: BatchNorm in the encoder.
        lstm_hidden, lstm_layers: LSTM size.
        lstm_dropout: dropout between LSTM layers and before the Linear head.
        rotation_weight: weight of the angle MSE in the loss (100: DeepVO, MC-Fusion).
        init: ``kaiming`` (DeepVO-pytorch) or ``xavier`` (MC-Fusion) for the LSTM and Linear head;
            LSTM forget-gate bias 1 either way.
        zero_head: start the Linear head at zero (the first prediction is zero motion). With
            ``init`` the head's first outputs are large (a first loss of ~29 at 64x192, almost all
            of it rotation), whose gradients reach a pretrained encoder before it is used (the
            measurement behind the choice: ``benchmarks/history.md``).
        flownet_weights: optional path of encoder weights loaded strictly at the start of
            training: FlowNet's (``encoder_width = 1``), or those of ``vobench pretrain`` (DIS-flow
            pretraining at any width; what the default benchmark uses).
        inference_batch: frame pairs per encoder batch at inference.
    """

    encoder_width: float = 0.25
    conv_dropout: tuple = DEFAULT_DROPOUT
    batch_norm: bool = True
    lstm_hidden: int = 256
    lstm_layers: int = 2
    lstm_dropout: float = 0.5
    rotation_weight: float = 100.0
    init: str = "kaiming"
    zero_head: bool = False
    flownet_weights: str | None = None
    inference_batch: int = 64

    ARCHITECTURE_FIELDS = ("image_size", "encoder_width", "batch_norm", "lstm_hidden", "lstm_layers")
    RESUMABLE_FIELDS = ("epochs", "val_max_sequences", "checkpoint_every", "inference_batch", "flownet_weights")

    @classmethod
    def presets(cls) -> dict:
        """Named presets (``default``, ``paper``): what ``vobench run --config NAME`` looks up."""
        return dict(PRESETS)

    def __post_init__(self):
        super().__post_init__()
        if self.init not in ("kaiming", "xavier"):
            raise ConfigError(f"DeepVOConfig.init must be 'kaiming' or 'xavier', got {self.init!r}")
        if len(self.conv_dropout) != 9:
            raise ConfigError(f"DeepVOConfig.conv_dropout needs 9 values, got {len(self.conv_dropout)}")
        if self.encoder_width <= 0 or self.lstm_hidden < 1 or self.lstm_layers < 1:
            raise ConfigError("DeepVOConfig: encoder_width, lstm_hidden and lstm_layers must be positive")


PRESETS: dict[str, DeepVOConfig] = {
    # CPU-sized: ~2.5M parameters at 64x192; see benchmarks/deepvo.py for its throughput. Dropout
    # for fine-tuning a pretrained encoder: DeepVO-pytorch's 0.2 per conv layer, 0.5 after conv6
    # and 0.5 in the LSTM kept the validation error at the level of predicting the mean motion on
    # v1's default data (with or without pretraining). Learning rate and epochs chosen on v2's val
    # split (benchmarks/learned_val_choice.md: Adam 1e-3 ahead of 3e-4 and 1e-4 at every epoch;
    # best epoch 3 of 8). Constant learning rate (lr_factor 1.0): ReduceLROnPlateau with the
    # paper's patience of 8 cannot act in 8 epochs; the paper preset keeps it over its 250 epochs.
    "default": DeepVOConfig(name="default", lr=1e-3, stride=2, epochs=8, conv_dropout=(0.0,) * 8 + (0.2,),
                            lstm_dropout=0.2, zero_head=True, lr_factor=1.0),
    # DeepVO-pytorch's settings (184x608, full encoder, LSTM 2x1000, Adagrad 5e-4, batch 8, 7 frames).
    "paper": DeepVOConfig(name="paper", image_size=(184, 608), encoder_width=1.0, lstm_hidden=1000,
                          lstm_layers=2, optimizer="adagrad", lr=5e-4, batch_size=8, window=7, stride=6,
                          epochs=250, init="kaiming"),
}


class DeepVONet(nn.Module):
    """DeepVO network: frames ``(B, L, 3, H, W)`` -> relative poses ``(B, L-1, 6)``."""

    def __init__(self, config: DeepVOConfig):
        super().__init__()
        self.encoder = FlowNetEncoder(6, config.encoder_width, config.conv_dropout, config.batch_norm)
        c, h, w = self.encoder.output_shape(config.image_size)
        self.feature_size = c * h * w
        self.lstm = nn.LSTM(self.feature_size, config.lstm_hidden, config.lstm_layers, batch_first=True,
                            dropout=config.lstm_dropout if config.lstm_layers > 1 else 0.0)
        self.dropout = nn.Dropout(config.lstm_dropout)
        self.head = nn.Linear(config.lstm_hidden, 6)
        init = nn.init.kaiming_normal_ if config.init == "kaiming" else nn.init.xavier_uniform_
        for name, p in self.lstm.named_parameters():
            if name.startswith("weight"):
                init(p)
            else:
                nn.init.zeros_(p)
                if name.startswith("bias_ih"):  # gate order i, f, g, o: forget-gate bias 1
                    n = p.shape[0] // 4
                    p.data[n:2 * n].fill_(1.0)
        if config.zero_head:
            nn.init.zeros_(self.head.weight)
        else:
            init(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def encode_pairs(self, pairs: torch.Tensor) -> torch.Tensor:
        """Stacked pairs ``(N, 6, H, W)`` -> flat features ``(N, D)``."""
        return self.encoder(pairs).flatten(1)

    def temporal(self, features: torch.Tensor) -> torch.Tensor:
        """Feature windows ``(B, K, D)`` -> poses ``(B, K, 6)``."""
        out, _ = self.lstm(features)
        return self.head(self.dropout(out))

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        b, length = frames.shape[:2]
        pairs = torch.cat([frames[:, :-1], frames[:, 1:]], dim=2)  # (B, L-1, 6, H, W)
        feats = self.encode_pairs(pairs.flatten(0, 1)).view(b, length - 1, -1)
        return self.temporal(feats)


def deepvo_loss(pred: torch.Tensor, target: torch.Tensor, rotation_weight: float = 100.0):
    """``rotation_weight * MSE(angles) + MSE(translation)`` of ``(..., 6)`` poses; returns
    ``(loss, translation_mse, rotation_mse)``."""
    t_mse = torch.mean((pred[..., TRANSLATION] - target[..., TRANSLATION]) ** 2)
    r_mse = torch.mean((pred[..., ROTATION] - target[..., ROTATION]) ** 2)
    return rotation_weight * r_mse + t_mse, t_mse, r_mse


class DeepVOMethod:
    """:class:`vobench.learning.method.LearnedMethod` for DeepVO."""

    name = METHOD

    def __init__(self, config: DeepVOConfig, model: DeepVONet | None = None):
        self.config = config
        self.model = model if model is not None else DeepVONet(config)

    def train_dataset(self, sequences):
        c = self.config
        return WindowDataset(sequences, c.window, c.stride, c.image_size, cameras=[c.camera],
                             mean=c.image_mean, std=c.image_std, skips=c.frame_skips, reverse=c.reverse_windows)

    def loss(self, model, batch: dict, device):
        pred = model(batch["images"].to(device, non_blocking=True))
        loss, t_mse, r_mse = deepvo_loss(pred, batch["labels"].to(device), self.config.rotation_weight)
        return loss, {"trans_mse": float(t_mse.detach()), "rot_mse": float(r_mse.detach())}

    def predict_sequence(self, model, sequence, device, camera=None):
        return predict_sequence(model, self.config, sequence, camera=camera, device=device)


def prepare_config(config: DeepVOConfig, train_sequences) -> DeepVOConfig:
    """Fill the image statistics from the training frames when the config leaves them None."""
    if config.image_mean is None or config.image_std is None:
        mean, std = image_statistics(train_sequences, config.image_size, config.camera)
        config = replace(config, image_mean=config.image_mean or mean, image_std=config.image_std or std)
    return config


def build_method(config: DeepVOConfig, pretrained: bool = True) -> DeepVOMethod:
    """DeepVO model + loss; loads ``config.flownet_weights`` into the encoder when ``pretrained``."""
    method = DeepVOMethod(config)
    if pretrained and config.flownet_weights:
        load_flownet_weights(method.model.encoder, config.flownet_weights)
    return method


@torch.no_grad()
def predict_sequence(model: DeepVONet, config: DeepVOConfig, sequence, camera=None, device=None):
    """world <- vehicle trajectory of one camera stream (see the module doc); model in eval mode."""
    device = torch.device(device or "cpu")
    stream = sequence.camera(camera or config.camera)
    n = len(stream)
    length = config.window
    if n < 2:
        raise DataError(f"sequence {sequence.name} {stream.channel}: {n} frame(s); DeepVO needs at least 2")
    feats = []
    prev = None
    for lo in range(0, n, config.inference_batch):
        hi = min(n, lo + config.inference_batch)
        imgs = np.stack([stream.image(k, size=config.image_size) for k in range(lo, hi)])
        x = normalise_images(imgs, config.image_mean, config.image_std).to(device)
        if prev is not None:
            x = torch.cat([prev, x])
        if len(x) >= 2:
            feats.append(model.encode_pairs(torch.cat([x[:-1], x[1:]], dim=1)))
        prev = x[-1:]
    feats = torch.cat(feats)  # (n-1, D)
    k = length - 1
    if len(feats) <= k:
        pred = model.temporal(feats[None])[0]
    else:
        windows = feats.unfold(0, k, 1).permute(0, 2, 1)  # (n-1-k+1, k, D): window j holds pairs j..j+k-1
        out = []
        for lo in range(0, len(windows), config.inference_batch):
            out.append(model.temporal(windows[lo:lo + config.inference_batch]))
        out = torch.cat(out)  # (W, k, 6)
        pred = torch.cat([out[0, :-1], out[:, -1]])  # pairs 0..k-2 from window 0, then each window's last
    labels = pred.double().cpu().numpy()
    return trajectory_from_labels(labels, stream.timestamps, name=sequence.name, frame="world<-vehicle")


def load_model(checkpoint, device=None) -> tuple[DeepVONet, DeepVOConfig]:
    """Model (eval mode) and config of a DeepVO checkpoint, cached per process (path, mtime, device).

    Raises:
        CheckpointError: missing/corrupt file, another method's checkpoint, or parameters that do
            not fit the stored config.
    """
    def build(path, blob, dev):
        config = config_from_json(DeepVOConfig, blob["config_json"], f"{path} config")
        model = DeepVONet(config)
        try:
            model.load_state_dict(blob["model"])
        except RuntimeError as exc:
            raise CheckpointError(f"{path}: parameters do not fit its DeepVO config "
                                  f"({str(exc).splitlines()[0]})") from None
        return model.to(dev).eval(), config

    return load_model_cached(checkpoint, METHOD, build, device)


def run_sequence(sequence, config: DeepVOConfig | None = None, camera=None, checkpoint=None,
                 device=None) -> MethodResult:
    """Run a trained DeepVO checkpoint over one sequence (contract: module doc)."""
    if checkpoint is None:
        raise CheckpointError("deepvo needs a trained checkpoint: run `vobench train --method deepvo` "
                              "and pass checkpoint=runs/.../best.pt")
    model, saved = load_model(checkpoint, device)
    if config is not None and config != DeepVOConfig():
        diffs = config_differences(saved, config, DeepVOConfig.ARCHITECTURE_FIELDS)
        if diffs:
            raise CheckpointError(
                f"{checkpoint}: trained with another DeepVO architecture; differing: "
                + ", ".join(f"{f} (checkpoint {getattr(saved, f)!r}, config {getattr(config, f)!r})" for f in diffs))
        saved = replace(saved, inference_batch=config.inference_batch, camera=config.camera or saved.camera)
    stream = sequence.camera(camera or saved.camera)
    tick = time.perf_counter()
    est = predict_sequence(model, saved, sequence, camera=stream.channel, device=next(model.parameters()).device)
    seconds = time.perf_counter() - tick
    return MethodResult(est, "complete", "", len(stream), len(est),
                        {"camera": stream.channel, "checkpoint": os.fspath(checkpoint), "config": saved.name,
                         "ms_per_frame": 1000.0 * seconds / max(len(stream), 1)}, reference_camera=stream.channel)


def fit(train_sequences, val_sequences, out_dir, *, config=None, overrides=None, resume=False, checkpoint=None,
        progress=True, **train_kwargs) -> dict:
    """What the built-in method's :meth:`vobench.method_api.Method.fit` calls: train DeepVO into ``out_dir``.

    ``resume=True`` continues a killed run and returns at once when all epochs are done.
    Returns ``{"checkpoint": out_dir/best.pt, ...}``.
    """
    from vobench.learning.trainer import train

    result = train(__name__, train_sequences, val_sequences, out_dir, config=config, overrides=overrides,
                   resume=resume, progress=progress, **train_kwargs)
    return {"checkpoint": str(result.best_checkpoint), "epochs": result.epochs_done,
            "best_metric": result.best_metric, "best_epoch": result.best_epoch}
