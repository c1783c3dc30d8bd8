"""Flow pretraining of the encoder: the DIS teacher, the targets' scaling, training, loading downstream."""

import json

import cv2
import numpy as np
import pytest
import torch

from vobench.errors import ConfigError, DataError
from vobench.learning.encoder import FlowNetEncoder, load_flownet_weights
from vobench.learning.flow_pretrain import FlowPairs, FlowPretrainConfig, dis_flow, pretrain_encoder


def _texture(shape, seed=0):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, shape, dtype=np.uint8), (0, 0), 1.5)


def test_dis_flow_recovers_a_known_shift():
    big = _texture((200, 300))
    first, second = big[50:146, 50:338 - 50], big[50 - 2:146 - 2, 50 - 3:338 - 50 - 3]  # content moves +3 x, +2 y
    flow = dis_flow(np.ascontiguousarray(first), np.ascontiguousarray(second))
    inner = flow[10:-10, 10:-10].reshape(-1, 2)
    np.testing.assert_allclose(np.median(inner, axis=0), [3.0, 2.0], atol=0.1)


def test_targets_are_in_network_pixels(sequence_factory):
    seq = sequence_factory("s", frames=4, size=(64, 192))
    stream = seq.camera()
    config = FlowPretrainConfig(image_size=(32, 96), frame_skips=(1,), stride=1)
    pairs = FlowPairs([seq], config, None, None)
    assert len(pairs) == 3 and pairs.flows.shape == (3, 2, 8, 24)
    native = dis_flow(stream.image(0, gray=True), stream.image(1, gray=True))
    # half-size network input: the mean flow halves
    np.testing.assert_allclose(pairs.flows[0].mean(axis=(1, 2)), native.reshape(-1, 2).mean(axis=0) / 2, atol=0.05)
    item = pairs[0]
    assert item["images"].shape == (6, 32, 96) and item["flow"].shape == (2, 8, 24)


def test_pretraining_learns_flow_and_feeds_the_downstream_encoder(tmp_path, tiny_sequences):
    config = FlowPretrainConfig(image_size=(48, 144), encoder_width=0.125, frame_skips=(1, 2), stride=1,
                                epochs=6, batch_size=8, lr=2e-3)
    record = pretrain_encoder(tiny_sequences[:2], tiny_sequences[2:], tmp_path / "enc", config, progress=False)
    first, last = record["history"][0], record["history"][-1]
    assert last["train_epe"] < 0.75 * first["train_epe"]
    assert last["val_epe_conv6"] < last["val_zero_flow_epe_conv6"]  # it reads motion on an unseen sequence
    saved = json.loads((tmp_path / "enc" / "encoder.json").read_text())
    assert saved["config"]["frame_skips"] == [1, 2] and "versions" in saved and len(saved["history"]) == 6
    encoder = FlowNetEncoder(width=0.125)
    assert load_flownet_weights(encoder, tmp_path / "enc" / "encoder.pt") > 0
    # a finished run of the same config is reused, another config retrains
    mtime = (tmp_path / "enc" / "encoder.pt").stat().st_mtime_ns
    assert (pretrain_encoder(tiny_sequences[:2], [], tmp_path / "enc", config, progress=False)["history"]
            == saved["history"])
    assert (tmp_path / "enc" / "encoder.pt").stat().st_mtime_ns == mtime


def test_deepvo_starts_from_the_pretrained_encoder(tmp_path, tiny_sequences):
    from baselines.deepvo import DeepVOConfig, build_method

    config = FlowPretrainConfig(image_size=(48, 144), encoder_width=0.125, frame_skips=(1,), stride=4, epochs=1)
    record = pretrain_encoder(tiny_sequences[:1], [], tmp_path / "enc", config, progress=False)
    weights = torch.load(record["encoder"], weights_only=True)
    method = build_method(DeepVOConfig(image_size=(48, 144), encoder_width=0.125, lstm_hidden=8, lstm_layers=1,
                                       flownet_weights=record["encoder"]))
    for key, value in weights.items():
        assert torch.equal(method.model.encoder.state_dict()[key], value), key


def test_bad_settings_and_empty_data_fail_clearly(sequence_factory):
    with pytest.raises(ConfigError, match="dis_preset"):
        FlowPretrainConfig(dis_preset="slow")
    with pytest.raises(ConfigError, match="frame_skips"):
        FlowPretrainConfig(frame_skips=(0,))
    seq = sequence_factory("one", frames=1)
    with pytest.raises(DataError, match="no camera stream with two frames"):
        FlowPairs([seq], FlowPretrainConfig(image_size=(48, 144)), None, None)


def test_pretraining_refuses_test_split_sequences(tmp_path, tiny_sequences):
    from dataclasses import replace

    on_test = replace(tiny_sequences[1], split="test")
    config = FlowPretrainConfig(image_size=(32, 96), encoder_width=0.125, epochs=1, stride=8)
    for train, val, role in (([tiny_sequences[0], on_test], [], "training"),
                             ([tiny_sequences[0]], [on_test], "validation")):
        with pytest.raises(ConfigError, match=f"{role} sequence\\(s\\) {on_test.name} belong to the test split"):
            pretrain_encoder(train, val, tmp_path / "enc", config, progress=False)
        assert not (tmp_path / "enc").exists()


def test_pretrain_cli_refuses_the_test_split(tmp_path, capsys):
    from vobench.cli import main

    for option in ("--train-split", "--val-split"):
        assert main(["pretrain", "--data", str(tmp_path), option, "test", "--out", str(tmp_path / "enc")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and f"{option} test: the encoder is pretrained on train/val only" in err
    assert not (tmp_path / "enc").exists()
