"""MC-Fusion on the real nuScenes firing pattern (per-camera delays, 100/100/50 ms gaps, a dropped
sweep, unequal frame counts): every camera learns and is scored on its own clock."""

import copy
import json

import numpy as np
import pytest
import torch

from vobench.clocks import camera_clocks, own_pairs
from vobench.data.base import synchronise
from vobench.learning.labels import relative_pose_labels
from vobench.learning.windows import MultiCameraWindowDataset
from vobench.mcfusion import McFusionConfig, train_two_stage
from vobench.mcfusion.inference import load_model, predict
from vobench.mcfusion.model import window_lengths

#: the cameras of the ``nuscenes_timing_sequences`` fixture (conftest.py)
CAMS = ("CAM_FRONT", "CAM_BACK_LEFT", "CAM_FRONT_LEFT", "CAM_BACK")

WINDOW = 6


def tiny_config(**kw):
    base = dict(name="tiny", cameras=CAMS, image_size=(32, 96), encoder_width=0.125, lstm_hidden=16, fusion_hidden=16,
                fusion_rnn_hidden=16, window=WINDOW, stride=2, batch_size=4, epochs=1, epochs_fusion=1, seed=0)
    base.update(kw)
    return McFusionConfig(**base)


def test_the_fixture_has_the_old_duplicate_frame_problem(nuscenes_timing_sequences):
    """Nearest-timestamp synchronisation on CAM_FRONT hands CAM_BACK_LEFT one frame twice: the
    pattern the own-clock pipeline must never train on."""
    assert tuple(nuscenes_timing_sequences[0].cameras) == CAMS
    _, idx = synchronise(nuscenes_timing_sequences[0], "CAM_FRONT", max_diff=0.05)
    picks = idx["CAM_BACK_LEFT"][idx["CAM_BACK_LEFT"] >= 0]
    assert (np.diff(picks) == 0).any()


def test_training_pairs_are_distinct_frames_labelled_over_their_own_interval(nuscenes_timing_sequences):
    ds = MultiCameraWindowDataset(nuscenes_timing_sequences, CAMS, window=WINDOW, stride=1, size=(32, 96))
    checked = 0
    for i in range(len(ds)):
        item = ds[i]
        seq, ref = ds.streams[int(ds.index[i, 0])]
        origin = float(ref.timestamps[int(ds.index[i, 1])])
        for c, channel in enumerate(CAMS):
            stream = seq.cameras[channel]
            avail = item["pair_available"][c].numpy()
            times = item["camera_times"][c].numpy() + origin
            for k in np.flatnonzero(avail):
                # the pair's frames are two different frames of this camera, consecutive in its own stream
                f0 = int(np.argmin(np.abs(stream.timestamps - times[k])))
                f1 = int(np.argmin(np.abs(stream.timestamps - times[k + 1])))
                assert f1 == f0 + 1 and abs(stream.timestamps[f0] - times[k]) < 1e-6
                assert not torch.equal(item["images"][c, k], item["images"][c, k + 1])
                # label interval == image interval: the vehicle motion between exactly these frames' times
                expected = relative_pose_labels(stream.ego_poses.poses[[f0, f1]])[0]
                np.testing.assert_allclose(item["camera_labels"][c, k].numpy(), expected, rtol=1e-5, atol=1e-6)
                np.testing.assert_allclose(item["images"][c, k + 1].permute(1, 2, 0).numpy(),
                                           stream.image(f1, size=(32, 96)) / 255.0 - 0.5, atol=1e-6)
                checked += 1
            # the camera's own frames cover the reference window
            ref_t = item["reference_times"].numpy() + origin
            first = times[0]
            assert first <= ref_t[0] + 1e-9 or first == stream.timestamps[0]
    assert checked > 500


def test_training_and_inference_see_the_same_pairs_and_window_lengths(nuscenes_timing_sequences):
    seq = nuscenes_timing_sequences[2]  # CAM_BACK lacks frame 8, CAM_BACK_LEFT frames 12-14
    cfg = tiny_config()
    full = camera_clocks(seq, CAMS, cfg.max_pair_dt)
    inference_len = window_lengths(torch.from_numpy(full.available), cfg.lstm_window).numpy()   # (C, P)
    for c, channel in enumerate(CAMS):
        np.testing.assert_array_equal(full.available[c, :len(seq.cameras[channel]) - 1],
                                      own_pairs(seq.cameras[channel].timestamps, cfg.max_pair_dt))
    # a camera firing 35 ms after the reference reaches full BiLSTM windows at inference (it used to restart
    # at every other step)
    assert inference_len[CAMS.index("CAM_BACK_LEFT")].max() == cfg.lstm_window
    assert (inference_len.max(axis=1) == cfg.lstm_window).all()
    ds = MultiCameraWindowDataset([seq], CAMS, window=WINDOW, stride=1, size=(32, 96), max_pair_dt=cfg.max_pair_dt)
    ref = seq.camera("CAM_FRONT")
    for i in range(len(ds)):
        item = ds[i]
        origin = float(ref.timestamps[int(ds.index[i, 1])])
        avail = item["pair_available"].numpy()
        train_len = window_lengths(torch.from_numpy(avail), cfg.lstm_window).numpy()
        for c, channel in enumerate(CAMS):
            t = seq.cameras[channel].timestamps
            present = np.isfinite(item["camera_times"][c].numpy())
            first = int(np.argmin(np.abs(t - (item["camera_times"][c, 0].item() + origin))))
            n = int(present.sum())
            # the same pair decisions as inference on the same frames
            np.testing.assert_array_equal(avail[c, :n - 1], full.available[c, first:first + n - 1])
            # windows: the inference window, cut where the clip starts
            for k in range(n - 1):
                assert train_len[c, k] == min(inference_len[c, first + k], k + 1)


@pytest.fixture(scope="module")
def trained_nuscenes(nuscenes_timing_sequences, tmp_path_factory):
    out = tmp_path_factory.mktemp("mcfusion_ns_run")
    _, second = train_two_stage(nuscenes_timing_sequences[:2], nuscenes_timing_sequences[2:], out,
                                config=tiny_config(), progress=False)
    return second.best_checkpoint


def test_inference_masks_cameras_absent_from_a_reference_interval(trained_nuscenes, nuscenes_timing_sequences):
    seq = nuscenes_timing_sequences[2]
    net, cfg, _ = load_model(trained_nuscenes)
    pred = predict(net, cfg, seq)
    ref_t = pred.timestamps
    for c, channel in enumerate(CAMS):
        t = seq.cameras[channel].timestamps
        avail = pred.available[c, :len(t) - 1]
        for j in range(len(ref_t) - 1):
            lo, hi = ref_t[j], ref_t[j + 1]
            inside = [k for k in range(len(t) - 1) if t[k + 1] > lo and t[k] < hi]
            covered = t[0] <= lo + 1e-9 and t[-1] >= hi - 1e-9 and all(avail[k] for k in inside)
            assert pred.reference_available[j, c] == covered, (channel, j)
    back_left = CAMS.index("CAM_BACK_LEFT")
    assert not pred.reference_available[:, back_left].all() and pred.reference_available[:, back_left].any()
    assert np.isfinite(pred.fused).all()


def test_table_one_scores_each_camera_on_its_own_frames_as_evo_does(trained_nuscenes, nuscenes_timing_sequences,
                                                                     tmp_path):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    from vobench.methods import get_method
    from vobench.runner import process_sequence

    seq = nuscenes_timing_sequences[2]
    status = process_sequence(get_method("mcfusion"), None, seq, tmp_path, checkpoint=trained_nuscenes)
    assert status["status"] == "complete", status.get("reason")
    scores = json.loads((tmp_path / "metrics.json").read_text())["cameras"]
    assert set(scores) == set(CAMS)
    for channel in CAMS:
        gt_file, est_file = tmp_path / f"groundtruth_{channel}.tum", tmp_path / f"estimate_{channel}.tum"
        ref = file_interface.read_tum_trajectory_file(str(gt_file))
        est = file_interface.read_tum_trajectory_file(str(est_file))
        # its own ground truth: its ego poses at its own timestamps (not the reference camera's)
        own = seq.cameras[channel]
        k = np.searchsorted(own.timestamps, ref.timestamps[0] - 1e-6)
        np.testing.assert_allclose(ref.timestamps, own.timestamps[k:k + len(ref.timestamps)], atol=1e-6)
        ref, est = sync.associate_trajectories(ref, est, max_diff=1e-4)
        rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1.0, metrics.Unit.frames, all_pairs=False)
        rpe.process_data((copy.deepcopy(ref), copy.deepcopy(est)))
        assert scores[channel]["rpe"]["rmse"] == pytest.approx(rpe.get_statistic(metrics.StatisticsType.rmse),
                                                                rel=1e-9)
        assert scores[channel]["n_matched"] == len(est.timestamps)


def test_windows_over_a_dropped_reference_sweep_hold_every_own_frame(multicam_factory, tmp_path):
    """Where the reference camera drops sweeps inside a window, the window spans more time and the
    other cameras need more frames: items are padded to the most any window needs."""
    seq = multicam_factory(tmp_path, "drops", frames=20, cameras=CAMS, nuscenes_timing=True,
                                 drop={"CAM_FRONT": [5, 7, 8]})
    ds = MultiCameraWindowDataset([seq], CAMS, window=WINDOW, stride=1, size=(32, 96))
    assert ds.frames_per_camera > WINDOW + 2
    ref = seq.camera("CAM_FRONT")
    for i in range(len(ds)):
        item = ds[i]
        start = int(ds.index[i, 1])
        span = ref.timestamps[[start, start + WINDOW - 1]]
        for c, channel in enumerate(CAMS):
            t = seq.cameras[channel].timestamps
            n = int(np.isfinite(item["camera_times"][c].numpy()).sum())
            first, last = np.searchsorted(t, span[0], side="right") - 1, np.searchsorted(t, span[1], side="left")
            assert n == min(last, len(t) - 1) - max(first, 0) + 1
