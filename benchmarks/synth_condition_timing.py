"""CPU time of the condition-dependent half of the renderer (light transport, exposure, weather):
ms per camera image for one route frame (frame 6 of route 0, seed 0, 13 frames) of the 6 cameras
under day / rain / night at 180x320, the frame's geometry traced once beforehand as
:func:`render_route_frame` does. Thread CPU time (``time.thread_time``), so a shared, loaded
machine inflates it far less than wall time; median over repeats.

    python benchmarks/synth_condition_timing.py [REPEATS] [ROUTE]     # timing
    python benchmarks/synth_condition_timing.py prof [ROUTE]          # cProfile (CPU time), by own time
    python benchmarks/synth_condition_timing.py full [REPEATS]        # whole render_route_frame, per image
"""

import cProfile
import pstats
import sys
import time

import cv2
import numpy as np

from vobench.synth import build_scene, scene_index
from vobench.synth.render import shadow_map
from vobench.synth.scene import _frame_geometry, _shade_and_expose, render_route_frame

CONDITIONS = ("day", "rain", "night")
CLOCK = time.thread_time


def main() -> None:
    cv2.setNumThreads(1)
    route = int(sys.argv[2]) if len(sys.argv) > 2 and sys.argv[1] != "full" else 0
    scenes = [build_scene(0, scene_index(route, c, 3), CONDITIONS, 13, (180, 320)) for c in range(3)]
    smaps = [shadow_map(sc.world, sc.lighting.sun_dir) if sc.lighting.sun > 0 else None for sc in scenes]
    frames = []
    for cam in scenes[0].rig:
        t, f = int(scenes[0].camera_us[cam.channel][6]), int(scenes[0].camera_frame[cam.channel][6])
        frames.append((cam, t, f, _frame_geometry(scenes[0], cam, t, wet=True, raining=True)))

    def shade_all() -> dict:
        per = dict.fromkeys(CONDITIONS, 0.0)
        for cam, t, f, geo in frames:
            for sc, sm in zip(scenes, smaps):
                t0 = CLOCK()
                _shade_and_expose(sc, cam, t, f, geo, sm)
                per[sc.condition] += CLOCK() - t0
        return per

    if len(sys.argv) > 1 and sys.argv[1] == "full":  # geometry included: what a dataset render pays
        def full() -> float:
            t0 = CLOCK()
            for cam, t, f, _geo in frames:
                render_route_frame(scenes, cam, t, f, smaps)
            return (CLOCK() - t0) / 18 * 1000

        full()
        v = sorted(full() for _ in range(int(sys.argv[2]) if len(sys.argv) > 2 else 3))
        print(f"render_route_frame: median {np.median(v):6.1f} ms CPU per camera image "
              f"(min {v[0]:.1f}, max {v[-1]:.1f}, n={len(v)})")
        return
    shade_all()  # compile / warm up
    if len(sys.argv) > 1 and sys.argv[1] == "prof":
        pr = cProfile.Profile(CLOCK)
        pr.enable()
        shade_all()
        shade_all()
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(35)
        return
    reps = [shade_all() for _ in range(int(sys.argv[1]) if len(sys.argv) > 1 else 5)]
    for c in CONDITIONS:
        v = sorted(r[c] / 6 * 1000 for r in reps)
        print(f"{c:6s} median {np.median(v):6.1f} ms CPU per camera image "
              f"(min {v[0]:.1f}, max {v[-1]:.1f}, n={len(v)})")
    tot = sorted(sum(r.values()) / 18 * 1000 for r in reps)
    print(f"all    median {np.median(tot):6.1f} ms CPU per camera image (mean over the conditions)")


if __name__ == "__main__":
    main()
