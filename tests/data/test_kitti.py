"""The KITTI odometry reader: the real sequence-06 excerpt and a hand-made test-set sequence."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vobench.data import detect_kind, open_dataset, synchronise
from vobench.data.kitti import KittiOdometry
from vobench.errors import ConfigError, DataError, FileFormatError

P0 = "7.070912e+02 0 6.018873e+02 0 0 7.070912e+02 1.831104e+02 0 0 0 1 0"
P1 = "7.070912e+02 0 6.018873e+02 -3.798145e+02 0 7.070912e+02 1.831104e+02 0 0 0 1 0"


@pytest.fixture
def kitti_excerpt(shared_data):
    root = shared_data / "kitti"
    if not (root / "sequences" / "06").is_dir():
        pytest.skip(f"{root}/sequences/06 is absent")
    return root


def make_sequence(root, name="11", n=4, poses=None, calib=None, times=None):
    folder = root / "sequences" / name
    for cam in ("image_0", "image_1"):
        (folder / cam).mkdir(parents=True, exist_ok=True)
        for k in range(n):
            cv2.imwrite(str(folder / cam / f"{k:06d}.png"), np.full((10, 24), 10 * k, np.uint8))
    (folder / "calib.txt").write_text(calib if calib is not None else f"P0: {P0}\nP1: {P1}\n")
    (folder / "times.txt").write_text(times if times is not None else "".join(f"{0.1 * k:e}\n" for k in range(n)))
    if poses is not None:
        (root / "poses").mkdir(exist_ok=True)
        (root / "poses" / f"{name}.txt").write_text(poses)
    return folder


def test_real_sequence_06(kitti_excerpt):
    ds = open_dataset(kitti_excerpt)
    assert ds.kind == "kitti" and detect_kind(kitti_excerpt) == "kitti"
    seq = ds.sequence("06")
    assert seq.dataset == "kitti" and seq.condition == "day" and seq.split == "train"
    assert list(seq.cameras) == ["image_0", "image_1"] and len(seq) == 51
    cam0, cam1 = seq.camera("image_0"), seq.camera("image_1")
    np.testing.assert_allclose(cam0.intrinsics, [[707.0912, 0, 601.8873], [0, 707.0912, 183.1104], [0, 0, 1]])
    assert cam0.image_size == (370, 1226) and cam0.image(0).shape == (370, 1226, 3)
    np.testing.assert_array_equal(cam0.T_vehicle_camera, np.eye(4))
    # image_1 sits b = 379.8145 / 707.0912 m to the right (+x) of camera 0
    np.testing.assert_allclose(cam1.T_vehicle_camera[:3, 3], [379.8145 / 707.0912, 0, 0], atol=1e-12)
    times = np.loadtxt(kitti_excerpt / "sequences" / "06" / "times.txt")
    np.testing.assert_array_equal(cam0.timestamps, times)
    # ground truth = rows 0..50 of the 1101-row pose file, camera 0 -> world
    rows = np.loadtxt(kitti_excerpt / "poses" / "06.txt")
    assert rows.shape[0] == 1101 and seq.flags["groundtruth_rows"] == 1101
    gt = seq.groundtruth
    np.testing.assert_allclose(gt.poses[:, :3, :], rows[:51].reshape(-1, 3, 4), atol=1e-12, rtol=0)
    np.testing.assert_allclose(gt.poses[0], np.eye(4), atol=1e-9)
    assert gt.positions[-1, 2] > 50  # camera z is forward: the car drives ~60 m ahead
    _, idx = synchronise(seq)
    np.testing.assert_array_equal(idx["image_1"], np.arange(51))


def test_open_dataset_signature_for_orb(kitti_excerpt):
    stream = open_dataset(str(kitti_excerpt)).sequence("06").camera()
    assert stream.image(10, gray=True).shape == (370, 1226)


def test_sequence_without_ground_truth(tmp_path):
    make_sequence(tmp_path, "11", n=4)
    ds = KittiOdometry(tmp_path)
    seq = ds.sequence("11")
    assert not seq.has_groundtruth and seq.groundtruth is None and seq.camera().ego_poses is None
    assert seq.split == "test" and ds.sequence_names("test") == ["11"] and ds.sequence_names("train") == []
    assert len(seq) == 4 and seq.camera().image(3, gray=True)[0, 0] == 30  # methods can still read it
    with pytest.raises(DataError, match="no ground-truth poses"):
        seq.camera().camera_trajectory()
    with pytest.raises(ConfigError, match="unknown KITTI split"):
        ds.sequence_names("val")


def test_bad_kitti_input(tmp_path):
    identity = "1 0 0 0 0 1 0 0 0 0 1 0\n"
    make_sequence(tmp_path, "00", n=3, poses=identity * 2)
    with pytest.raises(DataError, match=r"00\.txt: 2 pose rows for 3 images"):
        open_dataset(tmp_path).sequence("00")
    make_sequence(tmp_path, "01", n=3, calib=f"P0: {P0}\nP1: 1 2 3\n")
    with pytest.raises(FileFormatError, match=r"calib\.txt:2: expected 'NAME: 12 numbers'"):
        open_dataset(tmp_path).sequence("01")
    make_sequence(tmp_path, "02", n=3, times="0.0\n0.1\n")
    with pytest.raises(DataError, match=r"times\.txt: 2 timestamps for 3 images"):
        open_dataset(tmp_path).sequence("02")
    with pytest.raises(DataError, match="no such KITTI sequence"):
        open_dataset(tmp_path).sequence("42")


def test_detect_kind_rejects_other_folders(tmp_path):
    with pytest.raises(DataError, match="neither a nuScenes layout"):
        open_dataset(tmp_path)
    with pytest.raises(DataError, match="dataset folder not found"):
        open_dataset(tmp_path / "missing")
