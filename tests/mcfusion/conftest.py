"""Shared fixtures of the MC-Fusion tests: a tiny stand-in for the 9-layer encoder.

The stand-in lets the arm / fusion / masking logic be tested in milliseconds, independently of the
real encoder (which has its own tests under tests/learning/).
"""

from pathlib import Path

import numpy as np
import pytest
from torch import nn


class TinyEncoder(nn.Module):
    """(N, 6, H, W) -> (N, feature_dim): two strided convs, BatchNorm, global pooling."""

    def __init__(self, feature_dim: int = 16):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(6, 8, 3, stride=2, padding=1), nn.BatchNorm2d(8), nn.ReLU(),
            nn.Conv2d(8, feature_dim, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.feature_dim = feature_dim

    def forward(self, x):
        return self.net(x)


def tiny_factory(config):
    enc = TinyEncoder(16)
    return enc, enc.feature_dim


@pytest.fixture
def tiny_encoder_factory():
    return tiny_factory


# ----------------------------------------------------------------------------- tiny multi-camera sequences
def _smooth_poses(t):
    """world <- vehicle poses of a smooth drive (~6 m/s, gentle turns, small roll/pitch)."""
    from vobench import geometry

    x = 6.0 * t + 2.0 * np.sin(0.9 * t)
    y = 3.0 * np.sin(0.35 * t)
    yaw = np.arctan2(3.0 * 0.35 * np.cos(0.35 * t), 6.0 + 1.8 * np.cos(0.9 * t))
    rpy = np.stack([0.02 * np.sin(2.0 * t), 0.015 * np.cos(1.3 * t), yaw], axis=1)
    return geometry.poses_from_translation_euler_rpy(np.stack([x, y, 0.05 * np.sin(t)], axis=1), rpy)


def make_multicam_sequence(root, name, frames=16, size=(32, 96), cameras=("CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT"),
                           drop=None, seed=0, t0=0.0, nuscenes_timing=False):
    """A nuScenes-like :class:`Sequence`: each camera a crop of one random ground texture at the
    vehicle's pose (so frames encode the motion), its own clock offset, and ``drop`` =
    {channel: frame indices removed} for unequal frame counts.

    ``nuscenes_timing``: frames on nuScenes' 50 ms lidar grid with gaps 100/100/50 ms and each
    camera firing its real delay after the grid time (3-46 ms, :data:`FIRE_OFFSETS_US`); else a
    uniform 12 Hz clock offset by 11 ms per camera."""
    import cv2

    from vobench import geometry
    from vobench.data.base import CameraStream, Sequence
    from vobench.trajectory import Trajectory

    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (500, 1200, 3), dtype=np.uint8), (0, 0), 2.0)
    h, w = size
    streams = {}
    for c, channel in enumerate(cameras):
        keep = np.setdiff1d(np.arange(frames), np.asarray((drop or {}).get(channel, []), dtype=int))
        if nuscenes_timing:
            from vobench.synth.render import FIRE_OFFSETS_US
            from vobench.synth.scene import frame_grid_us

            t = t0 + (frame_grid_us(frames)[keep] + FIRE_OFFSETS_US[channel]) * 1e-6
        else:
            t = t0 + keep / 12.0 + 0.011 * c
        poses = _smooth_poses(t)
        folder = Path(root) / name / channel
        folder.mkdir(parents=True, exist_ok=True)
        paths = []
        for k in range(len(t)):
            px, py = poses[k, 0, 3] * 12 + 100 + 30 * c, poses[k, 1, 3] * 12 + 250
            yaw = np.degrees(geometry.matrix_to_euler_rpy(poses[k, :3, :3])[2]) + 90 * c
            m = cv2.getRotationMatrix2D((px, py), yaw, 1.0)
            m[:, 2] += np.array([w / 2 - px, h / 2 - py])
            path = folder / f"{k:05d}.png"
            cv2.imwrite(str(path), cv2.warpAffine(texture, m, (w, h)))
            paths.append(str(path))
        k_mat = np.array([[80.0, 0, w / 2], [0, 80.0, h / 2], [0, 0, 1]])
        streams[channel] = CameraStream(channel, t, tuple(paths), k_mat, (h, w), np.eye(4),
                                        Trajectory(poses, t, frame="world<-vehicle", name=name))
    return Sequence(name, "nuscenes", streams, cameras[0], condition="day")


@pytest.fixture
def multicam_factory():
    """:func:`make_multicam_sequence` for tests that build their own sequence."""
    return make_multicam_sequence


@pytest.fixture(scope="session")
def multicam_sequences(tmp_path_factory):
    """Three 16-frame, three-camera sequences; CAM_BACK of the last one lacks frames 5-7 and 12."""
    root = tmp_path_factory.mktemp("mcfusion_seqs")
    return [make_multicam_sequence(root, f"seq{i}", seed=i, t0=2.0 * i,
                                   drop={"CAM_BACK": [5, 6, 7, 12]} if i == 2 else None) for i in range(3)]


#: the cameras of the nuScenes-timing fixture: CAM_BACK_LEFT fires 43 ms after CAM_FRONT_LEFT
NUSCENES_TIMING_CAMERAS = ("CAM_FRONT", "CAM_BACK_LEFT", "CAM_FRONT_LEFT", "CAM_BACK")


@pytest.fixture(scope="session")
def nuscenes_timing_sequences(tmp_path_factory):
    """Three 20-frame, four-camera sequences on nuScenes' firing pattern (per-camera delays, 100/100/50 ms
    gaps); the last one's CAM_BACK lacks frame 8 (a dropped sweep) and CAM_BACK_LEFT frames 12-14."""
    root = tmp_path_factory.mktemp("mcfusion_nuscenes_timing")
    return [make_multicam_sequence(root, f"ns{i}", frames=20, seed=10 + i, t0=3.0 * i, cameras=NUSCENES_TIMING_CAMERAS,
                                   nuscenes_timing=True,
                                   drop={"CAM_BACK": [8], "CAM_BACK_LEFT": [12, 13, 14]} if i == 2 else None)
            for i in range(3)]
