"""How low can frame-to-frame RPE go on the real KITTI 06 excerpt? ORB VO against its
constant-velocity extrapolation, and a stereo VO as an independent, metric reference.

The 51 frames of ``../shared/data/kitti/sequences/06`` are a straight road at an almost constant
speed (ground-truth steps 1.186-1.208 m). On such a drive a constant-velocity extrapolation of an
accurate first step is nearly exact frame to frame, and the translation RPE at delta 1 frame is
bounded from below by what image evidence and ground truth disagree on. This script measures:

* ``baselines.orb`` (defaults): translation RPE at several deltas (Sim(3), evo's default pairs),
  APE, rotation RPE, and the same for the constant-velocity repetition of its first step;
* a **stereo VO** that no monocular ambiguity affects: left-right KLT disparities with the real
  0.54 m baseline give metric depth at frame k, PnP (RANSAC + Levenberg-Marquardt) against the
  left image k+1 gives the step. It is a measuring instrument here, not a vobench method;
* the mean direction of travel in the camera frame (yaw = atan2(x, z), pitch = atan2(y, z) of
  the per-frame translation) of the ground truth, ORB and the stereo VO: a constant offset
  between image-derived directions and the ground truth's is a per-step error that no
  image-based estimate avoids and that a constant-velocity extrapolation shares.

Usage::

    python benchmarks/kitti06_rpe_floor.py [--kitti DIR] [--orb '{"klt_window": 21}']
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vobench.paths import shared_data_dir

SHARED = shared_data_dir()
DELTAS = (1, 2, 5, 10, 20)


def stereo_steps(sequence, max_corners: int = 3000, window: int = 11) -> np.ndarray:
    """``(N-1, 4, 4)`` steps ``cam_k <- cam_k+1`` (metres) of camera 0 from rectified stereo."""
    import cv2

    left, right = sequence.camera("image_0"), sequence.camera("image_1")
    K = np.asarray(left.intrinsics, dtype=np.float64)
    baseline = float(np.linalg.norm(right.T_vehicle_camera[:3, 3]))
    lk = dict(winSize=(window, window), maxLevel=3,
              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01))
    steps = []
    for k in range(len(left) - 1):
        l0, r0, l1 = left.image(k, gray=True), right.image(k, gray=True), left.image(k + 1, gray=True)
        p = cv2.goodFeaturesToTrack(l0, max_corners, 0.01, 7).reshape(-1, 1, 2)
        pr, ok_r, _ = cv2.calcOpticalFlowPyrLK(l0, r0, p, None, **lk)
        pn, ok_n, _ = cv2.calcOpticalFlowPyrLK(l0, l1, p, None, **lk)
        p, pr, pn = p.reshape(-1, 2), pr.reshape(-1, 2), pn.reshape(-1, 2)
        disparity = p[:, 0] - pr[:, 0]
        ok = ((ok_r.ravel() == 1) & (ok_n.ravel() == 1) & (np.abs(pr[:, 1] - p[:, 1]) < 1.0)
              & (disparity > 2.0) & (disparity < 150.0))  # rectified: same row; 2 px ~ 190 m
        z = K[0, 0] * baseline / disparity[ok]
        X = np.c_[(p[ok, 0] - K[0, 2]) * z / K[0, 0], (p[ok, 1] - K[1, 2]) * z / K[1, 1], z]
        uv = pn[ok].astype(np.float64)
        found, rvec, tvec, inliers = cv2.solvePnPRansac(X, uv, K, None, reprojectionError=1.0, iterationsCount=300)
        if not found or inliers is None:
            raise RuntimeError(f"stereo PnP failed at frame {k}")
        inl = inliers.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv[inl], K, None, rvec, tvec)
        T = np.eye(4)  # cam_k+1 <- cam_k
        T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        steps.append(np.linalg.inv(T))
    return np.stack(steps)


def direction_deg(steps) -> tuple:
    """Mean (yaw, pitch) of the per-step translation direction in the camera frame (degrees)."""
    t = np.asarray(steps)[:, :3, 3]
    return (float(np.degrees(np.mean(np.arctan2(t[:, 0], t[:, 2])))),
            float(np.degrees(np.mean(np.arctan2(t[:, 1], t[:, 2])))))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kitti", type=Path, default=SHARED / "kitti", help="KITTI odometry root with sequences/06")
    parser.add_argument("--orb", default="{}", help="OrbConfig overrides as JSON, e.g. '{\"size\": [185, 613]}'")
    args = parser.parse_args(argv)
    import json

    from baselines.orb import OrbConfig, run_sequence
    from vobench import geometry
    from vobench.configs import config_from_dict
    from vobench.data import open_dataset
    from vobench.evaluate import evaluate
    from vobench.trajectory import Trajectory

    if not (args.kitti / "sequences" / "06" / "image_1").is_dir():
        raise SystemExit(f"KITTI 06 with both cameras not found under {args.kitti}")
    seq = open_dataset(args.kitti).sequence("06")
    gt = seq.groundtruth
    orb = run_sequence(seq, config_from_dict(OrbConfig, json.loads(args.orb), "--orb")).estimate
    cv = Trajectory.from_relative(np.repeat(orb.relative_poses()[:1], len(orb) - 1, axis=0), orb.timestamps)
    stereo = Trajectory(geometry.chain_relative_poses(stereo_steps(seq)), gt.timestamps)
    rows = {"orb": orb, "orb first step, constant velocity": cv, "stereo VO (metric)": stereo}

    def rpe(traj, delta, relation="trans_part"):
        return evaluate(gt, traj, metric="rpe", relation=relation, delta=delta, unit="frames",
                        align="sim3").stats["rmse"]

    print("KITTI 06, 51 frames, Sim(3)-aligned; translation RPE RMSE (m) at delta frames, APE (m), rotation RPE (deg)")
    print(f"{'':36s}" + "".join(f"  d={d:<5d}" for d in DELTAS) + "   APE     rot")
    for name, traj in rows.items():
        ape = evaluate(gt, traj, metric="ape", relation="trans_part", align="sim3").stats["rmse"]
        print(f"{name:36s}" + "".join(f"  {rpe(traj, d):.4f} " for d in DELTAS)
              + f"  {ape:.4f}  {rpe(traj, 1, 'angle_deg'):.4f}")
    print("\nmean direction of travel in the camera frame (deg): yaw = atan2(x, z), pitch = atan2(y, z)")
    for name, steps in (("ground truth", gt.relative_poses()), ("orb", orb.relative_poses()),
                        ("stereo VO", stereo.relative_poses())):
        yaw, pitch = direction_deg(steps)
        print(f"  {name:14s} yaw {yaw:+.3f}  pitch {pitch:+.3f}")
    yaw_g, pitch_g = direction_deg(gt.relative_poses())
    step = float(np.mean(np.linalg.norm(gt.relative_poses()[:, :3, 3], axis=1)))
    for name, traj in (("orb", orb), ("stereo VO", stereo)):
        yaw, pitch = direction_deg(traj.relative_poses())
        offset = np.radians(np.hypot(yaw - yaw_g, pitch - pitch_g))
        print(f"  {name}: direction offset from the ground truth {np.degrees(offset):.3f} deg = "
              f"{offset * step:.4f} m per {step:.3f} m step (a per-step error at every delta)")


if __name__ == "__main__":
    main()
