"""Training windows over camera streams, and the image normalisation every learned method uses.

A *window* is ``L`` frames of one camera of one sequence, with the ``L - 1`` relative-pose labels
between them (:mod:`vobench.learning.labels`, from that camera's own ego poses). By default the
frames are consecutive; two training augmentations (:func:`window_index`) reuse the same images
with other motions, so that a network cannot memorise "this scene moves at this speed" and has to
read the motion from the images: *frame skips* (every ``s``-th frame: the same views, ``s`` times
the motion) and *time reversal* (the frames backwards: the inverse motions). Labels are always
computed from the ego poses of the frames actually served, by full SE(3) composition. :class:`WindowDataset` serves them to a ``torch.utils.data.DataLoader``;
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

__all__ = ["normalise_images", "image_statistics", "WindowDataset", "SyncWindowDataset", "window_starts", "window_index",
           "window_frames"]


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


def window_index(n_frames: int, window: int, stride: int, skips=(1,), reverse: bool = False) -> np.ndarray:
    """Windows of one stream as rows ``(start, skip, reversed)`` int64 ``(N, 3)``.

    For every frame skip ``s`` in ``skips``: windows of frames ``start + s * (0 .. window - 1)``
    starting every ``stride`` frames (those that fit in ``n_frames``); with ``reverse`` each window
    also appears backwards (``reversed = 1``). ``skips=(1,)``, ``reverse=False``: the consecutive
    windows of :func:`window_starts`.
    """
    rows = []
    for skip in skips:
        span = (window - 1) * int(skip) + 1
        starts = window_starts(n_frames, span, stride)
        for rev in ((0, 1) if reverse else (0,)):
            rows.append(np.stack([starts, np.full(len(starts), skip), np.full(len(starts), rev)], axis=1))
    return np.concatenate(rows).astype(np.int64) if rows else np.zeros((0, 3), dtype=np.int64)


def window_frames(start: int, skip: int, reversed_: int, window: int) -> np.ndarray:
    """Frame indices ``(window,)`` of one :func:`window_index` row, in the order they are served."""
    frames = start + skip * np.arange(window, dtype=np.int64)
    return frames[::-1].copy() if reversed_ else frames


def _check_skips(skips) -> tuple:
    skips = tuple(int(s) for s in skips)
    if not skips or min(skips) < 1 or len(set(skips)) != len(skips):
        raise DataError(f"frame skips must be distinct integers >= 1, got {skips}")
    return skips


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
        skips, reverse: training augmentations (see :func:`window_index`); the defaults serve
            consecutive frames forwards only.

    Items are dicts: ``images`` float32 ``(L, 3, H, W)``, ``labels`` float32 ``(L-1, 6)``
    (translation m, rpy rad; vehicle frame of the earlier served frame), ``stream`` int (index into
    :attr:`streams`), ``start`` int (first frame index of the window in time order).

    Raises:
        DataError: no stream has ``window`` frames (names the longest stream and the window).
    """

    def __init__(self, sequences, window: int, stride: int = 1, size=(64, 192), cameras=None,
                 mean=None, std=None, cache: bool = True, skips=(1,), reverse: bool = False):
        self.window, self.stride, self.size = int(window), int(stride), (int(size[0]), int(size[1]))
        self.mean, self.std, self.cache = mean, std, cache
        self.skips, self.reverse = _check_skips(skips), bool(reverse)
        self.streams = []  # (sequence name, channel, CameraStream, poses float64 (F, 4, 4))
        self.skipped = []  # (sequence name, channel, frames) of streams shorter than the window
        index = []
        for seq in sequences:
            for channel in ([None] if cameras is None else list(cameras)):
                stream = _labelled_stream(seq, channel)
                rows = window_index(len(stream), self.window, self.stride, self.skips, self.reverse)
                if len(rows) == 0:
                    self.skipped.append((seq.name, stream.channel, len(stream)))
                    continue
                sid = len(self.streams)
                self.streams.append((seq.name, stream.channel, stream, stream.ego_poses.poses))
                index.append(np.concatenate([np.full((len(rows), 1), sid), rows], axis=1))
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
        sid, start, skip, rev = (int(v) for v in self.index[i])
        _, _, stream, poses = self.streams[sid]
        ks = window_frames(start, skip, rev, self.window)
        frames = np.stack([stream.image(int(k), size=self.size, cache=self.cache) for k in ks])
        return {
            "images": normalise_images(frames, self.mean, self.std),
            "labels": torch.from_numpy(relative_pose_labels(poses[ks]).astype(np.float32)),
            "stream": sid,
            "start": start,
        }


class SyncWindowDataset(Dataset):
    """Windows of several cameras synchronised on a reference camera (multi-camera methods).

    Frames are matched to the reference camera's frames by nearest timestamp
    (:func:`vobench.data.synchronise`, ``max_diff`` s); a camera frame missing within a window is
    zero-filled and flagged in ``present``. Labels are the vehicle motion between the reference
    camera's frames (its ego poses). ``skips`` and ``reverse`` are the augmentations of
    :func:`window_index`, applied to the reference camera's frames.

    Items: ``images`` float32 ``(C, L, 3, H, W)``, ``present`` bool ``(C, L)``, ``labels`` float32
    ``(L-1, 6)``, ``stream`` int (sequence index), ``start`` int (reference frame index).
    """

    def __init__(self, sequences, cameras, window: int, stride: int = 1, size=(64, 192), reference=None,
                 mean=None, std=None, max_diff: float = 0.05, cache: bool = True, skips=(1,), reverse: bool = False):
        self.cameras = tuple(cameras)
        self.window, self.stride, self.size = int(window), int(stride), (int(size[0]), int(size[1]))
        self.mean, self.std, self.cache = mean, std, cache
        self.skips, self.reverse = _check_skips(skips), bool(reverse)
        self.streams, self.skipped, index = [], [], []
        for seq in sequences:
            ref = _labelled_stream(seq, reference)
            rows = window_index(len(ref), self.window, self.stride, self.skips, self.reverse)
            if len(rows) == 0:
                self.skipped.append((seq.name, ref.channel, len(ref)))
                continue
            _, idx = synchronise(seq, ref.channel, max_diff=max_diff)
            missing = [c for c in self.cameras if c not in seq.cameras]
            if missing:
                raise DataError(f"sequence {seq.name}: no camera(s) {', '.join(missing)}; has {', '.join(seq.cameras)}")
            sid = len(self.streams)
            self.streams.append((seq, np.stack([idx[c] for c in self.cameras]), ref.ego_poses.poses))
            index.append(np.concatenate([np.full((len(rows), 1), sid), rows], axis=1))
        if not index:
            longest = max(self.skipped, key=lambda s: s[2], default=("-", "-", 0))
            raise DataError(f"no training window: every reference stream is shorter than the window of "
                            f"{self.window} frames (longest: {longest[0]} with {longest[2]} frames)")
        self.index = np.concatenate(index)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        sid, start, skip, rev = (int(v) for v in self.index[i])
        seq, frame_idx, poses = self.streams[sid]
        h, w = self.size
        ks = window_frames(start, skip, rev, self.window)
        picks = frame_idx[:, ks]  # (C, L)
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
                "labels": torch.from_numpy(relative_pose_labels(poses[ks]).astype(np.float32)),
                "stream": sid, "start": start}
