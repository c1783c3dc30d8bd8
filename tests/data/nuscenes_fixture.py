"""Hand-written miniature nuScenes folder in the real schema, for the reader tests and benchmark.

Written independently of vobench's reader (no vobench import): 32-hex tokens, integer
microsecond timestamps, w,x,y,z quaternions, one ego_pose per sample_data (same token, as in the
real data), 2 Hz keyframes with 12 Hz camera sweeps between them on the 50 ms grid (gaps
100/100/50 ms), per-camera firing offsets, a 20 Hz LIDAR_TOP chain that the reader must ignore,
key order as in the real files and ``json.dumps(rows, indent=0)``. Some sweeps are dropped (as
in real data under load), so cameras have unequal frame counts. Images are tiny JPEGs whose size
matches the ``height``/``width`` written.

:func:`build_mini_nuscenes` returns the ground truth of what it wrote, per scene and camera.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")
#: firing offset after the lidar keyframe (us), as measured on scene-0061
CAM_OFFSET_US = {"CAM_FRONT_LEFT": 3000, "CAM_FRONT": 11000, "CAM_FRONT_RIGHT": 19000,
                 "CAM_BACK_RIGHT": 26000, "CAM_BACK": 36000, "CAM_BACK_LEFT": 46000}
#: camera yaw in the vehicle frame (rad, x forward, y left)
CAM_YAW = {"CAM_FRONT": 0.0, "CAM_FRONT_RIGHT": -0.96, "CAM_BACK_RIGHT": -1.9, "CAM_BACK": np.pi,
           "CAM_BACK_LEFT": 1.9, "CAM_FRONT_LEFT": 0.96}
#: the 6 camera frames of one 500 ms keyframe period: offsets from the keyframe (us)
PERIOD_OFFSETS_US = (0, 100000, 200000, 250000, 350000, 450000)
IMAGE_HW = (18, 32)
K = [[20.0, 0.0, 15.5], [0.0, 20.0, 8.5], [0.0, 0.0, 1.0]]

#: scene name -> (description, speed m/s, yaw rate rad/s, log)
SCENES = {
    "scene-0061": ("Parked truck, construction, intersection, turn left, following a van", 12.0, 0.25, 0),
    "scene-0103": ("Rain, pedestrians, train station, wait at light", 15.0, -0.1, 1),
    "scene-0553": ("Night, drain, parked cars, wait at intersection", 0.0, 0.0, 1),
}
#: (scene, camera) -> indices of sweeps (within the camera's full frame list) to drop
DROPPED = {("scene-0061", "CAM_BACK"): (2,), ("scene-0061", "CAM_FRONT_RIGHT"): (3, 8),
           ("scene-0103", "CAM_BACK_LEFT"): (9,)}
LOGFILES = ("n015-2018-07-24-11-22-45+0800", "n008-2018-08-01-15-16-36-0400")


def token(*parts) -> str:
    """A deterministic 32-hex token."""
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


def quat_wxyz(rotation: Rotation) -> list:
    x, y, z, w = rotation.as_quat()
    return [float(w), float(x), float(y), float(z)]


def _dump(path: Path, rows) -> None:
    path.write_text(json.dumps(rows, indent=0))


def ego_state(t_s: float, speed: float, yaw_rate: float):
    """Ego pose (translation, Rotation) at time ``t_s`` since the scene start: a circular arc."""
    yaw0 = 0.4
    yaw = yaw0 + yaw_rate * t_s
    if abs(yaw_rate) > 1e-12:
        x = speed / yaw_rate * (np.sin(yaw) - np.sin(yaw0))
        y = -speed / yaw_rate * (np.cos(yaw) - np.cos(yaw0))
    else:
        x, y = speed * t_s * np.cos(yaw0), speed * t_s * np.sin(yaw0)
    # parked ego: 1 cm jitter as a real localiser would give
    jitter = 0.01 * np.sin(7.0 * t_s) if speed == 0 else 0.0
    trans = [float(411.3 + x + jitter), float(1180.9 + y), 0.0]
    rot = Rotation.from_euler("xyz", [0.01 * np.sin(t_s), -0.02 * np.cos(t_s), yaw])
    return trans, rot


def build_mini_nuscenes(root, version: str = "v1.0-mini", n_samples: int = 3, image_hw=IMAGE_HW,
                        dropped=None, splits: dict | None = None, scene_specs: dict | None = None,
                        write_images: bool = True) -> dict:
    """Write the miniature dataset under ``root``; return what was written.

    ``scene_specs`` replaces :data:`SCENES` (name -> (description, speed, yaw rate, log index));
    ``write_images=False`` writes only the tables (for table-size benchmarks).

    Returns:
        ``{"root", "version", "scenes": {name: {"token", "description", "cameras": {channel:
        {"tokens", "timestamps_us", "filenames", "is_key_frame", "translations", "quats_wxyz",
        "cs_token", "cs_translation", "cs_rotation_wxyz", "intrinsic"}}}}}``.
    """
    root = Path(root)
    vdir = root / version
    vdir.mkdir(parents=True, exist_ok=True)
    dropped = DROPPED if dropped is None else dropped
    h, w = image_hw
    rng = np.random.default_rng(0)

    sensors = [{"token": token("sensor", ch), "channel": ch, "modality": "camera"} for ch in CAMERAS]
    sensors.append({"token": token("sensor", "LIDAR_TOP"), "channel": "LIDAR_TOP", "modality": "lidar"})
    logs = [{"token": token("log", lf), "logfile": lf, "vehicle": "n015", "date_captured": lf[5:15],
             "location": "singapore-onenorth"} for lf in LOGFILES]
    scenes, samples, sample_data, ego_poses, calibs = [], [], [], [], []
    truth = {"root": root, "version": version, "scenes": {}}
    t_start = 1532402927647951

    for s_idx, (name, (desc, speed, yaw_rate, log_idx)) in enumerate((scene_specs or SCENES).items()):
        scene_tok = token("scene", name)
        t0 = t_start + s_idx * 60_000_000
        sample_toks = [token("sample", name, k) for k in range(n_samples)]
        sample_times = [t0 + 500000 * k for k in range(n_samples)]
        for k in range(n_samples):
            samples.append({"token": sample_toks[k], "timestamp": sample_times[k],
                            "prev": sample_toks[k - 1] if k else "",
                            "next": sample_toks[k + 1] if k + 1 < n_samples else "",
                            "scene_token": scene_tok})
        scenes.append({"token": scene_tok, "log_token": logs[log_idx]["token"], "nbr_samples": n_samples,
                       "first_sample_token": sample_toks[0], "last_sample_token": sample_toks[-1],
                       "name": name, "description": desc})
        scene_truth = {"token": scene_tok, "description": desc, "cameras": {}}
        truth["scenes"][name] = scene_truth
        logfile = LOGFILES[log_idx]

        channels = list(CAMERAS) + ["LIDAR_TOP"]
        for ch in channels:
            is_cam = ch != "LIDAR_TOP"
            cs_tok = token("cs", name, ch)
            if is_cam:
                cs_rot = Rotation.from_euler("z", CAM_YAW[ch]) * Rotation.from_matrix(
                    [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
                cs_t = [float(1.5 * np.cos(CAM_YAW[ch])), float(0.5 * np.sin(CAM_YAW[ch])), 1.51]
                calibs.append({"token": cs_tok, "sensor_token": token("sensor", ch), "translation": cs_t,
                               "rotation": quat_wxyz(cs_rot), "camera_intrinsic": K})
                # frames: every period offset between keyframes, plus the last keyframe
                frames = [(sample_times[k] + off + CAM_OFFSET_US[ch], k if off == 0 else k + 1, off == 0)
                          for k in range(n_samples - 1) for off in PERIOD_OFFSETS_US]
                frames.append((sample_times[-1] + CAM_OFFSET_US[ch], n_samples - 1, True))
                drop = {i for i in dropped.get((name, ch), ()) if i < len(frames)}
                assert not any(frames[i][2] for i in drop), "only sweeps are dropped"
                frames = [f for i, f in enumerate(frames) if i not in drop]
            else:
                calibs.append({"token": cs_tok, "sensor_token": token("sensor", ch),
                               "translation": [0.94, 0.0, 1.84], "rotation": [0.7078, -0.0065, 0.0106, -0.7063],
                               "camera_intrinsic": []})
                frames = [(sample_times[0] + 50000 * i, (i + 9) // 10, i % 10 == 0)
                          for i in range(10 * (n_samples - 1) + 1)]
            toks = [token("sd", name, ch, ts) for ts, _, _ in frames]
            cam_truth = {"tokens": toks, "timestamps_us": [], "filenames": [], "is_key_frame": [],
                         "translations": [], "quats_wxyz": [], "cs_token": cs_tok}
            for i, (ts, smp, key) in enumerate(frames):
                folder = "samples" if key else "sweeps"
                ext = "jpg" if is_cam else "pcd.bin"
                fname = f"{folder}/{ch}/{logfile}__{ch}__{ts}.{ext}"
                trans, rot = ego_state((ts - t0) * 1e-6, speed, yaw_rate)
                q = quat_wxyz(rot)
                sample_data.append({
                    "token": toks[i], "sample_token": sample_toks[smp], "ego_pose_token": toks[i],
                    "calibrated_sensor_token": cs_tok, "timestamp": ts, "fileformat": ext.split(".")[0],
                    "is_key_frame": key, "height": h if is_cam else 0, "width": w if is_cam else 0,
                    "filename": fname, "prev": toks[i - 1] if i else "",
                    "next": toks[i + 1] if i + 1 < len(frames) else ""})
                ego_poses.append({"token": toks[i], "timestamp": ts, "rotation": q, "translation": trans})
                if is_cam and write_images:
                    img = (rng.integers(0, 255, size=(h, w, 3))).astype(np.uint8)
                    path = root / fname
                    path.parent.mkdir(parents=True, exist_ok=True)
                    ok, buf = cv2.imencode(".jpg", img)
                    assert ok
                    path.write_bytes(buf.tobytes())
                if is_cam:
                    cam_truth["timestamps_us"].append(ts)
                    cam_truth["filenames"].append(fname)
                    cam_truth["is_key_frame"].append(key)
                    cam_truth["translations"].append(trans)
                    cam_truth["quats_wxyz"].append(q)
            if is_cam:
                cam_truth.update(cs_translation=cs_t, cs_rotation_wxyz=quat_wxyz(cs_rot), intrinsic=K)
                scene_truth["cameras"][ch] = cam_truth

    # Interleave rows the way the real tables are (not grouped by chain).
    order = rng.permutation(len(sample_data))
    sample_data = [sample_data[i] for i in order]
    ego_poses = [ego_poses[i] for i in order]
    for name, rows in (("scene", scenes), ("sample", samples), ("sample_data", sample_data),
                       ("ego_pose", ego_poses), ("calibrated_sensor", calibs), ("sensor", sensors), ("log", logs)):
        _dump(vdir / f"{name}.json", rows)
    if splits is not None:
        (vdir / "vobench_splits.json").write_text(json.dumps(splits, indent=1))
    return truth
