"""Tests of the ORB/KLT monocular VO baseline (``baselines.orb``).

Geometry is checked against exactly known synthetic motions (correspondences fed straight to
the back end), real quality against KITTI 06 with thresholds derived from trivial baselines
(zero motion, constant-velocity extrapolation of the method's own first step), and bad input
against the documented NR / error behaviour.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from baselines.orb import (
    OrbConfig,
    camera_to_vehicle,
    run_sequence,
    track_frames,
    two_view_geometry,
)
from vobench import geometry
from vobench.data.base import CameraStream, Sequence
from vobench.errors import ConfigError, DataError
from vobench.paths import shared_data_dir
from vobench.trajectory import Trajectory, align

SHARED_DATA = shared_data_dir()
KITTI_ROOT = SHARED_DATA / "kitti"

K_SYNTH = np.array([[400.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
HW_SYNTH = (480, 640)


# ---------------------------------------------------------------------- synthetic helpers
def curved_camera_path(n: int, step: float = 1.0) -> np.ndarray:
    """``(n, 4, 4)`` world <- camera poses: forward motion along camera z with a yaw rate and
    oscillating pitch/roll, so consecutive rotations do not commute (a wrong composition order
    gives a visibly wrong trajectory)."""
    k = np.arange(n)
    rpy = np.c_[0.03 * np.sin(0.4 * k), 0.025 * np.cos(0.3 * k), 0.035 * k]  # (roll, pitch, yaw) per frame, rad
    # camera axes: x right, y down, z forward; rotate about the camera's y (yaw), x (pitch), z (roll)
    rel = np.zeros((n - 1, 4, 4))
    d = np.diff(rpy, axis=0)
    rot = geometry.so3_exp(np.c_[d[:, 1], d[:, 2], d[:, 0]])
    rel[:, :3, :3] = rot
    rel[:, :3, 3] = np.c_[0.05 * np.sin(k[1:]), 0.02 * np.cos(k[1:]), np.full(n - 1, step)]
    rel[:, 3, 3] = 1.0
    return geometry.chain_relative_poses(rel)


def scene_points(cam_poses: np.ndarray, per_frame: int, rng) -> np.ndarray:
    """World points ``(m, 3)`` scattered in the view frustum of every camera, 6..60 m deep."""
    pts = []
    for T in cam_poses:
        u = rng.uniform(0, HW_SYNTH[1], per_frame)
        v = rng.uniform(0, HW_SYNTH[0], per_frame)
        z = rng.uniform(6.0, 60.0, per_frame)
        x_cam = np.c_[(u - K_SYNTH[0, 2]) / K_SYNTH[0, 0] * z, (v - K_SYNTH[1, 2]) / K_SYNTH[1, 1] * z, z]
        pts.append(x_cam @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(pts)


def project(T_world_cam, X, noise_px: float = 0.0, rng=None):
    """Pixels ``(m, 2)`` of world points and a visibility mask (in front, inside the image)."""
    Xc = (X - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
    uvw = Xc @ K_SYNTH.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:]
    if noise_px:
        uv = uv + rng.normal(0.0, noise_px, uv.shape)
    vis = (Xc[:, 2] > 1.0) & (uv[:, 0] >= 0) & (uv[:, 0] < HW_SYNTH[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < HW_SYNTH[0])
    return uv, vis


class ExactFrontend:
    """Stands in for :class:`KltOrbTracker`: the "image" of frame k is k, tracks are the exact
    projections of known world points (ids = point indices), optionally noisy; frames listed in
    ``blackout`` see nothing (a tracking loss)."""

    def __init__(self, cam_poses, X, noise_px=0.0, blackout=(), seed=0):
        self.cam_poses, self.X, self.noise, self.blackout = cam_poses, X, noise_px, set(blackout)
        self.rng = np.random.default_rng(seed)
        self.k = -1
        self.ids = np.zeros(0, np.int64)
        self.pts = np.zeros((0, 2), np.float32)
        self._uv = self._vis = None

    def _observe(self, k):
        self.k = k
        self._uv, self._vis = project(self.cam_poses[k], self.X, self.noise, self.rng)
        if k in self.blackout:
            self._vis = np.zeros_like(self._vis)

    def start(self, k):
        self._observe(k)
        self.ids = np.flatnonzero(self._vis)
        self.pts = self._uv[self.ids].astype(np.float32)
        return self.ids, self.pts

    def track(self, k):
        self._observe(k)
        self.ids = self.ids[self._vis[self.ids]]
        self.pts = self._uv[self.ids].astype(np.float32)
        return self.ids, self.pts

    def top_up(self):
        self.ids = np.flatnonzero(self._vis)
        self.pts = self._uv[self.ids].astype(np.float32)
        return self.ids, self.pts


def run_exact(n=30, noise_px=0.0, blackout=(), seed=1, **cfg):
    rng = np.random.default_rng(seed)
    truth = curved_camera_path(n)
    X = scene_points(truth, 60, rng)
    frontend = ExactFrontend(truth, X, noise_px, blackout, seed)
    vo = track_frames(range(n), K_SYNTH, HW_SYNTH, OrbConfig(**cfg), frontend=frontend)
    return vo, truth


def textured_image(seed=0, hw=(240, 320)) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, hw).astype(np.float32), (0, 0), 2.0)
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img.astype(np.uint8)


def image_sequence(paths, K=K_SYNTH, hw=(240, 320), T_vc=None, name="synthetic") -> Sequence:
    n = len(paths)
    stream = CameraStream("CAM_FRONT", np.arange(n) / 10.0, tuple(str(p) for p in paths), K, hw,
                          np.eye(4) if T_vc is None else T_vc, None)
    return Sequence(name, "nuscenes", {"CAM_FRONT": stream}, "CAM_FRONT")


def write_images(folder: Path, images) -> list:
    import cv2

    paths = []
    for i, img in enumerate(images):
        p = folder / f"{i:06d}.png"
        cv2.imwrite(str(p), img)
        paths.append(p)
    return paths


# ---------------------------------------------------------------------- two-view geometry
@pytest.mark.parametrize("noise_px", [0.0, 0.3])
def test_two_view_recovers_known_relative_pose(noise_px):
    rng = np.random.default_rng(3)
    T_ref = np.eye(4)
    T_rel = geometry.make_poses(geometry.so3_exp(np.array([0.02, -0.05, 0.01])), np.array([0.2, -0.1, 1.0]))
    X = scene_points(np.stack([T_ref]), 400, rng)
    p_ref, v_ref = project(T_ref, X, noise_px, rng)
    p_cur, v_cur = project(T_rel, X, noise_px, rng)
    vis = v_ref & v_cur
    tv = two_view_geometry(p_ref[vis], p_cur[vis], K_SYNTH, threshold_px=1.0)
    assert tv.ok and tv.n_inliers > 0.9 * vis.sum()
    rot_err = np.degrees(geometry.rotation_angle(tv.R_ref_cur.T @ T_rel[:3, :3]))
    t_true = T_rel[:3, 3] / np.linalg.norm(T_rel[:3, 3])
    dir_err = np.degrees(np.arccos(np.clip(tv.t_ref_cur @ t_true, -1, 1)))
    # 0.3 px on a 640 px, f = 400 camera: a tenth of a degree (the rotation/translation
    # ambiguity of a narrow view); exact input: exact output
    assert rot_err < (1e-4 if noise_px == 0 else 0.3)
    assert dir_err < (1e-3 if noise_px == 0 else 3.0)
    # triangulated points (unit baseline) are the true points divided by the baseline length
    base = np.linalg.norm(T_rel[:3, 3])
    idx = np.flatnonzero(vis)[tv.valid]
    rel_err = np.linalg.norm(tv.points_ref[tv.valid] * base - X[idx], axis=1) / np.linalg.norm(X[idx], axis=1)
    assert np.median(rel_err) < (1e-6 if noise_px == 0 else 0.15)


def test_two_view_rejects_too_few_points():
    tv = two_view_geometry(np.zeros((5, 2)), np.ones((5, 2)), K_SYNTH)
    assert not tv.ok and "correspondences" in tv.reason


# ---------------------------------------------------------------------- chaining and scale
def _similarity_errors(poses_est: dict, truth: np.ndarray):
    idx = np.array(sorted(poses_est))
    est = Trajectory(np.stack([poses_est[k] for k in idx]))
    ref = Trajectory(geometry.compose(geometry.inverse(truth[idx[0]]), truth[idx]))
    a = align(est, ref, "sim3")
    # rotations need no alignment: both trajectories start at the identity (scale-free)
    rot = np.degrees(geometry.rotation_angle(np.einsum("nji,njk->nik", est.rotations, ref.rotations)))
    pos = np.linalg.norm(a.estimate.positions - ref.positions, axis=1)
    return idx, rot, pos, ref


def test_chained_trajectory_matches_truth_on_exact_correspondences():
    vo, truth = run_exact(n=30)
    idx, rot, pos, ref = _similarity_errors(vo.poses, truth)
    assert len(idx) == 30 and vo.n["losses"] == 0
    # composition T_world_k = T_world_ref @ T_ref<-k with non-commuting rotations: exact
    assert rot.max() < 1e-3
    assert pos.max() < 1e-3 * ref.path_length()
    # one consistent scale: every step has the same ratio to the truth (relative-scale propagation)
    est_steps = np.linalg.norm(np.diff(np.stack([vo.poses[k][:3, 3] for k in idx]), axis=0), axis=1)
    ratio = est_steps / ref.step_lengths()
    assert np.ptp(ratio) / ratio.mean() < 1e-3


def test_chained_trajectory_with_pixel_noise_is_close():
    vo, truth = run_exact(n=30, noise_px=0.3)
    idx, rot, pos, ref = _similarity_errors(vo.poses, truth)
    assert len(idx) >= 29
    assert np.median(rot) < 0.3 and pos.max() < 0.05 * ref.path_length()


def test_wrong_composition_order_would_be_detected():
    """The synthetic path is sensitive to the order: composing T_rel @ T_world (the classic
    tutorial bug) gives a trajectory that fails the tolerances the method meets."""
    truth = curved_camera_path(30)
    rel = geometry.consecutive_relative_poses(truth)
    wrong = [np.eye(4)]
    for T in rel:
        wrong.append(T @ wrong[-1])
    wrong = np.stack(wrong)
    rot = np.degrees(geometry.rotation_angle(np.einsum("nji,njk->nik", wrong[:, :3, :3], truth[:, :3, :3])))
    assert rot.max() > 1.0


def test_tracking_loss_reinitialises_and_keeps_scale():
    vo, truth = run_exact(n=40, blackout=(15, 16))
    assert vo.n["losses"] >= 1 and vo.n["reinitialisations"] == 1
    assert 15 not in vo.poses and 16 not in vo.poses  # frames during the loss are not estimated
    idx = np.array(sorted(vo.poses))
    pos = np.stack([vo.poses[k][:3, 3] for k in idx])
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1) / np.diff(idx)
    before, after = steps[idx[1:] <= 14], steps[idx[:-1] >= 17]
    # the re-initialised segment continues with the last segment's speed (truth: constant speed)
    assert abs(np.median(after) / np.median(before) - 1) < 0.05
    # and its rotations stay right (chained from the extrapolated anchor)
    _, rot, _, _ = _similarity_errors(vo.poses, truth)
    assert np.median(rot) < 1.0


# ---------------------------------------------------------------------- frames and mapping
def test_camera_to_vehicle_uses_extrinsic_rotation():
    # nuScenes-like front camera: camera z (forward) = vehicle x, camera x (right) = vehicle -y
    R_vc = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T_vc = geometry.make_poses(R_vc, np.array([1.7, 0.0, 1.5]))
    cam = geometry.make_poses(np.repeat(np.eye(3)[None], 3, axis=0), np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 2.0]]))
    veh = camera_to_vehicle(cam, T_vc)
    np.testing.assert_allclose(veh[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(veh[:, :3, 3], [[0, 0, 0], [1, 0, 0], [2, 0, 0]], atol=1e-12)
    # a camera yaw (about camera -y = vehicle up) is a vehicle yaw about +z
    yaw = geometry.make_poses(geometry.so3_exp(np.array([0.0, -0.1, 0.0])), np.zeros(3))
    v = camera_to_vehicle(np.stack([np.eye(4), yaw]), T_vc)
    np.testing.assert_allclose(geometry.so3_log(v[1, :3, :3]), [0, 0, 0.1], atol=1e-12)


# ---------------------------------------------------------------------- bad / degenerate input
def test_static_sequence_holds_pose_and_is_nr(tmp_path):
    img = textured_image()
    seq = image_sequence(write_images(tmp_path, [img] * 8))
    # the same image repeated: no parallax, so no essential matrix is ever tried and every
    # frame holds the origin pose (no garbage motion) ...
    vo = track_frames([img] * 8, seq.camera().intrinsics, img.shape, OrbConfig())
    assert vo.n["init_attempts"] == 0 and not vo.initialised and vo.n["static"] == 7
    np.testing.assert_array_equal(np.stack([vo.poses[k] for k in range(8)]), np.repeat(np.eye(4)[None], 8, axis=0))
    # ... but a monocular trajectory without translation has no scale, so no Sim(3) alignment
    # can score it: the sequence is NR with the reason, not "complete" (the evaluator would fail)
    res = run_sequence(seq, OrbConfig())
    assert res.status == "NR" and "never initialised" in res.reason and "static" in res.reason
    assert res.estimate is None and res.frames_tracked == 0 and res.info["frames_static_or_held"] == 7


def test_static_frames_after_initialisation_hold_the_pose():
    truth = curved_camera_path(20)
    truth[12:] = truth[11]  # the vehicle stops at frame 11
    rng = np.random.default_rng(2)
    X = scene_points(truth, 60, rng)
    vo = track_frames(range(20), K_SYNTH, HW_SYNTH, OrbConfig(), frontend=ExactFrontend(truth, X))
    assert all(vo.kinds[k] == "static" for k in range(12, 20))
    for k in range(12, 20):
        np.testing.assert_array_equal(vo.poses[k], vo.poses[11])
    assert vo.n["static"] == 8


def test_one_frame_sequence_is_nr(tmp_path):
    seq = image_sequence(write_images(tmp_path, [textured_image()]))
    res = run_sequence(seq)
    assert res.status == "NR" and "at least 2" in res.reason and res.estimate is None


def test_blank_images_never_initialise(tmp_path):
    seq = image_sequence(write_images(tmp_path, [np.full((240, 320), 128, np.uint8)] * 4))
    res = run_sequence(seq)
    assert res.status == "NR" and "never initialised" in res.reason and res.frames_tracked == 0


def test_unreadable_image_raises_data_error_naming_the_file(tmp_path):
    paths = write_images(tmp_path, [textured_image(), textured_image(1)])
    paths[1].write_bytes(b"not a png")
    with pytest.raises(DataError, match="000001.png"):
        run_sequence(image_sequence(paths))


def test_missing_intrinsics_raise_data_error(tmp_path):
    paths = write_images(tmp_path, [textured_image(), textured_image(1)])
    with pytest.raises(DataError, match="intrinsics"):
        run_sequence(image_sequence(paths, K=None))
    with pytest.raises(DataError, match="intrinsics"):
        run_sequence(image_sequence(paths, K=np.full((3, 3), np.nan)))


def test_config_validation_and_registry():
    from vobench.configs import config_from_dict
    from vobench.methods import get_method

    with pytest.raises(ConfigError):
        OrbConfig(size=(8, 8))
    with pytest.raises(ConfigError):
        OrbConfig(ransac_method="MAGIC")
    with pytest.raises(ConfigError):
        OrbConfig(ransac_prob=1.5)
    orb = get_method("orb")
    assert orb.config_class is OrbConfig and orb.resolve_config(None) == OrbConfig() and orb.alignment == "sim3"
    assert config_from_dict(OrbConfig, {"size": [128, 384]}).size == (128, 384)


# ---------------------------------------------------------------------- real data: KITTI 06
@pytest.fixture(scope="module")
def kitti06():
    if not (KITTI_ROOT / "sequences" / "06" / "image_0").is_dir():
        pytest.skip(f"KITTI excerpt not found at {KITTI_ROOT} (shared data absent)")
    from vobench.data import open_dataset

    seq = open_dataset(KITTI_ROOT).sequence("06")
    return seq, run_sequence(seq, KITTI06_TRACKING)


#: The tracking these KITTI 06 checks were written for (11x11 KLT window, 3000 features, 2 px
#: forward-backward check), chosen on this excerpt itself: a check of the implementation on real
#: data, not a benchmark number. The defaults are chosen on the synthetic val split
#: (benchmarks/orb_val_choice.md); with them this excerpt scores 0.0126 m translation RPE.
KITTI06_TRACKING = OrbConfig(klt_window=11, max_features=3000, fb_threshold_px=2.0)


def test_kitti06_beats_zero_motion_and_constant_velocity(kitti06):
    from vobench.evaluate import evaluate

    seq, res = kitti06
    assert res.status == "complete" and res.frames_tracked >= 0.9 * res.frames_total
    gt, est = seq.groundtruth, res.estimate

    def score(traj, metric):
        return evaluate(gt, traj, metric=metric, relation="trans_part", delta=1, unit="frames",
                        align="sim3").stats["rmse"]

    # zero motion: every relative pose is identity (RPE = RMS of the true steps; no Sim(3) fit
    # exists for coincident points, and a scale cannot change zero motion); APE = RMS distance
    # of the truth from its centroid (the best any constant position can do)
    zero_rpe = evaluate(gt, Trajectory(np.repeat(np.eye(4)[None], len(est), axis=0), est.timestamps),
                        metric="rpe", relation="trans_part", delta=1, unit="frames").stats["rmse"]
    p = gt.subset(np.isin(gt.timestamps, est.timestamps)).positions
    zero_ape = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))
    # constant velocity: the method's own first relative motion repeated
    first = est.relative_poses()[0]
    cv = Trajectory.from_relative(np.repeat(first[None], len(est) - 1, axis=0), est.timestamps)
    orb_rpe, orb_ape = score(est, "rpe"), score(est, "ape")
    cv_rpe, cv_ape = score(cv, "rpe"), score(cv, "ape")
    rot = dict(metric="rpe", relation="angle_deg", delta=1, unit="frames", align="sim3")
    orb_rot, cv_rot = evaluate(gt, est, **rot).stats["rmse"], evaluate(gt, cv, **rot).stats["rmse"]
    long = dict(metric="rpe", relation="trans_part", delta=20, unit="frames", align="sim3")
    orb_long, cv_long = evaluate(gt, est, **long).stats["rmse"], evaluate(gt, cv, **long).stats["rmse"]
    assert orb_rpe < 0.02 * zero_rpe  # measured 0.0084 vs 1.197 m
    assert orb_ape < 0.05 * zero_ape
    # KITTI 06's first 51 frames are a straight road at constant speed (steps 1.19-1.21 m,
    # ~0.05 deg/frame): repeating an accurate first step is nearly exact frame to frame, and
    # at delta 1 both sit on the same floor, a constant 0.27 deg offset between the image-derived
    # and the ground truth's direction of travel (0.0056 m per step; a metric stereo VO has it
    # too and scores 0.0104 m; benchmarks/kitti06_rpe_floor.py). Measured 0.0084 vs 0.0088 m:
    # the VO must not be worse there, and must be far better wherever motion accumulates
    assert orb_rpe <= 1.05 * cv_rpe
    assert orb_ape < 0.2 * cv_ape  # measured 0.015 vs 0.191 m
    assert orb_long < 0.5 * cv_long  # delta 20 frames (24 m): measured 0.193 vs 0.535 m
    assert orb_rot < 0.5 * cv_rot  # measured 0.059 vs 0.166 deg
    assert res.info["reinitialisations"] == 0


def test_kitti06_low_resolution_still_tracks(kitti06):
    seq, _ = kitti06
    res = run_sequence(seq, OrbConfig(size=(128, 384)))
    assert res.status == "complete" and res.info["size"] == [128, 384]
    assert res.frames_tracked >= 0.9 * res.frames_total
