"""Speed of the ORB/KLT monocular VO (``baselines.orb``): frames per second per camera, one core.

Inputs (whatever of them exists under the shared data folder, ``VOBENCH_SHARED_DATA`` or
``<repo>/../shared/data``):

* ``kitti``: the 51 real KITTI 06 frames resized to each size (at 1600x900 the 1226x370 frames
  are stretched; K is scaled with them, so the geometry stays exact and the normal tracking
  path -- KLT, E, triangulation, relative scale -- runs on every frame);
* ``nuscenes``: the real nuScenes CAM_FRONT frame of scene-0061 moved by a sequence of small
  homographies (a zoom about the principal point plus a slow rotation, i.e. forward motion
  towards a fronto-parallel plane), which carries nuScenes' real texture statistics.

Images are decoded and resized before the clock starts (the VO's own cost); the decode + resize
cost per frame is printed separately. ``cv2.setNumThreads(1)``: single core. Usage::

    python benchmarks/orb.py [--sizes 900x1600 128x384] [--frames 51] [--repeats 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vobench.paths import shared_data_dir

SHARED = shared_data_dir()


def kitti_frames(n):
    import cv2

    folder = SHARED / "kitti" / "sequences" / "06"
    paths = sorted((folder / "image_0").glob("*.png"))[:n]
    if not paths:
        return None
    from vobench.data.kitti import read_calib

    K = read_calib(folder / "calib.txt")["P0"][:, :3]
    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths], K, paths


def nuscenes_frames(n):
    import cv2

    paths = sorted((SHARED / "nuscenes" / "scene-0061-first-sample" / "samples" / "CAM_FRONT").glob("*.jpg"))
    if not paths:
        return None
    base = cv2.imread(str(paths[0]), cv2.IMREAD_GRAYSCALE)
    h, w = base.shape
    # nuScenes CAM_FRONT intrinsics of that log are close to f = 1266, c = (816, 491)
    K = np.array([[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]])
    frames = []
    for k in range(n):
        s, a = 1.0 + 0.006 * k, np.radians(0.05 * k)
        zoom = np.array([[s, 0, (1 - s) * K[0, 2]], [0, s, (1 - s) * K[1, 2]], [0, 0, 1]])
        rot = K @ np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]) @ np.linalg.inv(K)
        frames.append(cv2.warpPerspective(base, zoom @ rot, (w, h), flags=cv2.INTER_LINEAR))
    return frames, K, paths[:1]


def run(name, frames, K, size, repeats):
    import cv2

    from baselines.orb import OrbConfig, track_frames
    from vobench.data.base import scale_intrinsics

    native = frames[0].shape[:2]
    t0 = time.perf_counter()
    resized = [cv2.resize(f, (size[1], size[0]), interpolation=cv2.INTER_AREA) for f in frames]
    resize_ms = (time.perf_counter() - t0) / len(frames) * 1e3
    Ks = scale_intrinsics(K, native, size)
    cfg = OrbConfig(size=size)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        vo = track_frames(resized, Ks, size, cfg)
        best = min(best, time.perf_counter() - t0)
    fps = len(frames) / best
    info = vo.info()
    print(f"{name:9s} {size[1]:5d}x{size[0]:<4d} frames {len(frames):3d}  tracked {len(vo.poses):3d}  "
          f"{best / len(frames) * 1e3:6.1f} ms/frame  {fps:6.1f} fps  (resize {resize_ms:4.1f} ms/frame)  "
          f"mean inliers {info['mean_inliers']:.0f}  keyframes {info['keyframes']}")
    return fps


def main(argv=None) -> int:
    import cv2

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["900x1600", "128x384"], help="HxW sizes")
    parser.add_argument("--frames", type=int, default=51)
    parser.add_argument("--repeats", type=int, default=2, help="best of N runs")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes]
    sources = {"kitti": kitti_frames(args.frames), "nuscenes": nuscenes_frames(args.frames)}
    for name, src in sources.items():
        if src is None:
            print(f"{name}: data not found under {SHARED}; skipped")
            continue
        frames, K, paths = src
        t0 = time.perf_counter()
        for p in paths[: min(len(paths), 10)]:
            cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        print(f"{name}: decode {(time.perf_counter() - t0) / min(len(paths), 10) * 1e3:.1f} ms/frame "
              f"({frames[0].shape[1]}x{frames[0].shape[0]} {paths[0].suffix})")
        for size in sizes:
            fps = run(name, frames, K, size, args.repeats)
            if size == (900, 1600):
                print(f"          target >= 12 Hz at 1600x900 on one core: {'met' if fps >= 12 else 'NOT met'} "
                      f"({fps / 12:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
