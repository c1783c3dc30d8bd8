"""Camera clocks of a multi-camera rig: each camera's own frame pairs, and the re-expression of
one camera's per-pair motion over another camera's (the reference's) frame intervals.

Every nuScenes camera fires at its own time (a fixed delay after the lidar tick, plus jitter,
with an occasional dropped sweep), so the cameras' frames never coincide. MC-Fusion therefore
works on two kinds of clock:

* **Own clock** (the arms): camera ``c``'s pair ``k`` is its own consecutive frames ``(k, k+1)``,
  labelled with the vehicle motion between *its own* frame timestamps (its own ego poses). A
  pair exists when both frames exist and are at most ``max_pair_dt`` seconds apart
  (:func:`own_pairs`); training windows and inference use this one rule, so a network is never
  shown two copies of one image, nor a label over another interval than its images.
* **Reference clock** (the fusion module, the fused pose): the frame intervals
  ``[tau_j, tau_(j+1)]`` of the reference camera. Each camera's predictions are re-expressed over
  every reference interval (:func:`reference_alignment`, :func:`align_mixture`):

  - the motion over the reference interval is taken as the part of each overlapping own
    interval's motion that falls inside it, under a constant twist within each own interval:
    with ``f_i = overlap_i / dt_own_i`` and ``xi_i = se3_log(T_i)``, ``T_ref = se3_exp(sum_i
    f_i xi_i)``. This is exact for a constant twist, and equals the SE(3) interpolation of the
    camera's chained motion at the reference times up to the commutator of consecutive twists (a
    second-order term: below 1 mm per step when the twist changes by 0.2 m/s and 0.05 rad/s from
    one frame to the next, against per-pair errors of ~0.1 m of the learned estimates);
  - each mixture component is mapped the same way (``mu`` through the twist sum, ``sigma ->
    sum_i f_i sigma_i``); weights ``alpha -> sum_i w_i alpha_i`` with ``w_i = overlap_i /
    dt_ref`` (the share of the reference interval each own interval covers). Summing sigmas
    treats consecutive own pairs' errors as fully correlated, because their BiLSTM windows share
    all but one pair; for a single own interval it is the exact scaling ``f sigma``;
  - a camera whose available own pairs do not cover the whole reference interval (it has no
    frame before ``tau_j`` or after ``tau_(j+1)``, or a pair inside is missing) is *missing* at
    that step, exactly like a camera the sequence lacks;
  - the fusion module also gets, per camera, the largest ``w_i`` (:attr:`ReferenceAlignment.share`,
    1 when one own interval spans the whole reference interval, ~0.5 when two share it), the
    only timing feature it needs: how much of the step was interpolated.

All times are seconds (float64), relative to any common origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vobench import geometry
from vobench.errors import DataError

__all__ = ["DEFAULT_MAX_PAIR_DT", "own_pairs", "CameraClocks", "camera_clocks", "clip_frames",
           "interval_overlaps", "ReferenceAlignment", "reference_alignment", "labels_to_twists",
           "twists_to_labels", "align_mixture"]

#: Longest own-clock pair (s): nuScenes' 50-100 ms frame gaps with up to two dropped sweeps.
DEFAULT_MAX_PAIR_DT = 0.3


def own_pairs(times, max_pair_dt: float = DEFAULT_MAX_PAIR_DT) -> np.ndarray:
    """``(F - 1,)`` bool: which consecutive frames of one camera form a pair (both exist, finite,
    ``0 < t_(k+1) - t_k <= max_pair_dt``). The one rule for training and inference."""
    t = np.asarray(times, dtype=np.float64)
    if t.shape[-1] < 2:
        return np.zeros(t.shape[:-1] + (0,), dtype=bool)
    dt = np.diff(t, axis=-1)
    with np.errstate(invalid="ignore"):
        return np.isfinite(dt) & (dt > 0) & (dt <= max_pair_dt)


@dataclass(frozen=True, eq=False)
class CameraClocks:
    """The cameras' own clocks over one stretch of a sequence.

    Attributes:
        cameras: ``C`` channel names.
        times: ``(C, P + 1)`` float64 own frame times (s), NaN after a camera's last frame.
        frames: ``(C, P + 1)`` int64 own frame indices into each camera's stream, -1 as padding.
        available: ``(C, P)`` bool own pairs (:func:`own_pairs`).
    """

    cameras: tuple
    times: np.ndarray
    frames: np.ndarray
    available: np.ndarray

    @property
    def n_pairs(self) -> int:
        return int(self.available.shape[1])


def clip_frames(times, start: float, end: float) -> tuple[int, int]:
    """Own frame index range ``[first, last]`` (inclusive) that covers ``[start, end]``: from the
    last frame at or before ``start`` to the first at or after ``end`` (clamped to the stream)."""
    t = np.asarray(times, dtype=np.float64)
    first = max(int(np.searchsorted(t, start, side="right")) - 1, 0)
    last = min(int(np.searchsorted(t, end, side="left")), len(t) - 1)
    return first, max(last, first)


def camera_clocks(sequence, cameras, max_pair_dt: float = DEFAULT_MAX_PAIR_DT, span=None, origin: float = 0.0,
                  pad: int | None = None) -> CameraClocks:
    """Own clocks of ``cameras`` of ``sequence`` (a camera it lacks has no frame).

    Args:
        span: ``(start, end)`` seconds: only each camera's frames covering it (:func:`clip_frames`);
            None: every frame.
        origin: subtracted from every time (keeps float64 resolution on Unix times).
        pad: frames per camera in the output (``P + 1``); None: the longest camera's. A camera
            with more frames than ``pad`` in the span is an error (its clock is faster than the
            window allows).
    """
    per_cam = []
    for channel in cameras:
        stream = sequence.cameras.get(channel)
        if stream is None or len(stream) == 0:
            per_cam.append(np.zeros(0, dtype=np.int64))
            continue
        t = stream.timestamps
        first, last = (0, len(t) - 1) if span is None else clip_frames(t, *span)
        per_cam.append(np.arange(first, last + 1, dtype=np.int64))
    width = max((len(f) for f in per_cam), default=0) if pad is None else int(pad)
    times = np.full((len(per_cam), max(width, 1)), np.nan)
    frames = np.full((len(per_cam), max(width, 1)), -1, dtype=np.int64)
    for c, (channel, idx) in enumerate(zip(cameras, per_cam)):
        if len(idx) > width:
            raise DataError(f"sequence {sequence.name} camera {channel}: {len(idx)} frames in a window that holds "
                            f"{width}; its clock is faster than the reference camera's")
        if len(idx):
            times[c, :len(idx)] = sequence.cameras[channel].timestamps[idx] - origin
            frames[c, :len(idx)] = idx
    return CameraClocks(tuple(cameras), times, frames, own_pairs(times, max_pair_dt) & (frames[:, 1:] >= 0))


def interval_overlaps(reference_times, own_times) -> np.ndarray:
    """Seconds each reference interval shares with each own interval.

    ``reference_times`` ``(..., T + 1)``, ``own_times`` ``(..., P + 1)`` (NaN padding allowed),
    broadcast over the leading dimensions. Returns ``(..., T, P)`` >= 0 (0 where NaN).
    """
    ref = np.asarray(reference_times, dtype=np.float64)
    own = np.asarray(own_times, dtype=np.float64)
    lo = np.maximum(ref[..., :-1, None], own[..., None, :-1])
    hi = np.minimum(ref[..., 1:, None], own[..., None, 1:])
    out = hi - lo
    return np.where(np.isfinite(out) & (out > 0), out, 0.0)


@dataclass(frozen=True, eq=False)
class ReferenceAlignment:
    """How a camera's own intervals map onto the reference intervals (see the module doc).

    Attributes:
        fraction: ``(..., T, P)`` ``overlap / dt_own``: the part of own pair ``i``'s motion inside
            reference step ``j`` (0 where the step is not covered).
        weight: ``(..., T, P)`` ``overlap / dt_ref``: the share of step ``j`` own pair ``i`` covers.
        covered: ``(..., T)`` bool: available own pairs cover the whole reference interval.
        share: ``(..., T)`` the largest ``weight`` of each step (0 where not covered).
    """

    fraction: np.ndarray
    weight: np.ndarray
    covered: np.ndarray
    share: np.ndarray


def reference_alignment(reference_times, own_times, own_available, tolerance: float = 1e-6) -> ReferenceAlignment:
    """Alignment of own pairs ``(..., P)`` (``own_times`` ``(..., P + 1)``) onto reference steps
    ``(..., T)`` (``reference_times`` ``(..., T + 1)``); ``tolerance`` in seconds."""
    own = np.asarray(own_times, dtype=np.float64)
    avail = np.asarray(own_available, dtype=bool)
    ref = np.asarray(reference_times, dtype=np.float64)
    overlap = interval_overlaps(ref, own) * avail[..., None, :]
    dt_ref = np.diff(ref, axis=-1)
    dt_own = np.diff(own, axis=-1)
    covered = np.abs(overlap.sum(-1) - dt_ref) <= tolerance
    overlap = np.where(covered[..., None], overlap, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(overlap > 0, overlap / dt_own[..., None, :], 0.0)
        weight = np.where(overlap > 0, overlap / dt_ref[..., None], 0.0)
    return ReferenceAlignment(fraction, weight, covered, weight.max(axis=-1, initial=0.0))


def labels_to_twists(labels) -> np.ndarray:
    """se(3) twists ``(..., 6)`` ``(rho, phi)`` of relative-pose labels ``(..., 6)`` (m, rad)."""
    from vobench.learning.labels import labels_to_relative_poses

    labels = np.asarray(labels, dtype=np.float64)
    flat = labels.reshape(-1, 6)
    return geometry.se3_log(labels_to_relative_poses(flat)).reshape(labels.shape)


def twists_to_labels(twists) -> np.ndarray:
    """Relative-pose labels ``(..., 6)`` (translation m, roll pitch yaw rad) of twists ``(..., 6)``."""
    twists = np.asarray(twists, dtype=np.float64)
    translation, rpy = geometry.poses_to_translation_euler_rpy(geometry.se3_exp(twists.reshape(-1, 6)))
    return np.concatenate([translation, rpy], axis=-1).reshape(twists.shape)


def align_mixture(log_alpha, mu, sigma, alignment: ReferenceAlignment):
    """One camera's mixtures over its own pairs, re-expressed over the reference steps.

    Args:
        log_alpha: ``(..., P, M)``; mu, sigma: ``(..., P, M, 6)``: physical units (m, rad), any
            value where the own pair is missing (it gets weight 0).
        alignment: from :func:`reference_alignment` with leading dimensions ``...``.

    Returns:
        ``(log_alpha (..., T, M), mu (..., T, M, 6), sigma (..., T, M, 6))``, NaN where the
        reference step is not covered.
    """
    frac, weight = alignment.fraction, alignment.weight
    used = (frac > 0).any(axis=-2)                                        # (..., P) pairs that count
    mu = np.where(used[..., None, None], np.asarray(mu, dtype=np.float64), 0.0)
    sigma = np.where(used[..., None, None], np.asarray(sigma, dtype=np.float64), 0.0)
    alpha = np.where(used[..., None], np.exp(np.asarray(log_alpha, dtype=np.float64)), 0.0)
    xi = labels_to_twists(mu)
    xi_ref = np.einsum("...tp,...pmk->...tmk", frac, xi)
    mu_ref = twists_to_labels(xi_ref)
    sigma_ref = np.einsum("...tp,...pmk->...tmk", frac, sigma)
    with np.errstate(divide="ignore"):
        log_alpha_ref = np.log(np.einsum("...tp,...pm->...tm", weight, alpha))
    nan = ~alignment.covered
    return (np.where(nan[..., None], np.nan, log_alpha_ref), np.where(nan[..., None, None], np.nan, mu_ref),
            np.where(nan[..., None, None], np.nan, sigma_ref))
