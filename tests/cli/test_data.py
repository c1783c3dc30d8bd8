"""``vobench data list``: every split with its size; an empty split exits 2 saying why (KITTI, small synthetic)."""

from __future__ import annotations

import pytest

from vobench.cli import main


@pytest.fixture(scope="module")
def three_scenes(tmp_path_factory):
    """A 3-scene synthetic set (one scene per condition): too small for a val or test split."""
    from vobench.synth import generate

    return generate(tmp_path_factory.mktemp("synth3") / "ds", routes=1, frames=4, size=(32, 96), workers=1,
                    progress=False)


def _listing(out: str) -> dict:
    return {split: int(n) for split, n in (line.split("\t") for line in out.strip().splitlines())}


def test_list_shows_every_split_and_size(capsys, three_scenes):
    assert main(["data", "list", str(three_scenes)]) == 0
    sizes = _listing(capsys.readouterr().out)
    assert sizes["train"] == 3 and sizes["val"] == 0 and sizes["test"] == 0 and sizes["all"] == 3
    assert main(["data", "list", str(three_scenes), "--split", "all"]) == 0
    assert len(capsys.readouterr().out.split()) == 3


@pytest.mark.parametrize("split", ["test", "val"])
def test_small_synthetic_split_says_too_small(capsys, three_scenes, split):
    assert main(["data", "list", str(three_scenes), "--split", split]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"split {split!r} holds no sequence" in err and "3 scenes (day 1, night 1, rain 1) is too small" in err
    assert "train (3)" in err and "all (3)" in err and "`--split all`" in err


def test_kitti_test_split_is_sequences_without_ground_truth(capsys, shared_data):
    kitti = shared_data / "kitti"
    if not (kitti / "sequences" / "06").is_dir():
        pytest.skip("KITTI excerpt not in the shared data")
    assert main(["data", "list", str(kitti)]) == 0
    assert _listing(capsys.readouterr().out) == {"test": 0, "train": 1, "all": 1}
    assert main(["data", "list", str(kitti), "--split", "test"]) == 2
    err = capsys.readouterr().err
    assert "test split is the sequences without ground truth (officially 11-21)" in err
    assert "(06) have a pose file" in err and "train (1), all (1)" in err and "`--split all`" in err
