"""The method contract: what a visual-odometry method gives vobench, and what vobench gives it.

A method is a subclass of :class:`Method` registered with :func:`vobench.methods.register_method`
(or found through the ``vobench.methods`` entry-point group, or named as ``package.module:Class``).
The built-in methods (:mod:`vobench.builtin_methods`) use exactly this contract. A minimal method::

    @dataclass(frozen=True)
    class MyConfig:
        step: float = 1.0                       # fields with defaults; presets are instances

    class MyMethod(Method):
        name = "mine"                           # results go to OUT/mine/
        config_class = MyConfig
        alignment = Alignment.SIM3              # monocular: the evaluator fixes the scale

        def run(self, sequence, config, context):
            stream = sequence.camera(context.camera)   # frames, intrinsics, timestamps
            ...                                        # (N, 4, 4) world <- vehicle poses
            return MethodResult(Trajectory(poses, stream.timestamps), Status.COMPLETE,
                                frames_total=len(stream), frames_tracked=len(poses))

Required: ``name``, ``config_class`` (a dataclass whose fields all have defaults) and :meth:`run`.
Optional, each with a working default: ``alignment`` (``none``), ``description``, :meth:`presets`,
``artifacts`` (files ``run`` needs, with where ``vobench benchmark`` writes them), :meth:`fit`
(training / tuning, used by ``vobench train`` and ``vobench benchmark``) and its companions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum, unique
from pathlib import Path
from typing import ClassVar

from vobench.trajectory import Trajectory

__all__ = ["Status", "Alignment", "ArtifactKind", "Artifact", "RunContext", "MethodResult", "Method", "STATUSES",
           "FINISHED"]


@unique
class Status(StrEnum):
    """What happened to one sequence (``status.json`` ``status``)."""

    #: a full estimate, scored
    COMPLETE = "complete"
    #: no result by the method's own stated rule (the reason says which)
    NR = "NR"
    #: the method crashed, or its estimate could not be scored as stated (the reason says why)
    FAILED = "failed"


#: every status, in the order tables list them
STATUSES = tuple(s.value for s in Status)
#: statuses that count as finished (a rerun skips them)
FINISHED = (Status.COMPLETE, Status.NR)


@unique
class Alignment(StrEnum):
    """How the evaluator aligns an estimate to the ground truth before scoring."""

    #: similarity (Umeyama with scale): monocular methods, whose scale is unobservable
    SIM3 = "sim3"
    #: rigid (Umeyama without scale)
    SE3 = "se3"
    #: none: metric methods starting at the identity (APE then aligns the first pose, evo's --align_origin)
    NONE = "none"


@unique
class ArtifactKind(StrEnum):
    """What kind of file a method needs from a fit: the ``--checkpoint`` or the ``--config``."""

    CHECKPOINT = "checkpoint"
    CONFIG = "config"


@dataclass(frozen=True)
class Artifact:
    """A file a method's :meth:`Method.run` needs, made by some method's :meth:`Method.fit`.

    Attributes:
        kind: which option of ``vobench run`` it fills (``--checkpoint`` or ``--config``).
        path: where ``vobench benchmark`` (and the train command named in errors) writes it,
            relative to the runs root (``runs/``), POSIX separators.
        producer: the method whose fit makes it (the EKF's checkpoint is MC-Fusion's).
        description: one phrase for messages ("the MC-Fusion checkpoint").
    """

    kind: ArtifactKind
    path: str
    producer: str
    description: str = ""


@dataclass
class RunContext:
    """What vobench hands a method with each sequence.

    Attributes:
        camera: the camera the user asked for (single-camera methods), or None: the sequence's
            default camera (``sequence.camera(None)`` returns it).
        checkpoint: the ``--checkpoint`` file (found under ``runs/`` when not given), or None.
        output_dir: the sequence's result folder: a method may store per-frame outputs there
            (e.g. MC-Fusion's mixtures); vobench writes its own files beside them.
        fault: the fault set's key (``vobench run --fault``; :mod:`vobench.faults`) when the
            sequence the method gets is a faulted view, else None. For information only: the
            faults are already in the sequence's images, timestamps and extrinsics.
    """

    camera: str | None = None
    checkpoint: Path | None = None
    output_dir: Path | None = None
    fault: str | None = None


@dataclass
class MethodResult:
    """What a method returns for one sequence.

    Attributes:
        estimate: world <- vehicle estimate at (a subset of) the ground-truth frame times; for
            monocular methods up to scale (the evaluator aligns with Sim(3)). None when NR/failed.
        status: a :class:`Status` (plain strings of its values are accepted).
        reason: why NR/failed (empty when complete).
        frames_total: frames of the sequence the method was given (>= 0).
        frames_tracked: frames with an estimate (0 <= frames_tracked <= frames_total).
        info: method-specific numbers (re-initialisations, inliers, ...), JSON-serialisable.
        camera_estimates: multi-camera methods only: each camera's own estimate (world <- vehicle)
            at that camera's own frame times, channel -> Trajectory; scored against that camera's
            own ground truth next to the fused one (the paper's Table I).
        reference_camera: the camera whose frame times the estimate is at (its ego poses are the
            ground truth); None: the camera the method was asked for, else the default camera.

    Raises:
        ValueError: an unknown status, negative counts, or more frames tracked than given.
    """

    estimate: Trajectory | None
    status: Status = Status.COMPLETE
    reason: str = ""
    frames_total: int = 0
    frames_tracked: int = 0
    info: dict = field(default_factory=dict)
    camera_estimates: dict = field(default_factory=dict)
    reference_camera: str | None = None

    def __post_init__(self):
        try:
            self.status = Status(self.status)
        except ValueError:
            raise ValueError(f"status must be one of {', '.join(STATUSES)}, got {self.status!r}") from None
        self.frames_total, self.frames_tracked = int(self.frames_total), int(self.frames_tracked)
        if self.frames_total < 0 or self.frames_tracked < 0:
            raise ValueError(f"frame counts must be >= 0, got frames_total={self.frames_total}, "
                             f"frames_tracked={self.frames_tracked}")
        if self.frames_tracked > self.frames_total:
            raise ValueError(f"frames_tracked ({self.frames_tracked}) exceeds frames_total ({self.frames_total}): "
                             "a method cannot track more frames than it was given")


class Method:
    """Base class of every method (see the module docstring for a complete example).

    Class attributes a subclass sets (``name`` and ``config_class`` required):
        name: registry name and results folder (``OUT/<name>/``).
        config_class: the config dataclass; every field has a default.
        alignment: :class:`Alignment` the evaluator applies before scoring.
        description: one line for ``vobench run --help`` and messages.
        artifacts: the files :meth:`run` needs (:class:`Artifact`), found under ``runs/`` when the
            user names none; at most one of each :class:`ArtifactKind`.
        trainer_module: see below.
        config_in_checkpoint: the checkpoint stores the config the method was trained with: with
            no ``--config`` the method gets ``config=None`` and reads it from the checkpoint.
        encoder_weights_field: config field that takes pretrained encoder weights (the benchmark
            fills it with its flow-pretrained encoder); None: the method has none.
    """

    name: ClassVar[str] = ""
    config_class: ClassVar[type]
    alignment: ClassVar[Alignment] = Alignment.NONE
    description: ClassVar[str] = ""
    artifacts: ClassVar[tuple[Artifact, ...]] = ()
    config_in_checkpoint: ClassVar[bool] = False
    encoder_weights_field: ClassVar[str | None] = None
    #: learned methods trained by vobench's shared trainer (:mod:`vobench.learning.trainer`): the
    #: module exposing ``PRESETS``, ``build_method`` and ``prepare_config``; None for the others
    trainer_module: ClassVar[str | None] = None

    # ------------------------------------------------------------------ required
    def run(self, sequence, config, context: RunContext) -> MethodResult:
        """Estimate one sequence (:class:`vobench.data.Sequence`) with ``config`` (an instance of
        :attr:`config_class`, or None when :attr:`config_in_checkpoint` and no config was given)."""
        raise NotImplementedError(f"method {self.name!r} does not implement run()")

    # ------------------------------------------------------------------ optional
    def presets(self) -> dict:
        """Named configs (``--config NAME``): name -> config instance, with ``default``."""
        return {"default": self.config_class()}

    def resolve_config(self, config=None):
        """The config to run with, from None (default; None for :attr:`config_in_checkpoint`
        methods: the checkpoint's), a preset name, a JSON file (optional ``"base"`` preset), a
        dict of fields or an instance. Raises ConfigError naming the source when it is bad."""
        from vobench.configs import config_from_dict, load_config

        if config is None and self.config_in_checkpoint:
            return None
        if isinstance(config, dict):
            return config_from_dict(self.config_class, config, f"{self.name} config")
        return load_config(self.config_class, self.presets(), config)

    @property
    def can_fit(self) -> bool:
        """Whether :meth:`fit` is implemented (learned or tuned methods)."""
        return type(self).fit is not Method.fit

    def fit(self, train_sequences, val_sequences, out_dir, *, config=None, overrides=None, resume=False,
            checkpoint=None, progress=True, **kwargs) -> dict:
        """Train or tune into ``out_dir``; returns ``{"checkpoint": path, "config": path, ...}``
        (the files :attr:`artifacts` names, as paths). ``checkpoint``: the upstream method's
        checkpoint for methods that consume one. Methods with nothing to fit leave this out."""
        raise NotImplementedError(f"method {self.name!r} has nothing to fit")

    def fit_command(self, runs_dir="runs") -> str:
        """The command that makes this method's fitted artifacts under ``runs_dir`` (for errors)."""
        return f"vobench train --method {self.name} --data DATA --out {Path(runs_dir) / self.name}"

    def check_checkpoint(self, path) -> None:
        """Refuse a checkpoint of the wrong kind before any worker starts (raise ConfigError or
        CheckpointError naming the file). Default: vobench checkpoints must be of the producer of
        this method's checkpoint artifact; other files are the method's own business."""
        producer = self.artifact(ArtifactKind.CHECKPOINT)
        if producer is None:
            return
        from vobench.errors import CheckpointError
        from vobench.learning.checkpoint import load_checkpoint

        try:
            load_checkpoint(path, producer.producer)
        except CheckpointError as exc:
            raise CheckpointError(f"{exc} (method {self.name} takes {producer.description or 'a checkpoint'} "
                                  f"as --checkpoint)") from None

    # ------------------------------------------------------------------ helpers (not overridden)
    def artifact(self, kind: ArtifactKind) -> Artifact | None:
        """This method's artifact of ``kind``, or None."""
        found = [a for a in self.artifacts if a.kind == kind]
        return found[0] if found else None

    @property
    def depends_on(self) -> str | None:
        """The other method whose fitted checkpoint this one consumes (EKF: ``mcfusion``), or None."""
        ckpt = self.artifact(ArtifactKind.CHECKPOINT)
        return ckpt.producer if ckpt is not None and ckpt.producer != self.name else None

    @property
    def needs_checkpoint(self) -> bool:
        return self.artifact(ArtifactKind.CHECKPOINT) is not None

    def __repr__(self) -> str:
        return f"<method {self.name} ({type(self).__module__}.{type(self).__qualname__})>"
