"""The interface between a learned method and the shared trainer / inference code.

A learned method lives in one module (``baselines.deepvo``, ``vobench.mcfusion``) named by its
registered method's ``trainer_module`` (:class:`vobench.method_api.Method`); the trainer is given
that module (or its import path) and uses:

* ``METHOD``: the registry name (stored in checkpoints);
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


def method_module(method):
    """The module of a learned method: ``method`` is that module or its import path (the
    registered method's ``trainer_module``, e.g. ``baselines.deepvo``, ``vobench.mcfusion``).

    The trainer takes the module rather than a registry name so that the learning code never
    depends on the registry (whose built-in methods depend on the trainer).

    Raises ConfigError when it cannot be imported or lacks ``METHOD``, ``PRESETS``,
    ``build_method`` or ``prepare_config``.
    """
    from vobench.errors import ConfigError

    if isinstance(method, str):
        try:
            module = importlib.import_module(method)
        except ImportError as exc:
            raise ConfigError(f"learned-method module {method!r} cannot be imported ({exc}); pass the "
                              f"registered method's trainer_module (vobench.methods.get_method(name).trainer_module)"
                              ) from exc
    else:
        module = method
    for attr in ("METHOD", "PRESETS", "build_method", "prepare_config"):
        if not hasattr(module, attr):
            raise ConfigError(f"{module.__name__} is not a learned-method module: it has no {attr}")
    return module
