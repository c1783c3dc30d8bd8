"""Official nuScenes split lists and split files."""

from __future__ import annotations

import json

import pytest

from vobench.data.splits import OFFICIAL_SPLITS, official_split_of, read_split_file
from vobench.errors import DataError


def test_official_split_sizes_and_disjointness():
    sizes = {k: len(v) for k, v in OFFICIAL_SPLITS.items()}
    assert sizes == {"train": 700, "val": 150, "test": 150, "mini_train": 8, "mini_val": 2,
                     "train_detect": 350, "train_track": 350}
    train, val, test = (set(OFFICIAL_SPLITS[k]) for k in ("train", "val", "test"))
    assert len(train | val | test) == 1000 and not (train & val) and not (train & test) and not (val & test)
    assert set(OFFICIAL_SPLITS["train_detect"]) | set(OFFICIAL_SPLITS["train_track"]) == train
    # mini_train holds two official val scenes (devkit fact)
    assert set(OFFICIAL_SPLITS["mini_train"]) & val == {"scene-0553", "scene-0796"}


def test_official_split_of():
    assert official_split_of("scene-0061") == "train"
    assert official_split_of("scene-0553") == "val"
    assert official_split_of("scene-0553", mini=True) == "mini_train"
    assert official_split_of("scene-0103", mini=True) == "mini_val"
    assert official_split_of("scene-9999") is None


def test_packaged_lists_equal_the_shared_copy(shared_data):
    path = shared_data / "nuscenes" / "splits.json"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    shared = json.loads(path.read_text())
    for k, names in OFFICIAL_SPLITS.items():
        assert list(names) == shared[k]


def test_split_file_validation(tmp_path):
    path = tmp_path / "vobench_splits.json"
    path.write_text(json.dumps({"_note": "x", "train": ["a", "b"], "test": []}))
    assert read_split_file(path) == {"train": ["a", "b"], "test": []}
    path.write_text(json.dumps({"train": "a"}))
    with pytest.raises(DataError, match="split 'train' must be a list"):
        read_split_file(path)
    path.write_text("[1, 2")
    with pytest.raises(DataError, match="not valid JSON"):
        read_split_file(path)


def test_split_file_train_val_test_must_be_disjoint(tmp_path):
    path = tmp_path / "vobench_splits.json"
    path.write_text(json.dumps({"train": ["a", "b", "c"], "val": ["b"], "test": ["c", "d"],
                                "night_test": ["a"]}))  # other splits may share scenes
    with pytest.raises(DataError) as info:
        read_split_file(path)
    msg = str(info.value)
    assert str(path) in msg and "b (train/val)" in msg and "c (train/test)" in msg
    assert "a (" not in msg and "d (" not in msg


def test_dataset_merged_splits_must_be_disjoint(tmp_path):
    from nuscenes_fixture import build_mini_nuscenes

    from vobench.data import open_dataset

    # the file overrides only "train"; the official "val" list (holding scene-0103) still applies
    build_mini_nuscenes(tmp_path, version="v1.0-synth", splits={"train": ["scene-0061", "scene-0103"]})
    with pytest.raises(DataError, match=r"vobench_splits.json: 1 scene\(s\).*scene-0103 \(train/val\)"):
        open_dataset(tmp_path)


def _hand_made_dataset():
    """An in-memory dataset: a parked car (8 m of jitter at most), a drive, a sequence without ground truth."""
    import numpy as np

    from vobench.data.base import CameraStream, Dataset, Sequence
    from vobench.trajectory import Trajectory

    def seq(name, step_m, gt=True, split="test"):
        t = np.arange(50) * 0.1
        poses = np.tile(np.eye(4), (50, 1, 1))
        poses[:, 0, 3] = np.cumsum(np.full(50, step_m))  # straight line, step_m per frame
        poses[:, 1, 3] = 0.05 * np.sin(np.arange(50))  # lateral jitter (a parked car's GPS noise)
        stream = CameraStream("CAM_FRONT", t, tuple(f"{name}/{k}.jpg" for k in range(50)), np.eye(3), (10, 10),
                              np.eye(4), Trajectory(poses, t) if gt else None)
        return Sequence(name, "nuscenes", {"CAM_FRONT": stream}, "CAM_FRONT", split=split)

    seqs = {"parked": seq("parked", 0.0), "creeping": seq("creeping", 0.1), "driving": seq("driving", 1.0),
            "no-gt": seq("no-gt", 0.0, gt=False)}

    class HandMade(Dataset):
        kind = "nuscenes"

        def sequence_names(self, split=None):
            return list(seqs)

        def sequence(self, name):
            return seqs[name]

    return HandMade(), seqs


def test_static_rule_on_hand_made_sequences():
    from vobench.data.splits import DEFAULT_MIN_PATH_LENGTH, drop_static, is_static

    ds, seqs = _hand_made_dataset()
    lengths = {n: s.groundtruth.path_length() for n, s in seqs.items() if s.groundtruth is not None}
    assert lengths["parked"] < 5.0 < lengths["creeping"] < DEFAULT_MIN_PATH_LENGTH < lengths["driving"]
    assert is_static(seqs["parked"]) and is_static(seqs["creeping"]) and not is_static(seqs["driving"])
    # the protocol is the default of Dataset.sequences; no ground truth: nothing to decide from, kept
    assert [s.name for s in ds.sequences("test")] == ["driving", "no-gt"]
    assert [s.name for s in ds.sequences("test", drop_static=False)] == list(seqs)
    assert [s.name for s in ds.sequences("test", min_path_length=lengths["creeping"] - 0.01)] == [
        "creeping", "driving", "no-gt"]
    assert drop_static(ds, list(seqs)) == (["driving", "no-gt"], ["parked", "creeping"])
