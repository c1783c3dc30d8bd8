"""Speed of vobench's evaluator against evo 1.38.1, in the same process.

Times, on synthetic drives of 10k, 100k and 1M poses (already matched, equal length):
  * RPE, translation part, delta 1 frame (evo: ``metrics.RPE().process_data``);
  * APE, translation part, after Sim(3) alignment (evo: ``traj.align(correct_scale=True)`` + ``metrics.APE``);
and the loading of a 100k-pose TUM file (vobench ``read_tum`` vs evo ``read_tum_trajectory_file``,
also with evo's lazily built pose matrices). Results of both are checked to agree before timing counts.

    python benchmarks/evaluator.py                # evo measured at every size (1M takes minutes)
    python benchmarks/evaluator.py --evo-max 100000   # evo at 1M extrapolated linearly, marked "extrap."
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vobench import evaluate as ev
from vobench.formats import read_tum, write_tum
from vobench.trajectory import Trajectory


def drive(n: int, seed: int):
    rng = np.random.default_rng(seed)
    rel = np.zeros((n - 1, 4, 4))
    rel[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=0.01, size=(n - 1, 3))).as_matrix()
    rel[:, :3, 3] = np.column_stack([1.0 + 0.1 * rng.standard_normal(n - 1), 0.05 * rng.standard_normal((n - 1, 2))])
    rel[:, 3, 3] = 1.0
    ref = Trajectory.from_relative(rel, 0.1 * np.arange(n))
    noisy = rel.copy()
    noisy[:, :3, :3] = Rotation.from_matrix(rel[:, :3, :3] @ Rotation.from_rotvec(
        rng.normal(scale=1e-3, size=(n - 1, 3))).as_matrix()).as_matrix()
    noisy[:, :3, 3] += 0.01 * rng.standard_normal((n - 1, 3))
    est = Trajectory.from_relative(noisy, 0.1 * np.arange(n), start=ref.poses[0]).scale(0.9)
    return ref, est


def timed(fn, repeat=1):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--evo-max", type=int, default=1_000_000,
                        help="largest size evo is timed at; larger sizes are extrapolated linearly (marked)")
    parser.add_argument("--tum-poses", type=int, default=100_000)
    args = parser.parse_args()

    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D
    from evo.tools import file_interface

    rows = []
    last_evo = {}
    for n in args.sizes:
        ref, est = drive(n, seed=n % 97)
        t_rpe, ours_rpe = timed(lambda: ev.rpe(ref, est), repeat=3 if n <= 100_000 else 1)
        t_ape, ours_ape = timed(lambda: ev.evaluate(ref, est, "ape", align="sim3"), repeat=3 if n <= 100_000 else 1)
        t_pipe, _ = timed(lambda: ev.evaluate(ref, est, "rpe"))  # incl. association by timestamps
        if n <= args.evo_max:
            r_evo = PoseTrajectory3D(poses_se3=list(np.array(ref.poses)), timestamps=np.array(ref.timestamps))
            e_evo = PoseTrajectory3D(poses_se3=list(np.array(est.poses)), timestamps=np.array(est.timestamps))
            m = metrics.RPE()
            te_rpe, _ = timed(lambda: m.process_data((r_evo, e_evo)))
            assert np.allclose(m.error, ours_rpe.errors, rtol=1e-9, atol=1e-9)
            e2 = copy.deepcopy(e_evo)

            def evo_ape():
                e2.align(r_evo, correct_scale=True)
                a = metrics.APE()
                a.process_data((r_evo, e2))
                return a

            te_ape, a = timed(evo_ape)
            assert np.allclose(a.error, ours_ape.errors, rtol=1e-9, atol=1e-9)
            last_evo = {"n": n, "rpe": te_rpe, "ape": te_ape}
            note = "measured"
        else:
            scale = n / last_evo["n"]
            te_rpe, te_ape = last_evo["rpe"] * scale, last_evo["ape"] * scale
            note = f"extrap. x{scale:g} from {last_evo['n']}"
        rows.append((n, t_rpe, te_rpe, t_ape, te_ape, t_pipe, note))
        print(f"  done {n} poses", flush=True)

    print("\nvobench vs evo 1.38.1, same process, seconds (ratio = evo / vobench)")
    print(f"{'poses':>9} | {'RPE vob':>8} {'RPE evo':>8} {'ratio':>7} | {'APE-Sim3 vob':>12} {'evo':>8} {'ratio':>7} "
          f"| {'pipeline*':>9} | evo timing")
    for n, a, b, c, d, p, note in rows:
        print(f"{n:>9} | {a:8.3f} {b:8.2f} {b / a:6.0f}x | {c:12.3f} {d:8.2f} {d / c:6.0f}x | {p:9.3f} | {note}")
    print("* pipeline = vobench evaluate(): timestamp association + RPE (evo equivalent not timed)")

    with tempfile.TemporaryDirectory() as tmp:
        ref, _ = drive(args.tum_poses, seed=1)
        path = write_tum(Path(tmp) / "traj.txt", ref)
        t_ours, traj = timed(lambda: read_tum(path), repeat=3)
        t_evo, evo_traj = timed(lambda: file_interface.read_tum_trajectory_file(str(path)), repeat=3)
        t_evo_poses, _ = timed(lambda: file_interface.read_tum_trajectory_file(str(path)).poses_se3)
        assert np.allclose(np.array(evo_traj.poses_se3), traj.poses, atol=1e-12)
        size_mb = path.stat().st_size / 1e6
    print(f"\nTUM load, {args.tum_poses} poses ({size_mb:.1f} MB written by vobench):")
    print(f"  vobench read_tum (poses + validation)      {t_ours:7.3f} s")
    print(f"  evo read_tum_trajectory_file               {t_evo:7.3f} s   ratio {t_evo / t_ours:5.1f}x")
    print(f"  evo read + poses_se3 (matrices built)      {t_evo_poses:7.3f} s   ratio {t_evo_poses / t_ours:5.1f}x")


if __name__ == "__main__":
    main()
