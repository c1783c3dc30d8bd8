"""End to end with the real encoder and the shared trainer: two-stage training on tiny three-camera
sequences, inference, saved outputs, missing frames, registry entry."""

import dataclasses

import numpy as np
import pytest
import torch

from vobench.errors import CheckpointError, ConfigError
from vobench.learning.labels import relative_pose_labels
from vobench.mcfusion import McFusionConfig, McFusionPrediction, build_method, run_sequence, train_two_stage
from vobench.mcfusion.inference import load_model, step_availability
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
    config_class, run = spec.load()
    assert config_class is McFusionConfig and run is run_sequence


def test_step_availability_marks_dropped_frames(multicam_sequences):
    seq = multicam_sequences[2]
    times, frames, avail = step_availability(seq, tiny_config())
    assert avail.shape == (15, 3) and avail[:, 0].all() and avail[:, 2].all()
    back = avail[:, 1]
    # reference frames 5, 6, 7 and 12 have no CAM_BACK frame: the pairs touching them are missing
    assert set(np.flatnonzero(~back)) == {4, 5, 6, 7, 11, 12}
    assert (frames[1] == -1).sum() == 4


def test_prepare_config_measures_statistics(multicam_sequences):
    cfg = prepare_config(tiny_config(), multicam_sequences[:2])
    labels = np.concatenate([relative_pose_labels(s.camera("CAM_FRONT").ego_poses.poses) for s in multicam_sequences[:2]])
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
    item = ds[1]  # start frame 2: covers reference frames 2..7, CAM_BACK missing at 5..7
    batch = {k: (v[None] if isinstance(v, torch.Tensor) else torch.tensor([v])) for k, v in item.items()}
    pairs, avail, labels = batch_to_pairs(batch)
    assert pairs.shape == (1, 5, 3, 6, 32, 96) and avail.shape == (1, 5, 3) and labels.shape == (1, 5, 6)
    torch.testing.assert_close(pairs[0, 0, 0, 3:], item["images"][0, 1])  # second frame of pair 0 = frame 1
    assert avail[0, :, 1].tolist() == [True, True, False, False, False]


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
    assert res.info["missing_steps"] == {"CAM_FRONT": 0, "CAM_BACK": 6, "CAM_FRONT_LEFT": 0}
    cal = res.info["calibration"]["CAM_BACK"]
    assert cal["n"] == 15 - 6 and len(cal["coverage_1sigma"]) == 6

    pred = McFusionPrediction.load(tmp_path / "mcfusion_outputs.npz")
    t, c = 15, 3
    assert pred.mean.shape == (t, c, 6) and pred.cov.shape == (t, c, 6, 6) and pred.fused.shape == (t, 6)
    assert pred.mu.shape == (t, c, 5, 6) and pred.log_alpha.shape == (t, c, 5)
    back = pred.available[:, 1]
    assert np.isnan(pred.mean[~back, 1]).all() and np.isnan(pred.cov[~back, 1]).all()
    ok = pred.available
    assert np.isfinite(pred.mean[ok]).all() and np.isfinite(pred.fused).all()
    assert np.all(np.linalg.eigvalsh(pred.cov[ok]) > 0)
    np.testing.assert_allclose(pred.vo[ok], pred.mean[ok])  # mixture mean is the VO estimate
    np.testing.assert_allclose(np.exp(pred.log_alpha[ok]).sum(-1), 1.0, rtol=1e-6)
    meas = pred.to_ekf_measurements()  # the EKF's input type accepts them (validates shapes, PSD)
    assert meas.means.shape == (t, c, 6)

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
    from vobench.mcfusion.model import McFusionStream

    _, _, second = trained
    net, cfg, _ = load_model(second.best_checkpoint)
    seq = multicam_sequences[2]
    res = run_sequence(seq, checkpoint=second.best_checkpoint)
    fused = res.estimate.relative_poses()
    times, frames, avail = step_availability(seq, cfg)
    stream = McFusionStream(net)
    for k in range(len(times) - 1):
        pairs = torch.zeros(3, 6, 32, 96)
        for c, ch in enumerate(cfg.cameras):
            if avail[k, c]:
                imgs = np.stack([seq.cameras[ch].image(int(frames[c, k + j]), size=cfg.image_size) for j in (0, 1)])
                x = normalise_images(imgs, cfg.image_mean, cfg.image_std)
                pairs[c] = torch.cat([x[0], x[1]])
        out = stream.step(pairs, torch.from_numpy(avail[k]))
        from vobench.learning.labels import labels_to_relative_poses

        rel = labels_to_relative_poses(out.fused[0, 0].double().numpy())
        np.testing.assert_allclose(rel, fused[k], atol=1e-5)


def test_config_json_roundtrip_through_trainer_helpers():
    from vobench.configs import config_from_json, config_to_json

    cfg = dataclasses.replace(tiny_config(), target_mean=(0.5,) * 6, target_std=(0.1,) * 6)
    back = config_from_json(McFusionConfig, config_to_json(cfg))
    assert back == cfg
