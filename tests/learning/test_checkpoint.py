"""Checkpoints: weights_only loading, atomic writes, refusal of foreign or broken files."""

import random

import numpy as np
import pytest
import torch

from vobench.errors import CheckpointError
from vobench.learning.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state


def _payload(model):
    opt = torch.optim.Adam(model.parameters())
    model(torch.randn(3, 4)).sum().backward()
    opt.step()
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt)
    sched.step(1.0)
    return {"method": "deepvo", "config_json": '{"a": 1}', "model": model.state_dict(),
            "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "epoch": 1, "step_in_epoch": 0,
            "global_step": 5, "best_metric": 0.5, "best_epoch": 1, "history": [{"epoch": 1, "x": 0.1}],
            "rng": [rng_state()]}


def test_round_trip_with_weights_only(tmp_path):
    model = torch.nn.Linear(4, 2)
    path = save_checkpoint(tmp_path / "last.pt", _payload(model))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]  # no temp file left
    blob = torch.load(path, weights_only=True)  # loadable without pickled code
    assert blob["format"] == "vobench-checkpoint" and blob["global_step"] == 5
    blob = load_checkpoint(path, "deepvo")
    assert torch.equal(blob["model"]["weight"], model.weight)
    opt = torch.optim.Adam(model.parameters())
    opt.load_state_dict(blob["optimizer"])


def test_rng_state_round_trip():
    state = rng_state()
    expected = (torch.rand(3), np.random.rand(3), random.random())
    set_rng_state(state)
    assert torch.equal(torch.rand(3), expected[0])
    np.testing.assert_array_equal(np.random.rand(3), expected[1])
    assert random.random() == expected[2]


def test_foreign_and_broken_checkpoints(tmp_path):
    path = save_checkpoint(tmp_path / "a.pt", _payload(torch.nn.Linear(4, 2)))
    with pytest.raises(CheckpointError, match="of method 'deepvo', expected 'mcfusion'"):
        load_checkpoint(path, "mcfusion")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt: cannot read"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"state_dict": {}}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a vobench checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_non_finite_model_is_not_written(tmp_path):
    good = save_checkpoint(tmp_path / "last.pt", _payload(torch.nn.Linear(4, 2)))
    before = good.read_bytes()
    model = torch.nn.Linear(4, 2)
    with torch.no_grad():
        model.weight[0, 0] = float("nan")
    payload = {"method": "deepvo", "config_json": "{}", "model": model.state_dict()}
    with pytest.raises(CheckpointError, match="'weight' holds NaN"):
        save_checkpoint(tmp_path / "last.pt", payload)
    assert good.read_bytes() == before
