"""The FlowNet-like encoder: DeepVO's layer table, sizes, strict FlowNet weight loading."""

import pytest
import torch
from torch import nn

from vobench.errors import CheckpointError
from vobench.learning.encoder import LAYERS, FlowNetEncoder, load_flownet_weights


def test_layer_structure_matches_deepvo():
    enc = FlowNetEncoder(width=1.0)
    assert enc.channels == (64, 128, 256, 256, 512, 512, 512, 512, 1024)
    for (name, _, k, s), p in zip(LAYERS, [0.2] * 8 + [0.5]):
        conv, bn, act, drop = getattr(enc, name)
        assert isinstance(conv, nn.Conv2d) and conv.bias is None
        assert conv.kernel_size == (k, k) and conv.stride == (s, s) and conv.padding == ((k - 1) // 2,) * 2
        assert isinstance(bn, nn.BatchNorm2d) and isinstance(act, nn.LeakyReLU) and act.negative_slope == 0.1
        assert isinstance(drop, nn.Dropout) and drop.p == p
    # the paper's input: conv6 gives 1024 x 3 x 10 = 30,720 features
    assert enc.output_shape((184, 608)) == (1024, 3, 10)


@pytest.mark.parametrize("size", [(184, 608), (64, 192), (37, 101)])
def test_output_shape_formula_matches_forward(size):
    enc = FlowNetEncoder(width=0.0625).eval()
    with torch.no_grad():
        out = enc(torch.zeros(1, 6, *size))
    assert tuple(out.shape[1:]) == enc.output_shape(size)


def _flownet_file(tmp_path, enc, prefix="module.", drop=None, extra=True):
    state = {prefix + k: v.clone() for k, v in enc.state_dict().items() if not k.endswith("num_batches_tracked")}
    if drop:
        state.pop(prefix + drop)
    if extra:  # FlowNetS has more layers than the encoder: they are ignored
        state[prefix + "conv6_1.0.weight"] = torch.zeros(1024, 1024, 3, 3)
        state[prefix + "predict_flow6.weight"] = torch.zeros(2, 1024, 3, 3)
    path = tmp_path / "flownets_bn.pth.tar"
    torch.save({"epoch": 1, "state_dict": state}, path)
    return path


def test_flownet_weights_load_by_name(tmp_path):
    torch.manual_seed(1)
    source = FlowNetEncoder(width=1.0)
    for m in source.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.normal_()
    path = _flownet_file(tmp_path, source)
    target = FlowNetEncoder(width=1.0)
    n = load_flownet_weights(target, path)
    assert n == len([k for k in source.state_dict() if not k.endswith("num_batches_tracked")])
    for k, v in source.state_dict().items():
        if not k.endswith("num_batches_tracked"):
            assert torch.equal(target.state_dict()[k], v), k


def test_flownet_weights_fail_loudly(tmp_path):
    source = FlowNetEncoder(width=1.0)
    with pytest.raises(CheckpointError, match=r"1 missing key\(s\): conv4_1.1.running_var"):
        load_flownet_weights(FlowNetEncoder(width=1.0), _flownet_file(tmp_path, source, drop="conv4_1.1.running_var"))
    with pytest.raises(CheckpointError, match="shape mismatch"):
        load_flownet_weights(FlowNetEncoder(width=0.5), _flownet_file(tmp_path, source))
    with pytest.raises(CheckpointError, match="not found"):
        load_flownet_weights(FlowNetEncoder(width=0.5), tmp_path / "nope.pth")


def test_encoder_loads_from_a_vobench_deepvo_checkpoint(tmp_path):
    from baselines.deepvo import DeepVOConfig, DeepVONet
    from vobench.learning.checkpoint import save_checkpoint

    torch.manual_seed(3)
    config = DeepVOConfig(encoder_width=0.125, lstm_hidden=8, lstm_layers=1, image_size=(32, 96))
    net = DeepVONet(config)
    path = save_checkpoint(tmp_path / "deepvo.pt", {"method": "deepvo", "config_json": "{}", "model": net.state_dict()})
    target = FlowNetEncoder(width=0.125)
    load_flownet_weights(target, path)
    for k, v in net.encoder.state_dict().items():
        assert torch.equal(target.state_dict()[k], v), k
    with pytest.raises(CheckpointError, match="shape mismatch"):
        load_flownet_weights(FlowNetEncoder(width=0.25), path)
    empty = save_checkpoint(tmp_path / "other.pt",
                            {"method": "ekf", "config_json": "{}", "model": {"w": torch.zeros(1)}})
    with pytest.raises(CheckpointError, match="no encoder"):
        load_flownet_weights(target, empty)
