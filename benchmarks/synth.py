"""Rendering speed of the synthetic world: six-camera frames per second at the default size,
per condition, single process (run: ``python benchmarks/synth.py [--frames N] [--size HxW]``)."""

from __future__ import annotations

import argparse
import time

import cv2


def main() -> None:
    from vobench.synth import DEFAULTS
    from vobench.synth.render import shadow_map
    from vobench.synth.scene import make_scene, render_image

    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--size", default="x".join(map(str, DEFAULTS["size"])))
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    cv2.setNumThreads(1)
    print(f"six-camera frames/s at {size[0]}x{size[1]}, 1 process, {args.frames} frames per condition")
    for cond in ("day", "rain", "night"):
        sc = make_scene(0, 1, cond, args.frames, size)
        smap = shadow_map(sc.world, sc.lighting.sun_dir) if sc.lighting.sun > 0 else None
        t0 = time.perf_counter()
        for f in range(args.frames):
            for cam in sc.rig:
                render_image(sc, cam, int(sc.camera_us[cam.channel][min(f, len(sc.camera_us[cam.channel]) - 1)]), f, smap)
        dt = time.perf_counter() - t0
        print(f"  {cond:<6} {args.frames / dt:6.2f} six-camera frames/s  ({1000 * dt / (6 * args.frames):6.1f} ms per camera image)")


if __name__ == "__main__":
    main()
