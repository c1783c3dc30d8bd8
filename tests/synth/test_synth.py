"""Tests of the synthetic world: determinism, nuScenes schema, ground truth, routes, conditions."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from vobench import geometry
from vobench.errors import ConfigError
from vobench.synth import build_scene, generate
from vobench.synth.render import CHANNELS, FIRE_OFFSETS_US
from vobench.synth.route import MAX_SPEED, plan_route
from vobench.synth.scene import frame_grid_us, make_scene, render_image
from vobench.synth.writer import route_splits

TINY = dict(routes=2, frames=12, size=(32, 96), conditions=("day", "night"), seed=7)
N_SCENES = TINY["routes"] * len(TINY["conditions"])
TOKEN = re.compile(r"^[0-9a-f]{32}$")
# key order of the real nuScenes records (v1.0 schema)
KEYS = {
    "scene": ["token", "log_token", "nbr_samples", "first_sample_token", "last_sample_token", "name", "description"],
    "sample": ["token", "timestamp", "prev", "next", "scene_token"],
    "sample_data": ["token", "sample_token", "ego_pose_token", "calibrated_sensor_token", "timestamp", "fileformat",
                    "is_key_frame", "height", "width", "filename", "prev", "next"],
    "ego_pose": ["token", "timestamp", "rotation", "translation"],
    "calibrated_sensor": ["token", "sensor_token", "translation", "rotation", "camera_intrinsic"],
    "sensor": ["token", "channel", "modality"],
    "log": ["token", "logfile", "vehicle", "date_captured", "location"],
}
REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "nuscenes" / "scene-0061-first-sample"


def _tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("synth") / "ds", workers=1, progress=False, **TINY)


def _tables(root):
    return {t: json.loads((root / "v1.0-synth" / f"{t}.json").read_text()) for t in KEYS}


def test_deterministic_whatever_the_workers(tiny, tmp_path):
    other = generate(tmp_path / "ds2", workers=2, progress=False, **TINY)
    assert _tree_hash(tiny) == _tree_hash(other)
    changed = generate(tmp_path / "ds3", workers=1, progress=False, **{**TINY, "seed": 8})
    assert _tree_hash(changed) != _tree_hash(tiny)


def test_tables_follow_the_real_schema(tiny):
    tables = _tables(tiny)
    for name, keys in KEYS.items():
        assert tables[name], name
        for row in tables[name]:
            assert list(row) == keys, name
            assert TOKEN.match(row["token"])
        text = (tiny / "v1.0-synth" / f"{name}.json").read_text()
        assert text == json.dumps(tables[name], indent=0) and not text.endswith("\n")
    if REAL.is_dir():  # the real records have the same key order where the excerpt has the fields
        for name in ("sensor", "calibrated_sensor", "ego_pose"):
            real = json.loads((REAL / "v1.0-test" / f"{name}.json").read_text())[0]
            assert list(real) == KEYS[name]
    assert {s["channel"] for s in tables["sensor"]} == set(CHANNELS)
    for cs in tables["calibrated_sensor"]:
        q = np.array(cs["rotation"])
        assert abs(np.linalg.norm(q) - 1) < 1e-12 and len(cs["camera_intrinsic"]) == 3


def test_timing_chains_and_poses(tiny):
    t = _tables(tiny)
    sd_by_tok = {r["token"]: r for r in t["sample_data"]}
    ego = {r["token"]: r for r in t["ego_pose"]}
    sample = {r["token"]: r for r in t["sample"]}
    chan = {c["token"]: {s["token"]: s["channel"] for s in t["sensor"]}[c["sensor_token"]]
            for c in t["calibrated_sensor"]}
    grid = frame_grid_us(TINY["frames"])
    assert list(np.diff(grid[:7])) == [100_000, 100_000, 50_000, 100_000, 100_000, 50_000]
    for scene in t["scene"]:
        # samples: a 2 Hz chain from first to last
        s, keys = sample[scene["first_sample_token"]], []
        while True:
            keys.append(s["timestamp"])
            if not s["next"]:
                break
            assert sample[s["next"]]["prev"] == s["token"]
            s = sample[s["next"]]
        assert s["token"] == scene["last_sample_token"] and len(keys) == scene["nbr_samples"]
        assert np.all(np.diff(keys) == 500_000)
        for ch in CHANNELS:
            first = [r for r in t["sample_data"] if r["prev"] == "" and chan[r["calibrated_sensor_token"]] == ch
                     and sample[r["sample_token"]]["scene_token"] == scene["token"]]
            assert len(first) == 1 and first[0]["is_key_frame"]
            chainl, r = [], first[0]
            while True:
                chainl.append(r)
                assert ego[r["ego_pose_token"]]["timestamp"] == r["timestamp"] and r["ego_pose_token"] == r["token"]
                assert r["filename"].startswith("samples/" if r["is_key_frame"] else "sweeps/")
                assert (tiny / r["filename"]).is_file() and f"__{ch}__{r['timestamp']}.jpg" in r["filename"]
                if not r["next"]:
                    break
                assert sd_by_tok[r["next"]]["prev"] == r["token"]
                r = sd_by_tok[r["next"]]
            ts = np.array([c["timestamp"] for c in chainl])
            # every frame sits on the grid plus this camera's firing delay (+- 0.4 ms jitter)
            rel = ts - keys[0] - FIRE_OFFSETS_US[ch]
            on_grid = np.abs(rel[:, None] - grid[None, :]).min(axis=1)
            assert on_grid.max() <= 400
            key_ts = ts[[c["is_key_frame"] for c in chainl]]
            assert np.abs(key_ts - np.array(keys) - FIRE_OFFSETS_US[ch]).max() <= 400
            assert len(key_ts) == len(keys)


def test_ground_truth_is_the_rendered_trajectory(tiny):
    t = _tables(tiny)
    scene_of = {s["token"]: s["scene_token"] for s in t["sample"]}
    idx_of = {s["token"]: int(s["name"].split("-")[1]) - 1 for s in t["scene"]}
    ego = {r["token"]: r for r in t["ego_pose"]}
    for i in range(N_SCENES):
        scene = build_scene(TINY["seed"], i, TINY["conditions"], TINY["frames"], TINY["size"])
        rows = [ego[sd["ego_pose_token"]] for sd in t["sample_data"] if idx_of[scene_of[sd["sample_token"]]] == i]
        ts = np.array([r["timestamp"] for r in rows])
        stored = geometry.poses_from_translation_quat_wxyz(np.array([r["translation"] for r in rows]),
                                                           np.array([r["rotation"] for r in rows]))
        assert np.abs(stored - scene.ego_poses_us(ts)).max() < 1e-9
        tum = np.loadtxt(tiny / "ground_truth" / f"{scene.name}.txt")
        assert np.allclose(tum[:, 0], np.unique(ts) * 1e-6, rtol=0, atol=1e-6)


def test_routes_are_varied_and_physical():
    signs, stopped, vmax = set(), False, 0.0
    for i in range(10):
        r = plan_route(np.random.default_rng([3, i]), 20.0)
        t = np.linspace(0, 20.0, 2001)
        s, v, a = r.kinematics(t)
        signs |= set(r.turn_signs)
        stopped |= bool(np.any(v < 1e-6)) and any(m == "stop" for _, m in r.maneuvers)
        vmax = max(vmax, v.max())
        assert np.all(np.diff(s) >= -1e-9) and np.abs(a).max() < 3.5
        P = r.poses_at(t)
        speed = np.linalg.norm(np.diff(P[:, :2, 3], axis=0), axis=1) / 0.01
        assert np.abs(speed - 0.5 * (v[1:] + v[:-1])).max() < 0.01  # the pose moves at the planned speed
        yaw_rate = np.diff(np.unwrap(geometry.matrix_to_euler_rpy(P[:, :3, :3])[:, 2])) / 0.01
        assert np.abs(np.diff(yaw_rate)).max() < 0.1  # smooth: no yaw-rate jumps
        rp = geometry.matrix_to_euler_rpy(P[:, :3, :3])[:, :2]
        assert np.abs(rp).max() < np.radians(3)  # small suspension pitch/roll
    assert signs == {-1, 1} and stopped and 10.0 < vmax <= MAX_SPEED + 1e-9 <= 17.0


def test_route_splits_keep_every_render_of_a_route_together():
    by_route = {r: [f"scene-{3 * r + c:04d}" for c in range(3)] for r in range(30)}
    sp = route_splits(by_route)
    assert sorted(sum(sp.values(), [])) == sorted(sum(by_route.values(), []))
    assert [len(sp[k]) // 3 for k in ("train", "val", "test")] == [14, 4, 12]  # the default study's routes
    where = {n: k for k, names in sp.items() for n in names}
    for names in by_route.values():
        assert len({where[n] for n in names}) == 1
    assert [len(route_splits({0: ["a"], 1: ["b"]})[k]) for k in ("train", "val", "test")] == [1, 0, 1]


def _orb(img):
    return len(cv2.ORB_create(nfeatures=100000).detect(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), None))


def test_conditions_change_image_statistics_physically():
    size = (72, 128)
    stats, night_cams = {}, {}
    for cond in ("day", "rain", "night"):
        sc = make_scene(11, 0, cond, 13, size)  # the same route under each condition
        per_cam = []
        for cam in sc.rig:  # mean over the rig: the front camera alone sees the headlights at night
            img = render_image(sc, cam, int(sc.camera_us[cam.channel][6]), 6)
            g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
            per_cam.append((g.mean(), g.std(), _orb(img)))
            if cond == "night":
                night_cams[cam.channel] = g.mean()
        stats[cond] = np.mean(per_cam, axis=0)
    day, rain, night = stats["day"], stats["rain"], stats["night"]
    assert night[0] < 0.6 * day[0]  # night is darker
    assert night[2] < day[2]  # ... and has fewer corners
    assert rain[1] > 0.6 * day[1]  # wet, overcast streets keep their contrast (no grey veil)
    assert min(night_cams.values()) < 0.6 * day[0]  # every camera is darker at night


def test_headlights_light_the_road_ahead_only():
    from vobench.synth.render import radiance, trace

    sc = make_scene(11, 0, "night", 13, (72, 128))
    t = int(sc.camera_us["CAM_FRONT"][6])
    T_we = sc.ego_poses_us([t])[0]
    world = sc.world_at(t)
    for cam in sc.rig:
        hits = trace(world, T_we @ cam.T_ego_cam, cam.K, cam.size)
        lit = radiance(world, hits, sc.lighting, ego_pose=T_we)
        dark = radiance(world, hits, sc.lighting, ego_pose=None)  # no ego pose: no headlights
        if cam.channel == "CAM_BACK":
            assert np.array_equal(lit, dark)  # the beams point forward
        if cam.channel == "CAM_FRONT":
            # the road 5-15 m ahead gains the luminance of asphalt (albedo ~0.1) under the ~10-30 lux
            # of a real low beam: ~0.1-1.5 cd/m2 (a beam ten times too strong would give ~5-15)
            from vobench.synth.conditions import CD_M2_PER_UNIT

            h, w = cam.size
            road = (hits.surface == 0).reshape(h, w) & (hits.depth.reshape(h, w) > 5) & (hits.depth.reshape(h, w) < 15)
            road[:, : w // 3] = road[:, 2 * w // 3:] = False
            added = (lit - dark).mean(axis=2)[road] * CD_M2_PER_UNIT
            assert road.sum() > 20 and 0.1 < added.mean() < 1.5


def test_bad_arguments(tmp_path):
    with pytest.raises(ConfigError):
        generate(tmp_path / "x", routes=1, frames=4, size=(32, 96), conditions="day,snow", progress=False)
    (tmp_path / "y").mkdir()
    (tmp_path / "y" / "precious.txt").write_text("keep")
    with pytest.raises(ConfigError):
        generate(tmp_path / "y", routes=1, frames=4, size=(32, 96), progress=False)


def test_value_noise_is_the_smoothstep_blend_of_lattice_hashes():
    from vobench.synth.textures import _hash, _value_noise

    rng = np.random.default_rng(0)
    x, y = rng.uniform(-700, 700, (2, 5000)).astype(np.float32)
    ix, iy = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    tx, ty = x - np.floor(x), y - np.floor(y)
    tx, ty = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
    a, b, c, d = (_hash(ix + i, iy + j, 5) for i, j in ((0, 0), (1, 0), (0, 1), (1, 1)))
    ref = a * (1 - tx) * (1 - ty) + b * tx * (1 - ty) + c * (1 - tx) * ty + d * tx * ty
    assert np.abs(_value_noise(x, y, 5) - ref).max() < 1e-5
    assert 0.0 <= _value_noise(x, y, 5).min() and _value_noise(x, y, 5).max() < 1.0


def test_lens_drops_change_only_their_neighbourhood():
    from vobench.synth.conditions import LensWeather, apply_lens_weather

    img = np.random.default_rng(1).random((48, 144, 3)).astype(np.float32)
    none = LensWeather(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    assert apply_lens_weather(img, none, 1.0) is img
    # a drop's stored centre is offset by one radius (it enters from above the frame): image centre (40, 20)
    out = apply_lens_weather(img, LensWeather(np.array([[40.0, 28.0]]), np.array([8.0]), np.array([0.0])), 0.0)
    yy, xx = np.mgrid[0:48, 0:144]
    far = np.hypot(xx - 40.0, yy - 20.0) > 1.6 * 8.0  # the defocused edge ends at 1.5 r
    assert np.array_equal(out[far], img[far])  # the rest of the image is untouched
    assert np.abs(out[~far] - img[~far]).mean() > 0.05  # the drop refracts what is behind it


def test_manifest_is_written_last(tmp_path, monkeypatch):
    from vobench.synth import writer

    written = []
    for name in ("atomic_write_bytes", "atomic_write_text"):
        real = getattr(writer, name)
        monkeypatch.setattr(writer, name,
                            lambda path, data, _real=real: written.append(Path(path)) or _real(path, data))
    root = generate(tmp_path / "ds", routes=1, frames=4, size=(32, 96), progress=False)
    assert written[-1] == root / "vobench_synth.json"
    assert any(p.suffix == ".jpg" for p in written)  # images went through the atomic writer too
    assert {p.name for p in written[:-1]} >= {f"{t}.json" for t in writer.TABLES}
    assert written.count(root / "vobench_synth.json") == 1


def test_partial_output_is_rendered_again(tiny, tmp_path):
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(tiny, root)
    (root / "vobench_synth.json").unlink()  # a render killed before its manifest
    stray = root / "samples" / "CAM_FRONT" / "left_over.jpg"
    stray.write_bytes(b"half a jpeg")
    (root / "v1.0-synth" / "scene.json").write_text("[")
    assert generate(root, workers=1, progress=False, **TINY) == root
    assert not stray.exists() and _tree_hash(root) == _tree_hash(tiny)
    # anything else in the folder still makes it refuse
    (root / "vobench_synth.json").unlink()
    (root / "notes.txt").write_text("keep")
    with pytest.raises(ConfigError, match="not a vobench synthetic dataset"):
        generate(root, workers=1, progress=False, **TINY)
