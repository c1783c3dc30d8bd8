"""The nuScenes-layout reader on a hand-written miniature folder and on the real excerpt."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from nuscenes_fixture import CAMERAS, SCENES, build_mini_nuscenes, token
from scipy.spatial.transform import Rotation

from vobench.data import open_dataset, synchronise
from vobench.data.base import IMAGE_CACHE, load_image, scale_intrinsics
from vobench.data.nuscenes import NuScenes, iter_json_array
from vobench.errors import ConfigError, DataError


def _wxyz_to_matrix(q):
    w, x, y, z = q
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def edit_table(root, name, fn, version="v1.0-mini"):
    path = root / version / f"{name}.json"
    rows = json.loads(path.read_text())
    rows = fn(rows) or rows
    path.write_text(json.dumps(rows, indent=0))


# ------------------------------------------------------------------------------- structure
def test_open_detects_version_and_cameras(mini_ns):
    root, _ = mini_ns
    ds = open_dataset(root)
    assert isinstance(ds, NuScenes) and ds.kind == "nuscenes" and ds.version == "v1.0-mini"
    assert ds.camera_channels == CAMERAS  # LIDAR_TOP is not a camera
    assert ds.sequence_names() == list(SCENES)
    assert ds.problems == []
    # the version folder itself works too
    assert open_dataset(root / "v1.0-mini").sequence_names() == list(SCENES)


def test_frame_counts_chains_and_timestamps(mini_ns):
    root, truth = mini_ns
    ds = open_dataset(root)
    for name, scene in truth["scenes"].items():
        seq = ds.sequence(name)
        assert list(seq.cameras) == list(CAMERAS)
        for ch, cam in scene["cameras"].items():
            stream = seq.camera(ch)
            assert len(stream) == len(cam["tokens"])
            assert [str(p.relative_to(root)) for p in stream.image_paths] == cam["filenames"]
            np.testing.assert_array_equal(stream.timestamps, np.asarray(cam["timestamps_us"]) * 1e-6)
            np.testing.assert_array_equal(stream.is_key_frame, cam["is_key_frame"])
            assert stream.image_size == (18, 32)
    counts = {ch: len(s) for ch, s in ds.sequence("scene-0061").cameras.items()}
    # 3 keyframes, 5 sweeps between each pair; CAM_BACK lost one sweep, CAM_FRONT_RIGHT two
    assert counts == {"CAM_FRONT": 13, "CAM_FRONT_RIGHT": 11, "CAM_BACK_RIGHT": 13, "CAM_BACK": 12,
                      "CAM_BACK_LEFT": 13, "CAM_FRONT_LEFT": 13}
    front = ds.sequence("scene-0061").camera()
    assert front.is_key_frame.sum() == 3
    steps = np.diff(front.timestamps)
    np.testing.assert_allclose(np.sort(np.unique(np.round(steps, 4))), [0.05, 0.1])  # 50 ms grid


def test_poses_equal_what_was_written(mini_ns):
    root, truth = mini_ns
    ds = open_dataset(root)
    for name, scene in truth["scenes"].items():
        seq = ds.sequence(name)
        for ch, cam in scene["cameras"].items():
            stream = seq.camera(ch)
            np.testing.assert_allclose(stream.ego_poses.positions, cam["translations"], atol=1e-9, rtol=0)
            expected_r = np.stack([_wxyz_to_matrix(q) for q in cam["quats_wxyz"]])
            np.testing.assert_allclose(stream.ego_poses.rotations, expected_r, atol=1e-9, rtol=0)
            np.testing.assert_allclose(stream.T_vehicle_camera[:3, 3], cam["cs_translation"], atol=1e-12)
            np.testing.assert_allclose(stream.T_vehicle_camera[:3, :3], _wxyz_to_matrix(cam["cs_rotation_wxyz"]),
                                       atol=1e-9)
            np.testing.assert_array_equal(stream.intrinsics, cam["intrinsic"])
            # world <- camera = world <- vehicle @ vehicle <- camera
            cam_traj = stream.camera_trajectory()
            np.testing.assert_allclose(cam_traj.poses[0], stream.ego_poses.poses[0] @ stream.T_vehicle_camera,
                                       atol=1e-12)
        assert seq.groundtruth.frame == "world<-vehicle"
        assert len(seq.groundtruth) == len(seq.camera("CAM_FRONT"))


def test_extrinsic_points_cameras_outwards(mini_ns):
    root, _ = mini_ns
    seq = open_dataset(root).sequence("scene-0061")
    # camera z axis (optical axis) in the vehicle frame: front camera looks along +x, back along -x
    np.testing.assert_allclose(seq.camera("CAM_FRONT").T_vehicle_camera[:3, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(seq.camera("CAM_BACK").T_vehicle_camera[:3, 2], [-1, 0, 0], atol=1e-12)


def test_conditions_and_official_splits(mini_ns):
    root, _ = mini_ns
    ds = open_dataset(root)
    conds = {n: ds.sequence(n).condition for n in ds.sequence_names()}
    # "train station" is not rain, "drain" is not rain; night wins
    assert conds == {"scene-0061": "day", "scene-0103": "rain", "scene-0553": "night"}
    # in a v1.0-mini folder the mini lists apply (scene-0553 is mini_train although official val)
    assert [ds.sequence(n).split for n in ds.sequence_names()] == ["mini_train", "mini_val", "mini_train"]
    assert ds.sequence_names("mini_train") == ["scene-0061", "scene-0553"]
    assert ds.sequence_names("val") == ["scene-0103", "scene-0553"]
    assert ds.sequence_names("test") == []
    with pytest.raises(ConfigError, match="unknown split 'nope'"):
        ds.sequence_names("nope")


def test_custom_split_file_takes_precedence(tmp_path):
    build_mini_nuscenes(tmp_path, version="v1.0-synth",
                        splits={"_comment": "synthetic", "train": ["scene-0061"], "night_test": ["scene-0553"]})
    ds = open_dataset(tmp_path)
    assert ds.sequence_names("train") == ["scene-0061"]
    assert ds.sequence_names("night_test") == ["scene-0553"]
    assert ds.sequence_names("val") == ["scene-0103", "scene-0553"]  # official fallback
    assert ds.sequence("scene-0061").split == "train"
    assert ds.sequence("scene-0553").split == "night_test"
    assert ds.sequence("scene-0103").split == "val"  # not in the file: official list
    assert "night_test" in ds.split_names()


def test_drop_static_scenes(mini_ns):
    root, _ = mini_ns
    ds = open_dataset(root)
    lengths = {s.name: s.groundtruth.path_length() for s in ds.sequences(drop_static=False)}
    assert lengths["scene-0553"] < 1.0 and lengths["scene-0061"] > 10.0 and lengths["scene-0103"] > 10.0
    assert [s.name for s in ds.sequences()] == ["scene-0061", "scene-0103"]  # the protocol is the default
    assert [s.name for s in ds.sequences(drop_static=True)] == ["scene-0061", "scene-0103"]
    assert [s.name for s in ds.sequences(drop_static=True, min_path_length=12.5)] == ["scene-0103"]


# ------------------------------------------------------------------------------- synchronise
def _brute_force_nearest(ref_t, t, max_diff):
    out = []
    for r in ref_t:
        d = np.abs(t - r)
        k = int(np.argmin(d))  # first minimum = the earlier frame on a tie
        out.append(k if d[k] <= max_diff else -1)
    return np.array(out)


def test_synchronise_matches_brute_force(mini_ns):
    root, _ = mini_ns
    seq = open_dataset(root).sequence("scene-0061")
    for max_diff in (0.02, 0.05, 0.3):
        ref_t, idx = synchronise(seq, max_diff=max_diff)
        np.testing.assert_array_equal(ref_t, seq.camera().timestamps)  # reference frames never dropped
        for ch, stream in seq.cameras.items():
            np.testing.assert_array_equal(idx[ch], _brute_force_nearest(ref_t, stream.timestamps, max_diff))
    ref_t, idx = synchronise(seq)
    np.testing.assert_array_equal(idx["CAM_FRONT"], np.arange(13))
    # front-right lost its frames 3 and 8: the front frame 8 has no partner within 50 ms
    assert idx["CAM_FRONT_RIGHT"][8] == -1 and (idx["CAM_FRONT_RIGHT"] >= 0).sum() == 12
    assert idx["CAM_BACK"][2] == -1


# ------------------------------------------------------------------------------- images
def test_images_resize_cache_and_scaled_intrinsics(tmp_path):
    # A blob at the projection of a 3-D point must stay at the projection with the scaled K.
    k = np.array([[300.0, 0.0, 159.3], [0.0, 310.0, 91.7], [0.0, 0.0, 1.0]])
    point = np.array([0.4, -0.2, 3.0])
    uv = (k @ point)[:2] / point[2]
    yy, xx = np.mgrid[0:180, 0:320]
    blob = np.exp(-((xx - uv[0]) ** 2 + (yy - uv[1]) ** 2) / (2 * 6.0 ** 2))
    path = tmp_path / "blob.png"
    cv2.imwrite(str(path), np.round(255 * blob).astype(np.uint8))
    small = load_image(path, size=(45, 80), gray=True).astype(np.float64)
    ys, xs = np.mgrid[0:45, 0:80]
    centroid = np.array([(small * xs).sum(), (small * ys).sum()]) / small.sum()
    k_small = scale_intrinsics(k, (180, 320), (45, 80))
    expected = (k_small @ point)[:2] / point[2]
    np.testing.assert_allclose(centroid, expected, atol=0.05)

    IMAGE_CACHE.clear()
    a = load_image(path, size=(45, 80), cache=True)
    hits = IMAGE_CACHE.hits
    b = load_image(path, size=(45, 80), cache=True)
    assert b is a and IMAGE_CACHE.hits == hits + 1 and not b.flags.writeable
    assert a.shape == (45, 80, 3)


def test_stream_image_decodes_lazily(mini_ns):
    root, _ = mini_ns
    stream = open_dataset(root).sequence("scene-0103").camera("CAM_BACK")
    img = stream.image(4)
    assert img.shape == (18, 32, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img, cv2.cvtColor(cv2.imread(str(stream.image_paths[4])), cv2.COLOR_BGR2RGB))
    np.testing.assert_allclose(stream.intrinsics_at((9, 16)), scale_intrinsics(stream.intrinsics, (18, 32), (9, 16)))


# ------------------------------------------------------------------------------- JSON streaming
@pytest.mark.parametrize("chunk", [5, 97, 1 << 20])
def test_streaming_parser_equals_json_load(mini_ns, chunk):
    root, _ = mini_ns
    path = root / "v1.0-mini" / "sample_data.json"
    assert list(iter_json_array(path, chunk_chars=chunk)) == json.loads(path.read_text())


def test_streaming_parser_rejects_bad_json(tmp_path):
    path = tmp_path / "t.json"
    path.write_text('[\n{"a": 1},\n{"a": 2,,}\n]')
    with pytest.raises(DataError, match=r"t\.json: invalid JSON in record 1"):
        list(iter_json_array(path, chunk_chars=4))
    path.write_text('[{"a": 1}, {"a": 2')
    with pytest.raises(DataError, match="t.json"):
        list(iter_json_array(path))
    path.write_text('{"a": 1}')
    with pytest.raises(DataError, match="expected a JSON array"):
        list(iter_json_array(path))
    path.write_text('[]')
    assert list(iter_json_array(path)) == []


# ------------------------------------------------------------------------------- bad input
def test_missing_table(fresh_ns):
    root, _ = fresh_ns
    (root / "v1.0-mini" / "ego_pose.json").unlink()
    with pytest.raises(DataError, match=r"missing table\(s\) ego_pose\.json"):
        open_dataset(root)


def test_dangling_ego_pose_token(fresh_ns):
    root, truth = fresh_ns
    victim = truth["scenes"]["scene-0103"]["cameras"]["CAM_BACK"]["tokens"][5]
    edit_table(root, "ego_pose", lambda rows: [r for r in rows if r["token"] != victim])
    ds = open_dataset(root)
    assert any(victim in p for p in ds.problems)
    ds.sequence("scene-0061")  # other scenes still read
    with pytest.raises(DataError, match=f"ego_pose_token {victim}"):
        ds.sequence("scene-0103")


def test_dangling_next_token(fresh_ns):
    root, truth = fresh_ns
    tokens = truth["scenes"]["scene-0061"]["cameras"]["CAM_FRONT"]["tokens"]
    bogus = "0" * 32

    def cut(rows):
        for r in rows:
            if r["token"] == tokens[4]:
                r["next"] = bogus
    edit_table(root, "sample_data", cut)
    with pytest.raises(DataError, match=f"record {tokens[4]}: next token {bogus} not found"):
        open_dataset(root).sequence("scene-0061")


def test_chain_leaving_scene_is_cut(fresh_ns):
    root, truth = fresh_ns
    a = truth["scenes"]["scene-0061"]["cameras"]["CAM_FRONT"]["tokens"]
    b = truth["scenes"]["scene-0103"]["cameras"]["CAM_FRONT"]["tokens"]

    def link(rows):
        for r in rows:
            if r["token"] == a[-1]:
                r["next"] = b[0]
    edit_table(root, "sample_data", link)
    seq = open_dataset(root).sequence("scene-0061")
    assert len(seq.camera()) == len(a)  # the guard stops at the scene boundary


def test_missing_and_corrupt_image(fresh_ns):
    root, truth = fresh_ns
    stream = open_dataset(root).sequence("scene-0061").camera("CAM_FRONT_LEFT")
    stream.image_paths[2].unlink()
    with pytest.raises(DataError, match=r"CAM_FRONT_LEFT__\d+\.jpg: image file not found"):
        stream.image(2)
    stream.image_paths[3].write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    with pytest.raises(DataError, match="cannot decode image"):
        stream.image(3)


def test_non_camera_channel(mini_ns):
    root, _ = mini_ns
    ds = open_dataset(root)
    with pytest.raises(DataError, match="'LIDAR_TOP' is a lidar sensor, not a camera"):
        ds.sequence("scene-0061", cameras=["CAM_FRONT", "LIDAR_TOP"])
    with pytest.raises(DataError, match="no camera 'LIDAR_TOP'"):
        ds.sequence("scene-0061").camera("LIDAR_TOP")
    seq = ds.sequence("scene-0061", cameras=["CAM_BACK"])
    assert list(seq.cameras) == ["CAM_BACK"] and seq.default_camera == "CAM_BACK"


def test_empty_scene_and_unknown_scene(fresh_ns):
    root, _ = fresh_ns
    empty_tok = token("scene", "scene-0999")

    def add(rows):
        rows.append({"token": empty_tok, "log_token": rows[0]["log_token"], "nbr_samples": 0,
                     "first_sample_token": "", "last_sample_token": "", "name": "scene-0999",
                     "description": "nothing"})
    edit_table(root, "scene", add)
    ds = open_dataset(root)
    with pytest.raises(DataError, match=f"scene scene-0999 \\(token {empty_tok}\\) is empty"):
        ds.sequence("scene-0999")
    with pytest.raises(DataError, match="no scene 'scene-4242'"):
        ds.sequence("scene-4242")


def test_several_versions_need_a_choice(mini_ns, tmp_path):
    build_mini_nuscenes(tmp_path, version="v1.0-mini")
    build_mini_nuscenes(tmp_path, version="v1.0-other", n_samples=2)
    with pytest.raises(DataError, match=r"several version folders \(v1\.0-mini, v1\.0-other\)"):
        open_dataset(tmp_path)
    ds = open_dataset(tmp_path, version="v1.0-other")
    assert len(ds.sequence("scene-0061").camera()) == 7


# ------------------------------------------------------------------------------- real excerpt
def test_real_excerpt_records(shared_data):
    root = shared_data / "nuscenes" / "scene-0061-first-sample"
    if not root.is_dir():
        pytest.skip(f"{root} is absent")
    ds = open_dataset(root)
    assert ds.version == "v1.0-test" and ds.problems == []
    seq = ds.sequence("scene-0061")
    assert {ch: len(s) for ch, s in seq.cameras.items()} == {ch: 1 for ch in CAMERAS}
    records = {r["token"]: r for r in json.loads((root / "v1.0-test" / "calibrated_sensor.json").read_text())}
    sd = {r["filename"].split("/")[1]: r for r in json.loads((root / "v1.0-test" / "sample_data.json").read_text())}
    egos = {r["token"]: r for r in json.loads((root / "v1.0-test" / "ego_pose.json").read_text())}
    for ch, stream in seq.cameras.items():
        cs = records[sd[ch]["calibrated_sensor_token"]]
        np.testing.assert_allclose(stream.T_vehicle_camera[:3, :3], _wxyz_to_matrix(cs["rotation"]), atol=1e-12)
        np.testing.assert_allclose(stream.intrinsics, cs["camera_intrinsic"])
        ego = egos[sd[ch]["ego_pose_token"]]
        np.testing.assert_allclose(stream.ego_poses.positions[0], ego["translation"], atol=1e-9)
        np.testing.assert_allclose(stream.ego_poses.rotations[0], _wxyz_to_matrix(ego["rotation"]), atol=1e-12)
        assert stream.timestamps[0] == sd[ch]["timestamp"] * 1e-6 and stream.image_size == (900, 1600)
    # w,x,y,z read in the right order: the front camera looks forward (+x), the vehicle is upright
    front = seq.camera("CAM_FRONT")
    assert front.T_vehicle_camera[0, 2] > 0.99
    assert front.ego_poses.rotations[0][2, 2] > 0.99
    # the intrinsics are for 1600x900: the principal point is near the image centre
    assert abs(front.intrinsics[0, 2] - 800) < 30 and abs(front.intrinsics[1, 2] - 450) < 50
    assert front.image(0, size=(90, 160)).shape == (90, 160, 3)
