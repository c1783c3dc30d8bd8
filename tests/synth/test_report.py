"""Tests of the realism report: each metric on constructed images with known answers, the real
frames' mapping to the synthetic view, the report on a tiny synthetic dataset, and the CLI."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from vobench.cli import main
from vobench.errors import DataError
from vobench.synth import generate
from vobench.synth.report import (
    METRICS,
    RealismReport,
    fit_to_view,
    format_report,
    frame_metrics,
    pair_tracking,
    realism_report,
    track_lengths,
)

TINY = dict(routes=2, frames=12, size=(32, 96), conditions=("day", "night"), seed=7)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("synth_report") / "ds", workers=1, progress=False, **TINY)


def _texture(h, w, seed=0, sigma=2.0):
    """Smooth random texture (uint8) with plenty of Shi-Tomasi corners."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)), (0, 0), sigma)
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img.astype(np.uint8)


def test_thirds_of_a_vertical_gradient():
    img = np.repeat(np.arange(90, dtype=np.uint8)[:, None], 60, axis=1)  # row r has grey r
    m = frame_metrics(img)
    assert (m["top"], m["middle"], m["bottom"]) == pytest.approx((14.5, 44.5, 74.5))
    assert m["mean"] == pytest.approx(44.5)
    assert m["contrast"] == pytest.approx(np.arange(90).std())


def test_dark_clipped_contrast_and_noise_of_flat_blocks():
    img = np.zeros((40, 80), np.uint8)
    img[:, 40:60] = 128
    img[:, 60:] = 255  # half black, a quarter mid grey, a quarter clipped
    m = frame_metrics(img)
    assert m["dark"] == 0.5 and m["clipped"] == 0.25
    assert m["contrast"] == pytest.approx(np.std([0, 0, 128, 255]))
    assert m["noise"] == 0.0  # a 3x3 median keeps straight edges
    noisy = np.clip(128 + np.random.default_rng(1).normal(0, 10, (200, 300)), 0, 255).astype(np.uint8)
    assert frame_metrics(noisy)["noise"] > 5


def test_gradient_histogram_and_high_frequency_ratio():
    ramp = np.repeat((5 * np.arange(48)).astype(np.uint8)[None, :], 30, axis=0)  # 5 DN per pixel
    m = frame_metrics(ramp)
    assert (m["grad2"], m["grad8"], m["grad32"]) == (1.0, 0.0, 0.0)
    assert m["hf"] == 0.0  # a linear ramp has no curvature
    # white noise of variance s2: the 4-neighbour Laplacian has variance 20 s2, the Sobel
    # gradient / 8 has 2 * 12 / 64 s2 per pixel: the ratio is 20 / 0.375 = 53.3
    noise = np.clip(128 + np.random.default_rng(2).normal(0, 20, (300, 400)), 0, 255).astype(np.uint8)
    assert frame_metrics(noise)["hf"] == pytest.approx(20 / 0.375, rel=0.03)
    # blurring removes high frequencies first
    assert frame_metrics(cv2.GaussianBlur(noise, (5, 5), 1.0))["hf"] < 0.3 * frame_metrics(noise)["hf"]


def test_corners_and_their_spatial_spread():
    img = np.zeros((64, 128), np.uint8)
    img[20:28, 36:44] = 255  # one square inside grid cell (row 1, column 2) of 4 x 8 cells of 16 x 16 px
    # softened: on a perfectly binary square the corner responses tie and non-maximum suppression drops them all
    m = frame_metrics(cv2.GaussianBlur(img, (3, 3), 0))
    assert m["fast"] >= 4 and m["fast_cells"] == 1 / 32
    assert frame_metrics(np.zeros((64, 128), np.uint8))["fast"] == 0
    tex = frame_metrics(_texture(96, 288, sigma=1.0))
    assert tex["fast_cells"] == 1.0 and tex["orb"] > 0


def test_klt_survives_a_pure_shift_and_not_a_new_image():
    big = _texture(140, 340)
    frames = [big[20 + k: 116 + k, 20 + 2 * k: 308 + 2 * k].copy() for k in range(6)]  # (dx, dy) = (2, 1) px per frame
    p = pair_tracking(frames[0], frames[1])
    assert p["corners"] > 100 and p["klt"] > 0.95 and p["fb_err"] < 0.05
    lengths = track_lengths(frames)
    assert np.median(lengths) == 5 and lengths.max() == 5
    other = pair_tracking(frames[0], _texture(96, 288, seed=5))
    assert other["klt"] < 0.3
    assert pair_tracking(np.zeros((40, 60), np.uint8), frames[0][:40, :60])["klt"] is None


def test_metrics_refuse_a_colour_image():
    with pytest.raises(ValueError, match="uint8 grey"):
        frame_metrics(np.zeros((10, 10, 3), np.uint8))


def test_fit_to_view_keeps_the_projection():
    """A bright dot drawn at the projection of a 3D point lands where the returned K projects it."""
    K = np.array([[707.0, 0, 601.9], [0, 707.0, 183.1], [0, 0, 1]])
    P = np.array([1.2, -0.4, 10.0])
    u, v = (K @ P)[:2] / P[2]
    yy, xx = np.mgrid[0:370, 0:1226]
    img = (250 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 6.0 ** 2))).astype(np.uint8)
    out, K2 = fit_to_view(img, (96, 288), 16 / 9, K=K)
    assert out.shape == (96, 288)
    w = out.astype(np.float64)
    yy2, xx2 = np.mgrid[0:96, 0:288]
    centroid = np.array([(w * xx2).sum(), (w * yy2).sum()]) / w.sum()
    assert centroid == pytest.approx((K2 @ P)[:2] / P[2], abs=0.3)


def test_fit_to_view_unsquashes_before_cropping():
    """A 2:1-stored 16:9 frame cropped to 3:1 keeps the central 1024/3 of its 576 true rows."""
    true = np.repeat(np.linspace(0, 255, 576)[:, None], 1024, axis=1)  # grey by true row
    squashed = cv2.resize(true, (1024, 512), interpolation=cv2.INTER_AREA).astype(np.uint8)
    out, _ = fit_to_view(squashed, (64, 192), 3.0, native_aspect=16 / 9)
    keep = 1024 / 3
    lo, hi = (576 - keep) / 2, (576 + keep) / 2
    assert out[0].mean() == pytest.approx(lo / 575 * 255, abs=2.5)
    assert out[-1].mean() == pytest.approx(hi / 575 * 255, abs=2.5)
    whole, _ = fit_to_view(squashed, (64, 114), 16 / 9, native_aspect=16 / 9)  # no crop at 16:9
    assert whole[0].mean() < 5 and whole[-1].mean() > 250


def test_report_on_a_tiny_synthetic_dataset(tiny, tmp_path):
    rep = realism_report(tiny, real_dir=tmp_path, window=4)
    assert rep.size == (32, 96) and rep.view_aspect == pytest.approx(16 / 9, rel=0.01)
    syn = [r for r in rep.rows if r.source == "synthetic"]
    assert {(r.condition, r.camera) for r in syn} >= {("day", "CAM_FRONT"), ("night", "all"), ("day", "all")}
    assert [r.condition for r in syn if r.camera == "all"] == ["day", "night"]
    front = rep.row("synthetic", "day", "CAM_FRONT")
    assert (front.n_images, front.n_pairs) == (8, 6)  # two scenes per condition, one window of 4 each
    assert rep.row("synthetic", "night", "all").n_images == 48
    assert set(front.values) == {k for k, _, _ in METRICS}
    assert front.values["klt"] is not None and 0 <= front.values["klt"] <= 1
    # the real references are absent here: skipped with a note each, no real rows
    assert len(rep.notes) == 3 and all(r.source == "synthetic" for r in rep.rows)
    (ratio,) = [q for q in rep.ratios if q.camera == "CAM_FRONT"]
    assert ratio.label == "synthetic night / synthetic day"
    night = rep.row("synthetic", "night", "CAM_FRONT").values
    assert ratio.values["mean"] == pytest.approx(night["mean"] / front.values["mean"])
    # the same seed gives the same report; the JSON form carries every row
    again = realism_report(tiny, real_dir=tmp_path, window=4)
    assert [r.values for r in again.rows] == [r.values for r in rep.rows]
    assert RealismReport.from_dict(json.loads(json.dumps(rep.to_dict()))) == rep
    # at most one scene per condition: half the frames, the same draw for the same seed
    one = realism_report(tiny, real_dir=tmp_path, window=4, max_scenes=1)
    assert one.row("synthetic", "day", "CAM_FRONT").n_images == 4
    assert one.to_dict()["rows"] == realism_report(tiny, real_dir=tmp_path, window=4, max_scenes=1).to_dict()["rows"]
    text = format_report(rep)
    assert "| synthetic | night | CAM_FRONT |" in text and "32x96" in text


def test_report_against_the_real_frames(tiny, shared_data):
    rep = realism_report(tiny, real_dir=shared_data, window=4)
    assert rep.notes == []
    assert {r.source for r in rep.rows} == {"synthetic", "nuscenes", "acdc", "kitti"}
    kitti = rep.row("kitti", "day", "cam0")
    assert kitti.n_pairs > 0 and 0.3 < kitti.values["klt"] <= 1 and kitti.values["track_len"] >= 1
    assert kitti.values["inliers"] == 0  # ORB's 31-px border leaves nothing of a 32-px-high image
    # the real night frame is darker than its daylight reference, mostly in its sky
    night, day = rep.row("acdc", "night", "front").values, rep.row("acdc", "day", "front").values
    assert night["dark"] > 0.2 > day["dark"] and night["top"] < 0.5 * day["top"]
    assert "real acdc: 1024x512" in format_report(rep)


def test_cli_report_writes_json_and_refuses_a_non_dataset(tiny, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["synth", "--report", str(tiny), "--report-window", "3", "--report-out", str(out), "--quiet",
                 "--real", str(tmp_path)]) == 0
    assert json.loads(out.read_text())["size"] == [32, 96]
    shown = capsys.readouterr().out
    assert "| synthetic | day | all |" in shown and "| synthetic | day | CAM_BACK |" not in shown
    assert main(["synth", "--report", str(tiny), "--report-window", "3", "--report-all-cameras", "--quiet",
                 "--real", str(tmp_path)]) == 0
    assert "| synthetic | day | CAM_BACK |" in capsys.readouterr().out
    empty = tmp_path / "not_a_dataset"
    empty.mkdir()
    assert main(["synth", "--report", str(empty)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(empty) in err and "not a vobench synthetic dataset" in err
    assert main(["synth", "--report", str(tiny), "--report-out", str(tmp_path / "r.txt")]) == 2
    assert ".md or .json" in capsys.readouterr().err


def test_report_refuses_broken_input(tiny, tmp_path):
    with pytest.raises(DataError, match="not a vobench synthetic dataset"):
        realism_report(tmp_path)
    with pytest.raises(ValueError, match="at least 2"):
        realism_report(tiny, window=1)
