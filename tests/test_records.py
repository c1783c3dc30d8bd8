"""The per-sequence score record (metrics.json): one writer, one reader, schema 1 files (the
committed results) read field for field, newer or malformed files refused naming the file, and
the coverage rule of the scorer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vobench.errors import DataError
from vobench.records import (
    ASSOCIATION_TOLERANCE_S,
    MIN_COVERAGE,
    SCHEMA_VERSION,
    FrameMatch,
    read_metrics,
    write_metrics,
)
from vobench.runner import CoverageError, score_estimate
from vobench.trajectory import Trajectory

RESULTS = Path(__file__).resolve().parents[1] / "results"
#: two metrics.json files of the v1 committed results (schema 1, before the schema was recorded):
#: MC-Fusion with its per-camera blocks, and a sequence with KITTI's t_rel / r_rel
SCHEMA_1 = Path(__file__).resolve().parent / "fixtures" / "metrics_schema1"


def _check_field_for_field(path: Path) -> bool:
    """Read ``path`` with :func:`read_metrics` and compare every field with the raw JSON;
    returns whether it carried KITTI's t_rel."""
    raw = json.loads(path.read_text())
    record = read_metrics(path)
    schema = raw.get("schema_version", 1)
    assert record.schema_version == schema and record.alignment == raw["alignment"]
    assert (record.match.matched, record.match.expected) == (raw["n_matched"], raw["n_groundtruth"])
    assert record.match.tolerance_s == (None if schema == 1 else raw["association_tolerance_s"])
    for key in ("rpe", "rpe_rot", "ape"):
        block = getattr(record, key)
        for stat in ("rmse", "mean", "median", "std", "min", "max", "sse"):
            assert getattr(block, stat) == raw[key][stat]
        np.testing.assert_array_equal(block.errors, np.asarray(raw[key]["errors"]))
    kitti = "t_rel" in raw["kitti"]
    if kitti:
        assert (record.kitti.t_rel, record.kitti.r_rel) == (raw["kitti"]["t_rel"], raw["kitti"]["r_rel"])
        segments = raw["kitti"]["rmse"] if schema == 1 else raw["kitti"]["segment_errors"]["rmse"]
        assert record.kitti.segment_errors["rmse"] == segments
    else:
        assert record.kitti.t_rel is None and record.kitti.unavailable == raw["kitti"]["unavailable"]
    np.testing.assert_array_equal(record.sim3, np.asarray(raw["sim3"]))
    for channel, cam in raw.get("cameras", {}).items():
        assert record.cameras[channel].rpe.rmse == cam["rpe"]["rmse"]
        assert record.cameras[channel].match.matched == cam["n_matched"]
    return kitti


def test_schema_1_files_read_field_for_field():
    files = sorted(SCHEMA_1.glob("*.json"))
    assert len(files) == 2
    for path in files:
        assert "schema_version" not in json.loads(path.read_text())  # written before the schema was recorded
    assert [_check_field_for_field(p) for p in files] == [True, False]  # constant-velocity has t_rel
    assert read_metrics(SCHEMA_1 / "mcfusion_scene-0055.json").cameras  # the per-camera blocks


def test_every_committed_file_reads_field_for_field():
    files = sorted(RESULTS.glob("*/*/metrics.json")) + sorted(RESULTS.glob("faults/*/*/*/metrics.json"))
    if not files:
        pytest.skip("no committed results in this checkout")
    for path in files:
        _check_field_for_field(path)


def test_scored_record_round_trips(trajgen, tmp_path):
    gt = trajgen.random_walk(160, seed=4, step=1.0)
    est = trajgen.perturbed(gt, seed=5)
    for alignment in ("none", "se3", "sim3"):
        record, _, _ = score_estimate(est, gt, alignment)
        path = write_metrics(tmp_path / alignment / "metrics.json", record)
        raw = json.loads(path.read_text())
        assert raw["schema_version"] == SCHEMA_VERSION and raw["association_tolerance_s"] == ASSOCIATION_TOLERANCE_S
        assert set(raw["kitti"]) == {"t_rel", "r_rel", "segment_errors"}  # 159 m: the 100 m segment exists
        back = read_metrics(path)
        assert back.match == record.match == FrameMatch(160, 160, ASSOCIATION_TOLERANCE_S)
        assert back.alignment == alignment and back.kitti == record.kitti
        for key in ("rpe", "rpe_rot", "ape"):
            a, b = getattr(back, key), getattr(record, key)
            np.testing.assert_array_equal(a.errors, b.errors)
            assert (a.rmse, a.max, a.unit, a.alignment) == (b.rmse, b.max, b.unit, b.alignment)
        np.testing.assert_array_equal(back.sim3, record.sim3)
        # the statistics are those of the stored errors
        assert back.rpe.rmse == pytest.approx(np.sqrt(np.mean(back.rpe.errors ** 2)), rel=1e-12)


@pytest.mark.parametrize("content, message", [
    ({"schema_version": 3, "rpe": {}}, "metrics schema 3, written by a newer vobench"),
    ({"rpe": {"rmse": "x", "errors": []}}, "rpe.rmse is not a number"),
    ({"rpe": {"errors": 3}}, "rpe.errors is not a list"),
    ({"n_matched": 30, "n_groundtruth": 29}, "between 0 and the expected 29"),
    ({"alignment": "scale"}, "alignment 'scale' is not one of sim3, se3, none"),
    ({"cameras": []}, "'cameras' is not an object"),
    ([1, 2], "the file is not an object"),
    ({"ape": {"rmse": 1.0, "errors": [1.0]}, "n_matched": 2, "n_groundtruth": 2}, "no 'rpe' entry"),
    ({"rpe": {}, "ape": {"rmse": 1.0, "errors": [1.0]}}, "no 'rpe' entry"),
])
def test_bad_files_are_refused_naming_the_file(tmp_path, content, message):
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps(content))
    with pytest.raises(DataError, match=message) as info:
        read_metrics(path)
    assert str(path) in str(info.value)
    path.write_text("{not json")
    with pytest.raises(DataError, match="corrupt metrics file"):
        read_metrics(path)


def test_millisecond_stamps_score_the_same_or_are_refused_with_the_count(trajgen):
    """Stamps off the ms grid (as a camera's), written rounded to ms by an outside tool: either every
    frame still matches and the scores are those of the full-precision stamps, or the sequence is
    refused with the matched count; never scored on the frames that happen to match."""
    gt = trajgen.random_walk(120, seed=7, dt=0.0833371, t0=1532402927.612404)
    full, _, _ = score_estimate(trajgen.perturbed(gt, seed=8), gt, "none")
    assert full.match.matched == 120
    for decimals in (4, 3, 2):
        est = trajgen.perturbed(gt, seed=8)
        rounded = Trajectory(est.poses, np.round(est.timestamps, decimals))
        try:
            record, _, _ = score_estimate(rounded, gt, "none")
        except CoverageError as exc:
            matched = int(np.sum(np.abs(np.round(gt.timestamps, decimals) - gt.timestamps) <= ASSOCIATION_TOLERANCE_S))
            assert f"matches {matched} of 120 ground-truth frames" in str(exc) and matched < MIN_COVERAGE * 120
            continue
        assert record.match.matched == 120 and record.rpe.rmse == full.rpe.rmse
    # millisecond rounding stays within the tolerance; stamps off by more than it are not matched
    assert score_estimate(Trajectory(est.poses, np.round(est.timestamps, 3)), gt, "none")[0].match.matched == 120
    off = est.timestamps + np.where(np.arange(120) % 3, 3 * ASSOCIATION_TOLERANCE_S, 0.0)
    with pytest.raises(CoverageError, match="matches 40 of 120 ground-truth frames"):
        score_estimate(Trajectory(est.poses, off), gt, "none")
