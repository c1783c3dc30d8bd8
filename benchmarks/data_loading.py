"""Dataset-reader speed: table indexing, chain walking, and the image decode + resize + cache path.

Run: ``python benchmarks/data_loading.py [--scenes 40] [--size 64 192]``. Prints figures; asserts
nothing. Parts:

1. open: index a generated nuScenes-schema table set (``--scenes`` scenes of 20 s: 6 cameras at
   12 Hz + LIDAR_TOP at 20 Hz, no images) and read every scene; rows/s and the Python heap (tracemalloc) give
   an extrapolation to v1.0-trainval (~2.6 M sample_data + 2.6 M ego_pose rows, 850 scenes).
2. images: frames/s of ``CameraStream.image(k, size, cache=True)`` over real images: the KITTI
   06 excerpt (1226x370 PNG) and the six real nuScenes 1600x900 JPEGs: the first epoch decodes
   and resizes, the second is served by the LRU cache.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "data"))

from nuscenes_fixture import build_mini_nuscenes  # noqa: E402

from vobench.data import open_dataset  # noqa: E402
from vobench.data.base import IMAGE_CACHE  # noqa: E402
from vobench.paths import shared_data_dir  # noqa: E402

SHARED = shared_data_dir()


def bench_open(n_scenes: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        scenes = {f"scene-{k:04d}": ("Night, rain" if k % 5 == 0 else "Day", 8.0, 0.05, k % 2)
                  for k in range(1, n_scenes + 1)}
        t = time.perf_counter()
        build_mini_nuscenes(tmp, version="v1.0-bench", n_samples=41, scene_specs=scenes, dropped={}, write_images=False)
        t_build = time.perf_counter() - t
        sd = Path(tmp) / "v1.0-bench" / "sample_data.json"
        size_mb = (sd.stat().st_size + (Path(tmp) / "v1.0-bench" / "ego_pose.json").stat().st_size) / 1e6
        t = time.perf_counter()
        ds = open_dataset(tmp)
        t_open = time.perf_counter() - t
        del ds
        tracemalloc.start()
        ds = open_dataset(tmp)
        _, peak = tracemalloc.get_traced_memory()
        kept = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        n_rows = sum(1 for _ in open(sd)) // 14  # indent=0: 14 lines per record
        t = time.perf_counter()
        frames = sum(len(s) for name in ds.sequence_names() for s in ds.sequence(name).cameras.values())
        t_walk = time.perf_counter() - t
        print(f"[open] {n_scenes} scenes, {n_rows} sample_data rows (+ as many ego_pose), {size_mb:.0f} MB JSON "
              f"(generated in {t_build:.1f} s)")
        print(f"[open] index: {t_open:.2f} s = {2 * n_rows / t_open:,.0f} rows/s; Python heap peak "
              f"{peak / 1e6:.0f} MB, kept {kept / 1e6:.0f} MB ({kept / n_rows:.0f} B per camera+lidar row)")
        print(f"[open] read all scenes: {t_walk:.2f} s for {frames} camera frames "
              f"({t_walk / n_scenes * 1e3:.1f} ms per scene)")
        trainval_rows = 2 * 2.6e6
        print(f"[open] extrapolated v1.0-trainval index time: {trainval_rows / (2 * n_rows / t_open):.0f} s")


def bench_images(stream, size, label: str, gray: bool = False) -> None:
    IMAGE_CACHE.clear()
    n = len(stream)
    for epoch in (1, 2):
        t = time.perf_counter()
        for k in range(n):
            stream.image(k, size=size, gray=gray, cache=True)
        dt = time.perf_counter() - t
        print(f"[images] {label} -> {size[0]}x{size[1]}{' grey' if gray else ''}: epoch {epoch}: "
              f"{n / dt:,.0f} frames/s ({dt / n * 1e3:.2f} ms/frame)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--size", type=int, nargs=2, default=(64, 192))
    args = ap.parse_args()
    size = tuple(args.size)
    bench_open(args.scenes)
    kitti = SHARED / "kitti"
    if (kitti / "sequences" / "06").is_dir():
        seq = open_dataset(kitti).sequence("06")
        bench_images(seq.camera("image_0"), size, "KITTI 06 image_0 (51 x 1226x370 PNG)", gray=True)
        bench_images(seq.camera("image_0"), size, "KITTI 06 image_0 (51 x 1226x370 PNG)")
    else:
        print(f"[images] {kitti} absent: KITTI part skipped")
    ns = SHARED / "nuscenes" / "scene-0061-first-sample"
    if ns.is_dir():
        seq = open_dataset(ns).sequence("scene-0061")
        IMAGE_CACHE.clear()
        paths = [s for s in seq.cameras.values()]
        for epoch in (1, 2):
            t = time.perf_counter()
            for s in paths:
                s.image(0, size=size, cache=True)
            dt = time.perf_counter() - t
            print(f"[images] nuScenes 6 x 1600x900 JPEG -> {size[0]}x{size[1]}: epoch {epoch}: "
                  f"{len(paths) / dt:,.0f} frames/s ({dt / len(paths) * 1e3:.2f} ms/frame)")
    else:
        print(f"[images] {ns} absent: nuScenes image part skipped")


if __name__ == "__main__":
    main()
