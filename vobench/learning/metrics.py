"""Validation metric of the trainer: RPE between consecutive frames, as evo computes it.

The quantity of evo's ``RPE(delta=1, delta_unit=frames, all_pairs=False)``, by direct SE(3)
composition (kept here so the trainer depends on nothing but geometry): ``E_i = inv(inv(Q_i) Q_(i+1)) inv(P_i) P_(i+1)``
(Q reference, P estimate, both world <- vehicle at the same timestamps), translation part
``|t(E_i)|`` (m) and rotation angle of ``R(E_i)`` (deg), RMSE over i.
"""

from __future__ import annotations

import numpy as np

from vobench import geometry

__all__ = ["consecutive_rpe"]


def consecutive_rpe(reference, estimate) -> dict:
    """RPE (delta 1 frame, no alignment) of two trajectories with the same number of poses.

    Returns ``{"rpe_trans_rmse": m, "rpe_rot_rmse": deg, "pairs": n}``.
    """
    ref = np.asarray(reference.poses)
    est = np.asarray(estimate.poses)
    if ref.shape != est.shape:
        raise ValueError(f"reference {ref.shape} and estimate {est.shape} differ in shape")
    err = geometry.compose(geometry.inverse(geometry.consecutive_relative_poses(ref)),
                           geometry.consecutive_relative_poses(est))
    trans = np.linalg.norm(err[:, :3, 3], axis=1)
    rot = np.degrees(geometry.rotation_angle(err[:, :3, :3]))
    return {"rpe_trans_rmse": float(np.sqrt(np.mean(trans ** 2))),
            "rpe_rot_rmse": float(np.sqrt(np.mean(rot ** 2))), "pairs": int(len(trans))}
