"""Reference estimators that every method must beat: zero motion and constant velocity.

``zero-motion`` predicts that the vehicle never moves (identity pose at every frame). Its
translation RPE at delta 1 frame equals the ground truth's per-frame travel, so a method's
RPE ratio against it says how much of the motion it explains. It uses no ground truth.

``constant-velocity`` is an *oracle* reference: it moves at the sequence's mean body twist,
``mean_k(se3_log(T_(k-1)^-1 T_k) / dt_k)``, computed **from the ground truth**, applied with the
real frame intervals. A method that does not beat it has learnt no more than the average speed
and turn rate of the sequence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vobench import geometry
from vobench.method_api import MethodResult
from vobench.trajectory import Trajectory

__all__ = ["ZeroMotionConfig", "run_sequence", "ConstantVelocityConfig", "run_constant_velocity"]


@dataclass(frozen=True)
class ZeroMotionConfig:
    """Zero motion has no parameters."""


def run_sequence(sequence, config: ZeroMotionConfig, camera: str | None = None) -> MethodResult:
    """Identity poses (world <- vehicle) at every frame time of ``camera`` (default camera)."""
    stream = sequence.camera(camera)
    n = len(stream.timestamps)
    est = Trajectory(geometry.identity(n), stream.timestamps, frame="world<-vehicle", name=sequence.name)
    return MethodResult(est, "complete", "", n, n, {})


@dataclass(frozen=True)
class ConstantVelocityConfig:
    """Constant velocity has no parameters (its velocity comes from the ground truth)."""


def run_constant_velocity(sequence, config: ConstantVelocityConfig, camera: str | None = None) -> MethodResult:
    """Poses moving at the ground truth's mean body twist, at every frame time of ``camera``."""
    stream = sequence.camera(camera)
    gt = stream.ego_poses
    if gt is None or len(gt) < 2:
        return MethodResult(None, "NR", "constant velocity needs a ground truth of at least 2 frames",
                            len(stream.timestamps), 0)
    dt = np.diff(gt.timestamps)
    twist = np.mean(geometry.se3_log(gt.relative_poses()) / dt[:, None], axis=0)
    est = Trajectory.from_relative(geometry.se3_exp(dt[:, None] * twist), gt.timestamps,
                                   frame="world<-vehicle", name=sequence.name)
    return MethodResult(est, "complete", "", len(gt), len(gt), {"mean_twist": twist.tolist()})
