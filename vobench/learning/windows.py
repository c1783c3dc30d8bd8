"""Training windows over camera streams, and the image normalisation every learned method uses.

A *window* is ``L`` consecutive frames of one camera of one sequence, with the ``L - 1``
relative-pose labels between them (:mod:`vobench.learning.labels`, from that camera's own ego
poses). :class:`WindowDataset` serves them to a ``torch.utils.data.DataLoader``;
:class:`SyncWindowDataset` serves windows of several cameras synchronised on a reference camera
(MC-Fusion's input).

Images: decoded RGB uint8, resized with ``cv2.INTER_AREA`` to the network size ``(H, W)``,
scaled to ``rgb / 255 - 0.5`` and normalised per channel with ``(x - mean) / std``
(DeepVO-pytorch's preprocessing). Decoded frames are cached (:data:`vobench.data.base.IMAGE_CACHE`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from vobench.data.base import synchronise
from vobench.errors import DataError
from vobench.learning.labels import relative_pose_labels

__all__ = ["normalise_images", "image_statistics", "WindowDataset", "SyncWindowDataset", "window_starts"]


def normalise_images(images, mean=None, std=None) -> torch.Tensor:
    """float32 tensor ``(..., 3, H, W)`` from uint8 RGB images ``(..., H, W, 3)``.

    ``x = rgb / 255 - 0.5``, then ``(x - mean) / std`` per channel when given (3 values each).
    """
    x = torch.from_numpy(np.ascontiguousarray(images)).to(torch.float32).movedim(-1, -3)
    x = x / 255.0 - 0.5
    if mean is not None:
        x = x - torch.tensor(mean, dtype=torch.float32).view(3, 1, 1)
    if std is not None:
        x = x / torch.tensor(std, dtype=torch.float32).view(3, 1, 1)
    return x


def image_statistics(sequences, size, camera=None, max_frames: int = 256) -> tuple[tuple, tuple]:
    """Per-channel mean and std of ``rgb / 255 - 0.5`` over up to ``max_frames`` frames, spread
    evenly over all the given sequences' ``camera`` streams (deterministic)."""
    paths = [(seq, k) for seq in sequences for k in range(len(seq.camera(camera)))]
    if not paths:
        raise DataError("no frames to measure image statistics on")
    pick = np.unique(np.linspace(0, len(paths) - 1, min(max_frames, len(paths))).round().astype(int))
    imgs = np.stack([paths[i][0].camera(camera).image(paths[i][1], size=size, cache=True) for i in pick])
    x = imgs.reshape(-1, 3).astype(np.float64) / 255.0 - 0.5
    std = np.maximum(x.std(axis=0), 1e-3)
    return tuple(float(v) for v in x.mean(axis=0)), tuple(float(v) for v in std)


def _labelled_stream(seq, channel):
    """``seq.camera(channel)``, which must have ground-truth poses to make training labels from."""
    stream = seq.camera(channel)
    if stream.ego_poses is None:
        raise DataError(f"sequence {seq.name} camera {stream.channel}: no ground-truth poses, "
                        f"cannot make training labels")
    return stream


def window_starts(n_frames: int, window: int, stride: int) -> np.ndarray:
    """First-frame indices of the windows of ``window`` frames every ``stride`` frames."""
    if n_frames < window:
        return np.zeros(0, dtype=np.int64)
    return np.arange(0, n_frames - window + 1, stride, dtype=np.int64)


class WindowDataset(Dataset):
    """Windows of ``window`` consecutive frames of single camera streams.

    Args:
        sequences: :class:`vobench.data.Sequence` objects.
        window: frames per window ``L`` (>= 2).
        stride: frames between window starts.
        size: network input ``(H, W)``.
        cameras: channels to draw windows from; None: each sequence's default camera. Every listed
            camera of every sequence is a separate stream of windows (labels from its own ego poses).
        mean, std: normalisation (see :func:`normalise_images`).
        cache: keep decoded frames in the process-wide LRU cache.

    Items are dicts: ``images`` float32 ``(L, 3, H, W)``, ``labels`` float32 ``(L-1, 6)``
    (translation m, rpy rad; vehicle frame of the earlier frame), ``stream`` int (index into
    :attr:`streams`), ``start`` int (first frame index).

    Raises:
        DataError: no stream has ``window`` frames (names the longest stream and the window).
    """

    def __init__(self, sequences, window: int, stride: int = 1, size=(64, 192), cameras=None,
                 mean=None, std=None, cache: bool = True):
        self.window, self.stride, self.size = int(window), int(stride), (int(size[0]), int(size[1]))
        self.mean, self.std, self.cache = mean, std, cache
        self.streams = []  # (sequence name, channel, CameraStream, labels float64 (F-1, 6))
        self.skipped = []  # (sequence name, channel, frames) of streams shorter than the window
        index = []
        for seq in sequences:
            for channel in ([None] if cameras is None else list(cameras)):
                stream = _labelled_stream(seq, channel)
                starts = window_starts(len(stream), self.window, self.stride)
                if len(starts) == 0:
                    self.skipped.append((seq.name, stream.channel, len(stream)))
                    continue
                sid = len(self.streams)
                self.streams.append((seq.name, stream.channel, stream, relative_pose_labels(stream.ego_poses.poses)))
                index.append(np.stack([np.full(len(starts), sid), starts], axis=1))
        if not index:
            longest = max(self.skipped, key=lambda s: s[2], default=("-", "-", 0))
            raise DataError(
                f"no training window: every camera stream is shorter than the window of {self.window} frames "
                f"(longest: {longest[0]} {longest[1]} with {longest[2]} frames; {len(self.skipped)} stream(s))")
        self.index = np.concatenate(index)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def pairs_per_item(self) -> int:
        return self.window - 1

    def __getitem__(self, i: int) -> dict:
        sid, start = (int(v) for v in self.index[i])
        _, _, stream, labels = self.streams[sid]
        frames = np.stack([stream.image(k, size=self.size, cache=self.cache) for k in range(start, start + self.window)])
        return {
            "images": normalise_images(frames, self.mean, self.std),
            "labels": torch.from_numpy(labels[start:start + self.window - 1].astype(np.float32)),
            "stream": sid,
            "start": start,
        }


class SyncWindowDataset(Dataset):
    """Windows of several cameras synchronised on a reference camera (multi-camera methods).

    Frames are matched to the reference camera's frames by nearest timestamp
    (:func:`vobench.data.synchronise`, ``max_diff`` s); a camera frame missing within a window is
    zero-filled and flagged in ``present``. Labels are the vehicle motion between the reference
    camera's frames (its ego poses).

    Items: ``images`` float32 ``(C, L, 3, H, W)``, ``present`` bool ``(C, L)``, ``labels`` float32
    ``(L-1, 6)``, ``stream`` int (sequence index), ``start`` int (reference frame index).
    """

    def __init__(self, sequences, cameras, window: int, stride: int = 1, size=(64, 192), reference=None,
                 mean=None, std=None, max_diff: float = 0.05, cache: bool = True):
        self.cameras = tuple(cameras)
        self.window, self.stride, self.size = int(window), int(stride), (int(size[0]), int(size[1]))
        self.mean, self.std, self.cache = mean, std, cache
        self.streams, self.skipped, index = [], [], []
        for seq in sequences:
            ref = _labelled_stream(seq, reference)
            starts = window_starts(len(ref), self.window, self.stride)
            if len(starts) == 0:
                self.skipped.append((seq.name, ref.channel, len(ref)))
                continue
            _, idx = synchronise(seq, ref.channel, max_diff=max_diff)
            missing = [c for c in self.cameras if c not in seq.cameras]
            if missing:
                raise DataError(f"sequence {seq.name}: no camera(s) {', '.join(missing)}; has {', '.join(seq.cameras)}")
            sid = len(self.streams)
            self.streams.append((seq, np.stack([idx[c] for c in self.cameras]),
                                 relative_pose_labels(ref.ego_poses.poses)))
            index.append(np.stack([np.full(len(starts), sid), starts], axis=1))
        if not index:
            longest = max(self.skipped, key=lambda s: s[2], default=("-", "-", 0))
            raise DataError(f"no training window: every reference stream is shorter than the window of "
                            f"{self.window} frames (longest: {longest[0]} with {longest[2]} frames)")
        self.index = np.concatenate(index)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        sid, start = (int(v) for v in self.index[i])
        seq, frame_idx, labels = self.streams[sid]
        h, w = self.size
        picks = frame_idx[:, start:start + self.window]  # (C, L)
        frames = np.zeros((len(self.cameras), self.window, h, w, 3), dtype=np.uint8)
        for c, channel in enumerate(self.cameras):
            stream = seq.cameras[channel]
            for j, k in enumerate(picks[c]):
                if k >= 0:
                    frames[c, j] = stream.image(int(k), size=self.size, cache=self.cache)
        images = normalise_images(frames, self.mean, self.std)
        present = torch.from_numpy(picks >= 0)
        images = images * present[..., None, None, None]
        return {"images": images, "present": present,
                "labels": torch.from_numpy(labels[start:start + self.window - 1].astype(np.float32)),
                "stream": sid, "start": start}
