"""Configuration of learned methods: the fields the shared trainer reads, one dataclass per method.

Every learned method (DeepVO, MC-Fusion) has a config dataclass deriving from
:class:`TrainConfig`, which holds the fields the shared trainer reads (optimiser, schedule,
windows, batch, seed). Presets are instances of the same class (``paper``, CPU ``default``);
every size is a field, so changing a network is a config change, not a code edit. A config is
selected by a preset name or a JSON file (``{"base": "default", "lstm_hidden": 512, ...}``: the
optional ``base`` preset is filled in first) with the helpers of :mod:`vobench.configs`, which
every method shares. Configs are stored as JSON strings in checkpoints.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass

from vobench.errors import ConfigError

__all__ = ["TrainConfig"]

OPTIMIZERS = ("adam", "adagrad", "sgd")


@dataclass(frozen=True)
class TrainConfig:
    """Fields the shared trainer (:mod:`vobench.learning.trainer`) uses.

    Attributes:
        name: preset name (informational; stored with every run).
        seed: seed of parameter init, dropout, data order.
        epochs: passes over the training windows.
        batch_size: windows per optimiser step *per process* (DDP: global batch = batch_size x world).
        optimizer: ``adam`` | ``adagrad`` | ``sgd``.
        lr: learning rate.
        betas: Adam betas.
        weight_decay: L2 penalty of the optimiser.
        grad_clip: max global gradient norm (0 disables clipping).
        lr_patience, lr_factor, lr_min: ReduceLROnPlateau on the validation metric: the rate is
            multiplied by ``lr_factor`` after ``lr_patience + 1`` epochs without improvement, so it
            can act only when ``lr_patience < epochs`` (:attr:`schedule_can_act`).
            ``lr_factor = 1.0`` switches the schedule off (constant learning rate).
        window: frames per training window (window - 1 frame pairs / labels).
        stride: frames between the starts of consecutive training windows.
        frame_skips: training windows are also drawn over every ``s``-th frame for each ``s``
            listed (``(1,)``: consecutive frames only); the same images then come with ``s`` times
            the motion, so the motion cannot be guessed from the scene (see
            :func:`vobench.learning.windows.window_index`). Inference always uses consecutive frames.
        reverse_windows: also train on every window played backwards (the inverse motions).
        image_size: network input ``(H, W)`` in pixels.
        image_mean, image_std: per-channel statistics of ``rgb / 255 - 0.5`` used to normalise the
            input; None: measured on the training frames when training starts (then stored).
        camera: camera channel to use; None: the sequence's default camera.
        checkpoint_every: also write ``last.pt`` every this many optimiser steps (0: per epoch only).
        sync_batchnorm: use SyncBatchNorm under DDP on GPU (CPU/gloo has none: per-process BN).
        val_max_sequences: validate on at most this many validation sequences (0: all).
    """

    name: str = "custom"
    seed: int = 0
    epochs: int = 20
    batch_size: int = 8
    optimizer: str = "adam"
    lr: float = 1e-3
    betas: tuple = (0.9, 0.999)
    weight_decay: float = 0.0
    grad_clip: float = 10.0
    lr_patience: int = 8
    lr_factor: float = 0.7
    lr_min: float = 1e-6
    window: int = 6
    stride: int = 5
    frame_skips: tuple = (1,)
    reverse_windows: bool = False
    image_size: tuple = (64, 192)
    image_mean: tuple | None = None
    image_std: tuple | None = None
    camera: str | None = None
    checkpoint_every: int = 0
    sync_batchnorm: bool = True
    val_max_sequences: int = 0

    #: fields that change the network's parameters (a checkpoint must match them to be loaded)
    ARCHITECTURE_FIELDS: typing.ClassVar[tuple] = ("image_size",)
    #: fields that may differ when resuming a run (everything else must be identical)
    RESUMABLE_FIELDS: typing.ClassVar[tuple] = ("epochs", "val_max_sequences", "checkpoint_every")

    def __post_init__(self):
        if self.optimizer not in OPTIMIZERS:
            raise ConfigError(f"{type(self).__name__}.optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.window < 2:
            raise ConfigError(f"{type(self).__name__}.window must be >= 2 frames (one pair), got {self.window}")
        object.__setattr__(self, "frame_skips", tuple(int(v) for v in self.frame_skips))
        if not self.frame_skips or min(self.frame_skips) < 1 or len(set(self.frame_skips)) != len(self.frame_skips):
            raise ConfigError(f"{type(self).__name__}.frame_skips must be distinct integers >= 1, "
                              f"got {self.frame_skips}")
        if self.stride < 1 or self.batch_size < 1 or self.epochs < 0:
            raise ConfigError(f"{type(self).__name__}: stride and batch_size must be >= 1 and epochs >= 0")
        if len(self.image_size) != 2 or min(self.image_size) < 8:
            raise ConfigError(f"{type(self).__name__}.image_size must be (H, W) >= 8 px, got {self.image_size}")
        if self.lr <= 0:
            raise ConfigError(f"{type(self).__name__}.lr must be > 0, got {self.lr}")
        if not 0.0 < self.lr_factor <= 1.0 or self.lr_patience < 0:
            raise ConfigError(f"{type(self).__name__}: lr_factor must be in (0, 1] (1: no schedule) and "
                              f"lr_patience >= 0, got {self.lr_factor}, {self.lr_patience}")

    @property
    def schedule_off(self) -> bool:
        """True when the learning rate is constant (``lr_factor == 1``)."""
        return self.lr_factor >= 1.0

    @property
    def schedule_can_act(self) -> bool:
        """True when the schedule is on and can lower the rate within ``epochs``."""
        return not self.schedule_off and self.lr_patience < self.epochs
