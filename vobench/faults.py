"""Camera faults injected into a sequence's input: what every method sees when a camera breaks.

A fault set (``vobench run --fault SPEC``, repeatable) turns a clean :class:`~vobench.data.Sequence`
into a faulted view of it (:func:`apply_faults`). The hook is the stream itself: a faulted
:class:`FaultedStream` decodes its frames through :meth:`CameraStream.image` with the pixel faults
applied, and carries the faulted frame list, timestamps and extrinsic. Every method reads images,
timestamps and calibration only through the stream (ORB, DeepVO, MC-Fusion, the EKF through
MC-Fusion's arms, the reference baselines), so every method sees exactly the same corrupted input.
The ground truth is never changed: the runner validates and scores against the clean sequence
(:func:`vobench.runner.process_sequence`).

Grammar (one fault; several join with ``+`` or repeat ``--fault``; applied in the order given)::

    KIND[:cams=CAMERAS][:t=WINDOW][:PARAM=VALUE]...

    CAMERAS  all (default) | random:K (K cameras drawn per sequence from the seed) | CAM_A,CAM_B,...
    WINDOW   A-B  fractions of the sequence, 0 <= A < B <= 1 (t=0.5-1: the second half)
             As-Bs seconds since the sequence's first frame (t=2s-5s)
             default: the whole sequence. The sequence's time axis is its default camera's (first
             frame = 0, last = 1); a frame of any camera is in the window when its (clean)
             timestamp is, bounds included.

    kind        params (default)                  what the method sees in the window
    blackout    -                                 every pixel 0
    frozen      -                                 the last frame before the window, repeated
                                                  (the window's first frame when none is before it;
                                                  the timestamps keep advancing)
    noise       sigma=25                          + Gaussian noise, std in 8-bit levels, rounded, clipped
    saltpepper  p=0.05                            a fraction p of pixels 0 or 255 (half each)
    occluder    r=0.2 x=? y=? value=0             a disc of radius r * H at (x W, y H) set to value;
                                                  x, y in [0, 1], default drawn per sequence and camera
                                                  in [0.25, 0.75] (the blob does not move)
    flare       gain=2 glow=0.6 size=0.35 x=? y=? I * gain + 255 glow exp(-d^2 / (2 (size H)^2)),
                                                  rounded, clipped (overexposure + a glare spot)
    drop        rate=0.2                          round(rate * n) of the window's n frames removed
    jitter      sigma=0.01                        timestamps + N(0, sigma) s, clipped to +-0.45 of the
                                                  smallest frame gap (order is kept)
    missing     - (no window)                     the camera is absent for the whole sequence
    extrinsic   deg=2 axis=random (no window)     T_vehicle_camera rotated by deg about a camera axis
                                                  (x, y, z, or a random unit axis per sequence/camera)

Pixel positions: pixel (u, v) has its centre at (u + 0.5, v + 0.5); a disc covers the pixels whose
centre lies within the radius. Pixel faults act on the decoded native RGB image; the method's own
resize and grey conversion come after (a faulted frame is converted with ``cv2.cvtColor``).

Randomness: every draw comes from ``numpy.random.default_rng(SeedSequence([seed, fault index,
crc32(sequence), crc32(camera), frame]))`` with the fault set's ``seed`` (``--fault-seed``,
default 0), so the same spec and seed give byte-identical input in any process, and composing a
fault never changes another's draws.

Methods report poses at the (faulted) timestamps they were given; :meth:`FaultedSequence.restamp`
maps them back to the true frame times for scoring (jitter corrupts what the method knows about
time, not when the frames were taken).
"""

from __future__ import annotations

import hashlib
import re
import zlib
from dataclasses import dataclass, field

import numpy as np

from vobench.data.base import CameraStream, Sequence
from vobench.errors import ConfigError, DataError

__all__ = ["KINDS", "Fault", "FaultSet", "PixelOp", "FaultedStream", "FaultedSequence", "CameraMissingError",
           "parse_fault", "parse_faults", "apply_faults", "STANDARD_SUITE", "standard_suite"]

#: kind -> (default parameters, takes a time window)
KINDS = {
    "blackout": ({}, True),
    "frozen": ({}, True),
    "noise": ({"sigma": 25.0}, True),
    "saltpepper": ({"p": 0.05}, True),
    "occluder": ({"r": 0.2, "x": None, "y": None, "value": 0.0}, True),
    "flare": ({"gain": 2.0, "glow": 0.6, "size": 0.35, "x": None, "y": None}, True),
    "drop": ({"rate": 0.2}, True),
    "jitter": ({"sigma": 0.01}, True),
    "missing": ({}, False),
    "extrinsic": ({"deg": 2.0, "axis": "random"}, False),
}
PIXEL_KINDS = ("blackout", "noise", "saltpepper", "occluder", "flare")
#: valid ranges of the numeric parameters (inclusive), for the parser's messages
_RANGES = {"sigma": (0.0, None), "p": (0.0, 1.0), "r": (0.0, None), "x": (0.0, 1.0), "y": (0.0, 1.0),
           "value": (0.0, 255.0), "gain": (0.0, None), "glow": (0.0, None), "size": (1e-9, None),
           "rate": (0.0, 1.0), "deg": (0.0, 180.0)}
_AXES = ("random", "x", "y", "z")
_CAMERA = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_NUMBER = r"(?:\d+(?:\.\d*)?|\.\d+)"
_WINDOW = re.compile(rf"^({_NUMBER})(s?)-({_NUMBER})(s?)$")


class CameraMissingError(DataError):
    """A method asked for a camera that a fault removed (the runner records the sequence as NR)."""


def _num(v: float) -> str:
    return f"{float(v):.12g}"


@dataclass(frozen=True)
class Fault:
    """One parsed fault.

    Attributes:
        kind: one of :data:`KINDS`.
        cameras: ``("all",)``, ``("random", k)`` or a tuple of channel names.
        window: ``(start, end, unit)`` with unit ``"frac"`` or ``"s"``; None: the whole sequence.
        params: the kind's parameters (defaults filled in), name -> float / str / None.
    """

    kind: str
    cameras: tuple = ("all",)
    window: tuple | None = None
    params: dict = field(default_factory=dict)

    @property
    def canonical(self) -> str:
        """The spec in one normal form (defaults written out): equal faults have equal strings."""
        cams = ("random:" + str(self.cameras[1])) if self.cameras[0] == "random" else ",".join(self.cameras)
        parts = [self.kind, f"cams={cams}"]
        if self.window is not None:
            a, b, unit = self.window
            parts.append(f"t={_num(a)}-{_num(b)}" if unit == "frac" else f"t={_num(a)}s-{_num(b)}s")
        for k in sorted(self.params):
            v = self.params[k]
            if v is not None:
                parts.append(f"{k}={v if isinstance(v, str) else _num(v)}")
        return ":".join(parts)


def parse_fault(text: str) -> Fault:
    """One fault from its spec (see the module docstring).

    Raises:
        ConfigError: one line naming the spec and what is wrong (unknown kind / key, bad value,
            window or camera list).
    """
    spec = str(text).strip()

    def bad(why: str):
        return ConfigError(f"fault spec {spec!r}: {why} (grammar: KIND[:cams=all|random:K|CAM,...][:t=A-B|As-Bs]"
                           "[:PARAM=VALUE]..., several joined by +; see the README's 'Camera faults')")

    if not spec:
        raise bad("empty")
    kind, _, rest = spec.partition(":")
    fields = re.split(r":(?=[A-Za-z_]+=)", rest) if rest else []
    if kind not in KINDS:
        raise bad(f"unknown fault kind {kind!r} (kinds: {', '.join(KINDS)})")
    defaults, windowed = KINDS[kind]
    params = dict(defaults)
    cameras, window, seen = ("all",), None, set()
    for item in fields:
        key, eq, value = item.partition("=")
        if not eq:
            raise bad(f"{item!r} is not KEY=VALUE")
        if key in seen:
            raise bad(f"{key} given twice")
        seen.add(key)
        if key == "cams":
            cameras = _parse_cameras(value, bad)
        elif key == "t":
            if not windowed:
                raise bad(f"{kind} takes no time window (it holds for the whole sequence; a camera lost for a "
                          "window is blackout:t=...)")
            window = _parse_window(value, bad)
        elif key in params:
            params[key] = _parse_param(key, value, bad)
        else:
            allowed = ", ".join(["cams", *(["t"] if windowed else []), *params])
            raise bad(f"unknown key {key!r} for {kind} (keys: {allowed})")
    return Fault(kind, cameras, window, params)


def _parse_cameras(value: str, bad) -> tuple:
    if value == "all":
        return ("all",)
    if value.startswith("random"):
        m = re.fullmatch(r"random:(\d+)", value)
        if not m or int(m.group(1)) < 1:
            raise bad(f"cams={value}: random needs a count >= 1, e.g. cams=random:1")
        return ("random", int(m.group(1)))
    names = value.split(",")
    if not value or not all(_CAMERA.match(n) for n in names):
        raise bad(f"cams={value}: expected all, random:K or camera names separated by commas")
    if len(set(names)) != len(names):
        raise bad(f"cams={value}: a camera named twice")
    return tuple(names)


def _parse_window(value: str, bad) -> tuple:
    m = _WINDOW.match(value)
    if not m:
        raise bad(f"t={value}: expected A-B (fractions of the sequence) or As-Bs (seconds), e.g. t=0.5-1 or t=2s-5s")
    a, ua, b, ub = float(m.group(1)), m.group(2), float(m.group(3)), m.group(4)
    if ua != ub:
        raise bad(f"t={value}: both bounds in seconds (As-Bs) or both fractions (A-B)")
    if not a < b:
        raise bad(f"t={value}: the window's start must be before its end")
    if not ua and b > 1.0:
        raise bad(f"t={value}: fractions of the sequence are in [0, 1] (seconds are written As-Bs)")
    return (a, b, "s" if ua else "frac")


def _parse_param(key: str, value: str, bad):
    if key == "axis":
        if value not in _AXES:
            raise bad(f"axis={value}: expected one of {', '.join(_AXES)}")
        return value
    try:
        v = float(value)
    except ValueError:
        raise bad(f"{key}={value}: not a number") from None
    lo, hi = _RANGES[key]
    if not np.isfinite(v) or v < lo or (hi is not None and v > hi):
        raise bad(f"{key}={value}: must be in [{_num(lo)}, {'inf' if hi is None else _num(hi)}]")
    return v


@dataclass(frozen=True)
class FaultSet:
    """The faults of one run, in order, with their seed and the name its results are stored under.

    Attributes:
        faults: the parsed :class:`Fault` objects (applied in this order).
        seed: the seed of every random draw.
        name: the results folder name (``OUT/faults/<name>/<method>/``); default
            ``<kinds>-<sha8>``, the kinds joined by ``+`` and 8 hex of the spec's hash.
    """

    faults: tuple
    seed: int = 0
    name: str = ""

    def __post_init__(self):
        if not self.faults:
            raise ConfigError("a fault set needs at least one fault")
        if not self.name:
            object.__setattr__(self, "name", "+".join(f.kind for f in self.faults) + "-" + self.sha256[:8])
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._+-]*", self.name):
            raise ConfigError(f"fault name {self.name!r}: use letters, digits and . _ + - (it names a folder)")

    @property
    def spec(self) -> str:
        """The canonical spec of the whole set (faults joined by ``+``)."""
        return "+".join(f.canonical for f in self.faults)

    @property
    def key(self) -> str:
        """What results are keyed by: the canonical spec and the seed."""
        return f"{self.spec};seed={self.seed}"

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.key.encode()).hexdigest()

    def record(self) -> dict:
        """The fault part of ``run.json`` / ``status.json``."""
        return {"name": self.name, "spec": self.spec, "seed": self.seed, "key": self.key,
                "faults": [{"kind": f.kind, "cameras": list(f.cameras), "window": None if f.window is None else
                            list(f.window), "params": dict(f.params)} for f in self.faults]}

    def camera_names(self) -> set:
        """Cameras the faults name explicitly (checked against the dataset up front)."""
        return {c for f in self.faults if f.cameras[0] not in ("all", "random") for c in f.cameras}


def parse_faults(specs, seed: int = 0, name: str | None = None) -> FaultSet | None:
    """A :class:`FaultSet` from spec strings (each may join several faults with ``+``); None when
    ``specs`` is empty. Raises ConfigError (one line) on anything malformed."""
    if specs is None or isinstance(specs, FaultSet):
        return specs
    if isinstance(specs, str):
        specs = [specs]
    faults = []
    for text in specs:
        for part in str(text).split("+"):
            faults.append(parse_fault(part))
    if not faults:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"--fault-seed must be a whole number >= 0, got {seed!r}")
    return FaultSet(tuple(faults), int(seed), name or "")


# ------------------------------------------------------------------------------ pixel faults
@dataclass(frozen=True)
class PixelOp:
    """One pixel fault on one frame: ``kind``, its concrete ``params`` (positions resolved) and
    the ``entropy`` of its random draws (noise)."""

    kind: str
    params: tuple = ()
    entropy: tuple = ()

    def apply(self, img: np.ndarray) -> np.ndarray:
        """The faulted copy of ``img`` ``(H, W, 3)`` or ``(H, W)`` uint8."""
        p = dict(self.params)
        h, w = img.shape[:2]
        if self.kind == "blackout":
            return np.zeros_like(img)
        if self.kind == "noise":
            rng = np.random.default_rng(np.random.SeedSequence(list(self.entropy)))
            noisy = img.astype(np.float64) + rng.normal(0.0, p["sigma"], img.shape)
            return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        if self.kind == "saltpepper":
            rng = np.random.default_rng(np.random.SeedSequence(list(self.entropy)))
            u = rng.random((h, w))
            out = img.copy()
            out[u < p["p"] / 2] = 0
            out[(u >= p["p"] / 2) & (u < p["p"])] = 255
            return out
        d2 = _distance2(h, w, p["x"], p["y"])
        if self.kind == "occluder":
            out = img.copy()
            out[d2 <= (p["r"] * h) ** 2] = int(round(p["value"]))
            return out
        if self.kind == "flare":
            glow = 255.0 * p["glow"] * np.exp(-d2 / (2.0 * (p["size"] * h) ** 2))
            if img.ndim == 3:
                glow = glow[..., None]
            return np.clip(np.rint(img.astype(np.float64) * p["gain"] + glow), 0, 255).astype(np.uint8)
        raise ValueError(f"not a pixel fault: {self.kind}")


def _distance2(h: int, w: int, x: float, y: float) -> np.ndarray:
    """``(H, W)`` squared pixel distance of each pixel centre ``(u + 0.5, v + 0.5)`` from ``(x W, y H)``."""
    v, u = np.ogrid[0:h, 0:w]
    return (u + 0.5 - x * w) ** 2 + (v + 0.5 - y * h) ** 2


# ------------------------------------------------------------------------------ faulted views
@dataclass(frozen=True, eq=False)
class FaultedStream(CameraStream):
    """A camera stream as a fault set leaves it (a :class:`CameraStream`: methods cannot tell).

    Extra attributes:
        clean: the stream it was made from (its images are decoded, then faulted).
        sources: ``(F,)`` the clean frame each frame shows (frozen frames repeat one).
        ops: ``F`` tuples of :class:`PixelOp`, applied in order to that frame's decoded image.
        true_timestamps: ``(F,)`` when each frame was really taken (the clean stamps).
    """

    clean: CameraStream | None = None
    sources: np.ndarray | None = None
    ops: tuple = ()
    true_timestamps: np.ndarray | None = None

    def image(self, k: int, size=None, gray: bool = False, cache: bool = False) -> np.ndarray:
        """Frame ``k`` as the faults leave it; an unfaulted frame is the clean decode itself."""
        src, ops = int(self.sources[k]), self.ops[k]
        if not ops:
            return self.clean.image(src, size=size, gray=gray, cache=cache)
        import cv2

        img = np.array(self.clean.image(src))  # native RGB
        for op in ops:
            img = op.apply(img)
        if gray:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        if size is not None and tuple(img.shape[:2]) != (int(size[0]), int(size[1])):
            img = cv2.resize(img, (int(size[1]), int(size[0])), interpolation=cv2.INTER_AREA)
        return img

    def frames_faulted(self) -> int:
        """Frames whose pixels differ from their clean decode."""
        return int(sum(1 for o in self.ops if o))


@dataclass(frozen=True, eq=False)
class FaultedSequence(Sequence):
    """A sequence as a fault set leaves it. ``camera()`` of a camera a fault removed raises
    :class:`CameraMissingError` (the runner records NR with the fault named).

    Extra attributes:
        fault_spec: the fault set's key (spec and seed).
        missing: channels removed by a ``missing`` fault.
    """

    fault_spec: str = ""
    missing: tuple = ()

    def camera(self, channel: str | None = None) -> CameraStream:
        channel = channel or self.default_camera
        if channel in self.missing:
            raise CameraMissingError(f"sequence {self.name}: camera {channel} is missing (fault {self.fault_spec})")
        return super().camera(channel)

    def restamp(self, trajectory, channel: str | None = None):
        """``trajectory`` (at this view's timestamps of ``channel``) at the true frame times.

        A pose whose stamp is not one of the view's frame stamps (within 10 us) keeps its stamp.
        Returns the trajectory itself when nothing changes (no jitter).
        """
        channel = channel or self.default_camera
        stream = self.cameras.get(channel)
        if trajectory is None or trajectory.timestamps is None or not isinstance(stream, FaultedStream) \
                or len(stream) == 0 or np.array_equal(stream.timestamps, stream.true_timestamps):
            return trajectory
        t = trajectory.timestamps
        idx = np.clip(np.searchsorted(stream.timestamps, t), 1, max(len(stream) - 1, 1))
        lower = np.maximum(idx - 1, 0)
        pick = np.where(np.abs(stream.timestamps[idx] - t) < np.abs(t - stream.timestamps[lower]), idx, lower)
        found = np.abs(stream.timestamps[pick] - t) <= 1e-5
        true = np.where(found, stream.true_timestamps[pick], t)
        return trajectory.replace(timestamps=true)

    def effects(self) -> dict:
        """Per camera what the faults did: frames kept / dropped, faulted pixels, missing."""
        out = {c: {"missing": True} for c in self.missing}
        for c, s in self.cameras.items():
            if isinstance(s, FaultedStream):
                out[c] = {"frames": len(s), "frames_dropped": len(s.clean) - len(s),
                          "frames_pixel_faulted": s.frames_faulted(),
                          "frames_frozen": _frozen(s),
                          "max_jitter_s": float(np.max(np.abs(s.timestamps - s.true_timestamps))) if len(s) else 0.0,
                          "extrinsic_changed": not np.array_equal(s.T_vehicle_camera, s.clean.T_vehicle_camera)}
        return out


def _frozen(s: FaultedStream) -> int:
    """Frames that show another frame's image."""
    if len(s) < 2:
        return 0
    return int(np.sum(s.sources[1:] == s.sources[:-1]))


def _crc(text: str) -> int:
    return zlib.crc32(str(text).encode())


def _rng(seed: int, index: int, sequence: str, channel: str = "", frame: int = -1) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, index, _crc(sequence), _crc(channel), frame + 1]))


@dataclass
class _View:
    """One camera's state while the faults are applied in order."""

    frames: np.ndarray           # clean indices of the frames kept
    sources: np.ndarray          # clean index of the image each shows
    ops: list                    # per frame: list of PixelOp
    stamps: np.ndarray           # timestamps the method sees
    T: np.ndarray


def _in_window(fault: Fault, true_t: np.ndarray, t0: float, duration: float) -> np.ndarray:
    if fault.window is None:
        return np.ones(len(true_t), dtype=bool)
    a, b, unit = fault.window
    rel = true_t - t0
    if unit == "frac":
        rel = rel / duration if duration > 0 else np.zeros_like(rel)
    return (rel >= a - 1e-12) & (rel <= b + 1e-12)


def _cameras(fault: Fault, index: int, seed: int, sequence: Sequence, present: list) -> list:
    if fault.cameras[0] == "all":
        return list(present)
    if fault.cameras[0] == "random":
        k = fault.cameras[1]
        if k > len(present):
            raise DataError(f"sequence {sequence.name}: fault {fault.canonical} draws {k} camera(s) of the "
                            f"{len(present)} present ({', '.join(present) or 'none'})")
        pick = _rng(seed, index, sequence.name).choice(len(present), size=k, replace=False)
        return [present[i] for i in sorted(pick)]
    return [c for c in fault.cameras if c in present]


def apply_faults(sequence: Sequence, faults: FaultSet | None) -> Sequence:
    """The view of ``sequence`` a method gets under ``faults`` (``sequence`` itself when None).

    The clean sequence is not modified (its streams, poses and ground truth stay as they are).

    Raises:
        DataError: a ``random:K`` fault asks for more cameras than the sequence has.
    """
    if faults is None:
        return sequence
    ref = sequence.cameras.get(sequence.default_camera)
    base = ref if ref is not None and len(ref) else next(iter(sequence.cameras.values()))
    t0 = float(base.timestamps[0]) if len(base) else 0.0
    duration = float(base.timestamps[-1] - base.timestamps[0]) if len(base) > 1 else 0.0
    views = {c: _View(np.arange(len(s)), np.arange(len(s)), [[] for _ in range(len(s))],
                      np.array(s.timestamps, dtype=np.float64), np.array(s.T_vehicle_camera, dtype=np.float64))
             for c, s in sequence.cameras.items()}
    missing: list = []
    for index, fault in enumerate(faults.faults):
        present = [c for c in sequence.cameras if c not in missing]
        for channel in _cameras(fault, index, faults.seed, sequence, present):
            clean, view = sequence.cameras[channel], views[channel]
            if fault.kind == "missing":
                missing.append(channel)
                continue
            if fault.kind == "extrinsic":
                view.T = view.T @ _rotation(fault, _rng(faults.seed, index, sequence.name, channel))
                continue
            inside = _in_window(fault, clean.timestamps[view.frames], t0, duration)
            _apply_one(fault, index, faults.seed, sequence.name, channel, clean, view, inside)
    streams = {}
    for channel, stream in sequence.cameras.items():
        if channel in missing:
            continue
        v = views[channel]
        poses = stream.ego_poses
        streams[channel] = FaultedStream(
            channel=stream.channel, timestamps=v.stamps, image_paths=tuple(stream.image_paths[i] for i in v.frames),
            intrinsics=stream.intrinsics, image_size=stream.image_size, T_vehicle_camera=v.T,
            ego_poses=None if poses is None else poses.subset(v.frames),
            is_key_frame=None if stream.is_key_frame is None else np.asarray(stream.is_key_frame)[v.frames],
            clean=stream, sources=v.sources, ops=tuple(tuple(o) for o in v.ops),
            true_timestamps=np.array(stream.timestamps, dtype=np.float64)[v.frames])
    return FaultedSequence(name=sequence.name, dataset=sequence.dataset, cameras=streams,
                           default_camera=sequence.default_camera, description=sequence.description,
                           condition=sequence.condition, flags=dict(sequence.flags), split=sequence.split,
                           fault_spec=faults.key, missing=tuple(missing))


def _apply_one(fault: Fault, index: int, seed: int, seq_name: str, channel: str, clean: CameraStream,
               view: _View, inside: np.ndarray) -> None:
    """Apply one windowed fault to one camera's view (in place)."""
    p = fault.params
    where = np.flatnonzero(inside)
    if fault.kind == "drop":
        n = int(round(p["rate"] * len(where)))
        gone = _rng(seed, index, seq_name, channel).choice(where, size=n, replace=False) if n else []
        keep = np.setdiff1d(np.arange(len(view.frames)), gone)
        view.frames, view.sources, view.stamps = view.frames[keep], view.sources[keep], view.stamps[keep]
        view.ops = [view.ops[i] for i in keep]
        return
    if fault.kind == "jitter":
        gaps = np.diff(view.stamps)
        bound = 0.45 * float(gaps.min()) if len(gaps) else 0.0
        noise = _rng(seed, index, seq_name, channel).normal(0.0, p["sigma"], len(where))
        view.stamps = view.stamps.copy()
        view.stamps[where] += np.clip(noise, -bound, bound)
        return
    if fault.kind == "frozen":
        if not len(where):
            return
        k0 = max(int(where[0]) - 1, 0)
        src, ops = int(view.sources[k0]), list(view.ops[k0])
        for k in where:
            view.sources[k] = src
            view.ops[k] = list(ops)
        return
    # pixel faults: positions fixed per sequence and camera, noise drawn per frame
    params = dict(p)
    if fault.kind in ("occluder", "flare"):
        rng = _rng(seed, index, seq_name, channel)
        xy = rng.uniform(0.25, 0.75, 2)
        params["x"] = xy[0] if p["x"] is None else p["x"]
        params["y"] = xy[1] if p["y"] is None else p["y"]
    frozen_params = tuple(sorted((k, float(v)) for k, v in params.items() if v is not None and not isinstance(v, str)))
    for k in where:
        entropy = (seed, index, _crc(seq_name), _crc(channel), int(view.frames[k]) + 1)
        view.ops[k] = [*view.ops[k], PixelOp(fault.kind, frozen_params, entropy)]


def _rotation(fault: Fault, rng: np.random.Generator) -> np.ndarray:
    """``(4, 4)`` rotation about the fault's camera axis (``T_vehicle_camera @ R``: in the camera frame)."""
    from scipy.spatial.transform import Rotation

    axis = fault.params["axis"]
    if axis == "random":
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
    else:
        a = np.eye(3)["xyz".index(axis)]
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(np.deg2rad(fault.params["deg"]) * a).as_matrix()
    return out


#: the documented standard suite (``vobench benchmark --faults``): name -> spec
STANDARD_SUITE = {
    "front-blackout-half": "blackout:cams=CAM_FRONT:t=0.5-1",
    "random-camera-missing": "missing:cams=random:1",
    "noise-all": "noise:cams=all:sigma=25",
    "front-occluder": "occluder:cams=CAM_FRONT:r=0.25",
    "drop-20pct": "drop:cams=all:rate=0.2",
}


def standard_suite(seed: int = 0, suite: dict | None = None) -> list:
    """The standard suite (or ``suite``: name -> spec) as :class:`FaultSet` objects."""
    return [parse_faults(spec, seed=seed, name=name) for name, spec in (suite or STANDARD_SUITE).items()]
