"""Training windows over camera streams, and the image normalisation every learned method uses.

A *window* is ``L`` frames of one camera of one sequence, with the ``L - 1`` relative-pose labels
between them (:mod:`vobench.learning.labels`, from that camera's own ego poses). By default the
frames are consecutive; two training augmentations (:func:`window_index`) reuse the same images
with other motions, so that a network cannot memorise "this scene moves at this speed" and has to
read the motion from the images: *frame skips* (every ``s``-th frame: the same views, ``s`` times
the motion) and *time reversal* (the frames backwards: the inverse motions). Labels are always
computed from the ego poses of the frames actually served, by full SE(3) composition.
:class:`WindowDataset` serves them to a ``torch.utils.data.DataLoader``;
:class:`MultiCameraWindowDataset` serves windows of several cameras, each on its own clock, spanning
a reference camera's window (MC-Fusion's input).

Images: decoded RGB uint8, resized with ``cv2.INTER_AREA`` to the network size ``(H, W)``,
scaled to ``rgb / 255 - 0.5`` and normalised per channel with ``(x - mean) / std``
(DeepVO-pytorch's preprocessing). Decoded frames are cached (:data:`vobench.data.base.IMAGE_CACHE`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from vobench.errors import DataError
from vobench.learning.labels import relative_pose_labels

__all__ = ["normalise_images", "image_statistics", "WindowDataset", "MultiCameraWindowDataset", "window_starts",
           "window_index", "window_frames"]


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


class MultiCameraWindowDataset(Dataset):
    """Windows of several cameras, each on its own clock, spanning one reference camera's window
    (MC-Fusion's training input; :mod:`vobench.clocks`).

    Each item is the reference camera's ``window`` consecutive frames ``tau_0..tau_(L-1)`` and,
    for every camera, *its own* frames covering ``[tau_0, tau_(L-1)]`` (from its last frame at or
    before ``tau_0`` to its first at or after ``tau_(L-1)``, :func:`vobench.clocks.clip_frames`):
    ``L + 1`` frames for a camera as fast as the reference, more where the reference dropped a
    sweep inside the window; items are padded to the most any window of the dataset needs
    (:attr:`frames_per_camera`). Its own pairs are decided by :func:`vobench.clocks.own_pairs` (the
    rule inference uses) and labelled with the vehicle motion between *its own* frame times (its
    own ego poses). A camera the sequence lacks has no frame. Frame skips and time reversal are not
    offered here: the reference alignment needs forward time on every clock.

    Items (``P = frames_per_camera - 1`` own pairs at most per camera, padded):

    * ``images`` float32 ``(C, P + 1, 3, H, W)`` (zeros as padding), ``present`` bool ``(C, P + 1)``;
    * ``pair_available`` bool ``(C, P)``, ``camera_labels`` float32 ``(C, P, 6)`` (own motion; 0 pad);
    * ``camera_times`` float64 ``(C, P + 1)`` s from ``tau_0`` (NaN pad), ``reference_times``
      float64 ``(L,)`` s from ``tau_0``;
    * ``labels`` float32 ``(L - 1, 6)``: the vehicle motion between the reference frames (the fused
      pose's target), ``stream`` int (sequence index), ``start`` int (reference frame index).
    """

    def __init__(self, sequences, cameras, window: int, stride: int = 1, size=(64, 192), reference=None,
                 mean=None, std=None, max_pair_dt: float | None = None, cache: bool = True):
        from vobench.clocks import DEFAULT_MAX_PAIR_DT

        self.cameras = tuple(cameras)
        self.window, self.stride, self.size = int(window), int(stride), (int(size[0]), int(size[1]))
        self.mean, self.std, self.cache = mean, std, cache
        self.max_pair_dt = DEFAULT_MAX_PAIR_DT if max_pair_dt is None else float(max_pair_dt)
        self.streams, self.skipped, index = [], [], []
        most = 2
        for seq in sequences:
            ref = _labelled_stream(seq, reference)
            starts = window_starts(len(ref), self.window, self.stride)
            if len(starts) == 0:
                self.skipped.append((seq.name, ref.channel, len(ref)))
                continue
            missing = [c for c in self.cameras if c not in seq.cameras]
            if missing:
                raise DataError(f"sequence {seq.name}: no camera(s) {', '.join(missing)}; has {', '.join(seq.cameras)}")
            for channel in self.cameras:
                t = _labelled_stream(seq, channel).timestamps
                # own frames covering each window (clip_frames, vectorised over the window starts)
                first = np.maximum(np.searchsorted(t, ref.timestamps[starts], side="right") - 1, 0)
                last = np.minimum(np.searchsorted(t, ref.timestamps[starts + self.window - 1], side="left"), len(t) - 1)
                most = max(most, int((np.maximum(last, first) - first).max()) + 1)
            sid = len(self.streams)
            self.streams.append((seq, ref))
            index.append(np.stack([np.full(len(starts), sid), starts], axis=1))
        if not index:
            longest = max(self.skipped, key=lambda s: s[2], default=("-", "-", 0))
            raise DataError(f"no training window: every reference stream is shorter than the window of "
                            f"{self.window} frames (longest: {longest[0]} with {longest[2]} frames)")
        self.index = np.concatenate(index).astype(np.int64)
        #: frames per camera in every item: the most any window's own frames need
        self.frames_per_camera = most

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        from vobench.clocks import camera_clocks

        sid, start = (int(v) for v in self.index[i])
        seq, ref = self.streams[sid]
        ks = np.arange(start, start + self.window)
        ref_t = ref.timestamps[ks]
        origin = float(ref_t[0])
        clocks = camera_clocks(seq, self.cameras, self.max_pair_dt, span=(ref_t[0], ref_t[-1]), origin=origin,
                               pad=self.frames_per_camera)
        h, w = self.size
        n = self.frames_per_camera
        frames = np.zeros((len(self.cameras), n, h, w, 3), dtype=np.uint8)
        labels = np.zeros((len(self.cameras), n - 1, 6))
        for c, channel in enumerate(self.cameras):
            stream = seq.cameras[channel]
            idx = clocks.frames[c][clocks.frames[c] >= 0]
            for j, k in enumerate(idx):
                frames[c, j] = stream.image(int(k), size=self.size, cache=self.cache)
            if len(idx) >= 2:
                labels[c, :len(idx) - 1] = relative_pose_labels(stream.ego_poses.poses[idx])
        present = torch.from_numpy(clocks.frames >= 0)
        images = normalise_images(frames, self.mean, self.std) * present[..., None, None, None]
        available = clocks.available
        labels = np.where(available[..., None], labels, 0.0)
        return {"images": images, "present": present,
                "pair_available": torch.from_numpy(available),
                "camera_labels": torch.from_numpy(labels.astype(np.float32)),
                "camera_times": torch.from_numpy(clocks.times),
                "reference_times": torch.from_numpy(ref_t - origin),
                "labels": torch.from_numpy(relative_pose_labels(ref.ego_poses.poses[ks]).astype(np.float32)),
                "stream": sid, "start": start}
