"""DeepVO: configs, network shapes, loss, sliding-window inference and the run_sequence contract."""

import importlib.util
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

# the learning tests' fixture builder, loaded by path (a bare `import conftest` could find another one)
_spec = importlib.util.spec_from_file_location(
    "vobench_learning_test_fixtures", Path(__file__).resolve().parents[1] / "learning" / "conftest.py")
_fixtures = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_fixtures)
make_sequence = _fixtures.make_sequence

from baselines import deepvo  # noqa: E402
from vobench.configs import config_from_json, config_to_json, load_config  # noqa: E402
from vobench.errors import CheckpointError, ConfigError  # noqa: E402
from vobench.learning.encoder import FlowNetEncoder  # noqa: E402
from vobench.learning.labels import relative_pose_labels  # noqa: E402
from vobench.learning.trainer import train  # noqa: E402
from vobench.methods import MethodResult, get_method  # noqa: E402

TINY = deepvo.DeepVOConfig(name="tiny", image_size=(32, 96), encoder_width=0.125, lstm_hidden=32, lstm_layers=1,
                           window=4, stride=2, batch_size=4, epochs=1, seed=0)


@pytest.fixture(scope="module")
def seqs(tmp_path_factory):
    root = tmp_path_factory.mktemp("deepvo_seqs")
    return [make_sequence(root, f"s{i}", frames=14, seed=i, t0=2.0 * i) for i in range(2)]


@pytest.fixture(scope="module")
def checkpoint(seqs, tmp_path_factory):
    out = tmp_path_factory.mktemp("deepvo_run")
    train("baselines.deepvo", seqs[:1], seqs[1:], out, config=TINY, progress=False)
    return out / "best.pt"


def test_registry_and_presets():
    spec = get_method("deepvo")
    assert spec.needs_checkpoint and spec.alignment == "none"
    assert spec.config_class is deepvo.DeepVOConfig and spec.presets() == deepvo.PRESETS
    assert spec.resolve_config("paper") == deepvo.PRESETS["paper"] and spec.resolve_config(None) is None
    paper = deepvo.PRESETS["paper"]
    assert paper.image_size == (184, 608) and paper.lstm_hidden == 1000 and paper.lstm_layers == 2
    assert paper.optimizer == "adagrad" and paper.lr == 5e-4 and paper.batch_size == 8
    enc = FlowNetEncoder(width=paper.encoder_width)
    c, h, w = enc.output_shape(paper.image_size)
    assert c * h * w == 30720  # 1024 x 3 x 10: the LSTM input of DeepVO-pytorch


def test_config_from_name_json_and_round_trip(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"base": "paper", "lstm_hidden": 512, "image_size": [92, 304]}))
    config = load_config(deepvo.DeepVOConfig, deepvo.PRESETS, str(path))
    assert config.lstm_hidden == 512 and config.image_size == (92, 304) and config.optimizer == "adagrad"
    assert config_from_json(deepvo.DeepVOConfig, config_to_json(config)) == config
    assert load_config(deepvo.DeepVOConfig, deepvo.PRESETS, "paper") == deepvo.PRESETS["paper"]
    path.write_text(json.dumps({"lstm_hiden": 3}))
    with pytest.raises(ConfigError, match="unknown field.*lstm_hiden"):
        load_config(deepvo.DeepVOConfig, deepvo.PRESETS, str(path))
    with pytest.raises(ConfigError, match="not a preset"):
        load_config(deepvo.DeepVOConfig, deepvo.PRESETS, "nosuchpreset")


def test_loss_weights_rotation_by_100():
    pred = torch.zeros(2, 3, 6)
    target = torch.zeros(2, 3, 6)
    target[..., 0] = 1.0  # translation error 1 on one of 3 columns
    target[..., 5] = 0.1  # yaw error 0.1 on one of 3 columns
    loss, t_mse, r_mse = deepvo.deepvo_loss(pred, target)
    assert t_mse.item() == pytest.approx(1 / 3) and r_mse.item() == pytest.approx(0.01 / 3)
    assert loss.item() == pytest.approx(1 / 3 + 100 * 0.01 / 3)


def test_sliding_inference_equals_causal_windows(seqs):
    torch.manual_seed(0)
    model = deepvo.DeepVONet(TINY).eval()
    stream = seqs[0].camera()
    config = replace(TINY, inference_batch=5)  # batches straddle frames: pairs across batch borders
    traj = deepvo.predict_sequence(model, config, seqs[0])
    from vobench.learning.windows import normalise_images

    frames = normalise_images(np.stack([stream.image(k, size=TINY.image_size) for k in range(len(stream))]))
    with torch.no_grad():
        first = model(frames[None, :TINY.window])[0]
        expected = [first[j] for j in range(TINY.window - 2)]
        for j in range(TINY.window - 2, len(stream) - 1):  # pair j from the window ending with it
            expected.append(model(frames[None, j - TINY.window + 2: j + 2])[0, -1])
    labels = relative_pose_labels(traj.poses)
    np.testing.assert_allclose(labels, torch.stack(expected).double().numpy(), atol=2e-5)
    np.testing.assert_allclose(traj.poses[0], np.eye(4))
    np.testing.assert_array_equal(traj.timestamps, stream.timestamps)


def test_run_sequence_contract(seqs, checkpoint):
    result = deepvo.run_sequence(seqs[1], None, camera=None, checkpoint=checkpoint)
    assert isinstance(result, MethodResult) and result.status == "complete"
    est = result.estimate
    assert len(est) == len(seqs[1].camera()) == result.frames_total == result.frames_tracked
    np.testing.assert_array_equal(est.timestamps, seqs[1].camera().timestamps)
    np.testing.assert_allclose(est.poses[0], np.eye(4))
    # loaded once per process
    assert deepvo.load_model(checkpoint)[0] is deepvo.load_model(checkpoint)[0]
    # the matching training config is accepted; another architecture is refused
    again = deepvo.run_sequence(seqs[1], deepvo.load_model(checkpoint)[1], checkpoint=checkpoint)
    np.testing.assert_allclose(again.estimate.poses, est.poses)
    with pytest.raises(CheckpointError, match=r"lstm_hidden \(checkpoint 32, config 1000\)"):
        deepvo.run_sequence(seqs[1], deepvo.PRESETS["paper"], checkpoint=checkpoint)
    # the bare class default (a runner's "no config chosen") defers to the checkpoint's config
    default = deepvo.run_sequence(seqs[1], deepvo.DeepVOConfig(), checkpoint=checkpoint)
    np.testing.assert_allclose(default.estimate.poses, est.poses)
    assert deepvo.DeepVOConfig.presets()["paper"] == deepvo.PRESETS["paper"]
    with pytest.raises(CheckpointError, match="needs a trained checkpoint"):
        deepvo.run_sequence(seqs[1], None)


def test_checkpoint_of_another_method_or_broken_parameters(checkpoint, tmp_path):
    blob = torch.load(checkpoint, weights_only=True)
    blob["method"] = "mcfusion"
    torch.save(blob, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="of method 'mcfusion', expected 'deepvo'"):
        deepvo.load_model(tmp_path / "other.pt")
    blob = torch.load(checkpoint, weights_only=True)
    blob["config_json"] = config_to_json(replace(TINY, lstm_hidden=16))
    torch.save(blob, tmp_path / "wrong.pt")
    with pytest.raises(CheckpointError, match="do not fit its DeepVO config"):
        deepvo.load_model(tmp_path / "wrong.pt")
