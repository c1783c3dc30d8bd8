"""Fixture builder for learning tests: tiny :class:`vobench.data.Sequence` objects on disk.

Images are crops of one large random texture ("the ground seen from above") taken at the
vehicle's planar position and heading, so consecutive frames really encode the motion and a
network can learn it; poses follow a known smooth 6-DoF trajectory (roll, pitch and height
oscillate too). Each camera gets its own timestamps (a fixed offset) and the ego poses at them,
as nuScenes cameras do.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from vobench import geometry
from vobench.data.base import CameraStream, Sequence
from vobench.trajectory import Trajectory

RATE_HZ = 12.0
PX_PER_M = 12.0


def smooth_poses(t: np.ndarray) -> np.ndarray:
    """world <- vehicle poses ``(N, 4, 4)`` at times ``t`` (s) of a smooth drive (~6 m/s)."""
    x = 6.0 * t + 2.0 * np.sin(0.9 * t)  # speed varies between 4.2 and 7.8 m/s
    y = 3.0 * np.sin(0.35 * t)
    yaw = np.arctan2(3.0 * 0.35 * np.cos(0.35 * t), 6.0 + 1.8 * np.cos(0.9 * t))
    rpy = np.stack([0.02 * np.sin(2.0 * t), 0.015 * np.cos(1.3 * t), yaw], axis=1)
    xyz = np.stack([x, y, 0.05 * np.sin(t)], axis=1)
    return geometry.poses_from_translation_euler_rpy(xyz, rpy)


def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (600, 1400, 3), dtype=np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 2.0)


def make_sequence(root, name: str, frames: int = 24, size=(48, 144), cameras=("CAM_FRONT",), seed: int = 0,
                  t0: float = 0.0) -> Sequence:
    """A :class:`Sequence` with ``frames`` PNG frames per camera under ``root/name``."""
    root = Path(root) / name
    texture = _texture(seed)
    h, w = size
    streams = {}
    for c, channel in enumerate(cameras):
        t = t0 + np.arange(frames) / RATE_HZ + 0.013 * c  # each camera its own clock
        poses = smooth_poses(t)
        folder = root / channel
        folder.mkdir(parents=True, exist_ok=True)
        paths = []
        for k in range(frames):
            px, py = poses[k, 0, 3] * PX_PER_M + 100 + 40 * c, poses[k, 1, 3] * PX_PER_M + 300
            yaw = np.degrees(geometry.matrix_to_euler_rpy(poses[k, :3, :3])[2])
            m = cv2.getRotationMatrix2D((px, py), yaw, 1.0)
            m[:, 2] += np.array([w / 2 - px, h / 2 - py])
            img = cv2.warpAffine(texture, m, (w, h), flags=cv2.INTER_LINEAR)
            path = folder / f"{k:05d}.png"
            cv2.imwrite(str(path), img)
            paths.append(str(path))
        k_mat = np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]])
        streams[channel] = CameraStream(channel, t, tuple(paths), k_mat, (h, w), np.eye(4),
                                        Trajectory(poses, t, frame="world<-vehicle", name=name))
    return Sequence(name, "nuscenes", streams, cameras[0], condition="day", split=None)


@pytest.fixture(scope="session")
def tiny_sequences(tmp_path_factory):
    """Three sequences (two for training, one for validation) of 20 frames, one camera."""
    root = tmp_path_factory.mktemp("tiny_seqs")
    return [make_sequence(root, f"seq{i}", frames=20, seed=i, t0=3.0 * i) for i in range(3)]


@pytest.fixture
def sequence_factory(tmp_path):
    def factory(name="seq", **kw):
        return make_sequence(tmp_path, name, **kw)
    return factory


@pytest.fixture(scope="session")
def tiny_config():
    """A tiny DeepVO config factory (32x96 input, encoder width 1/8, LSTM 1x32)."""
    from baselines.deepvo import DeepVOConfig

    base = DeepVOConfig(name="tiny", image_size=(32, 96), encoder_width=0.125, lstm_hidden=32, lstm_layers=1,
                        window=4, stride=2, batch_size=4, epochs=2, lr=1e-3, seed=0)

    def factory(**kw):
        return replace(base, **kw)
    return factory
