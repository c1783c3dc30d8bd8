"""The shared trainer: learning, exact resume, run files, and its failure modes."""

import json

import pytest
import torch

from baselines import deepvo
from vobench.errors import CheckpointError, ConfigError, DataError
from vobench.learning.checkpoint import load_checkpoint
from vobench.learning.trainer import TrainingError, train


def _params(path):
    return load_checkpoint(path, "deepvo")["model"]


def test_loss_decreases_on_a_tiny_set(tiny_sequences, tiny_config, tmp_path):
    result = train("baselines.deepvo", tiny_sequences[:2], tiny_sequences[2:], tmp_path / "run",
                   config=tiny_config(epochs=6, lr=3e-3), progress=False)
    losses = [h["train_loss"] for h in result.history]
    assert len(losses) == 6
    assert losses[-1] < 0.2 * losses[0], losses
    # run folder: checkpoints, history, run record
    for name in ("last.pt", "best.pt", "history.json", "run.json"):
        assert (tmp_path / "run" / name).is_file(), name
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert record["seed"] == 0 and record["versions"]["torch"] and "commit" in record["git"]
    assert record["config"]["image_mean"] is not None  # statistics measured and stored
    best = load_checkpoint(tmp_path / "run" / "best.pt", "deepvo")
    assert best["best_epoch"] == result.best_epoch
    val = [h["val_rpe_trans_rmse"] for h in result.history]
    assert best["best_metric"] == pytest.approx(min(val))
    assert torch.load(tmp_path / "run" / "last.pt", weights_only=True)["epoch"] == 6


def test_resume_mid_epoch_matches_an_uninterrupted_run(tiny_sequences, tiny_config, tmp_path):
    config = tiny_config(epochs=2)  # dropout on, shuffled windows: RNG state must be restored
    train("baselines.deepvo", tiny_sequences[:2], tiny_sequences[2:], tmp_path / "full", config=config, progress=False)
    stopped = train("baselines.deepvo", tiny_sequences[:2], tiny_sequences[2:], tmp_path / "cut", config=config,
                    progress=False, max_steps=3)  # killed in the middle of epoch 1
    assert stopped.stopped and stopped.global_step == 3
    resumed = train("baselines.deepvo", tiny_sequences[:2], tiny_sequences[2:], tmp_path / "cut", resume=True,
                    progress=False)
    assert resumed.epochs_done == 2
    full, cut = _params(tmp_path / "full" / "last.pt"), _params(tmp_path / "cut" / "last.pt")
    assert full.keys() == cut.keys()
    for key in full:
        assert torch.equal(full[key], cut[key]), key
    a = json.loads((tmp_path / "full" / "history.json").read_text())
    b = json.loads((tmp_path / "cut" / "history.json").read_text())
    assert [h["val_rpe_trans_rmse"] for h in a] == [h["val_rpe_trans_rmse"] for h in b]


def test_existing_run_and_incompatible_resume(tiny_sequences, tiny_config, tmp_path):
    config = tiny_config(epochs=1)
    train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", config=config, progress=False)
    with pytest.raises(ConfigError, match="already holds a run"):
        train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", config=config, progress=False)
    with pytest.raises(CheckpointError, match=r"lstm_hidden \(saved 32, requested 64\)"):
        train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", config=tiny_config(lstm_hidden=64),
              resume=True, progress=False)
    # more epochs is a legitimate resume
    more = train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", config=config, overrides={"epochs": 2},
                 resume=True, progress=False)
    assert more.epochs_done == 2


def test_training_on_the_test_split_is_refused(tiny_sequences, tiny_config, tmp_path):
    from dataclasses import replace

    on_test = replace(tiny_sequences[1], split="test")
    with pytest.raises(ConfigError, match=f"training sequence\\(s\\) {on_test.name} belong to the test split"):
        train("baselines.deepvo", [tiny_sequences[0], on_test], [], tmp_path / "run", config=tiny_config(epochs=1),
              progress=False)
    assert not (tmp_path / "run").exists()
    # validating on a test sequence stays the caller's choice
    result = train("baselines.deepvo", tiny_sequences[:1], [on_test], tmp_path / "run", config=tiny_config(epochs=1),
                   progress=False)
    assert result.epochs_done == 1 and "val_rpe_trans_rmse" in result.history[0]


def test_resume_without_config_checks_the_overrides(tiny_sequences, tiny_config, tmp_path):
    train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", config=tiny_config(epochs=1), progress=False)
    with pytest.raises(CheckpointError, match=r"lstm_hidden \(saved 32, requested 64\)"):
        train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", overrides={"lstm_hidden": 64},
              resume=True, progress=False)
    more = train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", overrides={"epochs": 2},
                 resume=True, progress=False)
    assert more.epochs_done == 2


def test_checkpoint_of_another_method_is_refused(tiny_sequences, tiny_config, tmp_path):
    train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", config=tiny_config(epochs=1), progress=False)
    blob = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    blob["method"] = "mcfusion"
    torch.save(blob, tmp_path / "run" / "last.pt")
    with pytest.raises(CheckpointError, match="of method 'mcfusion', expected 'deepvo'"):
        train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", resume=True, progress=False)


def test_window_longer_than_the_data(tiny_sequences, tiny_config, tmp_path):
    with pytest.raises(DataError, match="shorter than the window of 25 frames"):
        train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "run", config=tiny_config(window=25),
              progress=False)


def test_nan_loss_stops_naming_the_step_and_keeps_the_checkpoint(tiny_sequences, tiny_config, tmp_path, monkeypatch):
    calls = {"n": 0}
    real_loss = deepvo.DeepVOMethod.loss

    def flaky_loss(self, model, batch, device):
        calls["n"] += 1
        loss, metrics = real_loss(self, model, batch, device)
        return (loss * float("nan") if calls["n"] == 4 else loss), metrics

    monkeypatch.setattr(deepvo.DeepVOMethod, "loss", flaky_loss)
    with pytest.raises(TrainingError, match=r"non-finite loss .* epoch 1, step 4 \(global step 4\).*left untouched"):
        train("baselines.deepvo", tiny_sequences[:2], [], tmp_path / "run", config=tiny_config(checkpoint_every=1),
              progress=False)
    blob = load_checkpoint(tmp_path / "run" / "last.pt", "deepvo")
    assert blob["global_step"] == 3 and blob["step_in_epoch"] == 3
    assert all(torch.isfinite(v).all() for v in blob["model"].values() if v.is_floating_point())


def test_freed_memory_is_handed_back_on_glibc():
    import sys

    from vobench.learning.trainer import release_freed_memory

    # glibc keeps freed heap pages; MC-Fusion's stage 2 grew to 17-24 GB without the trim
    assert release_freed_memory() is sys.platform.startswith("linux")


def test_every_preset_schedule_acts_within_its_epochs_or_is_off():
    from vobench.mcfusion.config import McFusionConfig

    presets = {**{f"deepvo {k}": v for k, v in deepvo.PRESETS.items()},
               **{f"mcfusion {k}": v for k, v in McFusionConfig.presets().items()}}
    for name, config in presets.items():
        assert config.schedule_off or config.schedule_can_act, name
        if isinstance(config, McFusionConfig) and not config.schedule_off:  # stage 2 runs epochs_fusion epochs
            assert config.lr_patience < config.epochs_fusion, name
    # the CPU defaults train at a constant rate; the paper presets keep ReduceLROnPlateau (8, 0.7)
    assert deepvo.PRESETS["default"].schedule_off and McFusionConfig().schedule_off
    assert deepvo.PRESETS["paper"].lr_factor == McFusionConfig.paper().lr_factor == 0.7
    with pytest.raises(ConfigError, match="lr_factor must be in"):
        deepvo.DeepVOConfig(lr_factor=1.5)


def test_schedule_off_keeps_the_rate_and_an_active_one_lowers_it(tiny_sequences, tiny_config, tmp_path):
    off = train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "off",
                config=tiny_config(epochs=2, lr_factor=1.0), progress=False)
    assert [h["lr"] for h in off.history] == [1e-3, 1e-3]
    assert load_checkpoint(tmp_path / "off" / "last.pt", "deepvo")["scheduler"] is None
    # a learning rate so high that the loss cannot improve on epoch 1: patience 0 halves it at once
    on = train("baselines.deepvo", tiny_sequences[:1], [], tmp_path / "on",
               config=tiny_config(epochs=3, lr=1e3, lr_factor=0.5, lr_patience=0, grad_clip=0.0), progress=False)
    losses = [h["train_loss"] for h in on.history]
    rates = [h["lr"] for h in on.history]
    expected, lr, best = [], 1e3, float("inf")
    for loss in losses:  # ReduceLROnPlateau(patience=0): every epoch that does not improve halves the rate
        if loss < best * (1 - 1e-4):
            best = loss
        else:
            lr *= 0.5
        expected.append(lr)
    assert rates == pytest.approx(expected) and rates[-1] < rates[0]  # it did act within the 3 epochs
