"""The whole pipeline on a tiny synthetic set: every method fitted and run, tables from the stored
files equal evo run on them, the EKF tuned on train/val only, calibration and figures written."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from vobench import tables
from vobench.data import open_dataset


def _evo_rpe(seq_dir, alignment: str, relation: str):
    """evo's delta-1 RPE of a result folder's estimate.tum against its groundtruth.tum (Sim(3)-aligned first
    for ``alignment == "sim3"``)."""
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(seq_dir / "groundtruth.tum"))
    est = file_interface.read_tum_trajectory_file(str(seq_dir / "estimate.tum"))
    ref, est = sync.associate_trajectories(ref, est, max_diff=1e-4)
    if alignment == "sim3":
        est.align(ref, correct_scale=True)
    rpe = metrics.RPE(getattr(metrics.PoseRelation, relation), 1.0, metrics.Unit.frames)
    rpe.process_data((copy.deepcopy(ref), copy.deepcopy(est)))
    return rpe

def test_every_method_ran_on_the_test_split(tiny_benchmark):
    config, record = tiny_benchmark
    dataset = open_dataset(config.data)
    static = {s.name for s in dataset.sequences("test", drop_static=False) if s.groundtruth.path_length() < 10.0}
    assert static, "the tiny set has a static test sequence (a start from standstill): the rule is exercised"
    assert record["stages"]["data"]["static_dropped"]["test"] == sorted(static)
    test_names = set(dataset.sequence_names("test")) - static
    for method in ("zero-motion", "orb", "deepvo", "mcfusion", "ekf"):
        run = json.loads((config.results / method / "run.json").read_text())
        assert set(run["sequences"]) == test_names and run["static_dropped"] == sorted(static)
        assert not any((config.results / method / name).exists() for name in static)
        statuses = {json.loads((config.results / method / n / "status.json").read_text())["status"] for n in test_names}
        assert statuses <= {"complete", "NR"}, (method, statuses)
    summary = tables.summarise(config.results)
    assert {"zero-motion", "deepvo", "mcfusion", "ekf"} <= set(summary.method)
    assert (config.results / "tables" / "table2_rpe.md").is_file()
    assert (config.results / "tables" / "table1_cameras.md").is_file()
    assert (config.results / "tables" / "calibration.md").is_file()
    assert (config.results / "plots" / "rpe_by_condition.png").is_file()
    assert record["stages"]["fit mcfusion"]["checkpoint"].endswith("fusion/best.pt")


def test_learned_methods_start_from_the_flow_pretrained_encoder(tiny_benchmark):
    import torch

    from vobench.learning.checkpoint import load_checkpoint

    config, record = tiny_benchmark
    encoder = record["stages"]["pretrain encoder"]["encoder"]
    assert encoder == str(config.runs / "encoder" / "encoder.pt")
    deepvo = json.loads(load_checkpoint(config.runs / "deepvo" / "best.pt", "deepvo")["config_json"])
    arms = json.loads(load_checkpoint(config.runs / "mcfusion" / "arms" / "best.pt", "mcfusion")["config_json"])
    assert deepvo["flownet_weights"] == encoder and arms["pretrained_encoder"] == encoder
    history = json.loads((config.runs / "encoder" / "encoder.json").read_text())["history"]
    assert history and np.isfinite(history[-1]["train_epe"])
    assert torch.load(encoder, weights_only=True)["conv1.0.weight"].shape[1] == 6


def test_ekf_was_tuned_on_train_and_val_only(tiny_benchmark):
    config, _ = tiny_benchmark
    tuning = json.loads((config.runs / "ekf" / "tuning.json").read_text())
    dataset = open_dataset(config.data)
    allowed = set(dataset.sequence_names("train")) | set(dataset.sequence_names("val"))
    tuned_on = {s["name"] if isinstance(s, dict) else s for s in tuning["streams"]}
    assert tuned_on and tuned_on <= allowed
    run = json.loads((config.results / "ekf" / "run.json").read_text())
    assert run["config"] == json.loads((config.runs / "ekf" / "config.json").read_text())


def test_stored_metrics_equal_evo_on_the_saved_files(tiny_benchmark):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    config, _ = tiny_benchmark
    checked = 0
    for method in ("mcfusion", "ekf", "orb"):
        for seq_dir in sorted((config.results / method).iterdir()):
            if not (seq_dir / "metrics.json").is_file():
                continue
            stored = json.loads((seq_dir / "metrics.json").read_text())
            rpe = _evo_rpe(seq_dir, stored["alignment"], "translation_part")
            assert stored["rpe"]["rmse"] == pytest.approx(rpe.get_statistic(metrics.StatisticsType.rmse), rel=1e-9)
            assert stored["rpe"]["max"] == pytest.approx(rpe.get_statistic(metrics.StatisticsType.max), rel=1e-9)
            checked += 1
            for camera, cam in stored.get("cameras", {}).items():
                cam_est = file_interface.read_tum_trajectory_file(str(seq_dir / f"estimate_{camera}.tum"))
                # each camera against its own ground truth (its ego poses at its own timestamps)
                r2, e2 = sync.associate_trajectories(
                    file_interface.read_tum_trajectory_file(str(seq_dir / f"groundtruth_{camera}.tum")), cam_est,
                    max_diff=1e-4)
                assert len(e2.timestamps) == cam["n_matched"] == len(cam_est.timestamps)
                rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1.0, metrics.Unit.frames)
                rpe.process_data((r2, e2))
                assert cam["rpe"]["rmse"] == pytest.approx(rpe.get_statistic(metrics.StatisticsType.rmse), rel=1e-9)
    assert checked >= 3
    # the paper's aggregation: the table cell is the mean of the stored per-sequence RMSEs
    rows = tables.load_results(config.results)
    mcf = rows[(rows.method == "mcfusion") & (rows.camera == "") & (rows.status == "complete")]
    cell = tables.summarise(config.results).query("method == 'mcfusion' and condition == 'all'").iloc[0]
    assert cell.rmse == pytest.approx(np.mean(mcf.rpe_rmse), rel=1e-12)


def test_mcfusion_outputs_saved_with_the_run(tiny_benchmark):
    from vobench.mcfusion.inference import McFusionPrediction

    config, _ = tiny_benchmark
    seq_dir = next(p.parent for p in sorted((config.results / "mcfusion").glob("*/mcfusion_outputs.npz")))
    pred = McFusionPrediction.load(seq_dir / "mcfusion_outputs.npz")
    # (C, P, ...): six cameras, each over its own frame pairs
    assert (pred.mean.shape[0] == 6 and pred.mean.shape[2] == 6
            and pred.cov.shape[0] == 6 and pred.cov.shape[2:] == (6, 6))
    ok = pred.available
    assert np.isfinite(pred.mean[ok]).all() and np.isnan(pred.mean[~ok]).all()


def test_pretrain_and_fit_stages_never_open_a_test_sequence(tiny_benchmark):
    """The reader was instrumented during the benchmark (see the fixture): every sequence opened
    and every image decoded, with the stage that did it."""
    config, _ = tiny_benchmark
    reads = json.loads((config.results.parent / "reads.json").read_text())
    dataset = open_dataset(config.data)
    split_of = {s.name: s.split for s in dataset.sequences(drop_static=False)}
    scene_of_image = {path: s.name for s in dataset.sequences(drop_static=False)
                      for stream in s.cameras.values() for path in map(str, stream.image_paths)}
    touched = {}
    for stage, kind, what in reads:
        name = what if kind == "sequence" else scene_of_image.get(what, "?")
        touched.setdefault(stage, {}).setdefault(kind, set()).add(name)
    for stage in ("pretrain", "fit"):
        opened = touched[stage]["sequence"] | touched[stage]["image"]
        assert opened and "?" not in opened, stage
        assert {split_of[n] for n in opened} <= {"train", "val"}, (stage, sorted(opened))
        assert touched[stage]["image"], f"{stage} decoded no image: the instrument saw nothing"
    # the instrument does see test sequences where they are meant to be read (the scored split)
    assert "test" in {split_of[n] for n in touched["run"]["sequence"]}
    # the static training sequence is dropped from training as well
    static_train = set(json.loads((config.results / "benchmark.json").read_text())
                       ["stages"]["data"]["static_dropped"]["train"])
    assert static_train and not static_train & (touched["fit"]["image"] | touched["pretrain"]["image"])


def test_rotation_table_equals_evo_angle_deg_rpe_on_the_saved_files(tiny_benchmark):
    from evo.core import metrics

    config, _ = tiny_benchmark
    summary = tables.summarise(config.results, part="rot")
    checked = 0
    for method in ("orb", "deepvo", "zero-motion", "constant-velocity"):
        evo_rmse = []
        for seq_dir in sorted((config.results / method).iterdir()):
            if not (seq_dir / "metrics.json").is_file():
                continue
            stored = json.loads((seq_dir / "metrics.json").read_text())
            rpe = _evo_rpe(seq_dir, stored["alignment"], "rotation_angle_deg")
            evo_rmse.append(rpe.get_statistic(metrics.StatisticsType.rmse))
            assert stored["rpe_rot"]["rmse"] == pytest.approx(evo_rmse[-1], rel=1e-9, abs=1e-12)
            assert stored["rpe_rot"]["max"] == pytest.approx(rpe.get_statistic(metrics.StatisticsType.max),
                                                             rel=1e-9, abs=1e-12)
        if evo_rmse:
            cell = summary.query(f"method == '{method}' and condition == 'all'").iloc[0]
            assert cell.rmse == pytest.approx(np.mean(evo_rmse), rel=1e-12) and cell.n_sequences == len(evo_rmse)
            checked += len(evo_rmse)
    assert checked >= 4
    md = tables.format_table(summary, "md", part="rot")
    assert "RPE rotation (deg per frame" in md and "angle_deg" in md
    for name in ("table2_rpe_rot.md", "table2_rpe_rot.csv", "table2_rpe_rot.tex", "compare_rpe.md",
                 "compare_rpe_rot.md", "conditions_rpe.md"):
        assert (config.results / "tables" / name).is_file(), name
    tables_dir = config.results / "tables"
    assert (tables_dir / "table1_cameras.md").is_file() == (tables_dir / "table1_cameras_rot.md").is_file()
    assert (config.results / "plots" / "rpe_rot_by_condition.png").is_file()


def test_benchmark_refuses_synthetic_data_rendered_with_other_arguments(tmp_path):
    import json

    from vobench.benchmark import _check_synthetic_args
    from vobench.errors import ConfigError
    from vobench.synth import DEFAULTS
    from vobench.synth.writer import FORMAT_VERSION, MANIFEST

    ok = {"format_version": FORMAT_VERSION, **DEFAULTS, "size": list(DEFAULTS["size"]),
          "conditions": list(DEFAULTS["conditions"])}
    (tmp_path / MANIFEST).write_text(json.dumps(ok))
    _check_synthetic_args(tmp_path, {})  # the default study's own data
    with pytest.raises(ConfigError, match=r"routes 30 \(needs 2\)"):
        _check_synthetic_args(tmp_path, {"routes": 2})
    # the previous version's default left in data/default: 72 scenes at 96x288, manifest version 1
    old = {"format_version": 1, "scenes": 72, "frames": 121, "size": [96, 288], "conditions": ["day", "rain", "night"],
           "seed": 0}
    (tmp_path / MANIFEST).write_text(json.dumps(old))
    with pytest.raises(ConfigError, match=r"format_version 1 .*size \[96, 288\] \(needs \[180, 320\]\)"):
        _check_synthetic_args(tmp_path, {})
    (tmp_path / MANIFEST).unlink()
    _check_synthetic_args(tmp_path, {})  # not a synthetic dataset: nothing to compare


def test_quick_benchmark_keeps_a_moving_route_in_every_split():
    # the static rule drops a sequence whose ground-truth path is under 10 m; a quick dataset with
    # a stationary train or test route would fail ("no training sequence") before anything ran
    from vobench.benchmark import QUICK
    from vobench.data.splits import DEFAULT_MIN_PATH_LENGTH
    from vobench.synth import DEFAULTS, SPLIT_FRACTIONS
    from vobench.synth.route import plan_route
    from vobench.synth.scene import frame_grid_us
    from vobench.synth.writer import route_splits

    synth = {**DEFAULTS, **QUICK.synth}
    t = frame_grid_us(synth["frames"]) * 1e-6
    lengths = {}
    for route in range(synth["routes"]):
        # the route's motion as vobench.synth.scene.make_scene draws it: first from (seed, route)
        path = plan_route(np.random.default_rng([int(synth["seed"]), route, 0x5CE7E]), t[-1] + 0.1)
        lengths[route] = float(np.linalg.norm(np.diff(path.poses_at(t)[:, :3, 3], axis=0), axis=1).sum())
    splits = route_splits({r: [r] for r in lengths}, SPLIT_FRACTIONS)
    for split in ("train", "val", "test"):
        assert splits[split] and all(lengths[r] >= DEFAULT_MIN_PATH_LENGTH for r in splits[split]), (split, lengths)


def test_route_as_redrawn_is_the_route_a_scene_drives():
    # the check above re-draws the route; make sure that is the route a scene of the dataset drives
    from vobench.synth.route import plan_route
    from vobench.synth.scene import frame_grid_us, make_scene

    scene = make_scene(4, 1, "day", 24, (36, 64))
    t = frame_grid_us(24) * 1e-6
    path = plan_route(np.random.default_rng([4, 1, 0x5CE7E]), t[-1] + 0.1)
    np.testing.assert_allclose(path.poses_at(t), scene.route.poses_at(t), atol=0)


def test_a_reference_only_benchmark_completes_with_its_plots(tmp_path):
    """`vobench benchmark --methods zero-motion constant-velocity`: only reference rows, which the
    figures leave out by default; with nothing else to draw they are drawn, and the study completes."""
    import sys
    from pathlib import Path

    from vobench.benchmark import BenchmarkConfig, run_benchmark

    sys.path.insert(0, str(Path(__file__).parent / "data"))
    from nuscenes_fixture import build_mini_nuscenes

    build_mini_nuscenes(tmp_path / "data", splits={"train": ["scene-0553"], "val": [],
                                                   "test": ["scene-0061", "scene-0103"]})
    config = BenchmarkConfig(data=tmp_path / "data", results=tmp_path / "results", runs=tmp_path / "runs",
                             methods=("zero-motion", "constant-velocity"), verify_synth=False, workers=1)
    record = run_benchmark(config, progress=False, log=lambda *_: None)
    assert record["stages"]["plots"]["files"] > 0
    plots = config.results / "plots"
    for name in ("rpe_by_condition", "rpe_over_time_by_condition", "trajectory_scene-0061"):
        assert (plots / f"{name}.png").is_file(), name
    assert (config.results / "tables" / "table2_rpe.md").is_file()


def test_a_changed_preset_moves_the_stale_run_aside_and_trains_afresh(tiny_benchmark, tmp_path, monkeypatch):
    """A rerun after the method's default preset changed (or with other train_overrides) keeps the
    old run folder under <folder>.replaced-<time>, byte for byte, and trains the new config; a
    rerun with the same config moves nothing."""
    import dataclasses
    import shutil

    import baselines.deepvo
    from vobench import benchmark as bench

    config, _ = tiny_benchmark
    runs = tmp_path / "runs"
    shutil.copytree(config.runs / "deepvo", runs / "deepvo")
    old_last = (runs / "deepvo" / "last.pt").read_bytes()
    changed = dataclasses.replace(config, runs=runs)
    preset = baselines.deepvo.PRESETS["default"]
    monkeypatch.setitem(baselines.deepvo.PRESETS, "default", dataclasses.replace(preset, lr=preset.lr / 2))
    dataset, logs = open_dataset(config.data), []
    encoder = config.runs / "encoder" / "encoder.pt"
    bench._fit("deepvo", dataset, changed, False, None, encoder, log=logs.append)
    aside = sorted(runs.glob("deepvo.replaced-*"))
    assert len(aside) == 1 and (aside[0] / "last.pt").read_bytes() == old_last
    assert len(logs) == 1 and "lr (saved" in logs[0] and str(aside[0]) in logs[0]
    assert json.loads((runs / "deepvo" / "run.json").read_text())["config"]["lr"] == preset.lr / 2
    bench._fit("deepvo", dataset, changed, False, None, encoder, log=logs.append)
    assert len(logs) == 1 and len(list(runs.glob("deepvo.replaced-*"))) == 1
    # other train_overrides than the stored run's: moved aside as well
    other = dataclasses.replace(changed, train_overrides={
        **config.train_overrides, "deepvo": {**config.train_overrides["deepvo"], "lstm_dropout": 0.3}})
    bench._fit("deepvo", dataset, other, False, None, encoder, log=logs.append)
    assert len(logs) == 2 and "lstm_dropout (saved" in logs[1] and len(list(runs.glob("deepvo.replaced-*"))) == 2
