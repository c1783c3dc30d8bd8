"""The interface between a learned method and the shared trainer / inference code.

A learned method lives in one module (``baselines.deepvo``, ``vobench.mcfusion``) named by its
registered method's ``trainer_module`` (:class:`vobench.method_api.Method`); the trainer finds it
through the registry and uses:

* ``PRESETS``: dict name -> config instance (a :class:`vobench.learning.config.TrainConfig`
  subclass), with at least ``"default"``;
* ``build_method(config, pretrained=True) -> LearnedMethod``: the model and its loss
  (``pretrained``: load optional initial weights such as FlowNet's; False when a checkpoint will
  overwrite them anyway);
* ``prepare_config(config, train_sequences) -> config``: fill data-dependent fields (image
  statistics) before training; stored with the checkpoint.
"""

from __future__ import annotations

import importlib
from typing import Protocol, runtime_checkable

__all__ = ["LearnedMethod", "method_module"]


@runtime_checkable
class LearnedMethod(Protocol):
    """What the trainer needs from a learned method.

    Attributes:
        name: registry name (stored in checkpoints; a checkpoint of another method is refused).
        config: the method's config dataclass instance.
        model: the ``torch.nn.Module`` trained (wrapped in DDP by the trainer when distributed).
    """

    name: str
    config: object
    model: object

    def train_dataset(self, sequences):
        """A ``torch.utils.data.Dataset`` of training items (dicts of tensors with ``labels``
        ``(L-1, 6)``; the trainer counts frame pairs from ``labels``)."""

    def loss(self, model, batch: dict, device):
        """``(scalar loss tensor, {name: float})`` of a collated batch; ``model`` is the (possibly
        DDP-wrapped) module to call, so gradients synchronise."""

    def predict_sequence(self, model, sequence, device):
        """world <- vehicle :class:`vobench.trajectory.Trajectory` of one sequence (model in eval
        mode, no grad: the caller arranges both)."""


def method_module(name: str):
    """The module of a learned method registered as ``name`` (raises ConfigError if unknown)."""
    from vobench.errors import ConfigError
    from vobench.methods import get_method

    spec = get_method(name)
    if spec.trainer_module is None:
        raise ConfigError(f"method {name!r} is not trained by vobench's trainer (it names no trainer_module)")
    module = importlib.import_module(spec.trainer_module)
    for attr in ("PRESETS", "build_method", "prepare_config"):
        if not hasattr(module, attr):
            raise ConfigError(f"method {name!r} ({spec.trainer_module}) is not trainable: it has no {attr}")
    return module
