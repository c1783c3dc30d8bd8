"""Write synthetic scenes in the real nuScenes on-disk layout.

``<root>/v1.0-synth/<table>.json`` hold the tables in the real schema and key order, written as
``json.dumps(rows, indent=0)`` without a trailing newline; images are JPEG under
``samples/<CHANNEL>/<logfile>__<CHANNEL>__<timestamp>.jpg`` (keyframes) and ``sweeps/...``
(the frames in between). Tokens are 32 lowercase hex digits derived from the dataset seed
and the record's identity; timestamps are int microseconds; quaternions are **w, x, y, z**.
Every camera frame has its own ``ego_pose`` row (same token and timestamp as its sample_data).
The annotation tables (category, attribute, visibility, instance, sample_annotation) are
written empty and ``map`` lists every log, so the official devkit can open the folder too.

Extra files (not nuScenes tables): ``v1.0-synth/vobench_splits.json`` (split -> scene names,
by route: every render of a route in one split), ``ground_truth/<scene>.txt`` (TUM, ego poses at every camera
timestamp, quaternion x,y,z,w as TUM requires) and ``vobench_synth.json`` (the generation
arguments).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np

from vobench import geometry
from vobench.formats import atomic_write_bytes, atomic_write_text, write_tum
from vobench.synth.render import CHANNELS
from vobench.synth.scene import KEYFRAME_EVERY, Scene
from vobench.trajectory import Trajectory

__all__ = [
    "VERSION",
    "FORMAT_VERSION",
    "MANIFEST",
    "OUTPUT_FOLDERS",
    "TABLES",
    "token",
    "logfile_name",
    "scene_records",
    "write_image",
    "write_tables",
    "route_splits",
]

#: Version of the synthetic dataset's manifest and world (2: routes rendered under every condition).
FORMAT_VERSION = 2
#: Version folder name of a synthetic dataset.
VERSION = "v1.0-synth"
#: The manifest (generation arguments), written last: its presence marks a finished dataset.
MANIFEST = "vobench_synth.json"
#: The entries of a synthetic dataset root besides the manifest (folders).
OUTPUT_FOLDERS = ("samples", "sweeps", VERSION, "ground_truth")
#: Tables written, in the devkit's order.
TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose",
          "log", "scene", "sample", "sample_data", "sample_annotation", "map")
JPEG_QUALITY = 90


def token(seed: int, *parts) -> str:
    """Deterministic 32-hex-digit token for the record identified by ``parts``."""
    key = "|".join(["vobench-synth", str(int(seed))] + [str(p) for p in parts])
    return hashlib.md5(key.encode("utf-8")).hexdigest()


def sensor_token(channel: str) -> str:
    """Sensor tokens are per channel, the same in every synthetic dataset (as in nuScenes)."""
    return hashlib.md5(f"vobench-synth-sensor|{channel}".encode()).hexdigest()


def logfile_name(seed: int, index: int) -> str:
    return f"vbsynth{int(seed) % 10000:04d}-{index + 1:04d}"


def _floats(a) -> list:
    return [float(x) for x in np.asarray(a, dtype=np.float64).ravel()]


def image_relpath(scene: Scene, channel: str, t_us: int, key: bool) -> str:
    folder = "samples" if key else "sweeps"
    return f"{folder}/{channel}/{logfile_name(scene.seed, scene.index)}__{channel}__{int(t_us)}.jpg"


def write_image(root: Path, relpath: str, rgb: np.ndarray) -> None:
    """JPEG-encode (fixed quality, deterministic) and write atomically (:func:`vobench.formats.atomic_write_bytes`)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:  # pragma: no cover - OpenCV failure
        raise RuntimeError(f"JPEG encoding failed for {relpath}")
    atomic_write_bytes(root / relpath, buf.tobytes())


def scene_records(scene: Scene) -> dict:
    """All table rows of one scene (dicts in the real key order), plus its frame list.

    Returns ``{"log": [...], "scene": [...], "sample": [...], "sample_data": [...],
    "ego_pose": [...], "calibrated_sensor": [...], "frames": [(channel, t_us, frame, relpath, key)]}``.
    """
    seed, idx = scene.seed, scene.index
    log_tok = token(seed, "log", idx)
    scene_tok = token(seed, "scene", idx)
    key_us = scene.keyframe_us
    sample_toks = [token(seed, "sample", idx, k) for k in range(len(key_us))]
    samples = []
    for k, ts in enumerate(key_us):
        samples.append({
            "token": sample_toks[k],
            "timestamp": int(ts),
            "prev": sample_toks[k - 1] if k > 0 else "",
            "next": sample_toks[k + 1] if k + 1 < len(key_us) else "",
            "scene_token": scene_tok,
        })
    h, w = scene.rig[0].size
    cal, sds, egos, frames = [], [], [], []
    for ci, cam in enumerate(scene.rig):
        ch = cam.channel
        cs_tok = token(seed, "calibrated_sensor", idx, ch)
        cal.append({
            "token": cs_tok,
            "sensor_token": sensor_token(ch),
            "translation": _floats(cam.translation),
            "rotation": _floats(cam.rotation_wxyz),
            "camera_intrinsic": [_floats(row) for row in cam.K],
        })
        ts = scene.camera_us[ch]
        fr = scene.camera_frame[ch]
        is_key = (fr % KEYFRAME_EVERY) == 0
        # a sweep belongs to the nearest sample in time (as in nuScenes)
        nearest = np.abs(ts[:, None] - key_us[None, :]).argmin(axis=1)
        toks = [token(seed, "sample_data", idx, ch, int(f)) for f in fr]
        poses = scene.ego_poses_us(ts)
        trans, quat = geometry.poses_to_translation_quat_wxyz(poses)
        for j in range(len(ts)):
            rel = image_relpath(scene, ch, ts[j], bool(is_key[j]))
            sds.append({
                "token": toks[j],
                "sample_token": sample_toks[nearest[j]],
                "ego_pose_token": toks[j],
                "calibrated_sensor_token": cs_tok,
                "timestamp": int(ts[j]),
                "fileformat": "jpg",
                "is_key_frame": bool(is_key[j]),
                "height": int(h),
                "width": int(w),
                "filename": rel,
                "prev": toks[j - 1] if j > 0 else "",
                "next": toks[j + 1] if j + 1 < len(ts) else "",
            })
            egos.append({
                "token": toks[j],
                "timestamp": int(ts[j]),
                "rotation": _floats(quat[j]),
                "translation": _floats(trans[j]),
            })
            frames.append((ch, int(ts[j]), int(fr[j]), rel, bool(is_key[j])))
    scene_row = {
        "token": scene_tok,
        "log_token": log_tok,
        "nbr_samples": len(samples),
        "first_sample_token": sample_toks[0],
        "last_sample_token": sample_toks[-1],
        "name": scene.name,
        "description": scene.description(),
    }
    date = f"2020-{(idx // 28) % 12 + 1:02d}-{idx % 28 + 1:02d}"
    log_row = {
        "token": log_tok,
        "logfile": logfile_name(seed, idx),
        "vehicle": "vbsynth",
        "date_captured": date,
        "location": "vobench-synthetic-city",
    }
    return {"log": [log_row], "scene": [scene_row], "sample": samples, "sample_data": sds,
            "ego_pose": egos, "calibrated_sensor": cal, "frames": frames}


def route_splits(scenes_by_route: dict, fractions=(0.47, 0.13, 0.40)) -> dict:
    """``{"train": [...], "val": [...], "test": [...]}`` of scene names, every render of a route in
    the same split (a route seen in training is never tested); ``fractions`` (train, val, test)
    of the routes, at least one test route from 2 routes and one val route from 3.

    Routes are taken in order (the last ones to test, the ones before to val, the rest to train):
    they are independent draws, so order is as good as random.
    """
    routes = sorted(scenes_by_route)
    n = len(routes)
    if n >= 3:
        n_test = max(1, int(round(fractions[2] * n)))
        n_val = min(max(1, int(round(fractions[1] * n))), n - n_test - 1)
    else:
        n_test, n_val = (1 if n >= 2 else 0), 0
    n_train = n - n_test - n_val
    parts = {"train": routes[:n_train], "val": routes[n_train:n_train + n_val], "test": routes[n_train + n_val:]}
    return {k: sorted(name for r in v for name in scenes_by_route[r]) for k, v in parts.items()}


def _dump(rows) -> str:
    return json.dumps(rows, indent=0)


def write_tables(root: Path, records: list, splits: dict, manifest: dict, scenes: list) -> None:
    """Write every table of the dataset (records of all scenes, in scene order), the splits,
    the ground-truth TUM files and, LAST, the manifest ``vobench_synth.json``. Every file is
    written atomically and the manifest only after all tables (and, in :func:`generate`, all
    images), so a killed render never leaves a folder that looks like a finished dataset."""
    root = Path(root)
    tables = {t: [] for t in TABLES}
    tables["sensor"] = [{"token": sensor_token(ch), "channel": ch, "modality": "camera"} for ch in CHANNELS]
    for rec in records:
        for t in ("log", "scene", "sample", "sample_data", "ego_pose", "calibrated_sensor"):
            tables[t] += rec[t]
    tables["map"] = [{"category": "semantic_prior", "token": token(manifest["seed"], "map"), "filename": "",
                      "log_tokens": [r["token"] for r in tables["log"]]}]
    for scene, rec in zip(scenes, records):
        ts = np.unique(np.array([r["timestamp"] for r in rec["ego_pose"]], dtype=np.int64))
        traj = Trajectory(scene.ego_poses_us(ts), ts * 1e-6, name=scene.name)
        write_tum(root / "ground_truth" / f"{scene.name}.txt", traj)
    version = root / VERSION
    atomic_write_text(version / "vobench_splits.json", json.dumps(splits, indent=2))
    for t in TABLES:
        atomic_write_text(version / f"{t}.json", _dump(tables[t]))
    atomic_write_text(root / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True))
