"""Rendering speed of the synthetic world, today's renderer side by side with a base revision.

    python benchmarks/synth.py [--base 5b6203b] [--size 180x320] [--frames 4] [--repeats 5]

Each renderer runs in its own processes (the base from a ``git archive`` copy of ``--base`` in a
temporary folder, imported through ``PYTHONPATH``), one thread, on the same scenes (seed 0, one
scene per condition, 121-frame routes): ``--frames`` frames x 6 cameras per condition, after one
warm-up image (numba's compile or cache load; its time is printed as "first image"). A repeat is
one process of each renderer, alternating, so that the machine's changing load hits both. Printed
per condition: ms per camera image and microseconds per pixel of the whole ``render_image`` and of
the geometry/material half (``trace`` + ``view_geometry`` + ``materials``, shared by every condition
of a route), each the median over ``--repeats`` repeats of the mean over the images, and the base /
current ratios; in process CPU time (what the renderer itself costs, little affected by other jobs
on the machine: it runs single-threaded) and in wall time.

Measured at commit 4c7172e (2026-12-15, ``python benchmarks/synth.py --repeats 5``, the 2 cores
shared with 4 other sessions at load 7.8-8.2, so wall time was ~5x CPU time; process CPU time, ms per
180x320 image, microseconds per pixel in brackets)::

                base 5b6203b: whole   trace+materials   current: whole   trace+materials   ratio: whole   part
      day             80.0 (1.389)      49.8 (0.865)      38.2 (0.663)      13.5 (0.234)        2.09x   3.69x
      rain           100.6 (1.746)      51.7 (0.898)      51.1 (0.888)      12.7 (0.220)        1.97x   4.08x
      night          112.7 (1.957)      58.7 (1.019)      64.9 (1.127)      13.1 (0.227)        1.74x   4.48x

The rest of the current image (25-52 ms) is the light transport (``lighting.radiance``), the camera
(``conditions.expose``, motion blur) and the flow projection. numba compiles the kernels once per
source version (12 s in a fresh cache at load ~3, cached in ``__pycache__``); a later process loads them
in ~0.3-1 s (the "first image" line).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import numpy as np

CONDITIONS = ("day", "rain", "night")


def _worker(size, frames: int) -> dict:
    """Timings of the renderer importable here (this process's ``vobench``), as a dict."""
    import cv2

    from vobench.synth.render import shadow_map, trace
    from vobench.synth.scene import make_scene, render_image
    from vobench.synth.shading import materials, view_geometry

    cv2.setNumThreads(1)
    out = {}
    for i, cond in enumerate(CONDITIONS):
        sc = make_scene(0, i, cond, 121, size)
        smap = shadow_map(sc.world, sc.lighting.sun_dir) if sc.lighting.sun > 0 else None
        jobs = []
        for f in np.linspace(0, 110, frames).astype(int):
            for cam in sc.rig:
                t = int(sc.camera_us[cam.channel][min(f, len(sc.camera_us[cam.channel]) - 1)])
                jobs.append((cam, t, int(f)))
        t0 = time.perf_counter()
        render_image(sc, jobs[0][0], jobs[0][1], jobs[0][2], smap)  # warm-up (compile or cache load)
        first = time.perf_counter() - t0
        clocks = (time.perf_counter, time.process_time)
        t0 = [c() for c in clocks]
        for cam, t, f in jobs:
            render_image(sc, cam, t, f, smap)
        whole = [(c() - s) / len(jobs) for c, s in zip(clocks, t0)]
        t0 = [c() for c in clocks]
        for cam, t, f in jobs:
            lighting = dataclasses.replace(sc.lighting, pixel_angle=1.0 / float(cam.K[0, 0]))
            hits = trace(sc.world, sc.ego_poses_us([t])[0] @ cam.T_ego_cam, cam.K, cam.size)
            fp = view_geometry(hits, lighting)[3]
            materials(sc.world, hits, lighting, fp)
        part = [(c() - s) / len(jobs) for c, s in zip(clocks, t0)]
        out[cond] = {"vobench": str(Path(sys.modules["vobench"].__file__).parent), "whole": whole[0], "part": part[0],
                     "whole_cpu": whole[1], "part_cpu": part[1],
                     "first": first, "images": len(jobs)}
    from vobench.synth import scene as scene_module

    if hasattr(scene_module, "render_route_frame"):
        # as the dataset renders (v2): one route traced once per camera frame, shaded under every condition
        scenes = [make_scene(0, 0, c, 121, size, index=i) for i, c in enumerate(CONDITIONS)]
        smaps = [shadow_map(s.world, s.lighting.sun_dir) if s.lighting.sun > 0 else None for s in scenes]
        jobs = [(cam, int(scenes[0].camera_us[cam.channel][min(f, len(scenes[0].camera_us[cam.channel]) - 1)]), int(f))
                for f in np.linspace(0, 110, frames).astype(int) for cam in scenes[0].rig]
        scene_module.render_route_frame(scenes, jobs[0][0], jobs[0][1], jobs[0][2], smaps)
        clocks = (time.perf_counter, time.process_time)
        t0 = [c() for c in clocks]
        for cam, t, f in jobs:
            scene_module.render_route_frame(scenes, cam, t, f, smaps)
        per = [(c() - s) / (len(jobs) * len(scenes)) for c, s in zip(clocks, t0)]
        out["route"] = {"whole": per[0], "whole_cpu": per[1], "images": len(jobs) * len(scenes)}
    return out


def _run(root: Path, args) -> dict:
    """Run :func:`_worker` in a subprocess importing ``vobench`` from ``root``."""
    one = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}
    env = {**os.environ, "PYTHONPATH": str(root), **one}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--size", args.size, "--frames", str(args.frames)]
    res = subprocess.run(cmd, env=env, cwd=root, capture_output=True, text=True)
    if res.returncode:
        sys.exit(f"benchmark worker in {root} failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="5b6203b", help="git revision of the renderer to compare with")
    ap.add_argument("--size", default="180x320", help="HxW of the camera images")
    ap.add_argument("--frames", type=int, default=4, help="frames per condition (x 6 cameras)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    if args.worker:
        print(json.dumps(_worker(size, args.frames)))
        return
    repo = Path(__file__).resolve().parents[1]
    runs = {"base": [], "current": []}
    with tempfile.TemporaryDirectory(prefix="vobench_base_") as tmp:
        archive = subprocess.run(["git", "-C", str(repo), "archive", args.base], capture_output=True)
        if archive.returncode:
            sys.exit(f"git archive {args.base} failed: {archive.stderr.decode().strip()}")
        tarfile.open(fileobj=BytesIO(archive.stdout)).extractall(tmp, filter="data")
        # alternate the two renderers' processes, so that a change in the machine's load hits both
        for _ in range(args.repeats):
            runs["base"].append(_run(Path(tmp), args))
            runs["current"].append(_run(repo, args))
    med = lambda rs, c, k: float(np.median([r[c][k] for r in rs]))  # noqa: E731
    base, cur = ({c: {k: med(rs, c, k) for k in ("whole", "part", "whole_cpu", "part_cpu", "first", "images")}
                  | {"vobench": rs[0][c]["vobench"]}
                  for c in CONDITIONS} for rs in (runs["base"], runs["current"]))
    px = size[0] * size[1]
    print(f"base: {base['day']['vobench']}, current: {cur['day']['vobench']}")
    print(f"{size[0]}x{size[1]} camera images, 1 process, 1 thread, {int(base['day']['images'])} images per condition, "
          f"median of {args.repeats} repeats; ms per image (us per pixel)")
    for clock, suffix in (("process CPU time", "_cpu"), ("wall time", "")):
        print(f"{clock + ':':<18}{'base ' + args.base + ': whole':>18}{'trace+materials':>22}{'current: whole':>22}"
              f"{'trace+materials':>22}{'ratio: whole':>14}{'part':>7}")
        for cond in CONDITIONS:
            b, c = base[cond], cur[cond]
            t = [r[k + suffix] for r in (b, c) for k in ("whole", "part")]
            cells = [f"{1e3 * v:7.1f} ({1e6 * v / px:5.3f})" for v in t]
            print(f"  {cond:<16}{cells[0]:>18}{cells[1]:>22}{cells[2]:>22}{cells[3]:>22}"
                  f"{t[0] / t[2]:13.2f}x{t[1] / t[3]:6.2f}x")
    if all("route" in r for r in runs["current"]):
        for clock, suffix in (("process CPU time", "_cpu"), ("wall time", "")):
            b = float(np.mean([base[c]["whole" + suffix] for c in CONDITIONS]))
            r = float(np.median([run["route"]["whole" + suffix] for run in runs["current"]]))
            print(f"as the dataset renders ({clock}): base {1e3 * b:.1f} ms ({1e6 * b / px:.3f} us/px, mean of the "
                  f"three conditions, each scene alone); current {1e3 * r:.1f} ms ({1e6 * r / px:.3f} us/px, one route "
                  f"under the three conditions, traced once per camera frame): {b / r:.2f}x")
    print("first image of a process (compile or cache load, s): base "
          + ", ".join(f"{base[c]['first']:.2f}" for c in CONDITIONS) + "; current "
          + ", ".join(f"{cur[c]['first']:.2f}" for c in CONDITIONS))


if __name__ == "__main__":
    main()
