"""The synthetic six-camera driving world, rendered and written in the nuScenes layout.

``generate(out_dir, ...)`` plans ``routes`` independent routes (each its own motion, city,
traffic and camera timing), renders each under every one of ``conditions`` (paired renders: only
what the condition physically changes differs), writes the six cameras at nuScenes timing and
geometry in a dataset the nuScenes reader (:mod:`vobench.data.nuscenes`) loads like real data,
and splits it by route. Output is byte-identical for the same arguments whatever ``workers`` is:
every random draw is seeded from ``(seed, route[, condition][, scene, camera, frame])`` and JPEG
encoding is deterministic.

Modules: :mod:`.route` (vehicle motion), :mod:`.world` (procedural city), :mod:`.render`
(ray casting, textures, lighting), :mod:`.conditions` (weather, exposure, sensor, ISP),
:mod:`.scene` (a scene + the per-frame pipeline), :mod:`.writer` (tables and files),
:mod:`.report` (realism statistics).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import shutil
from pathlib import Path

from vobench.errors import ConfigError

__all__ = ["DEFAULTS", "SPLIT_FRACTIONS", "generate", "render_route", "build_scene", "scene_index"]

#: Default dataset: 30 routes, each rendered under day, rain and night (90 scenes; a third of the
#: routes have a rainy night), split by route into 14 train, 4 val and 12 test routes; 121 frames
#: per camera (10.0 s at 12 Hz, 21 keyframes), 180x320 px (nuScenes' 900x1600 scaled by 1/5, the
#: same intrinsics and fields of view). Stage times: ``benchmarks/synth.py`` and the README.
DEFAULTS = {"routes": 30, "frames": 121, "size": (180, 320), "conditions": ("day", "rain", "night"), "seed": 0}
#: Shares of the routes in the train, val and test splits (every render of a route in the same one).
SPLIT_FRACTIONS = (0.47, 0.13, 0.40)


def scene_index(route: int, condition_index: int, n_conditions: int) -> int:
    """Scene number of route ``route`` under the ``condition_index``-th condition."""
    return int(route) * int(n_conditions) + int(condition_index)


def build_scene(seed: int, index: int, conditions, frames: int, size):
    """Scene ``index`` of the dataset: route ``index // len(conditions)`` under condition
    ``conditions[index % len(conditions)]``."""
    from vobench.synth.scene import make_scene

    n = len(conditions)
    return make_scene(seed, index // n, conditions[index % n], frames, size, index=index)


def render_route(task) -> tuple:
    """Render and write one route's images under every condition; returns ``[(scene index, table
    records), ...]``. ``task = (root, seed, route, conditions, frames, size)``; runs in a worker
    process. Each camera frame is traced and its materials shaded once for all conditions."""
    import cv2

    from vobench.synth.render import shadow_map
    from vobench.synth.scene import render_route_frame
    from vobench.synth.writer import scene_records, write_image

    cv2.setNumThreads(1)
    root, seed, route, conditions, frames, size = task
    n = len(conditions)
    scenes = [build_scene(seed, scene_index(route, c, n), conditions, frames, size) for c in range(n)]
    recs = [scene_records(sc) for sc in scenes]
    smaps = [shadow_map(sc.world, sc.lighting.sun_dir) if sc.lighting.sun > 0 else None for sc in scenes]
    cams = {c.channel: c for c in scenes[0].rig}
    # the renders of a route share their camera timing: walk the first one's frames
    for k, (ch, t_us, frame, _rel, _key) in enumerate(recs[0]["frames"]):
        images = render_route_frame(scenes, cams[ch], t_us, frame, smaps)
        for rec, img in zip(recs, images):
            rec_ch, rec_t, _f, rel, _k = rec["frames"][k]
            assert (rec_ch, rec_t) == (ch, t_us), "paired renders must share their camera timing"
            write_image(Path(root), rel, img)
    return [(sc.index, rec) for sc, rec in zip(scenes, recs)]


def _parse_conditions(conditions) -> tuple:
    from vobench.data.base import CONDITIONS

    if isinstance(conditions, str):
        conditions = [c.strip() for c in conditions.split(",") if c.strip()]
    conditions = tuple(conditions)
    bad = [c for c in conditions if c not in CONDITIONS]
    if not conditions or bad:
        raise ConfigError(f"conditions must be a non-empty subset of {', '.join(CONDITIONS)}; got {conditions!r}")
    return conditions


def _is_partial_output(root: Path) -> bool:
    """True when ``root`` holds only what a killed render leaves: the output folders (and the
    temporary file of a manifest write cut short), no manifest."""
    from vobench.synth import writer

    for entry in root.iterdir():
        if entry.name in writer.OUTPUT_FOLDERS and entry.is_dir():
            continue
        if entry.name.startswith(f".{writer.MANIFEST}.") and entry.name.endswith(".tmp") and entry.is_file():
            continue
        return False
    return True


def generate(out_dir, routes: int = DEFAULTS["routes"], frames: int = DEFAULTS["frames"],
             size=DEFAULTS["size"], conditions=DEFAULTS["conditions"], seed: int = DEFAULTS["seed"],
             workers: int = 1, progress: bool = True, overwrite: bool = True) -> Path:
    """Render a synthetic dataset into ``out_dir`` (the dataset root) and return that path.

    Args:
        out_dir: dataset root (created; an existing synthetic dataset there is replaced, and so
            is the partial output of a killed render: only its folders, no manifest).
        routes: number of routes (>= 1); each is rendered under every condition, so the dataset
            has ``routes * len(conditions)`` scenes, scene ``r * len(conditions) + c`` being
            route ``r`` under ``conditions[c]``.
        frames: camera frames per camera per scene before dropped sweeps (>= 2; 12 per second,
            a keyframe every 6th).
        size: ``(H, W)`` image size in pixels (>= 16 x 32).
        conditions: names among ``day``, ``rain``, ``night`` (a comma-separated string is accepted).
        seed: dataset seed; with the other arguments it fixes the output bit for bit.
        workers: processes rendering routes in parallel (does not change the output).
        progress: show a tqdm bar over camera images.
        overwrite: allow replacing an existing synthetic dataset in ``out_dir``.

    Raises:
        ConfigError: bad arguments, or ``out_dir`` holds something that is not a synthetic dataset.
    """
    from tqdm import tqdm

    from vobench.synth import writer

    conditions = _parse_conditions(conditions)
    h, w = (int(size[0]), int(size[1]))
    if routes < 1 or frames < 2 or h < 16 or w < 32 or workers < 1:
        raise ConfigError(f"need routes >= 1, frames >= 2, size >= 16x32 and workers >= 1; got routes={routes}, "
                          f"frames={frames}, size={h}x{w}, workers={workers}")
    root = Path(out_dir)
    if root.exists() and any(root.iterdir()):
        manifest_path = root / writer.MANIFEST
        if manifest_path.is_file():
            if not overwrite:
                raise ConfigError(f"{root}: a synthetic dataset already exists (overwrite=False)")
        elif not _is_partial_output(root):
            raise ConfigError(f"{root}: exists and is not a vobench synthetic dataset (no {writer.MANIFEST}, and "
                              f"entries other than {', '.join(writer.OUTPUT_FOLDERS)}); refusing to write into it")
        # The manifest goes first: should this clean-up be killed, the folder reads as partial.
        manifest_path.unlink(missing_ok=True)
        for sub in writer.OUTPUT_FOLDERS:
            shutil.rmtree(root / sub, ignore_errors=True)
        for tmp in root.glob(f".{writer.MANIFEST}.*.tmp"):
            tmp.unlink(missing_ok=True)
    root.mkdir(parents=True, exist_ok=True)
    tasks = [(str(root), int(seed), r, conditions, int(frames), (h, w)) for r in range(routes)]
    records = {}
    per_route = 6 * frames * len(conditions)
    with tqdm(total=routes * per_route, unit="img", desc="vobench synth", disable=not progress) as bar:
        if workers == 1:
            results = map(render_route, tasks)
            pool = None
        else:
            pool = mp.get_context("spawn").Pool(min(workers, routes))
            results = pool.imap_unordered(render_route, tasks)
        try:
            for done in results:
                for index, rec in done:
                    records[index] = rec
                bar.update(per_route)
        finally:
            if pool is not None:
                pool.close()
                pool.join()
    n_scenes = routes * len(conditions)
    scene_objs = [build_scene(seed, i, conditions, frames, (h, w)) for i in range(n_scenes)]
    splits = writer.route_splits({r: [s.name for s in scene_objs if s.route_index == r] for r in range(routes)},
                                 SPLIT_FRACTIONS)
    manifest = {"generator": "vobench.synth", "format_version": writer.FORMAT_VERSION, "routes": routes,
                "scenes": n_scenes, "frames": frames, "size": [h, w], "conditions": list(conditions),
                "seed": int(seed),
                "scene_conditions": {s.name: s.condition for s in scene_objs},
                "scene_routes": {s.name: s.route_name for s in scene_objs},
                "night_rain": sorted(s.name for s in scene_objs if s.condition == "night" and s.lighting.raining)}
    writer.write_tables(root, [records[i] for i in range(n_scenes)], splits, manifest, scene_objs)
    n_img = sum(len(r["sample_data"]) for r in records.values())
    if progress:
        logging.getLogger(__name__).info("vobench synth: %d routes x %d conditions, %d images (%dx%d) -> %s", routes,
                                         len(conditions), n_img, h, w, root)
    return root
