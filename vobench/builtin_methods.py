"""The built-in methods, written against :mod:`vobench.method_api` exactly as a user's method is.

Each class wraps the public per-sequence function of its implementation (``baselines.*``,
:mod:`vobench.mcfusion`), imported when the method is first used, so listing methods imports no
torch, OpenCV or filterpy. :func:`vobench.methods.register_method` registers them like any plugin.

Artifacts (what ``vobench run`` finds under ``runs/`` when no ``--checkpoint`` / ``--config`` is
given; ``vobench benchmark`` writes them there):

=========  ===================================  ==================================
method     checkpoint                           config
=========  ===================================  ==================================
deepvo     ``runs/deepvo/best.pt``              stored in the checkpoint
mcfusion   ``runs/mcfusion/fusion/best.pt``     stored in the checkpoint
ekf        ``runs/mcfusion/fusion/best.pt``     ``runs/ekf/config.json`` (tuned)
=========  ===================================  ==================================
"""

from __future__ import annotations

from pathlib import Path

from vobench.method_api import Alignment, Artifact, ArtifactKind, Method, MethodResult, RunContext

__all__ = ["ZeroMotion", "ConstantVelocity", "Orb", "DeepVO", "McFusion", "Ekf", "BUILTIN_METHODS"]

#: where MC-Fusion's fitted (stage-2, fusion) checkpoint lives under the runs root
MCFUSION_CHECKPOINT = Artifact(ArtifactKind.CHECKPOINT, "mcfusion/fusion/best.pt", "mcfusion",
                               "the MC-Fusion checkpoint")


class ZeroMotion(Method):
    name = "zero-motion"
    description = "reference: the vehicle never moves (identity poses); every method must beat it"

    @property
    def config_class(self):
        from baselines.reference import ZeroMotionConfig

        return ZeroMotionConfig

    def run(self, sequence, config, context: RunContext) -> MethodResult:
        from baselines.reference import run_sequence

        return run_sequence(sequence, config, camera=context.camera)


class ConstantVelocity(Method):
    name = "constant-velocity"
    description = "oracle reference: moves at the ground truth's mean velocity and turn rate"

    @property
    def config_class(self):
        from baselines.reference import ConstantVelocityConfig

        return ConstantVelocityConfig

    def run(self, sequence, config, context: RunContext) -> MethodResult:
        from baselines.reference import run_constant_velocity

        return run_constant_velocity(sequence, config, camera=context.camera)


class Orb(Method):
    name = "orb"
    alignment = Alignment.SIM3
    description = "OpenCV ORB monocular VO (front camera), scale by Sim(3) Umeyama alignment"

    @property
    def config_class(self):
        from baselines.orb import OrbConfig

        return OrbConfig

    def run(self, sequence, config, context: RunContext) -> MethodResult:
        from baselines.orb import run_sequence

        return run_sequence(sequence, config, camera=context.camera)


class DeepVO(Method):
    name = "deepvo"
    description = "DeepVO (FlowNet-like CNN + LSTM, one camera); train with `vobench train --method deepvo`"
    artifacts = (Artifact(ArtifactKind.CHECKPOINT, "deepvo/best.pt", "deepvo", "the DeepVO checkpoint"),)
    config_in_checkpoint = True
    encoder_weights_field = "flownet_weights"
    trainer_module = "baselines.deepvo"

    @property
    def config_class(self):
        from baselines.deepvo import DeepVOConfig

        return DeepVOConfig

    def presets(self) -> dict:
        return self.config_class.presets()

    def run(self, sequence, config, context: RunContext) -> MethodResult:
        from baselines.deepvo import run_sequence

        return run_sequence(sequence, config, camera=context.camera, checkpoint=context.checkpoint)

    def fit(self, train_sequences, val_sequences, out_dir, **kwargs) -> dict:
        from baselines.deepvo import fit

        return fit(train_sequences, val_sequences, out_dir, **kwargs)


class McFusion(Method):
    name = "mcfusion"
    description = ("MC-Fusion: per-camera CNN + BiLSTM + MDN arms fused by a neural module (six cameras); "
                   "two-stage training")
    artifacts = (MCFUSION_CHECKPOINT,)
    config_in_checkpoint = True
    encoder_weights_field = "pretrained_encoder"
    trainer_module = "vobench.mcfusion"

    @property
    def config_class(self):
        from vobench.mcfusion import McFusionConfig

        return McFusionConfig

    def presets(self) -> dict:
        return self.config_class.presets()

    def run(self, sequence, config, context: RunContext) -> MethodResult:
        from vobench.mcfusion import run_sequence

        return run_sequence(sequence, config, camera=context.camera, checkpoint=context.checkpoint,
                            output_dir=context.output_dir)

    def fit(self, train_sequences, val_sequences, out_dir, **kwargs) -> dict:
        from vobench.mcfusion.method import fit

        return fit(train_sequences, val_sequences, out_dir, **kwargs)


class Ekf(Method):
    name = "ekf"
    description = ("EKF (filterpy) fusing the six cameras' MC-Fusion MDN means and covariances; "
                   "--checkpoint is the MC-Fusion checkpoint, --config the tuned EKF config")
    artifacts = (MCFUSION_CHECKPOINT,
                 Artifact(ArtifactKind.CONFIG, "ekf/config.json", "ekf", "the tuned EKF config"))

    @property
    def config_class(self):
        from baselines.ekf import EkfConfig

        return EkfConfig

    def run(self, sequence, config, context: RunContext) -> MethodResult:
        from baselines.ekf import run_sequence

        return run_sequence(sequence, config, camera=context.camera, checkpoint=context.checkpoint,
                            output_dir=context.output_dir)

    def fit(self, train_sequences, val_sequences, out_dir, **kwargs) -> dict:
        from baselines.ekf import fit

        return fit(train_sequences, val_sequences, out_dir, **kwargs)

    def fit_command(self, runs_dir="runs") -> str:
        # tuning runs MC-Fusion on train + val: it needs that checkpoint first
        return (f"vobench train --method ekf --data DATA --checkpoint {Path(runs_dir) / MCFUSION_CHECKPOINT.path} "
                f"--out {Path(runs_dir) / self.name}")


#: in the order the benchmark runs them (the EKF consumes MC-Fusion's outputs)
BUILTIN_METHODS = (ZeroMotion, ConstantVelocity, Orb, DeepVO, McFusion, Ekf)
