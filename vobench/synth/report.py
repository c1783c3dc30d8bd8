"""Realism report: image statistics of a synthetic dataset side by side with real frames.

Every metric is measured on 8-bit grey images at the synthetic dataset's size (``H x W``), on
frames sampled from each (scene, camera) stream of the synthetic dataset and on the real
references in the shared data folder (:func:`vobench.paths.shared_data_dir`):

- ``nuscenes``: one synchronised nuScenes sample (scene-0061, Singapore, daylight; six cameras,
  1600x900): the absolute daylight reference for single-frame metrics;
- ``acdc``: single GoPro frames at night, in rain, fog and snow and a Cityscapes daylight frame
  (1024x512, squashed from 1920x1080): compared as ratios to their own daylight frame;
- ``kitti``: KITTI odometry 06, 51 consecutive greyscale frames at 10 Hz (1226x370): the only real
  sequence, so the real reference for the tracking metrics.

Real frames are brought to the synthetic camera's view: ACDC is first un-squashed to 16:9, then
every real frame is centre-cropped to the synthetic camera's field-of-view aspect
``(W / fx) / (H / fy)`` (16:9 for the nuScenes-like rigs, whose pixels need not be square) and
resized to ``H x W`` with ``cv2.INTER_AREA``. Missing real references are skipped with a note.

Per-image metrics (:func:`frame_metrics`; DN = 8-bit grey level):

``mean``, ``top``, ``middle``, ``bottom``
    mean grey of the whole image and of its top / middle / bottom third of rows (DN);
``dark``, ``clipped``
    fraction of pixels ``< 20`` DN and ``>= 250`` DN;
``contrast``
    RMS contrast, the standard deviation of the grey levels (DN);
``noise``
    standard deviation of the image minus its 3x3 median (DN);
``grad2``, ``grad8``, ``grad32``
    fraction of interior pixels whose 3x3 Sobel gradient magnitude, divided by 8 so that it is in
    DN per pixel, is at least 2, 8 and 32 DN/px (a cumulative gradient histogram);
``hf``
    high-frequency energy ratio: sum of the squared 4-neighbour Laplacian over the sum of the
    squared gradient magnitude (DN/px), interior pixels (0 for a linear ramp, 53.3 for white
    noise; blur lowers it);
``fast``, ``fast_cells``
    FAST-9 corners at the fixed threshold 20 DN with non-maximum suppression, and the fraction of
    the cells of a 4 x 8 grid (rows x columns) holding at least one of them;
``orb``
    ORB keypoints, uncapped (``cv2.ORB_create(nfeatures=100000)``; its 31-px border leaves none in
    images under 63 px high).

Per consecutive-frame pair (:func:`pair_tracking`, :func:`pair_inliers`):

``klt``
    survival of Shi-Tomasi corners (``goodFeaturesToTrack``, up to 500, quality 0.01, 5 px apart)
    tracked by pyramidal Lucas-Kanade forward then backward: the fraction with both tracks found,
    inside the image, and a forward-backward error below 1 px;
``fb_err``
    median forward-backward error (px) of the corners tracked both ways;
``inliers``
    ORB matches (Hamming, cross-check) that are essential-matrix RANSAC inliers (1 px); a pair
    whose essential matrix is degenerate (no parallax: the vehicle stands still) is left out.

Per window of consecutive frames (:func:`track_lengths`): ``track_len``, the median number of
frames a Shi-Tomasi corner of the window's first frame is tracked (forward-backward checked at each
step, capped at the window's length). Synthetic cameras run at 12 Hz, KITTI at 10 Hz.

Aggregates over a row's frames: the mean of each per-image and per-pair metric, the pooled median
track length, and the spread of the corner counts over frames, ``fast_cv`` and ``orb_cv``
(std / mean, ``None`` for a single frame). ``ratios`` divide rows by their daylight row: synthetic
conditions by the synthetic day of the same camera, ACDC conditions by the ACDC daylight frame, and
the synthetic day by the real daylight references (nuScenes for single frames, KITTI for tracking).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vobench.errors import DataError

__all__ = [
    "METRICS",
    "ReportRow",
    "RatioRow",
    "RealismReport",
    "frame_metrics",
    "pair_tracking",
    "track_lengths",
    "pair_inliers",
    "fit_to_view",
    "realism_report",
    "format_report",
    "print_report",
    "default_real_dir",
    "contact_sheet",
]

_ORB_FEATURES = 100_000
DARK_DN = 20  # "dark": below 20 DN (issue 16's audit: 37 % of a real ACDC night frame)
CLIP_DN = 250  # "clipped": at or above 250 DN
GRAD_BINS = (2.0, 8.0, 32.0)  # DN per pixel
FAST_THRESHOLD = 20  # DN; ORB's own FAST threshold, fixed so counts compare across images
GRID = (4, 8)  # rows x columns of the corner-spread grid
FB_MAX_PX = 1.0
_GFTT = dict(maxCorners=500, qualityLevel=0.01, minDistance=5, blockSize=3)
_LK = dict(winSize=(15, 15), maxLevel=3, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01))
ACDC_FILES = {  # file -> condition (shared/data/README.md)
    "zurich_000087_000019_leftImg8bit.png": "day",
    "GP010376_frame_000129_rgb_anon.png": "night",
    "GP010400_frame_000032_rgb_anon.png": "rain",
    "GOPR0475_frame_000049_rgb_anon.png": "fog",
    "GOPR0122_frame_000234_rgb_anon.png": "snow",
}
ACDC_NATIVE_ASPECT = 16 / 9  # the frames were squashed from 1920x1080 to 1024x512

#: (key, column header, description) of every aggregated metric, in table order.
METRICS = (
    ("mean", "grey", "mean grey (DN)"),
    ("top", "top", "mean grey of the top third (DN)"),
    ("middle", "mid", "mean grey of the middle third (DN)"),
    ("bottom", "bot", "mean grey of the bottom third (DN)"),
    ("dark", "dark", f"fraction of pixels < {DARK_DN} DN"),
    ("clipped", "clip", f"fraction of pixels >= {CLIP_DN} DN"),
    ("contrast", "RMS", "RMS contrast: std of grey (DN)"),
    ("noise", "noise", "std of image minus its 3x3 median (DN)"),
    ("grad2", "g>=2", "fraction of pixels with |Sobel gradient| >= 2 DN/px"),
    ("grad8", "g>=8", "fraction with |gradient| >= 8 DN/px"),
    ("grad32", "g>=32", "fraction with |gradient| >= 32 DN/px"),
    ("hf", "HF", "Laplacian energy / gradient energy"),
    ("fast", "FAST", f"FAST corners at threshold {FAST_THRESHOLD} DN"),
    ("fast_cv", "FAST cv", "std/mean of the FAST count over frames"),
    ("fast_cells", "cells", f"fraction of {GRID[0]}x{GRID[1]} grid cells with a FAST corner"),
    ("orb", "ORB", "ORB keypoints, uncapped"),
    ("orb_cv", "ORB cv", "std/mean of the ORB count over frames"),
    ("klt", "KLT", f"KLT corner survival to the next frame (forward-backward error < {FB_MAX_PX:g} px)"),
    ("fb_err", "FB px", "median forward-backward error of tracked corners (px)"),
    ("track_len", "track", "median track length (frames) within a window"),
    ("inliers", "inl", "ORB essential-matrix RANSAC inliers between consecutive frames"),
)
_FRAME_KEYS = ("mean", "top", "middle", "bottom", "dark", "clipped", "contrast", "noise",
               "grad2", "grad8", "grad32", "hf", "fast", "fast_cells", "orb")
_PHOTOMETRIC = ("mean", "top", "middle", "bottom", "dark", "clipped", "contrast", "noise",
                "grad2", "grad8", "grad32", "hf")


def default_real_dir() -> Path:
    """The shared real data folder (``VOBENCH_SHARED_DATA`` or ``<repo>/../shared/data``)."""
    from vobench.paths import shared_data_dir

    return shared_data_dir()


# ---------------------------------------------------------------- metrics of one image / pair


def _check_gray(gray) -> np.ndarray:
    gray = np.asarray(gray)
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"expected an (H, W) uint8 grey image, got shape {gray.shape} dtype {gray.dtype}")
    return gray


def frame_metrics(gray: np.ndarray) -> dict:
    """Per-image metrics (the keys ``mean`` .. ``orb`` of :data:`METRICS`) of one (H, W) uint8 grey image."""
    gray = _check_gray(gray)
    g = gray.astype(np.float64)
    thirds = np.array_split(g, 3, axis=0)
    out = {"mean": float(g.mean()), "top": float(thirds[0].mean()), "middle": float(thirds[1].mean()),
           "bottom": float(thirds[2].mean()), "dark": float(np.mean(gray < DARK_DN)),
           "clipped": float(np.mean(gray >= CLIP_DN)), "contrast": float(g.std()),
           "noise": float(np.std(g - cv2.medianBlur(gray, 3).astype(np.float64)))}
    # Sobel's 3x3 kernel weighs a 2-px central difference by 1+2+1: / 8 gives DN per pixel
    gx = cv2.Sobel(g, cv2.CV_64F, 1, 0, ksize=3)[1:-1, 1:-1] / 8.0
    gy = cv2.Sobel(g, cv2.CV_64F, 0, 1, ksize=3)[1:-1, 1:-1] / 8.0
    lap = cv2.Laplacian(g, cv2.CV_64F, ksize=1)[1:-1, 1:-1]  # 4-neighbour kernel
    mag2 = gx * gx + gy * gy
    for edge in GRAD_BINS:
        out[f"grad{edge:g}"] = float(np.mean(mag2 >= edge * edge))
    energy = float(mag2.sum())
    out["hf"] = float((lap * lap).sum() / energy) if energy > 0 else 0.0
    fast = cv2.FastFeatureDetector_create(threshold=FAST_THRESHOLD, nonmaxSuppression=True).detect(gray, None)
    out["fast"] = len(fast)
    out["fast_cells"] = _cell_fraction(np.float64([k.pt for k in fast]).reshape(-1, 2), gray.shape)
    out["orb"] = len(cv2.ORB_create(nfeatures=_ORB_FEATURES).detect(gray, None))
    return out


def _cell_fraction(pts: np.ndarray, shape) -> float:
    """Fraction of the :data:`GRID` cells of an image of ``shape`` (H, W) holding a point of ``pts`` (N, 2) x, y."""
    if len(pts) == 0:
        return 0.0
    h, w = shape
    rows = np.clip((pts[:, 1] * GRID[0] / h).astype(int), 0, GRID[0] - 1)
    cols = np.clip((pts[:, 0] * GRID[1] / w).astype(int), 0, GRID[1] - 1)
    return len(set(zip(rows.tolist(), cols.tolist()))) / (GRID[0] * GRID[1])


def _corners(gray: np.ndarray) -> np.ndarray:
    pts = cv2.goodFeaturesToTrack(gray, **_GFTT)
    return np.zeros((0, 1, 2), np.float32) if pts is None else pts


def _fb_track(g0: np.ndarray, g1: np.ndarray, p0: np.ndarray):
    """Track ``p0`` (N, 1, 2) float32 from g0 to g1 and back: (p1 (N, 1, 2), ok (N,), fb error (N,) px)."""
    if len(p0) == 0:
        return p0, np.zeros(0, bool), np.zeros(0)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0, None, **_LK)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, None, **_LK)
    err = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
    h, w = g0.shape
    xy = p1.reshape(-1, 2)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] <= w - 1) & (xy[:, 1] >= 0) & (xy[:, 1] <= h - 1)
    tracked = (st1.ravel() == 1) & (st2.ravel() == 1) & inside
    return p1, tracked, err


def pair_tracking(g0: np.ndarray, g1: np.ndarray) -> dict:
    """``{"klt", "fb_err", "corners"}`` of Shi-Tomasi corners of ``g0`` tracked into ``g1`` and back.

    ``klt``: fraction of the corners tracked both ways, inside the image, with forward-backward
    error < :data:`FB_MAX_PX` (None without corners); ``fb_err``: median error (px) of the corners
    tracked both ways (None if none); ``corners``: how many corners ``g0`` gave.
    """
    g0, g1 = _check_gray(g0), _check_gray(g1)
    p0 = _corners(g0)
    _, tracked, err = _fb_track(g0, g1, p0)
    if len(p0) == 0:
        return {"klt": None, "fb_err": None, "corners": 0}
    ok = tracked & (err < FB_MAX_PX)
    return {"klt": float(ok.mean()), "fb_err": float(np.median(err[tracked])) if tracked.any() else None,
            "corners": len(p0)}


def track_lengths(frames) -> np.ndarray:
    """(N,) int: for each Shi-Tomasi corner of ``frames[0]``, how many consecutive frames it is
    tracked (each step forward-backward checked as in :func:`pair_tracking`); at most ``len(frames) - 1``."""
    frames = [_check_gray(f) for f in frames]
    pts = _corners(frames[0])
    length = np.zeros(len(pts), int)
    alive = np.arange(len(pts))
    for g0, g1 in zip(frames[:-1], frames[1:]):
        if len(alive) == 0:
            break
        p1, tracked, err = _fb_track(g0, g1, pts)
        ok = tracked & (err < FB_MAX_PX)
        alive, pts = alive[ok], p1[ok]
        length[alive] += 1
    return length


def pair_inliers(g0: np.ndarray, g1: np.ndarray, K: np.ndarray):
    """ORB matches between two grey frames that are essential-matrix RANSAC inliers (int), or
    None when the essential matrix is degenerate (no parallax at all). ``K``: (3, 3) intrinsics."""
    orb = cv2.ORB_create(nfeatures=_ORB_FEATURES)
    k0, d0 = orb.detectAndCompute(g0, None)
    k1, d1 = orb.detectAndCompute(g1, None)
    if d0 is None or d1 is None or len(k0) < 5 or len(k1) < 5:
        return 0
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d0, d1)
    if len(matches) < 5:
        return 0
    p0 = np.float64([k0[m.queryIdx].pt for m in matches])
    p1 = np.float64([k1[m.trainIdx].pt for m in matches])
    cv2.setRNGSeed(0)
    try:
        _, mask = cv2.findEssentialMat(p0, p1, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
    except cv2.error:
        return None  # degenerate (e.g. the vehicle stands still and every match has zero parallax)
    return 0 if mask is None or mask.shape[0] != len(p0) else int(mask.sum())


# ---------------------------------------------------------------- real frames to the synthetic view


def fit_to_view(img: np.ndarray, size, view_aspect: float, native_aspect: float | None = None, K=None):
    """Bring a real grey frame to the synthetic camera's view.

    ``img`` (h, w) uint8; ``size`` (H, W) target; ``view_aspect``: the synthetic field of view's
    width / height in square-pixel units, ``(W / fx) / (H / fy)``; ``native_aspect``: the real
    frame's true width / height when it was stored squashed (ACDC), restored first. The frame is
    centre-cropped to ``view_aspect`` and resized to ``size`` (``INTER_AREA``). Returns
    ``(image (H, W) uint8, K' (3, 3) or None)``: ``K`` (3, 3) moved by the same crop and scaling.
    """
    h, w = img.shape
    if native_aspect is not None and abs(w / h - native_aspect) > 1e-3:
        h = int(round(w / native_aspect))
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if h < img.shape[0] else cv2.INTER_LINEAR)
    if w / h > view_aspect:
        cw, ch = int(round(h * view_aspect)), h
    else:
        cw, ch = w, int(round(w / view_aspect))
    x0, y0 = (w - cw) // 2, (h - ch) // 2
    H, W = size
    out = cv2.resize(img[y0:y0 + ch, x0:x0 + cw], (W, H), interpolation=cv2.INTER_AREA)
    if K is None:
        return out, None
    sx, sy = W / cw, H / ch
    K = np.asarray(K, np.float64)
    # pixel centres: x' = (x - x0 + 0.5) * sx - 0.5
    K2 = np.array([[K[0, 0] * sx, 0.0, (K[0, 2] - x0 + 0.5) * sx - 0.5],
                   [0.0, K[1, 1] * sy, (K[1, 2] - y0 + 0.5) * sy - 0.5], [0.0, 0.0, 1.0]])
    return out, K2


# ---------------------------------------------------------------- the report


@dataclass
class ReportRow:
    """One row: a source (``synthetic``, ``nuscenes``, ``acdc``, ``kitti``), a condition, a camera
    (a channel, ``all`` = pooled over the cameras, ``front`` for ACDC, ``cam0`` for KITTI).

    ``values``: metric key (:data:`METRICS`) -> float, or None where it does not apply (single
    frames have no tracking, one frame has no spread). ``n_images`` frames and ``n_pairs``
    consecutive pairs were measured.
    """

    source: str
    condition: str
    camera: str
    n_images: int
    n_pairs: int
    values: dict


@dataclass
class RatioRow:
    """``values[k] = numerator[k] / denominator[k]`` (None where either is missing or the
    denominator is 0). ``numerator`` and ``denominator`` are ``(source, condition, camera)``."""

    label: str
    camera: str
    numerator: tuple
    denominator: tuple
    values: dict


@dataclass
class RealismReport:
    """The result of :func:`realism_report`; :meth:`to_dict` is its JSON form (same fields)."""

    dataset: str
    size: tuple  # (H, W) of every measured image
    view_aspect: float  # the synthetic field of view's width / height (square pixels)
    window: int  # consecutive frames sampled per synthetic stream (and per KITTI window)
    seed: int
    real_sizes: dict  # source -> "native size -> cropped/resized" description
    rows: list = field(default_factory=list)  # ReportRow
    ratios: list = field(default_factory=list)  # RatioRow
    notes: list = field(default_factory=list)  # skipped references and other remarks
    seconds: float = 0.0

    def row(self, source: str, condition: str, camera: str) -> ReportRow | None:
        for r in self.rows:
            if (r.source, r.condition, r.camera) == (source, condition, camera):
                return r
        return None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> RealismReport:
        """The inverse of :meth:`to_dict` (e.g. of a ``--report-out FILE.json`` read back)."""
        try:
            return cls(**{**d, "size": tuple(d["size"]),
                          "rows": [ReportRow(**r) for r in d["rows"]],
                          "ratios": [RatioRow(**{**q, "numerator": tuple(q["numerator"]),
                                                 "denominator": tuple(q["denominator"])}) for q in d["ratios"]]})
        except (KeyError, TypeError) as exc:
            raise DataError(f"not a realism report ({exc})") from None


class _Acc:
    """Collects per-image, per-pair and track-length measurements of one row."""

    def __init__(self):
        self.frames, self.pairs, self.tracks = [], [], []

    def add_window(self, grays, K=None, tracking: bool = True):
        self.frames.extend(frame_metrics(g) for g in grays)
        if tracking and len(grays) > 1:
            for g0, g1 in zip(grays[:-1], grays[1:]):
                p = pair_tracking(g0, g1)
                p["inliers"] = pair_inliers(g0, g1, K) if K is not None else None
                self.pairs.append(p)
            self.tracks.append(track_lengths(grays))

    @staticmethod
    def pooled(accs) -> _Acc:
        acc = _Acc()
        for o in accs:
            acc.frames += o.frames
            acc.pairs += o.pairs
            acc.tracks += o.tracks
        return acc

    def values(self) -> dict:
        v = {}
        for k in _FRAME_KEYS:
            v[k] = float(np.mean([f[k] for f in self.frames])) if self.frames else None
        for k in ("fast", "orb"):
            c = np.array([f[k] for f in self.frames], float)
            v[f"{k}_cv"] = float(c.std() / c.mean()) if len(c) > 1 and c.mean() > 0 else None
        for k in ("klt", "fb_err", "inliers"):
            vals = [p[k] for p in self.pairs if p[k] is not None]
            v[k] = float(np.mean(vals)) if vals else None
        tracks = np.concatenate(self.tracks) if self.tracks else np.zeros(0)
        v["track_len"] = float(np.median(tracks)) if len(tracks) else None
        return {k: v[k] for k, _, _ in METRICS}


def _gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DataError(f"{path}: cannot read image")
    return img


def _load_synthetic(root: Path):
    """(streams {(condition, scene, channel): [sample_data sorted by time]}, K per channel,
    (H, W), condition order) of a vobench synthetic dataset; DataError naming what is missing."""
    version = root / "v1.0-synth"
    tables = {}
    try:
        manifest = json.loads((root / "vobench_synth.json").read_text())
        for t in ("scene", "sample", "sample_data", "calibrated_sensor", "sensor"):
            tables[t] = json.loads((version / f"{t}.json").read_text())
    except FileNotFoundError as exc:
        raise DataError(f"{root}: not a vobench synthetic dataset ({exc.filename} missing)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{root}: a table of the synthetic dataset is not valid JSON ({exc})") from None
    try:
        cond_of = manifest["scene_conditions"]
        scene_of_sample = {s["token"]: s["scene_token"] for s in tables["sample"]}
        name_of_scene = {s["token"]: s["name"] for s in tables["scene"]}
        chan = {s["token"]: s["channel"] for s in tables["sensor"]}
        cs = {c["token"]: c for c in tables["calibrated_sensor"]}
        streams: dict = {}
        K: dict = {}
        sizes = set()
        for sd in tables["sample_data"]:
            scene = name_of_scene[scene_of_sample[sd["sample_token"]]]
            c = cs[sd["calibrated_sensor_token"]]
            ch = chan[c["sensor_token"]]
            K.setdefault(ch, np.array(c["camera_intrinsic"], np.float64))
            sizes.add((int(sd["height"]), int(sd["width"])))
            streams.setdefault((cond_of[scene], scene, ch), []).append(sd)
    except (KeyError, TypeError) as exc:
        raise DataError(f"{root}: broken record in the synthetic dataset (missing {exc})") from None
    if not streams:
        raise DataError(f"{root}: the synthetic dataset has no camera frames")
    if len(sizes) != 1:
        raise DataError(f"{root}: images of several sizes {sorted(sizes)}; the report needs one")
    for frames in streams.values():
        frames.sort(key=lambda r: r["timestamp"])
    listed = list(manifest.get("conditions", []))
    found = sorted({c for c, _, _ in streams},
                   key=lambda c: (c != "day", listed.index(c) if c in listed else len(listed), c))
    return streams, K, sizes.pop(), found


def realism_report(root, real_dir=None, window: int = 10, max_scenes: int | None = None, seed: int = 0,
                   progress: bool = False) -> RealismReport:
    """The realism report of the synthetic dataset at ``root`` against the real references in
    ``real_dir`` (default :func:`default_real_dir`).

    From every (scene, camera) stream (at most ``max_scenes`` scenes per condition, drawn with
    ``seed``; all by default) one window of ``window`` consecutive frames is measured, starting
    at a frame drawn with ``seed``. Rows per synthetic condition and camera plus pooled ``all``
    rows; real rows as available; ratio rows against each source's daylight. Raises DataError
    when ``root`` is not a synthetic dataset; a missing real reference is a note, not an error.
    """
    t_start = time.perf_counter()
    if window < 2:
        raise ValueError(f"window must hold at least 2 frames, got {window}")
    root = Path(root)
    streams, K, size, conditions = _load_synthetic(root)
    H, W = size
    Kf = K.get("CAM_FRONT", next(iter(K.values())))
    view_aspect = float((W / Kf[0, 0]) / (H / Kf[1, 1]))
    rng = np.random.default_rng(seed)
    keys = sorted(streams)
    if max_scenes is not None:
        keep = set()
        for c in conditions:
            names = sorted({s for cc, s, _ in keys if cc == c})
            keep |= {(c, s) for s in rng.permutation(names)[:max_scenes].tolist()}
        keys = [k for k in keys if (k[0], k[1]) in keep]
    starts = {k: int(rng.integers(0, max(1, len(streams[k]) - window + 1))) for k in keys}
    accs: dict = {}
    items = keys
    if progress:
        from tqdm import tqdm

        items = tqdm(keys, desc="realism report", unit="stream")
    for key in items:
        cond, _, ch = key
        frames = streams[key][starts[key]:starts[key] + window]
        grays = [_gray(root / sd["filename"]) for sd in frames]
        for g, sd in zip(grays, frames):
            if g.shape != (H, W):
                raise DataError(f"{root / sd['filename']}: image is {g.shape[0]}x{g.shape[1]}, its record says {H}x{W}")
        accs.setdefault((cond, ch), _Acc()).add_window(grays, K[ch])
    report = RealismReport(dataset=str(root), size=(H, W), view_aspect=view_aspect, window=window, seed=seed,
                           real_sizes={})
    for cond in conditions:
        chans = sorted(ch for c, ch in accs if c == cond)
        for ch in chans:
            a = accs[(cond, ch)]
            report.rows.append(ReportRow("synthetic", cond, ch, len(a.frames), len(a.pairs), a.values()))
        a = _Acc.pooled(accs[(cond, ch)] for ch in chans)
        report.rows.append(ReportRow("synthetic", cond, "all", len(a.frames), len(a.pairs), a.values()))
    _real_rows(report, Path(real_dir) if real_dir is not None else default_real_dir())
    _ratio_rows(report)
    report.seconds = time.perf_counter() - t_start
    return report


def _real_rows(report: RealismReport, real: Path) -> None:
    size, aspect = report.size, report.view_aspect
    # nuScenes: one synchronised daylight sample, one frame per camera
    ns = real / "nuscenes" / "scene-0061-first-sample" / "samples"
    files = sorted(ns.glob("CAM_*/*.jpg")) if ns.is_dir() else []
    if files:
        accs = {}
        for f in files:
            img = _gray(f)
            report.real_sizes.setdefault("nuscenes", f"{img.shape[1]}x{img.shape[0]}")
            accs.setdefault(f.parent.name, _Acc()).add_window([fit_to_view(img, size, aspect)[0]], tracking=False)
        for ch, a in sorted(accs.items()):
            report.rows.append(ReportRow("nuscenes", "day", ch, len(a.frames), 0, a.values()))
        a = _Acc.pooled(accs.values())
        report.rows.append(ReportRow("nuscenes", "day", "all", len(a.frames), 0, a.values()))
    else:
        report.notes.append(f"nuScenes reference skipped: no images under {ns}")
    # ACDC / Cityscapes: single frames, compared as ratios to their daylight frame
    acdc = real / "acdc"
    found = [(f, c) for f, c in ACDC_FILES.items() if (acdc / f).is_file()]
    missing = [f for f in ACDC_FILES if not (acdc / f).is_file()]
    if missing:
        report.notes.append(f"ACDC reference: {len(missing)} of {len(ACDC_FILES)} frames missing under {acdc} "
                            f"({', '.join(missing)})")
    for f, cond in sorted(found, key=lambda fc: list(ACDC_FILES.values()).index(fc[1])):
        img = _gray(acdc / f)
        report.real_sizes.setdefault("acdc", f"{img.shape[1]}x{img.shape[0]} (un-squashed to 16:9)")
        a = _Acc()
        a.add_window([fit_to_view(img, size, aspect, native_aspect=ACDC_NATIVE_ASPECT)[0]], tracking=False)
        report.rows.append(ReportRow("acdc", cond, "front", 1, 0, a.values()))
    # KITTI 06: the only real sequence (10 Hz), windows of the synthetic window's length
    seq = real / "kitti" / "sequences" / "06"
    pngs = sorted((seq / "image_0").glob("*.png")) if (seq / "image_0").is_dir() else []
    K = _kitti_K(seq / "calib.txt")
    if len(pngs) >= report.window and K is not None:
        a = _Acc()
        for i in range(0, len(pngs) - report.window + 1, report.window):
            grays, K2 = [], None
            for f in pngs[i:i + report.window]:
                img = _gray(f)
                report.real_sizes.setdefault("kitti", f"{img.shape[1]}x{img.shape[0]}")
                g, K2 = fit_to_view(img, size, aspect, K=K)
                grays.append(g)
            a.add_window(grays, K2)
        report.rows.append(ReportRow("kitti", "day", "cam0", len(a.frames), len(a.pairs), a.values()))
    else:
        report.notes.append(f"KITTI reference skipped: needs >= {report.window} images under {seq / 'image_0'} "
                            f"and {seq / 'calib.txt'}")
    for src, native in report.real_sizes.items():
        report.real_sizes[src] = f"{native} -> centre crop to {aspect:.3f}:1 -> {size[1]}x{size[0]}"


def _kitti_K(path: Path):
    try:
        for line in path.read_text().splitlines():
            if line.startswith("P0:"):
                P = np.array(line.split()[1:13], np.float64).reshape(3, 4)
                return P[:, :3]
    except (OSError, ValueError):
        return None
    return None


def _ratio(num: ReportRow, den: ReportRow, keys=None) -> dict:
    out = {}
    for k, _, _ in METRICS:
        a, b = num.values.get(k), den.values.get(k)
        ok = (keys is None or k in keys) and a is not None and b is not None and abs(b) > 1e-12
        out[k] = float(a / b) if ok else None
    return out


def _ratio_rows(report: RealismReport) -> None:
    def add(label, num, den, keys=None):
        if num is not None and den is not None:
            report.ratios.append(RatioRow(label, num.camera, (num.source, num.condition, num.camera),
                                          (den.source, den.condition, den.camera), _ratio(num, den, keys)))

    syn_conds = [r.condition for r in report.rows if r.source == "synthetic" and r.camera == "all"]
    for cam in ("CAM_FRONT", "all"):
        for c in syn_conds:
            if c != "day":
                add(f"synthetic {c} / synthetic day", report.row("synthetic", c, cam),
                    report.row("synthetic", "day", cam))
    for c in ("night", "rain", "fog", "snow"):
        add(f"ACDC {c} / ACDC day", report.row("acdc", c, "front"), report.row("acdc", "day", "front"))
    frame_keys = {k for k, _, _ in METRICS} - {"klt", "fb_err", "track_len", "inliers"}
    for cam in ("CAM_FRONT", "all"):
        add("synthetic day / nuScenes day", report.row("synthetic", "day", cam), report.row("nuscenes", "day", cam),
            frame_keys)
    add("synthetic day / KITTI 06", report.row("synthetic", "day", "CAM_FRONT"), report.row("kitti", "day", "cam0"))


def _fmt(k: str, v) -> str:
    if v is None:
        return "-"
    if k in ("dark", "clipped", "grad2", "grad8", "grad32", "fast_cells", "klt"):
        return f"{v:.3f}"
    if k in ("fast", "orb", "inliers"):
        return f"{v:.0f}"
    if k in ("fast_cv", "orb_cv", "fb_err", "noise", "hf"):
        return f"{v:.2f}"
    return f"{v:.1f}"


def _fmt_ratio(v) -> str:
    return "-" if v is None else (f"{v:.3g}" if v < 100 else f"{v:.0f}")


_GROUPS = (("photometry", _PHOTOMETRIC),
           ("features and tracking",
            ("fast", "fast_cv", "fast_cells", "orb", "orb_cv", "klt", "fb_err", "track_len", "inliers")))


def format_report(report: RealismReport, cameras=("CAM_FRONT", "all")) -> str:
    """The report as markdown: what was measured, then per metric group the absolute table and
    the ratio table. Of the multi-camera sources (synthetic, nuScenes) only the rows of
    ``cameras`` are shown (``None``: every camera); the single-camera references always."""
    H, W = report.size
    head = {k: h for k, h, _ in METRICS}
    lines = [f"Realism report of `{report.dataset}`: grey images at {H}x{W} (every row), "
             f"{report.window} consecutive frames per (scene, camera) stream (seed {report.seed}); "
             f"synthetic field of view {report.view_aspect:.3f}:1 (width:height).", ""]
    for src, desc in report.real_sizes.items():
        lines.append(f"- real {src}: {desc}")
    for note in report.notes:
        lines.append(f"- note: {note}")
    desc = {k: d for k, _, d in METRICS}
    desc["track_len"] += f" (at most {report.window - 1}, the window's pairs)"
    lines.append("- columns: " + "; ".join(f"{h} = {desc[k]}" for k, h, _ in METRICS))
    lines.append(f"- measured in {report.seconds:.0f} s")
    multi = {r.source for r in report.rows if r.camera == "all"}  # sources with several cameras
    rows = [r for r in report.rows if r.source not in multi or cameras is None or r.camera in cameras]
    for title, keys in _GROUPS:
        lines += ["", f"**{title}**", "",
                  "| source | condition | camera | n | " + " | ".join(head[k] for k in keys) + " |",
                  "|---|---|---|---|" + "---|" * len(keys)]
        for r in rows:
            n = f"{r.n_images}" + (f"/{r.n_pairs}" if r.n_pairs else "")
            lines.append(f"| {r.source} | {r.condition} | {r.camera} | {n} | "
                         + " | ".join(_fmt(k, r.values[k]) for k in keys) + " |")
        if report.ratios:
            lines += ["", f"**{title}: ratios**", "",
                      "| ratio | camera | " + " | ".join(head[k] for k in keys) + " |",
                      "|---|---|" + "---|" * len(keys)]
            for q in report.ratios:
                if cameras is None or q.camera in cameras or q.numerator[0] not in multi:
                    lines.append(f"| {q.label} | {q.camera} | "
                                 + " | ".join(_fmt_ratio(q.values[k]) for k in keys) + " |")
    lines += ["", "n = images/consecutive pairs measured; - = does not apply (single frames have no "
              "tracking or spread) or a zero denominator."]
    return "\n".join(lines) + "\n"


def print_report(report: RealismReport, cameras=("CAM_FRONT", "all")) -> None:
    """Print :func:`format_report`."""
    print(format_report(report, cameras), end="")


def contact_sheet(path, size=None, seed: int = 0, frame: int = 30) -> Path:
    """Write a PNG with the six cameras (columns) in day, rain and night (rows) of one street.

    The three rows share route and city (same seed and scene index), only the condition differs.
    """
    from vobench.formats import atomic_write_bytes
    from vobench.synth import DEFAULTS
    from vobench.synth.render import shadow_map
    from vobench.synth.scene import make_scene, render_image

    size = tuple(size or DEFAULTS["size"])
    rows = []
    for cond in ("day", "rain", "night"):
        sc = make_scene(seed, 0, cond, frame + 1, size)
        smap = shadow_map(sc.world, sc.lighting.sun_dir) if sc.lighting.sun > 0 else None
        imgs = []
        for cam in sc.rig:
            j = int(np.searchsorted(sc.camera_frame[cam.channel], frame))
            j = min(j, len(sc.camera_us[cam.channel]) - 1)
            img = render_image(sc, cam, int(sc.camera_us[cam.channel][j]), frame, smap)
            cv2.putText(img, f"{cond} {cam.channel}", (3, 11), cv2.FONT_HERSHEY_PLAIN, 0.7, (255, 255, 0), 1)
            imgs.append(img)
        rows.append(np.concatenate(imgs, axis=1))
    sheet = cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", sheet)
    return atomic_write_bytes(path, buf.tobytes())
