"""Configuration of learned methods: one dataclass per method, named presets, JSON round-trip.

Every learned method (DeepVO, MC-Fusion) has a config dataclass deriving from
:class:`TrainConfig`, which holds the fields the shared trainer reads (optimiser, schedule,
windows, batch, seed). Presets are instances of the same class (``paper``, CPU ``default``);
every size is a field, so changing a network is a config change, not a code edit. A config is
selected by a preset name or a JSON file (``{"base": "default", "lstm_hidden": 512, ...}``: the
optional ``base`` preset is filled in first). Configs are stored as JSON strings in checkpoints.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass
from pathlib import Path

from vobench.errors import ConfigError

__all__ = [
    "TrainConfig",
    "config_to_dict",
    "config_to_json",
    "config_from_dict",
    "config_from_json",
    "load_config",
    "config_differences",
]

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
        lr_patience, lr_factor, lr_min: ReduceLROnPlateau on the validation metric.
        window: frames per training window (window - 1 frame pairs / labels).
        stride: frames between the starts of consecutive training windows.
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
        if self.stride < 1 or self.batch_size < 1 or self.epochs < 0:
            raise ConfigError(f"{type(self).__name__}: stride and batch_size must be >= 1 and epochs >= 0")
        if len(self.image_size) != 2 or min(self.image_size) < 8:
            raise ConfigError(f"{type(self).__name__}.image_size must be (H, W) >= 8 px, got {self.image_size}")
        if self.lr <= 0:
            raise ConfigError(f"{type(self).__name__}.lr must be > 0, got {self.lr}")


def config_to_dict(config) -> dict:
    """Plain JSON-ready dict of a config dataclass (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def config_to_json(config) -> str:
    return json.dumps(config_to_dict(config), sort_keys=True)


def _coerce(value, hint):
    # JSON has no tuples: restore them for fields annotated as tuples (so configs compare equal).
    text = str(hint)
    if isinstance(value, list) and "tuple" in text:
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)
    return value


def config_from_dict(config_class, values: dict, source: str = "config"):
    """Build ``config_class`` from a dict; unknown keys raise :class:`ConfigError` naming ``source``."""
    fields = {f.name: f for f in dataclasses.fields(config_class)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"{source}: unknown field(s) {', '.join(unknown)} for {config_class.__name__}; "
                          f"known: {', '.join(sorted(fields))}")
    hints = typing.get_type_hints(config_class)
    try:
        return config_class(**{k: _coerce(v, hints.get(k, fields[k].type)) for k, v in values.items()})
    except TypeError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def config_from_json(config_class, text: str, source: str = "config"):
    try:
        values = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{source}: not valid JSON ({exc})") from None
    if not isinstance(values, dict):
        raise ConfigError(f"{source}: expected a JSON object of config fields")
    return config_from_dict(config_class, values, source)


def load_config(config_class, presets: dict, spec=None, overrides: dict | None = None):
    """Resolve a config from a preset name, a JSON file path, or a config instance.

    Args:
        config_class: the method's config dataclass.
        presets: name -> config instance (must contain ``"default"``).
        spec: None (``default``), a preset name, a path to a JSON file (``.json`` or an existing
            file; its optional ``"base"`` key names the preset it starts from), or an instance.
        overrides: field -> value applied last.
    """
    if isinstance(spec, config_class):
        config = spec
    elif spec is None or (isinstance(spec, str) and spec in presets):
        config = presets["default" if spec is None else spec]
    else:
        path = Path(spec)
        if not (path.suffix == ".json" or path.is_file()):
            raise ConfigError(f"unknown config {spec!r}: not a preset ({', '.join(presets)}) nor a JSON file")
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            values = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(values, dict):
            raise ConfigError(f"{path}: expected a JSON object of config fields")
        base = values.pop("base", "default")
        if base not in presets:
            raise ConfigError(f"{path}: base preset {base!r} unknown; presets: {', '.join(presets)}")
        merged = {**config_to_dict(presets[base]), "name": path.stem, **values}
        config = config_from_dict(config_class, merged, str(path))
    if overrides:
        config = config_from_dict(config_class, {**config_to_dict(config), **overrides}, "overrides")
    return config


def config_differences(a, b, fields=None) -> list[str]:
    """Names of the fields (all, or ``fields``) whose values differ between two configs."""
    da, db = config_to_dict(a), config_to_dict(b)
    names = fields if fields is not None else sorted(set(da) | set(db))
    return [n for n in names if da.get(n) != db.get(n)]
