"""``vobench data check``: every problem of a broken folder is listed, clean folders pass."""

from __future__ import annotations

import json

import cv2
import numpy as np
from nuscenes_fixture import CAMERAS, SCENES, token
from test_nuscenes import edit_table

from vobench.cli import main
from vobench.data.check import check_dataset, check_image


def test_clean_folder_passes(mini_ns, capsys):
    root, truth = mini_ns
    assert main(["data", "check", str(root), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["kind"] == "nuscenes" and out["version"] == "v1.0-mini" and out["problems"] == []
    assert [s["name"] for s in out["scenes"]] == list(SCENES)
    assert [s["condition"] for s in out["scenes"]] == ["day", "rain", "night"]
    assert out["scenes"][0]["description"] == SCENES["scene-0061"][0]
    for s in out["scenes"]:
        assert s["cameras"] == {ch: len(truth["scenes"][s["name"]]["cameras"][ch]["tokens"]) for ch in CAMERAS}
    assert main(["data", "check", str(root)]) == 0
    table = capsys.readouterr().out
    assert "scene-0553  night" in table and "no problems found" in table


def test_all_problems_are_listed(fresh_ns, capsys):
    root, truth = fresh_ns
    cams = {n: s["cameras"] for n, s in truth["scenes"].items()}
    # images: one missing, one truncated, one of the wrong size
    missing = root / cams["scene-0061"]["CAM_FRONT"]["filenames"][2]
    missing.unlink()
    truncated = root / cams["scene-0061"]["CAM_BACK"]["filenames"][1]
    truncated.write_bytes(truncated.read_bytes()[:-40])
    wrong = root / cams["scene-0103"]["CAM_FRONT_LEFT"]["filenames"][0]
    wrong.write_bytes(cv2.imencode(".jpg", np.zeros((10, 10, 3), np.uint8))[1].tobytes())
    # references: a dangling ego pose, a dangling next, a chain into another scene
    ego_victim = cams["scene-0103"]["CAM_BACK"]["tokens"][5]
    edit_table(root, "ego_pose", lambda rows: [r for r in rows if r["token"] != ego_victim])
    cut_at = cams["scene-0103"]["CAM_FRONT"]["tokens"][6]
    leave_at = cams["scene-0553"]["CAM_FRONT_LEFT"]["tokens"][-1]
    gone = set(cams["scene-0553"]["CAM_BACK_RIGHT"]["tokens"])

    def breaks(rows):
        for r in rows:
            if r["token"] == cut_at:
                r["next"] = "f" * 32
            if r["token"] == leave_at:
                r["next"] = cams["scene-0061"]["CAM_FRONT_LEFT"]["tokens"][0]
        return [r for r in rows if r["token"] not in gone]  # scene-0553 loses a camera
    edit_table(root, "sample_data", breaks)
    edit_table(root, "scene", lambda rows: rows.append(
        {"token": token("scene", "scene-0999"), "log_token": rows[0]["log_token"], "nbr_samples": 0,
         "first_sample_token": "", "last_sample_token": "", "name": "scene-0999", "description": "empty"}))

    report = check_dataset(root)
    text = "\n".join(report.problems)
    assert f"{missing}: image file not found" in text
    assert f"{truncated}: truncated JPEG" in text
    assert f"{wrong}: image is 10x10, the table says 18x32" in text
    assert f"ego_pose_token {ego_victim}" in text
    assert f"record {cut_at}: next token {'f' * 32} not found" in text
    assert "scene scene-0103 CAM_FRONT: 6 frame(s) of the scene are not reached" in text
    assert f"scene scene-0553 CAM_FRONT_LEFT: chain leaves the scene at record {leave_at}" in text
    assert "scene scene-0553: no CAM_BACK_RIGHT frames" in text
    assert "scene scene-0999" in text and "is empty" in text
    assert len(report.scenes) == 4
    by_name = {s["name"]: s for s in report.scenes}
    assert by_name["scene-0103"]["cameras"]["CAM_FRONT"] == 7 and by_name["scene-0103"]["cameras"]["CAM_BACK"] == 0

    assert main(["data", "check", str(root), "--json"]) == 2
    out = json.loads(capsys.readouterr().out)
    assert out["problems"] == report.problems


def test_missing_tables_all_listed(fresh_ns, capsys):
    root, _ = fresh_ns
    for t in ("sensor", "sample"):
        (root / "v1.0-mini" / f"{t}.json").unlink()
    report = check_dataset(root)
    assert len(report.problems) == 2 and all("table missing" in p for p in report.problems)
    assert main(["data", "check", str(root)]) == 2
    assert "sensor.json: table missing" in capsys.readouterr().out


def test_deep_check_catches_undecodable_image(tmp_path):
    path = tmp_path / "x.png"
    good = cv2.imencode(".png", np.random.default_rng(0).integers(0, 255, (32, 32, 3)).astype(np.uint8))[1].tobytes()
    path.write_bytes(good)
    assert check_image(path, (32, 32), deep=True) is None
    # header and IEND intact, compressed pixel data destroyed: only the deep decode sees it
    bad = bytearray(good)
    start = good.find(b"IDAT") + 10
    bad[start:start + 50] = bytes(v ^ 0x55 for v in bad[start:start + 50])
    path.write_bytes(bytes(bad))
    assert check_image(path, (32, 32)) is None
    assert check_image(path, (32, 32), deep=True) == f"{path}: OpenCV cannot decode the image"
    path.write_bytes(b"garbage")
    assert "not a readable image" in check_image(path)


def test_kitti_check(shared_data, tmp_path, capsys):
    root = shared_data / "kitti"
    if (root / "sequences" / "06").is_dir():
        assert main(["data", "check", str(root), "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["kind"] == "kitti" and out["scenes"][0]["cameras"] == {"image_0": 51, "image_1": 51}
    # a broken KITTI folder: missing image_1 partner, short times, bad calib, all reported
    from test_kitti import make_sequence

    folder = make_sequence(tmp_path, "00", n=3, times="0.0\n", calib="P0: 1 2\n")
    (folder / "image_1" / "000002.png").unlink()
    report = check_dataset(tmp_path)
    text = "\n".join(report.problems)
    assert "calib.txt:1" in text and "1 timestamps for 3 images" in text and "without image_1" in text
