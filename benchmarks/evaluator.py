"""Speed of vobench's evaluator against evo 1.38.1, side by side (evo is a benchmark-only dependency).

Three measurements, each printed with its ratio evo / vobench next to the issue-19 goal:

* **in-process**, on synthetic drives of 10k, 100k (and 1M) poses, already matched, equal length:
  RPE translation part, delta 1 frame (evo: ``metrics.RPE().process_data``) and APE translation
  part after Sim(3) alignment (evo: ``traj.align(correct_scale=True)`` + ``metrics.APE``); results
  of both checked to agree before a timing counts. Goals: RPE >= 100x, APE-Sim(3) >= 30x.
* **command line** on two 100k-pose TUM files: ``vobench eval REF EST`` against ``evo_rpe tum REF
  EST`` (and ``--metric ape --align sim3`` against ``evo_ape tum REF EST -as``), each a fresh
  process, so interpreter start, imports, parsing and scoring all count. Goal: >= 10x.
* **file loading** of one 100k-pose TUM file (vobench ``read_tum`` vs evo ``read_tum_trajectory_file``).
* **breakdown** of ``vobench eval``'s CPU time by phase (interpreter, imports, reading -- with its
  ``%.18e`` number conversion and the ``np.fromstring`` one it replaced; the RPE's read, which
  builds the rotations, and the APE's, which defers the quaternions --, scoring).

Each timing is reported as wall seconds *and* CPU seconds (user + sys of the process or child):
on a shared machine wall time includes waiting for a core, CPU time does not, so the CPU ratio is
the one to compare between runs; on an idle machine the two agree. In-process, vobench is timed as
the best of ``--repeat`` runs, evo as the best of ``--evo-repeat`` (fewer: it is slow); on the
command line each is the median of its runs, after one untimed warm-up run of each command, with
bytecode caching allowed (:func:`cli_env`). Reference figures of
issue 19 (before the import/parse work): CLI 1.2 s vs evo 5.2 s (4.4x), RPE 63-80x, APE-Sim(3) 10-17x.

    python benchmarks/evaluator.py                       # 10k, 100k, 1M in-process (evo at 1M: minutes)
    python benchmarks/evaluator.py --sizes 10000 100000  # what benchmarks/history.md quotes
"""

from __future__ import annotations

import argparse
import copy
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vobench import evaluate as ev
from vobench.exactfloat import parse_e18_tokens
from vobench.formats import read_tum, write_tum
from vobench.trajectory import Trajectory

#: issue 19's goals (evo / vobench)
GOALS = {"rpe": 100.0, "ape": 30.0, "cli": 10.0}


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
    """``(best wall s, best CPU s, result)`` over ``repeat`` calls."""
    wall, cpu, out = np.inf, np.inf, None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        cpu = min(cpu, time.process_time() - c0)
        wall = min(wall, time.perf_counter() - t0)
    return wall, cpu, out


def timed_command(cmd, repeat=1, env=None, stat=min):
    """``(wall s, CPU s of the child)`` of a command run ``repeat`` times (stdout dropped), each the
    ``stat`` (best: ``min``; ``np.median``) over the runs."""
    walls, cpus = [], []
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
    return float(stat(walls)), float(stat(cpus))


def cli_env() -> dict:
    """The environment of the timed commands: this one, but bytecode caching allowed. An installed
    package runs from compiled ``.pyc`` files (pip compiles site-packages, a source checkout writes
    ``__pycache__`` on first import); with PYTHONDONTWRITEBYTECODE set (as in some sandboxes) every
    run of vobench from a checkout would recompile its modules (~15 ms), while evo's installed
    modules are compiled already. A warm-up run of each command writes the cache before timing."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return env


def _ratio(evo, ours, goal=None):
    r = evo / ours
    return f"{r:6.1f}x" + ("" if goal is None else (" ok" if r >= goal else " <goal"))


def in_process(sizes, evo_max, repeat, evo_repeat):
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D

    print("in-process, seconds wall / CPU (ratio = evo / vobench; goals RPE >= "
          f"{GOALS['rpe']:g}x, APE-Sim3 >= {GOALS['ape']:g}x)")
    print(f"{'poses':>9} | {'RPE vob':>15} {'RPE evo':>13} {'wall':>10} {'CPU':>10} | "
          f"{'APE vob':>15} {'APE evo':>13} {'wall':>10} {'CPU':>10} | evo timing")
    last = {}
    for n in sizes:
        ref, est = drive(n, seed=n % 97)
        reps = repeat if n <= 100_000 else 1
        w_rpe, c_rpe, ours_rpe = timed(lambda: ev.rpe(ref, est), reps)
        w_ape, c_ape, ours_ape = timed(lambda: ev.evaluate(ref, est, "ape", align="sim3"), reps)
        if n <= evo_max:
            r_evo = PoseTrajectory3D(poses_se3=list(np.array(ref.poses)), timestamps=np.array(ref.timestamps))
            e_evo = PoseTrajectory3D(poses_se3=list(np.array(est.poses)), timestamps=np.array(est.timestamps))
            m = metrics.RPE()
            we_rpe, ce_rpe, _ = timed(lambda: m.process_data((r_evo, e_evo)), evo_repeat)
            assert np.allclose(m.error, ours_rpe.errors, rtol=1e-9, atol=1e-9)

            def evo_ape():
                e2 = copy.deepcopy(e_evo)  # align() works in place; the copy is part of each run
                e2.align(r_evo, correct_scale=True)
                a = metrics.APE()
                a.process_data((r_evo, e2))
                return a

            we_ape, ce_ape, a = timed(evo_ape, evo_repeat)
            assert np.allclose(a.error, ours_ape.errors, rtol=1e-9, atol=1e-9)
            last = {"n": n, "rpe": (we_rpe, ce_rpe), "ape": (we_ape, ce_ape)}
            note = "measured"
        else:
            k = n / last["n"]
            (we_rpe, ce_rpe), (we_ape, ce_ape) = [(w * k, c * k) for w, c in (last["rpe"], last["ape"])]
            note = f"extrap. x{k:g} from {last['n']}"
        print(f"{n:>9} | {w_rpe:7.4f}/{c_rpe:7.4f} {we_rpe:6.2f}/{ce_rpe:6.2f} {_ratio(we_rpe, w_rpe):>10} "
              f"{_ratio(ce_rpe, c_rpe, GOALS['rpe']):>10} | {w_ape:7.4f}/{c_ape:7.4f} {we_ape:6.2f}/{ce_ape:6.2f} "
              f"{_ratio(we_ape, w_ape):>10} {_ratio(ce_ape, c_ape, GOALS['ape']):>10} | {note}", flush=True)


def command_line(n, repeat, evo_repeat):
    vob = shutil.which("vobench") or None
    evo_rpe, evo_ape = shutil.which("evo_rpe"), shutil.which("evo_ape")
    if not (vob and evo_rpe and evo_ape):
        print("\ncommand line: skipped (vobench / evo_rpe / evo_ape not on PATH)")
        return
    env = cli_env()
    with tempfile.TemporaryDirectory() as tmp:
        ref, est = drive(n, seed=1)
        rp, ep = str(write_tum(Path(tmp) / "ref.tum", ref)), str(write_tum(Path(tmp) / "est.tum", est))
        print(f"\ncommand line, two {n}-pose TUM files, fresh process each, seconds wall / CPU, median of "
              f"{repeat} (vobench) / {evo_repeat} (evo) runs after one warm-up run each "
              f"(goal >= {GOALS['cli']:g}x; issue 19 before: 1.2 s vs 5.2 s, 4.4x)")
        for label, ours, theirs in (
                ("RPE", [vob, "eval", rp, ep], [evo_rpe, "tum", rp, ep]),
                ("APE Sim(3)", [vob, "eval", rp, ep, "--metric", "ape", "--align", "sim3"],
                 [evo_ape, "tum", rp, ep, "-as"])):
            for cmd in (ours, theirs):  # warm-up: bytecode caches written, files in the page cache
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
            w, c = timed_command(ours, repeat, env, stat=np.median)
            we, ce = timed_command(theirs, evo_repeat, env, stat=np.median)
            print(f"  {label:<10} vobench {w:6.3f} / {c:6.3f}   evo {we:6.2f} / {ce:6.2f}   "
                  f"wall {_ratio(we, w, GOALS['cli'])}   CPU {_ratio(ce, c, GOALS['cli'])}", flush=True)


def file_loading(n, repeat):
    from evo.tools import file_interface

    with tempfile.TemporaryDirectory() as tmp:
        ref, _ = drive(n, seed=1)
        path = write_tum(Path(tmp) / "traj.txt", ref)
        w, c, traj = timed(lambda: read_tum(path), repeat)
        we, ce, evo_traj = timed(lambda: file_interface.read_tum_trajectory_file(str(path)), repeat)
        wp, cp, _ = timed(lambda: file_interface.read_tum_trajectory_file(str(path)).poses_se3)
        assert np.allclose(np.array(evo_traj.poses_se3), traj.poses, atol=1e-12)
        size_mb = path.stat().st_size / 1e6
    print(f"\nTUM load, {n} poses ({size_mb:.1f} MB written by vobench), seconds wall / CPU:")
    print(f"  vobench read_tum (poses + validation)      {w:6.3f} / {c:6.3f}")
    print(f"  evo read_tum_trajectory_file               {we:6.3f} / {ce:6.3f}   CPU ratio {ce / c:5.1f}x")
    print(f"  evo read + poses_se3 (matrices built)      {wp:6.3f} / {cp:6.3f}   CPU ratio {cp / c:5.1f}x")


def breakdown(n, repeat):
    """CPU seconds of each phase of ``vobench eval`` on two ``n``-pose TUM files: where the floor is."""
    with tempfile.TemporaryDirectory() as tmp:
        ref, est = drive(n, seed=1)
        rp, ep = write_tum(Path(tmp) / "ref.tum", ref), write_tum(Path(tmp) / "est.tum", est)
        print(f"\nvobench eval, CPU seconds per phase (best of {repeat}; two {n}-pose TUM files):")
        py = sys.executable
        env = {"OPENBLAS_NUM_THREADS": "1", **cli_env()}  # as `vobench eval` starts numpy
        start = timed_command([py, "-c", "pass"], repeat, env)[1]
        numpy_cpu = timed_command([py, "-c", "import numpy"], repeat, env)[1]
        rows = [("interpreter start", start),
                ("import numpy", numpy_cpu - start),
                ("import vobench eval path", timed_command(
                    [py, "-c", "import numpy, vobench.cli.eval, vobench.evaluate, vobench.formats"], repeat, env)[1]
                 - numpy_cpu)]
        raw = rp.read_bytes()
        rows.append(("  of each read: np.fromstring (before)", timed(lambda: np.fromstring(raw, sep=" "), repeat)[1]))
        seps = np.flatnonzero(np.frombuffer(raw, dtype=np.uint8) <= 32)
        rows.append(("  of each read: %.18e conversion (now)", timed(lambda: parse_e18_tokens(raw, seps), repeat)[1]))
        rows.append(("read_tum, each file", timed(lambda: read_tum(rp), repeat)[1]))
        rows.append(("  and its rotations (RPE's read)", timed(lambda: read_tum(rp).rotations, repeat)[1]))
        rows.append(("  quaternions deferred (APE's read)", timed(lambda: read_tum(rp, defer_rotations=True),
                                                               repeat)[1]))
        r, e = read_tum(rp), read_tum(ep)
        _ = r.rotations, e.rotations
        rows.append(("evaluate RPE", timed(lambda: ev.evaluate(r, e), repeat)[1]))
        r, e = read_tum(rp, defer_rotations=True), read_tum(ep, defer_rotations=True)
        rows.append(("evaluate APE Sim(3)", timed(lambda: ev.evaluate(r, e, "ape", align="sim3"), repeat)[1]))
        for label, sec in rows:
            print(f"  {label:<42} {sec:6.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--evo-max", type=int, default=1_000_000,
                        help="largest size evo is timed at in-process; larger sizes are extrapolated linearly (marked)")
    parser.add_argument("--tum-poses", type=int, default=100_000, help="poses of the command-line and loading files")
    parser.add_argument("--repeat", type=int, default=5, help="vobench runs per timing (best counts)")
    parser.add_argument("--evo-repeat", type=int, default=2, help="evo runs per timing (best counts)")
    parser.add_argument("--skip", nargs="*", default=[], choices=["in-process", "cli", "load", "breakdown"])
    args = parser.parse_args()
    try:
        import evo  # noqa: F401
    except ImportError:
        sys.exit("evo is not installed: pip install evo (a benchmark-only dependency); compare with the "
                 "reference figures in benchmarks/history.md instead")
    import platform

    print(f"python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}\n")
    if "in-process" not in args.skip:
        in_process(args.sizes, args.evo_max, args.repeat, args.evo_repeat)
    if "cli" not in args.skip:
        command_line(args.tum_poses, args.repeat, args.evo_repeat)
    if "load" not in args.skip:
        file_loading(args.tum_poses, args.repeat)
    if "breakdown" not in args.skip:
        breakdown(args.tum_poses, args.repeat)


if __name__ == "__main__":
    main()
