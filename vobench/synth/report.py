"""Realism statistics of a synthetic dataset, side by side with real nuScenes images.

Per condition and camera: mean grey level, noise level (std of the image minus its 3x3
median), ORB keypoints (``cv2.ORB_create(nfeatures=100000)``, i.e. uncapped) and, between
consecutive frames of a camera, ORB matches (brute-force Hamming with cross-check) that
survive ``cv2.findEssentialMat`` RANSAC (inliers). The real images (one synchronised nuScenes
sample) are resized to the synthetic resolution first; they are single frames, so inliers are
not available for them.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from vobench.errors import DataError

__all__ = ["image_statistics", "pair_inliers", "realism_report", "print_report", "default_real_dir", "contact_sheet"]

_ORB_FEATURES = 100_000


def default_real_dir() -> Path:
    """The shared real nuScenes sample (``VOBENCH_SHARED_DATA`` or ``<repo>/../shared/data``)."""
    from vobench.paths import shared_data_dir

    return shared_data_dir() / "nuscenes" / "scene-0061-first-sample"


def image_statistics(gray: np.ndarray) -> dict:
    """``{"brightness", "noise", "keypoints"}`` of one uint8 grey image."""
    noise = float(np.std(gray.astype(np.float32) - cv2.medianBlur(gray, 3).astype(np.float32)))
    kps = cv2.ORB_create(nfeatures=_ORB_FEATURES).detect(gray, None)
    return {"brightness": float(gray.mean()), "noise": noise, "keypoints": len(kps)}


def pair_inliers(g0: np.ndarray, g1: np.ndarray, K: np.ndarray):
    """ORB matches between two grey frames that are essential-matrix RANSAC inliers (int), or
    None when the essential matrix is degenerate (no parallax at all)."""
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
    return 0 if mask is None else int(mask.sum())


def _gray(path: Path, size=None) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DataError(f"{path}: cannot read image")
    if size is not None and img.shape != tuple(size):
        img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    return img


def realism_report(root, real_dir=None, max_pairs: int = 12, progress: bool = False) -> dict:
    """Statistics of the dataset at ``root`` (a vobench synthetic nuScenes-layout folder).

    Returns ``{"size": (H, W), "rows": [{"condition", "camera", "brightness", "noise",
    "keypoints", "inliers", "n_images"}]}``: means over up to ``max_pairs`` consecutive frame
    pairs per scene and camera; real rows have condition ``"real-day"`` and inliers ``None``.
    """
    root = Path(root)
    version = root / "v1.0-synth"
    try:
        manifest = json.loads((root / "vobench_synth.json").read_text())
        scenes = json.loads((version / "scene.json").read_text())
        samples = json.loads((version / "sample.json").read_text())
        sds = json.loads((version / "sample_data.json").read_text())
        cal = json.loads((version / "calibrated_sensor.json").read_text())
        sensors = json.loads((version / "sensor.json").read_text())
    except FileNotFoundError as exc:
        raise DataError(f"{root}: not a vobench synthetic dataset ({exc.filename} missing)") from None
    h, w = manifest["size"]
    cond_of = manifest["scene_conditions"]
    scene_of_sample = {s["token"]: s["scene_token"] for s in samples}
    name_of_scene = {s["token"]: s["name"] for s in scenes}
    chan = {s["token"]: s["channel"] for s in sensors}
    cs = {c["token"]: c for c in cal}
    streams: dict = {}
    for sd in sds:
        scene = name_of_scene[scene_of_sample[sd["sample_token"]]]
        ch = chan[cs[sd["calibrated_sensor_token"]]["sensor_token"]]
        streams.setdefault((scene, ch), []).append(sd)
    acc: dict = {}
    items = sorted(streams.items())
    if progress:
        from tqdm import tqdm

        items = tqdm(items, desc="realism report", unit="stream")
    for (scene, ch), frames in items:
        frames.sort(key=lambda r: r["timestamp"])
        K = np.array(cs[frames[0]["calibrated_sensor_token"]]["camera_intrinsic"], dtype=np.float64)
        step = max(1, (len(frames) - 1) // max_pairs)
        idx = list(range(0, len(frames) - 1, step))[:max_pairs]
        key = (cond_of[scene], ch)
        for i in idx:
            g0 = _gray(root / frames[i]["filename"])
            g1 = _gray(root / frames[i + 1]["filename"])
            st = image_statistics(g0)
            st["inliers"] = pair_inliers(g0, g1, K)
            acc.setdefault(key, []).append(st)
    rows = []
    for (c, ch), sts in sorted(acc.items(), key=lambda kv: (["day", "rain", "night"].index(kv[0][0]), kv[0][1])):
        rows.append({"condition": c, "camera": ch, "n_images": len(sts),
                     **{k: float(np.mean([s[k] for s in sts])) for k in ("brightness", "noise", "keypoints")},
                     "inliers": float(np.mean([s["inliers"] for s in sts if s["inliers"] is not None] or [0.0]))})
    real_dir = Path(real_dir) if real_dir is not None else default_real_dir()
    if (real_dir / "samples").is_dir():
        for cam_dir in sorted((real_dir / "samples").iterdir()):
            files = sorted(cam_dir.glob("*.jpg"))
            if files:
                st = image_statistics(_gray(files[0], (h, w)))
                rows.append({"condition": "real-day", "camera": cam_dir.name, "n_images": 1, **st, "inliers": None})
    return {"size": (h, w), "rows": rows}


def print_report(report: dict) -> None:
    """Print the per-condition/camera table and per-condition means (with ratios to day)."""
    h, w = report["size"]
    print(f"realism statistics at {h}x{w} (ORB uncapped; inliers = consecutive-frame essential-matrix RANSAC)")
    print(f"{'condition':<10} {'camera':<16} {'n':>3} {'bright':>7} {'noise':>6} {'kps':>7} {'inliers':>8}")
    for r in report["rows"]:
        inl = "-" if r["inliers"] is None else f"{r['inliers']:.1f}"
        print(f"{r['condition']:<10} {r['camera']:<16} {r['n_images']:>3} {r['brightness']:>7.1f} {r['noise']:>6.2f} "
              f"{r['keypoints']:>7.1f} {inl:>8}")
    means = {}
    for r in report["rows"]:
        means.setdefault(r["condition"], []).append(r)
    print("per condition (mean over cameras):")
    day = means.get("day")
    for c, rs in means.items():
        m = {k: np.mean([r[k] for r in rs]) for k in ("brightness", "noise", "keypoints")}
        inl = [r["inliers"] for r in rs if r["inliers"] is not None]
        line = f"  {c:<9} bright {m['brightness']:6.1f}  noise {m['noise']:5.2f}  kps {m['keypoints']:7.1f}"
        if inl:
            line += f"  inliers {np.mean(inl):6.1f}"
            if day and c != "day":
                d_inl = np.mean([r["inliers"] for r in day])
                line += f"  ({np.mean(inl) / max(d_inl, 1e-9):.2f} x day)"
        if day and c == "real-day":
            line += f"  (day/real kps {np.mean([r['keypoints'] for r in day]) / max(m['keypoints'], 1e-9):.2f})"
        print(line)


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
