"""Reference estimators that every method must beat: zero motion.

``zero-motion`` predicts that the vehicle never moves (identity pose at every frame). Its
translation RPE at delta 1 frame equals the ground truth's per-frame travel, so a method's
RPE ratio against it says how much of the motion it explains. It uses no ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

from vobench import geometry
from vobench.methods import MethodResult
from vobench.trajectory import Trajectory

__all__ = ["ZeroMotionConfig", "run_sequence"]


@dataclass(frozen=True)
class ZeroMotionConfig:
    """Zero motion has no parameters."""


def run_sequence(sequence, config: ZeroMotionConfig, camera: str | None = None) -> MethodResult:
    """Identity poses (world <- vehicle) at every frame time of ``camera`` (default camera)."""
    stream = sequence.camera(camera)
    n = len(stream.timestamps)
    est = Trajectory(geometry.identity(n), stream.timestamps, frame="world<-vehicle", name=sequence.name)
    return MethodResult(est, "complete", "", n, n, {})
