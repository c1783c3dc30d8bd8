"""Per-camera arms, sliding-window BiLSTM, fusion module, missing cameras, streaming, tiny training.

Uses the tiny stand-in encoder of conftest.py (the real encoder is exercised in test_real_encoder).
"""

import dataclasses
import math

import numpy as np
import pytest
import torch

from vobench.errors import ConfigError
from vobench.mcfusion.config import McFusionConfig
from vobench.mcfusion.mdn import MixtureParams, moment_match
from vobench.mcfusion.model import McFusionNet, fusion_loss, window_lengths
from vobench.mcfusion.stream import McFusionStream

H, W = 16, 24


def one_clock(b, t, c, dt=0.1):
    """Own times ``(B, C, T + 1)`` and reference times ``(B, T + 1)`` of cameras that fire together
    (the reference alignment is then the identity)."""
    ref = torch.arange(t + 1, dtype=torch.float64).expand(b, t + 1) * dt
    return ref[:, None].expand(b, c, t + 1).clone(), ref.clone()


def small_config(**kw):
    base = dict(cameras=("CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT"), reference_camera="CAM_FRONT", image_size=(H, W),
                lstm_hidden=8, fusion_hidden=16, fusion_rnn_hidden=12, camera_dropout=0.0)
    base.update(kw)
    return McFusionConfig(**base)


def test_window_lengths_match_loop_reference():
    rng = np.random.default_rng(0)
    avail = rng.random((4, 30)) > 0.25
    got = window_lengths(torch.from_numpy(avail), 5).numpy()
    ref = np.zeros_like(got)
    for b in range(4):
        run = 0
        for t in range(30):
            run = run + 1 if avail[b, t] else 0
            ref[b, t] = min(run, 5)
    np.testing.assert_array_equal(got, ref)


def test_arm_window_representation_matches_explicit_bilstm(tiny_encoder_factory):
    torch.manual_seed(0)
    net = McFusionNet(small_config(), tiny_encoder_factory).eval()
    arm = net.arms[0]
    b, t = 2, 9
    feats = torch.randn(b, t, 16)
    avail = torch.ones(b, t, dtype=torch.bool)
    avail[0, 4] = False  # a gap restarts the window
    r = arm.represent(feats, avail)
    for bi in range(b):
        for ti in range(t):
            if not avail[bi, ti]:
                assert torch.all(r[bi, ti] == 0)
                continue
            start = ti
            while start - 1 >= 0 and avail[bi, start - 1] and ti - start + 1 < 5:
                start -= 1
            _, (h, _) = arm.lstm(feats[bi, start:ti + 1][None])
            torch.testing.assert_close(r[bi, ti], torch.cat([h[-2, 0], h[-1, 0]]), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("share,layers,cov,fusion", [(True, 1, "diagonal", "window"),
                                                     (False, 1, "isotropic", "sequence"),
                                                     (True, 2, "diagonal", "window"),
                                                     (True, 1, "diagonal", "sequence")])
def test_streaming_equals_offline_with_missing_cameras(tiny_encoder_factory, share, layers, cov, fusion):
    """Batched fast path (1 layer) and per-camera fallback (2 layers) both equal the offline pass,
    with the fusion over sliding training-length windows or over the whole sequence."""
    torch.manual_seed(1)
    cfg = small_config(share_encoder=share, lstm_layers=layers, covariance=cov, fusion_inference=fusion)
    net = McFusionNet(cfg, tiny_encoder_factory).eval()
    net.scaler.fit(np.random.default_rng(0).normal(size=(50, 6)) * 0.1)
    t, c = 11, 3
    pairs = torch.randn(1, t, c, 6, H, W)
    avail = torch.ones(1, t, c, dtype=torch.bool)
    avail[0, 3:5, 1] = False
    avail[0, 8, 2] = False
    avail[0, 6, :] = False  # every camera missing at one step
    cam_t, ref_t = one_clock(1, t, c)
    with torch.no_grad():
        arms = net.arm_mixtures(pairs, avail)
        offline = net(pairs, avail, camera_times=cam_t, reference_times=ref_t)
        fused = offline.fused if fusion == "sequence" else net.fuse_windowed(offline.mixtures, offline.available,
                                                                             offline.share, cfg.window - 1)
    assert t > cfg.window  # several windows
    torch.testing.assert_close(offline.available, avail)  # one clock: a camera covers exactly its own pairs
    for fold, tol in ((False, 1e-5), (True, 1e-4)):  # BatchNorm folding: same function up to rounding
        stream = McFusionStream(net, fold_batchnorm=fold)
        for k in range(t):
            mix = stream.step(pairs[0, k], avail[0, k])
            torch.testing.assert_close(mix.mu[0, 0], arms.mu[0, k], rtol=tol, atol=tol)
            out = stream.fuse_step(offline.mixtures.map(lambda x: x[:, k:k + 1]), offline.available[:, k:k + 1],
                                   offline.share[:, k:k + 1])
            torch.testing.assert_close(out.fused[0, 0], fused[0, k], rtol=tol, atol=tol)


def test_missing_camera_inputs_are_ignored_and_outputs_nan(tiny_encoder_factory):
    torch.manual_seed(2)
    net = McFusionNet(small_config(), tiny_encoder_factory).eval()
    t = 6
    pairs = torch.randn(2, t, 3, 6, H, W)
    avail = torch.ones(2, t, 3, dtype=torch.bool)
    avail[:, 2:, 1] = False
    cam_t, ref_t = one_clock(2, t, 3)
    with torch.no_grad():
        out = net(pairs, avail, camera_times=cam_t, reference_times=ref_t)
        # garbage (even NaN) images of the missing camera change nothing
        pairs2 = pairs.clone()
        pairs2[:, 2:, 1] = float("nan")
        out2 = net(pairs2, avail, camera_times=cam_t, reference_times=ref_t)
    torch.testing.assert_close(out.fused, out2.fused)
    assert torch.isfinite(out.fused).all()
    assert torch.all(out.mixtures.mu[:, 2:, 1] == 0) and torch.all(out.mixtures.sigma[:, 2:, 1] == 0)
    # the fusion module also ignores whatever mixture values a missing camera carries
    junk = MixtureParams(*(x.clone() for x in (out.mixtures.log_alpha, out.mixtures.mu, out.mixtures.sigma)))
    junk.mu[:, 2:, 1] = float("nan")
    with torch.no_grad():
        fused3, _ = net.fuse(junk, avail, out.share)
    torch.testing.assert_close(fused3, out.fused)
    mean, cov = net.physical_moments(net.arm_mixtures(pairs, avail), avail)
    assert mean.shape == (2, t, 3, 6) and cov.shape == (2, t, 3, 6, 6)
    assert torch.isnan(mean[:, 2:, 1]).all() and torch.isnan(cov[:, 2:, 1]).all()
    assert torch.isfinite(mean[:, :, 0]).all() and torch.isfinite(cov[:, :, 0]).all()
    vo = net.vo_estimates(net.arm_mixtures(pairs, avail), avail)
    torch.testing.assert_close(vo[avail], mean[avail])  # mixture mean = moment-matched mean
    # the availability flag and the interpolation share reach the fusion input
    inp = net.fusion.inputs(out.mixtures, out.available, out.share)
    per_cam = inp.reshape(2, t, 3, -1)
    assert torch.all(per_cam[:, 2:, 1, -2] == 0) and torch.all(per_cam[:, :, 0, -2] == 1)
    assert torch.all(per_cam[:, 2:, 1, -1] == 0) and torch.allclose(per_cam[:, :, 0, -1], torch.ones(2, t))


def test_physical_moments_undo_standardisation(tiny_encoder_factory):
    torch.manual_seed(3)
    net = McFusionNet(small_config(), tiny_encoder_factory).eval()
    labels = np.random.default_rng(1).normal(size=(100, 6)) * np.array([1, 0.1, 0.01, 1e-3, 1e-3, 5e-3]) + 0.3
    net.scaler.fit(labels)
    pairs = torch.randn(1, 4, 3, 6, H, W)
    avail = torch.ones(1, 4, 3, dtype=torch.bool)
    with torch.no_grad():
        mix = net.arm_mixtures(pairs, avail)
    mean, cov = net.physical_moments(mix, avail)
    phys = net.scaler.mixture_to_physical(mix.map(lambda x: x.double()))
    ref_mean, ref_cov = moment_match(phys)
    torch.testing.assert_close(mean, ref_mean)
    torch.testing.assert_close(cov, ref_cov)
    std = torch.from_numpy(labels.std(0))
    assert torch.all(torch.diagonal(cov, dim1=-2, dim2=-1) >= (1e-3 * std) ** 2 * 0.999)


def test_mode_component_estimate(tiny_encoder_factory):
    net = McFusionNet(small_config(vo_estimate="mode_component"), tiny_encoder_factory)
    # shapes (B, T, C, M[, D]) = (1, 1, 1, 5, 6); scaler unfitted (identity)
    la = torch.log(torch.tensor([0.1, 0.6, 0.3, 1e-12, 1e-12])).reshape(1, 1, 1, 5)
    mu = torch.arange(30, dtype=torch.float32).reshape(1, 1, 1, 5, 6)
    mix = MixtureParams(la, mu, torch.ones_like(mu))
    est = net.vo_estimates(mix, torch.ones(1, 1, 1, dtype=torch.bool))
    torch.testing.assert_close(est[0, 0, 0], mu[0, 0, 0, 1].double())


def test_fusion_loss_weights_rotation():
    pred = torch.zeros(1, 2, 6)
    target = torch.tensor([[[1.0, 0, 0, 0, 0, 0], [0, 0, 0, 0.1, 0, 0]]])
    assert fusion_loss(pred, target, 100.0).item() == pytest.approx((1.0 + 100 * 0.01) / 2)


def test_xavier_init_and_forget_bias(tiny_encoder_factory):
    torch.manual_seed(0)
    net = McFusionNet(small_config(), tiny_encoder_factory)
    lstm = net.arms[0].lstm
    w = lstm.weight_ih_l0
    bound = math.sqrt(6.0 / (w.shape[0] + w.shape[1]))
    assert w.abs().max() <= bound and w.abs().max() > 0.8 * bound
    h = lstm.hidden_size
    forget = lstm.bias_ih_l0[h:2 * h] + lstm.bias_hh_l0[h:2 * h]
    assert torch.allclose(forget, torch.ones(h))
    assert torch.all(lstm.bias_ih_l0[:h] == 0)


def _toy_batch(gen, b=8, t=6, c=3):
    """Images whose channel means encode the motion: target_d = mean(ch d of frame 2) - mean(ch d of frame 1)."""
    targets = torch.randn(b, t, 6, generator=gen) * torch.tensor([1.0, 0.3, 0.1, 0.01, 0.01, 0.05])
    base = torch.randn(b, t, c, 6, H, W, generator=gen) * 0.1
    code = targets / torch.tensor([1.0, 0.3, 0.1, 0.01, 0.01, 0.05])
    pairs = base + code[:, :, None, :, None, None]
    avail = torch.ones(b, t, c, dtype=torch.bool)
    return pairs, avail, targets


def test_tiny_two_stage_training_reduces_both_losses(tiny_encoder_factory):
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    net = McFusionNet(small_config(camera_dropout=0.2), tiny_encoder_factory)
    pairs, avail, targets = _toy_batch(gen)
    net.scaler.fit(targets.reshape(-1, 6))
    net.train()
    opt = torch.optim.Adam(net.arm_parameters(), lr=1e-2)
    losses = []
    cam_targets = targets[:, :, None].expand(-1, -1, 3, -1)  # one clock: every camera's own motion
    cam_t, ref_t = one_clock(*avail.shape)
    for _ in range(40):
        opt.zero_grad()
        loss = net.arm_loss(pairs, avail, cam_targets)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) - 3.0  # NLL summed over 3 cameras
    net.config = dataclasses.replace(net.config, stage="fusion")  # stage 2, arms frozen
    net.train()
    assert not net.arms.training and net.fusion.training
    frozen = {k: v.clone() for k, v in net.state_dict().items() if k.startswith("arms.")}
    opt2 = torch.optim.Adam(net.fusion_parameters(), lr=1e-2)
    assert all(not n.startswith("arms.") for n, p in net.named_parameters()
               if any(p is q for q in net.fusion_parameters()))
    flosses = []
    for _ in range(40):
        opt2.zero_grad()
        loss = net.fusion_loss(pairs, avail, targets, cam_t, ref_t, generator=gen)
        loss.backward()
        opt2.step()
        flosses.append(loss.item())
    assert np.mean(flosses[-5:]) < 0.6 * np.mean(flosses[:5])
    for k, v in net.state_dict().items():  # parameters and BatchNorm statistics untouched
        if k.startswith("arms."):
            assert torch.equal(v, frozen[k]), f"{k} changed in stage 2 with frozen arms"


def test_gradients_finite_at_extreme_inputs(tiny_encoder_factory):
    torch.manual_seed(0)
    net = McFusionNet(small_config(), tiny_encoder_factory).train()
    net.scaler.fit(np.random.default_rng(0).normal(size=(20, 6)) * 1e-3)
    pairs = torch.full((2, 5, 3, 6, H, W), 1e4)
    pairs[1] = -1e4
    avail = torch.ones(2, 5, 3, dtype=torch.bool)
    avail[0, :, 2] = False
    targets = torch.full((2, 5, 6), 50.0)
    cam_t, ref_t = one_clock(2, 5, 3)
    loss = net.arm_loss(pairs, avail, targets[:, :, None].expand(-1, -1, 3, -1)) + net.fusion_loss(
        pairs, avail, targets, cam_t, ref_t)
    net.zero_grad()
    loss.backward()
    assert torch.isfinite(loss)
    for name, p in net.named_parameters():
        if p.grad is not None:
            assert torch.isfinite(p.grad).all(), name


def test_camera_count_mismatch_is_a_clear_error(tiny_encoder_factory):
    net = McFusionNet(small_config(), tiny_encoder_factory)
    with pytest.raises(ConfigError, match="3 cameras"):
        net.arm_mixtures(torch.zeros(1, 2, 2, 6, H, W), torch.ones(1, 2, 2, dtype=torch.bool))


def test_config_presets_and_validation():
    presets = McFusionConfig.presets()
    assert set(presets) >= {"default", "paper"}
    paper = presets["paper"]
    assert paper.num_components == 5 and paper.lstm_window == 5 and paper.lambda_rot == 100.0
    assert paper.lr == 1e-3 and paper.lr_patience == 8 and paper.lr_factor == 0.7
    assert paper.share_encoder is False and paper.covariance == "isotropic"
    with pytest.raises(ConfigError):
        McFusionConfig(covariance="full")
    with pytest.raises(ConfigError):
        McFusionConfig(reference_camera="CAM_NOPE")
    with pytest.raises(ConfigError, match="finetune_arms"):
        McFusionConfig(finetune_arms=True)
    with pytest.raises(ConfigError, match="frame_skips"):
        McFusionConfig(frame_skips=(1, 2))
    assert dataclasses.replace(McFusionConfig(), cameras=["CAM_FRONT"]).cameras == ("CAM_FRONT",)


def test_windowed_fusion_restarts_from_a_zero_state_for_each_window(tiny_encoder_factory):
    torch.manual_seed(4)
    cfg = small_config()
    net = McFusionNet(cfg, tiny_encoder_factory).eval()
    k = cfg.window - 1
    t = k + 4
    pairs, avail = torch.randn(1, t, 3, 6, H, W), torch.ones(1, t, 3, dtype=torch.bool)
    cam_t, ref_t = one_clock(1, t, 3)
    with torch.no_grad():
        out = net(pairs, avail, camera_times=cam_t, reference_times=ref_t)
        mix, share = out.mixtures, out.share
        windowed = net.fuse_windowed(mix, avail, share, k)
        for step in range(t):
            lo = max(0, step - k + 1)
            clip = mix.map(lambda x: x[:, lo:step + 1])
            expected, _ = net.fuse(clip, avail[:, lo:step + 1], share[:, lo:step + 1])
            torch.testing.assert_close(windowed[0, step], expected[0, -1])
        carried, _ = net.fuse(mix, avail, share)
    assert not torch.allclose(windowed[0, k:], carried[0, k:])  # the carried state differs after one window
    torch.testing.assert_close(windowed[0, :k], carried[0, :k])
