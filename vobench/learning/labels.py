"""Relative-pose labels for learned odometry, and trajectories rebuilt from them.

A label is the motion of the vehicle between two consecutive frames of one camera,
``T_(t-1)<-t = inv(T_world_vehicle(t-1)) @ T_world_vehicle(t)`` (full SE(3) composition, expressed
in the vehicle frame at ``t-1``), written as 6 numbers::

    (tx, ty, tz, roll, pitch, yaw)      translation in m, Euler angles in rad, R = Rz(yaw) Ry(pitch) Rx(roll)

(the convention of :func:`vobench.geometry.poses_to_translation_euler_rpy`). Translation comes
first (:data:`TRANSLATION`), rotation second (:data:`ROTATION`). Labels are *not* differences of
absolute Euler angles and trajectories are rebuilt by composing the full SE(3) increments (not
yaw only): the two defects users report in DeepVO-pytorch.

nuScenes cameras each have their own timestamps and ego poses, so the labels of a camera stream
come from *that stream's* ``ego_poses`` (:func:`stream_labels`).
"""

from __future__ import annotations

import numpy as np

from vobench import geometry
from vobench.errors import DataError
from vobench.trajectory import Trajectory

__all__ = [
    "TRANSLATION",
    "ROTATION",
    "LABEL_NAMES",
    "relative_pose_labels",
    "labels_to_relative_poses",
    "trajectory_from_labels",
    "stream_labels",
]

#: Label columns holding the translation (m) and the Euler angles (rad).
TRANSLATION = slice(0, 3)
ROTATION = slice(3, 6)
LABEL_NAMES = ("tx", "ty", "tz", "roll", "pitch", "yaw")


def relative_pose_labels(poses) -> np.ndarray:
    """Labels ``(N-1, 6)`` float64 of consecutive motions of world <- vehicle poses ``(N, 4, 4)``.

    ``labels[k]`` describes ``inv(T_k) @ T_(k+1)`` (vehicle frame of ``k``): translation (m) then
    (roll, pitch, yaw) (rad).
    """
    poses = geometry.as_poses(poses)
    translation, rpy = geometry.poses_to_translation_euler_rpy(geometry.consecutive_relative_poses(poses))
    return np.concatenate([translation, rpy], axis=-1)


def labels_to_relative_poses(labels) -> np.ndarray:
    """Relative poses ``(..., 4, 4)`` float64 from labels ``(..., 6)`` (translation m, rpy rad)."""
    labels = np.asarray(labels, dtype=np.float64)
    if labels.shape[-1] != 6:
        raise DataError(f"pose labels must have 6 columns (tx, ty, tz, roll, pitch, yaw), got shape {labels.shape}")
    return geometry.poses_from_translation_euler_rpy(labels[..., TRANSLATION], labels[..., ROTATION])


def trajectory_from_labels(labels, timestamps=None, start=None, name: str = "",
                           frame: str = "world<-vehicle") -> Trajectory:
    """Chain ``K`` labels ``(K, 6)`` into a ``K + 1``-pose trajectory (full SE(3) composition).

    Args:
        labels: ``(K, 6)`` consecutive motions.
        timestamps: ``(K + 1,)`` seconds, or None.
        start: ``(4, 4)`` first pose; identity when None.
    """
    labels = np.asarray(labels, dtype=np.float64).reshape(-1, 6)
    return Trajectory(geometry.chain_relative_poses(labels_to_relative_poses(labels), start),
                      timestamps, frame=frame, name=name)


def stream_labels(stream) -> np.ndarray:
    """Labels ``(F-1, 6)`` of a :class:`vobench.data.CameraStream` from its own ego poses."""
    return relative_pose_labels(stream.ego_poses.poses)
