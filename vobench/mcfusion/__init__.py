"""MC-Fusion (Kaygusuz et al.): per-camera CNN + bidirectional LSTM + Mixture Density Network arms,
fused by an uncertainty-aware neural module.

* :mod:`~vobench.mcfusion.mdn`: MDN head, log-space NLL, moment matching, target standardisation.
* :mod:`~vobench.mcfusion.model`: per-camera arms, fusion module, missing-camera masking.
* :mod:`~vobench.mcfusion.stream`: causal frame-by-frame inference (hand-written LSTM cells).
* :mod:`~vobench.mcfusion.config`: :class:`McFusionConfig` and its ``paper`` / ``default`` presets.
* :mod:`~vobench.mcfusion.method`: the shared trainer's interface and the two-stage training.
* :mod:`~vobench.mcfusion.inference`: ``run_sequence`` and the saved per-step outputs.
* :mod:`~vobench.mcfusion.calibration`: NLL and interval coverage of each camera's uncertainty.

This module is the registry entry (``vobench.methods.REGISTRY["mcfusion"]``): it exposes what the
runner (``McFusionConfig``, ``run_sequence``) and the trainer (``PRESETS``, ``build_method``,
``prepare_config``) look up.
"""

from vobench.mcfusion.config import NUSCENES_CAMERAS, McFusionConfig
from vobench.mcfusion.inference import METHOD, McFusionPrediction, load_model, predict, run_sequence
from vobench.mcfusion.method import PRESETS, build_method, prepare_config, train_two_stage

__all__ = ["METHOD", "NUSCENES_CAMERAS", "McFusionConfig", "McFusionPrediction", "PRESETS", "build_method",
           "prepare_config", "train_two_stage", "predict", "load_model", "run_sequence"]
