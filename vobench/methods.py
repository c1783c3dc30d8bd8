"""The single registry of methods (nerfstudio style: a dataclass config + one entry per method).

A method turns one :class:`vobench.data.Sequence` into a :class:`MethodResult`. Each method
module defines a config dataclass (fields with defaults, named presets) and a ``run_sequence``
function; this registry maps the method name to them, so adding a method is one file plus one
entry in :data:`REGISTRY`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from vobench.errors import ConfigError
from vobench.trajectory import Trajectory

__all__ = ["STATUSES", "MethodResult", "MethodSpec", "REGISTRY", "get_method"]

#: ``complete``: a full estimate; ``NR``: no result by the method's own stated rule (reason given);
#: ``failed``: the method crashed (the error message is the reason).
STATUSES = ("complete", "NR", "failed")


@dataclass
class MethodResult:
    """What a method returns for one sequence.

    Attributes:
        estimate: world <- vehicle estimate at (a subset of) the ground-truth frame times; for
            monocular methods up to scale (the evaluator aligns with Sim(3)). None when NR/failed.
        status: one of :data:`STATUSES`.
        reason: why NR/failed (empty when complete).
        reference_camera: the camera whose frame times the estimate is at (its ego poses are the
            ground truth); None: the ``camera`` the method was asked for, else the default camera.
        frames_total: frames of the sequence the method was given.
        frames_tracked: frames with an estimate.
        info: method-specific numbers (re-initialisations, inliers, ...), JSON-serialisable.
        camera_estimates: multi-camera methods only: each camera's own estimate (world <- vehicle)
            at that camera's own frame times, channel -> Trajectory; the runner scores it against
            that camera's own ground truth (its ego poses at its timestamps) next to the fused one
            (the paper's Table I).
    """

    estimate: Trajectory | None
    status: str = "complete"
    reason: str = ""
    frames_total: int = 0
    frames_tracked: int = 0
    info: dict = field(default_factory=dict)
    camera_estimates: dict = field(default_factory=dict)
    reference_camera: str | None = None

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")


@dataclass(frozen=True)
class MethodSpec:
    """Registry entry: where the config class and the per-sequence function live."""

    name: str
    module: str
    config_class: str
    run_function: str = "run_sequence"
    #: alignment the evaluator applies before scoring (monocular methods: sim3)
    alignment: str = "none"
    needs_checkpoint: bool = False
    description: str = ""
    #: ``module:function`` that prepares what the method needs before it can run (training for
    #: learned methods, tuning for the EKF): ``fit(train_sequences, val_sequences, out_dir, *,
    #: config=None, overrides=None, resume=False, checkpoint=None, progress=True, **kw) -> dict``
    #: with ``checkpoint`` and/or ``config`` paths for ``vobench run``. None: nothing to fit.
    fit_function: str | None = None
    #: a method whose fitted checkpoint this one consumes as its ``checkpoint`` (EKF: MC-Fusion)
    depends_on: str | None = None
    #: the checkpoint stores the method's config (learned methods): run with it unless asked otherwise
    config_in_checkpoint: bool = False
    #: config field taking encoder weights to start training from (learned methods): the benchmark
    #: fills it with its flow-pretrained encoder (:mod:`vobench.learning.flow_pretrain`)
    encoder_weights_field: str | None = None

    def load(self):
        """Import the method module: returns ``(config_class, run_function)``."""
        mod = importlib.import_module(self.module)
        return getattr(mod, self.config_class), getattr(mod, self.run_function)

    def load_fit(self):
        """The ``fit`` function, or None for methods with nothing to fit."""
        if self.fit_function is None:
            return None
        module, name = self.fit_function.split(":")
        return getattr(importlib.import_module(module), name)


REGISTRY: dict[str, MethodSpec] = {
    "zero-motion": MethodSpec(
        "zero-motion", "baselines.reference", "ZeroMotionConfig",
        description="reference: the vehicle never moves (identity poses); every method must beat it",
    ),
    "constant-velocity": MethodSpec(
        "constant-velocity", "baselines.reference", "ConstantVelocityConfig", run_function="run_constant_velocity",
        description="oracle reference: moves at the ground truth's mean velocity and turn rate",
    ),
    "orb": MethodSpec(
        "orb", "baselines.orb", "OrbConfig", alignment="sim3",
        description="OpenCV ORB monocular VO (front camera), scale by Sim(3) Umeyama alignment",
    ),
    "deepvo": MethodSpec(
        "deepvo", "baselines.deepvo", "DeepVOConfig", alignment="none", needs_checkpoint=True,
        fit_function="baselines.deepvo:fit", config_in_checkpoint=True, encoder_weights_field="flownet_weights",
        description="DeepVO (FlowNet-like CNN + LSTM, one camera); train with `vobench train --method deepvo`",
    ),
    "mcfusion": MethodSpec(
        "mcfusion", "vobench.mcfusion", "McFusionConfig", alignment="none", needs_checkpoint=True,
        fit_function="vobench.mcfusion.method:fit", config_in_checkpoint=True,
        encoder_weights_field="pretrained_encoder",
        description="MC-Fusion: per-camera CNN + BiLSTM + MDN arms fused by a neural module (six cameras); "
                    "two-stage training (vobench.mcfusion.train_two_stage)",
    ),
    "ekf": MethodSpec(
        "ekf", "baselines.ekf", "EkfConfig", alignment="none", needs_checkpoint=True,
        fit_function="baselines.ekf:fit", depends_on="mcfusion",
        description="EKF (filterpy) fusing the six cameras' MC-Fusion MDN means and covariances; "
                    "--checkpoint is the MC-Fusion checkpoint, --config the tuned EKF config",
    ),
}


def get_method(name: str) -> MethodSpec:
    if name not in REGISTRY:
        raise ConfigError(f"unknown method {name!r}; available: {', '.join(REGISTRY)}")
    return REGISTRY[name]
