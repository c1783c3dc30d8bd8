"""Per-camera Gaussian relative-pose measurements: MC-Fusion's output and the EKF baseline's input.

A neutral module: :mod:`vobench.mcfusion.inference` produces :class:`CameraMeasurements` and
``baselines.ekf`` consumes them, so neither imports the other for the type.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from vobench.errors import ConfigError, DataError

__all__ = ["CameraMeasurements", "MeasurementStatus"]


class MeasurementStatus(enum.IntEnum):
    """What a fusion did with one measurement slot (stored as ``int8`` in ``status (P, C)`` arrays)."""

    MISSING = 0   # no finite mean/covariance
    ACCEPTED = 1  # fused
    REJECTED = 2  # refused by the gate
    OUTSIDE = 3   # its interval's midpoint lies outside the output span (not used)


@dataclass(frozen=True, eq=False)
class CameraMeasurements:
    """Per-camera Gaussian relative-pose measurements of one sequence (MC-Fusion's MDN output).

    Attributes:
        timestamps: ``(T + 1,)`` output frame times in seconds (the reference camera's), strictly
            increasing; output step ``t`` covers ``timestamps[t] -> timestamps[t + 1]``.
        means: ``(P, C, 6)`` relative pose ``y_(k-1,k)`` of measurement slot ``k`` of camera ``c``
            in the vehicle frame of its start: translation (m), then roll, pitch, yaw (rad),
            ``R = Rz Ry Rx``. NaN/inf row: missing.
        covariances: ``(P, C, 6, 6)`` covariance of ``means`` (same order and units).
        channels: ``C`` camera names.
        name: sequence name (for messages).
        split: the split the sequence belongs to (``train``, ``val``, ``test``...); :func:`tune`
            refuses ``test`` streams.
        camera_timestamps: ``(P + 1, C)`` each camera's own frame times (s, same origin as
            ``timestamps``; NaN padding): slot ``k`` of camera ``c`` spans
            ``camera_timestamps[k, c] -> camera_timestamps[k + 1, c]``. None: every camera's slots
            are the output steps (``P = T``).

    Construction validates shapes, timestamps and that each present covariance is symmetric
    positive semi-definite, naming the frame and the camera of the first bad record.
    """

    timestamps: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    channels: tuple
    name: str = ""
    split: str | None = None
    camera_timestamps: np.ndarray | None = None

    def __post_init__(self):
        who = f"measurements {self.name!r}"
        stamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        means = np.asarray(self.means, dtype=np.float64)
        covs = np.asarray(self.covariances, dtype=np.float64)
        channels = tuple(str(c) for c in self.channels)
        if means.ndim != 3 or means.shape[2] != 6:
            raise DataError(f"{who}: means must have shape (T, C, 6), got {means.shape}")
        n_steps, n_cams = means.shape[:2]
        if covs.shape != (n_steps, n_cams, 6, 6):
            raise DataError(f"{who}: covariances must have shape {(n_steps, n_cams, 6, 6)}, got {covs.shape}")
        if len(channels) != n_cams:
            raise DataError(f"{who}: {len(channels)} channel names for {n_cams} cameras")
        if len(set(channels)) != n_cams:
            raise DataError(f"{who}: duplicate channel names {channels}")
        if self.camera_timestamps is None and stamps.shape[0] != n_steps + 1:
            raise DataError(f"{who}: expected {n_steps + 1} timestamps (T + 1) for {n_steps} steps, "
                            f"got {stamps.shape[0]}")
        if stamps.shape[0] < 1:
            raise DataError(f"{who}: no timestamps")
        if not np.all(np.isfinite(stamps)):
            raise DataError(f"{who}: non-finite timestamp at index {int(np.flatnonzero(~np.isfinite(stamps))[0])}")
        steps = np.diff(stamps)
        if np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0])
            raise DataError(f"{who}: timestamps must be strictly increasing; index {k} ({stamps[k]!r}) "
                            f"-> {k + 1} ({stamps[k + 1]!r})")
        present = np.isfinite(means).all(axis=2) & np.isfinite(covs).all(axis=(2, 3))
        cam_t = None
        if self.camera_timestamps is not None:
            cam_t = np.asarray(self.camera_timestamps, dtype=np.float64)
            if cam_t.shape != (n_steps + 1, n_cams):
                raise DataError(f"{who}: camera_timestamps must have shape {(n_steps + 1, n_cams)} (P + 1, C), "
                                f"got {cam_t.shape}")
            span = cam_t[1:] - cam_t[:-1]
            with np.errstate(invalid="ignore"):
                bad_span = present & ~(np.isfinite(span) & (span > 0))
            if bad_span.any():
                k, c = np.argwhere(bad_span)[0]
                raise DataError(f"{who}: measurement {k} of camera {channels[c]!r} has no increasing finite time span "
                                f"({cam_t[k, c]!r} -> {cam_t[k + 1, c]!r})")
            cam_t = cam_t.copy()
            cam_t.flags.writeable = False
        object.__setattr__(self, "camera_timestamps", cam_t)
        if present.any():
            c_ok = covs[present]
            asym = np.abs(c_ok - np.swapaxes(c_ok, 1, 2)).max(axis=(1, 2))
            scale = np.maximum(np.abs(c_ok).max(axis=(1, 2)), 1e-300)
            min_eig = np.linalg.eigvalsh(0.5 * (c_ok + np.swapaxes(c_ok, 1, 2)))[:, 0]
            bad = (asym > 1e-9 * scale) | (min_eig < -1e-9 * scale)
            if bad.any():
                t, c = np.argwhere(present)[int(np.flatnonzero(bad)[0])]
                what = "not symmetric" if asym[bad][0] > 1e-9 * scale[bad][0] else "not positive semi-definite"
                raise DataError(f"{who}: covariance of frame step {t} camera {channels[c]!r} is {what}")
        for name, value in (("timestamps", stamps), ("means", means), ("covariances", covs)):
            value = value.copy()
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "channels", channels)

    @property
    def n_steps(self) -> int:
        """Output steps ``T`` (the reference camera's frame intervals)."""
        return int(self.timestamps.shape[0]) - 1

    @property
    def n_slots(self) -> int:
        """Measurement slots ``P`` per camera (``T`` on one shared clock)."""
        return int(self.means.shape[0])

    @property
    def n_cameras(self) -> int:
        return int(self.means.shape[1])

    @property
    def dt(self) -> np.ndarray:
        """``(T,)`` output step durations (s)."""
        return np.diff(self.timestamps)

    def spans(self) -> np.ndarray:
        """``(P, C, 2)`` start and end time (s) of every measurement slot."""
        if self.camera_timestamps is None:
            t = np.broadcast_to(self.timestamps[:, None], (self.n_slots + 1, self.n_cameras))
        else:
            t = self.camera_timestamps
        return np.stack([t[:-1], t[1:]], axis=-1)

    @property
    def present(self) -> np.ndarray:
        """``(T, C)`` bool: camera has a finite mean and covariance at that step."""
        return np.isfinite(self.means).all(axis=2) & np.isfinite(self.covariances).all(axis=(2, 3))

    def select(self, channels) -> CameraMeasurements:
        """The measurements of a subset of cameras, in the given order."""
        channels = [channels] if isinstance(channels, str) else list(channels)
        missing = [c for c in channels if c not in self.channels]
        if missing:
            raise ConfigError(f"measurements {self.name!r}: no camera {missing[0]!r}; "
                              f"cameras are {', '.join(self.channels)}")
        idx = [self.channels.index(c) for c in channels]
        cam_t = None if self.camera_timestamps is None else self.camera_timestamps[:, idx]
        return CameraMeasurements(self.timestamps, self.means[:, idx], self.covariances[:, idx],
                                  tuple(channels), self.name, self.split, camera_timestamps=cam_t)
