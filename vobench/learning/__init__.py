"""Machinery every learned method shares: labels, training windows, the FlowNet-like encoder,
checkpoints, the DDP-capable trainer.

* :mod:`~vobench.learning.labels`: relative-pose labels (SE(3) composition) and their inverse.
* :mod:`~vobench.learning.windows`: torch Datasets of consecutive-frame windows, image normalisation.
* :mod:`~vobench.learning.encoder`: the 9-layer FlowNet-like encoder, strict FlowNet weight loading.
* :mod:`~vobench.learning.config`: the config base class of the learned methods (JSON helpers: :mod:`vobench.configs`).
* :mod:`~vobench.learning.checkpoint`: atomic, ``weights_only``-loadable checkpoints.
* :mod:`~vobench.learning.method`: the protocol a learned method implements for the trainer.
* :mod:`~vobench.learning.trainer`: ``train(...)`` (checkpoints, resume, DDP via torchrun).

Submodules import torch; this package imports nothing on its own so ``import vobench`` stays light.
"""

__all__ = ["labels", "windows", "encoder", "config", "checkpoint", "method", "metrics", "distributed", "trainer"]
