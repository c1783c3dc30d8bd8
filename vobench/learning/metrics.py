"""Validation metric of the trainer: RPE between consecutive frames, as evo computes it.

The quantity of evo's ``RPE(delta=1, delta_unit=frames, all_pairs=False)``, computed by
:func:`vobench.evaluate.relative_errors` on the pairs ``(i, i + 1)``: ``E_i = inv(inv(Q_i) Q_(i+1)) inv(P_i) P_(i+1)``
(Q reference, P estimate, both world <- vehicle at the same timestamps), translation part
``|t(E_i)|`` (m) and rotation angle of ``R(E_i)`` (deg), RMSE over i.
"""

from __future__ import annotations

import numpy as np

from vobench.errors import MetricError
from vobench.evaluate import relative_errors

__all__ = ["consecutive_rpe"]


def consecutive_rpe(reference, estimate) -> dict:
    """RPE (delta 1 frame, no alignment) of two trajectories with the same number of poses.

    Args:
        reference, estimate: :class:`vobench.trajectory.Trajectory` of ``N >= 2`` poses each,
            matched by index.

    Returns:
        ``{"rpe_trans_rmse": m, "rpe_rot_rmse": deg, "pairs": N - 1}``.

    Raises:
        MetricError: different pose counts, or fewer than 2 poses (no pair).
    """
    n = len(reference)
    if len(estimate) != n:
        raise MetricError(f"reference ({n} poses) and estimate ({len(estimate)} poses) differ in length")
    if n < 2:
        raise MetricError(f"consecutive RPE needs at least 2 poses, got {n}")
    pairs = np.c_[0:n - 1, 1:n]
    try:
        trans, _ = relative_errors(reference, estimate, pairs, "trans_part")
        rot, _ = relative_errors(reference, estimate, pairs, "angle_deg")
    except ValueError as exc:
        raise MetricError(f"consecutive RPE: {exc}") from exc
    return {"rpe_trans_rmse": float(np.sqrt(np.mean(trans ** 2))),
            "rpe_rot_rmse": float(np.sqrt(np.mean(rot ** 2))), "pairs": int(len(trans))}
