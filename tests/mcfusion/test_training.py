"""End to end with the real encoder and the shared trainer: two-stage training on tiny three-camera
sequences, inference, saved outputs, missing frames, registry entry."""

import dataclasses

import numpy as np
import pytest
import torch

from vobench.errors import CheckpointError, ConfigError
from vobench.learning.labels import relative_pose_labels
from vobench.mcfusion import McFusionConfig, McFusionPrediction, build_method, run_sequence, train_two_stage
from vobench.mcfusion.inference import load_model, sequence_clocks
from vobench.mcfusion.method import batch_to_pairs, prepare_config
from vobench.methods import get_method

CAMS = ("CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT")


def tiny_config(**kw):
    base = dict(name="tiny", cameras=CAMS, image_size=(32, 96), encoder_width=0.125, lstm_hidden=16,
                fusion_hidden=16, fusion_rnn_hidden=16, window=6, stride=2, batch_size=4, epochs=1,
                epochs_fusion=1, seed=0, camera_dropout=0.2)
    base.update(kw)
    return McFusionConfig(**base)


@pytest.fixture(scope="module")
def trained(multicam_sequences, tmp_path_factory):
    out = tmp_path_factory.mktemp("mcfusion_run")
    first, second = train_two_stage(multicam_sequences[:2], multicam_sequences[2:], out, config=tiny_config(),
                                    progress=False)
    return out, first, second


def test_registry_entry():
    spec = get_method("mcfusion")
    assert spec.needs_checkpoint and spec.alignment == "none"
    assert spec.config_class is McFusionConfig and spec.presets() == McFusionConfig.presets()
    assert spec.config_in_checkpoint and spec.artifacts[0].path == "mcfusion/fusion/best.pt"


def test_own_clocks_mark_gaps(multicam_sequences):
    seq = multicam_sequences[2]
    ref_times, clocks, origin = sequence_clocks(seq, tiny_config())
    np.testing.assert_allclose(ref_times + origin, seq.camera("CAM_FRONT").timestamps)
    assert clocks.available.shape == (3, 15) and clocks.available[0].all() and clocks.available[2].all()
    # CAM_BACK lacks frames 5-7 and 12: 12 own frames; 4 -> 8 (333 ms) is no pair, 11 -> 13 (167 ms) is
    back = clocks.available[1]
    assert back[:11].tolist() == [True] * 4 + [False] + [True] * 6 and not back[11:].any()
    np.testing.assert_array_equal(clocks.frames[1, :12], np.arange(12))
    assert (clocks.frames[1, 12:] == -1).all() and np.isnan(clocks.times[1, 12:]).all()


def test_prepare_config_measures_statistics(multicam_sequences):
    cfg = prepare_config(tiny_config(), multicam_sequences[:2])
    # the label standardisation pools every camera's own-pair motion
    labels = np.concatenate([relative_pose_labels(s.cameras[c].ego_poses.poses) for s in multicam_sequences[:2]
                             for c in CAMS])
    np.testing.assert_allclose(cfg.target_std, labels.std(0))
    assert cfg.image_mean is not None and len(cfg.image_std) == 3
    net = build_method(cfg).model
    np.testing.assert_allclose(net.scaler.std.numpy(), labels.std(0))


def test_stage_two_needs_arms_checkpoint():
    with pytest.raises(ConfigError, match="arms_checkpoint"):
        build_method(tiny_config(stage="fusion"))


def test_batch_to_pairs_layout(multicam_sequences):
    cfg = prepare_config(tiny_config(), multicam_sequences[2:])
    method = build_method(cfg)
    ds = method.train_dataset(multicam_sequences[2:])
    item = ds[1]  # reference frames 2..7; CAM_BACK's own frames 2, 3, 4, then 8 (frames 5-7 dropped)
    batch = {k: (v[None] if isinstance(v, torch.Tensor) else torch.tensor([v])) for k, v in item.items()}
    pairs, avail, labels = batch_to_pairs(batch)
    # P = 6 own pairs at most per camera: CAM_FRONT_LEFT (+22 ms) needs 7 frames to cover 6 reference frames
    p = ds.frames_per_camera - 1
    assert p == 6
    assert pairs.shape == (1, p, 3, 6, 32, 96) and avail.shape == (1, p, 3) and labels.shape == (1, p, 3, 6)
    torch.testing.assert_close(pairs[0, 0, 0, 3:], item["images"][0, 1])  # second frame of pair 0 = frame 1
    # CAM_FRONT (the reference): its frames 2..7 exactly; CAM_BACK (+11 ms): from its frame 1 (before tau_0)
    assert avail[0, :, 0].tolist() == [True] * 5 + [False]
    assert avail[0, :, 1].tolist() == [True, True, True, False, False, False]
    assert avail[0, :, 2].all()
    back = multicam_sequences[2].cameras["CAM_BACK"]
    np.testing.assert_allclose(item["camera_times"][1, :5].numpy() + item_origin(multicam_sequences[2], 2),
                               back.timestamps[[1, 2, 3, 4, 5]])
    np.testing.assert_allclose(labels[0, :3, 1].numpy(), relative_pose_labels(back.ego_poses.poses[1:5]),
                               rtol=1e-5, atol=1e-6)
    assert item["labels"].shape == (5, 6) and item["reference_times"].shape == (6,)


def item_origin(seq, start):
    """Origin of a training item's times: its first reference frame."""
    return float(seq.camera("CAM_FRONT").timestamps[start])


def test_two_stage_training_and_inference(trained, multicam_sequences, tmp_path):
    out, first, second = trained
    assert second is not None and first.best_checkpoint.is_file() and second.best_checkpoint.is_file()
    assert all(np.isfinite(h["train_loss"]) for h in first.history + second.history)
    # stage 2 left the arms exactly as stage 1 made them
    a = torch.load(first.best_checkpoint, weights_only=True)["model"]
    b = torch.load(second.best_checkpoint, weights_only=True)["model"]
    arm_keys = [k for k in a if k.startswith(("arms.", "scaler."))]
    assert arm_keys and all(torch.equal(a[k], b[k]) for k in arm_keys)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("fusion."))

    seq = multicam_sequences[2]
    res = run_sequence(seq, camera=None, checkpoint=second.best_checkpoint, output_dir=tmp_path)
    assert res.status == "complete" and len(res.estimate) == len(seq.camera("CAM_FRONT"))
    np.testing.assert_allclose(res.estimate.timestamps, seq.camera("CAM_FRONT").timestamps)
    assert set(res.camera_estimates) == set(CAMS)
    assert res.info["own_pairs"] == {"CAM_FRONT": 15, "CAM_BACK": 10, "CAM_FRONT_LEFT": 15}
    # CAM_BACK is missing on the reference steps its gap overlaps (4..8) and at step 0 (its first frame
    # is after tau_0); CAM_FRONT_LEFT only at step 0
    assert res.info["missing_reference_steps"] == {"CAM_FRONT": 0, "CAM_BACK": 6, "CAM_FRONT_LEFT": 1}
    cal = res.info["calibration"]["CAM_BACK"]
    assert cal["n"] == 10 and len(cal["coverage_1sigma"]) == 6
    # each camera's estimate is on its own frame times, never filled across a gap: CAM_BACK's longest run
    back = seq.cameras["CAM_BACK"]
    np.testing.assert_allclose(res.camera_estimates["CAM_BACK"].timestamps, back.timestamps[5:12])
    np.testing.assert_allclose(res.camera_estimates["CAM_FRONT_LEFT"].timestamps,
                               seq.cameras["CAM_FRONT_LEFT"].timestamps)

    pred = McFusionPrediction.load(tmp_path / "mcfusion_outputs.npz")
    p, t, c = 15, 15, 3
    assert pred.mean.shape == (c, p, 6) and pred.cov.shape == (c, p, 6, 6) and pred.fused.shape == (t, 6)
    assert pred.mu.shape == (c, p, 5, 6) and pred.log_alpha.shape == (c, p, 5)
    assert pred.reference_available.shape == (t, c) and pred.reference_share.shape == (t, c)
    np.testing.assert_allclose(pred.camera_timestamps[1, :12], back.timestamps)
    ok = pred.available
    assert np.isnan(pred.mean[~ok]).all() and np.isnan(pred.cov[~ok]).all()
    assert np.isfinite(pred.mean[ok]).all() and np.isfinite(pred.fused).all()
    assert np.all(np.linalg.eigvalsh(pred.cov[ok]) > 0)
    np.testing.assert_allclose(pred.vo[ok], pred.mean[ok])  # mixture mean is the VO estimate
    np.testing.assert_allclose(np.exp(pred.log_alpha[ok]).sum(-1), 1.0, rtol=1e-6)
    meas = pred.to_ekf_measurements()  # the EKF's input type accepts them (validates shapes, PSD, time spans)
    assert meas.means.shape == (p, c, 6) and meas.n_steps == t and meas.camera_timestamps.shape == (p + 1, c)

    # the per-camera estimate path and the stage-1 guard
    res_cam = run_sequence(seq, camera="CAM_FRONT_LEFT", checkpoint=first.best_checkpoint)
    assert res_cam.info["camera"] == "CAM_FRONT_LEFT"
    with pytest.raises(CheckpointError, match="stage-1"):
        run_sequence(seq, camera=None, checkpoint=first.best_checkpoint)
    with pytest.raises(CheckpointError, match="architecture"):
        run_sequence(seq, config=tiny_config(lstm_hidden=32), checkpoint=second.best_checkpoint)
    with pytest.raises(CheckpointError):
        run_sequence(seq, checkpoint=None)


def test_inference_matches_streaming(trained, multicam_sequences):
    """The offline sequence pass and the frame-by-frame stream give the same fused poses."""
    from vobench.learning.windows import normalise_images
    from vobench.mcfusion.stream import McFusionStream

    _, _, second = trained
    net, cfg, _ = load_model(second.best_checkpoint)
    seq = multicam_sequences[2]
    from vobench.learning.labels import labels_to_relative_poses
    from vobench.mcfusion.mdn import MixtureParams

    res = run_sequence(seq, checkpoint=second.best_checkpoint)
    fused = res.estimate.relative_poses()
    ref_times, clocks, _ = sequence_clocks(seq, cfg)
    avail = clocks.available.T  # (P, C)
    stream = McFusionStream(net)
    mixes = []
    for k in range(clocks.n_pairs):  # every camera's next own pair
        pairs = torch.zeros(3, 6, 32, 96)
        for c, ch in enumerate(cfg.cameras):
            if avail[k, c]:
                imgs = np.stack([seq.cameras[ch].image(int(clocks.frames[c, k + j]), size=cfg.image_size)
                                 for j in (0, 1)])
                x = normalise_images(imgs, cfg.image_mean, cfg.image_std)
                pairs[c] = torch.cat([x[0], x[1]])
        mixes.append(stream.step(pairs, torch.from_numpy(avail[k])))
    mix = MixtureParams.join(mixes, torch.cat, dim=1)
    ref_mix, ref_avail, share = net.align_to_reference(mix, torch.from_numpy(avail)[None], clocks.times[None],
                                                       ref_times[None])
    for k in range(len(ref_times) - 1):
        out = stream.fuse_step(ref_mix.map(lambda x: x[:, k:k + 1]), ref_avail[:, k:k + 1], share[:, k:k + 1])
        rel = labels_to_relative_poses(out.fused[0, 0].double().numpy())
        np.testing.assert_allclose(rel, fused[k], atol=1e-5)


def test_config_json_roundtrip_through_trainer_helpers():
    from vobench.configs import config_from_json, config_to_json

    cfg = dataclasses.replace(tiny_config(), target_mean=(0.5,) * 6, target_std=(0.1,) * 6)
    back = config_from_json(McFusionConfig, config_to_json(cfg))
    assert back == cfg
