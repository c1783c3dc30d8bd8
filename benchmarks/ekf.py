"""Speed of the EKF fusion baseline: fused frames per second with six cameras, on one core.

Usage::

    python benchmarks/ekf.py [--frames 5000] [--repeats 3] [--tune-streams 54 [--tune-steps 120]]

Streams come from :func:`baselines.ekf.simulate_stream` (6 cameras, 50/100 ms steps, correlated
per-frame covariances). Reports the best of ``--repeats`` runs of :func:`baselines.ekf.fuse`
(conversion of all measurements + the sequential filter loop), for both state models and both
update paths (in-place numpy Joseph update vs filterpy's ``KalmanFilter.update``), and the
correlation-aware updates (``joint``, ``covariance_intersection``). Target: >= 2,000 fused
frames/s. ``--tune-streams N`` also times the default :func:`baselines.ekf.tune` on N simulated
streams with correlated cameras (the default benchmark tunes on 54 streams of ~120 steps).
"""

from __future__ import annotations

import os

# one core: keep BLAS/OpenMP single-threaded (set before numpy is imported)
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from baselines import ekf  # noqa: E402

TARGET_FPS = 2000.0


def best_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5000, help="frame steps per stream")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case (best is reported)")
    parser.add_argument("--tune-streams", type=int, default=0,
                        help="also time the default tune() on this many simulated streams (the benchmark: 54)")
    parser.add_argument("--tune-steps", type=int, default=120, help="steps per simulated tuning stream")
    args = parser.parse_args(argv)
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # pin to one core
    except (AttributeError, OSError):
        pass

    meas, _, _ = ekf.simulate_stream(np.random.default_rng(0), args.frames, n_cameras=6)
    t_conv = best_time(lambda: ekf.relative_pose_cov_to_twist_cov(
        meas.means.reshape(-1, 6), meas.covariances.reshape(-1, 6, 6), np.repeat(meas.dt, 6)), args.repeats)
    print(f"EKF fusion benchmark: {args.frames} frames x {meas.n_cameras} cameras, best of {args.repeats}, "
          f"numpy {np.__version__}")
    print(f"  measurement conversion (vectorised, all frames): {args.frames / t_conv:10.0f} frames/s")
    rows = []
    for model in ekf.STATE_MODELS:
        for fast in (False, True):
            cfg = ekf.EkfConfig(state_model=model, fast_update=fast)
            t = best_time(lambda: ekf.fuse(meas, cfg), args.repeats)
            fps = args.frames / t
            rows.append((model, fast, fps))
            path = "in-place numpy update" if fast else "filterpy update     "
            print(f"  {model:22s} {path}: {fps:8.0f} fused frames/s  ({1e6 * t / args.frames:6.1f} us/frame)")
    for model in ekf.CORRELATION_MODELS[1:]:
        cfg = ekf.EkfConfig(correlation_model=model, correlation=0.7, fast_update=True)
        t = best_time(lambda: ekf.fuse(meas, cfg), args.repeats)
        print(f"  constant_velocity      {model:23s}: {args.frames / t:8.0f} fused frames/s  "
              f"({1e6 * t / args.frames:6.1f} us/frame, in-place update)")
    if args.tune_streams:
        q = np.asarray(ekf.ROBOT_LOCALIZATION_PROCESS_NOISE) * 30
        sims = [ekf.simulate_stream(np.random.default_rng(s), args.tune_steps, process_noise=q, camera_correlation=0.7,
                                    covariance_report_scale=0.6, split="train", name=f"s{s}")
                for s in range(args.tune_streams)]
        t0 = time.perf_counter()
        res = ekf.tune([s[0] for s in sims], [s[1] for s in sims], progress=False)
        seconds = time.perf_counter() - t0
        print(f"  tune (default TuneSpec): {args.tune_streams} streams x {args.tune_steps} steps x 6 cameras, "
              f"{len(res.table)} configs in {seconds:.1f} s ({seconds / len(res.table):.2f} s per config); chose "
              f"{res.config.correlation_model}, NEES {res.best['mean_nees']:.2f}")
    default_fps = rows[0][2]
    print(f"summary: default EKF (constant_velocity, filterpy update) {default_fps:.0f} frames/s = "
          f"{default_fps / TARGET_FPS:.2f}x the {TARGET_FPS:.0f} frames/s target; "
          f"in-place update (fast_update=True) {rows[1][2]:.0f} frames/s ({rows[1][2] / default_fps:.2f}x faster)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
