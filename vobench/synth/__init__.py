"""The synthetic six-camera driving world, rendered and written in the nuScenes layout.

``generate(out_dir, ...)`` plans ``scenes`` independent scenes (each its own route, city and
lighting, condition cycling through ``conditions``), renders the six cameras at nuScenes timing
and writes a dataset the nuScenes reader (:mod:`vobench.data.nuscenes`) loads like real data.
Output is byte-identical for the same arguments whatever ``workers`` is: every random draw is
seeded from ``(seed, scene index[, camera, frame])`` and JPEG encoding is deterministic.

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

__all__ = ["DEFAULTS", "generate", "render_scene", "build_scene"]

#: Default dataset: 72 scenes (24 per condition: 14 train, 4 val, 6 test each) of 121 frames per
#: camera (10.0 s at 12 Hz, 21 keyframes), 96x288 px (the nuScenes 16:9 field of view resized as
#: the learned methods see it). Measured: ~40 ms per camera image on one core; the 51,476 images
#: (2 % of sweeps dropped) took 27 min with ``workers=2`` on 2 cores shared with other jobs. (The first default, 24
#: scenes with 5 training scenes per condition, was too little for the learned methods: they fitted
#: their training scenes and predicted about the mean motion on unseen ones.)
DEFAULTS = {"scenes": 72, "frames": 121, "size": (96, 288), "conditions": ("day", "rain", "night"), "seed": 0}


def build_scene(seed: int, index: int, conditions, frames: int, size):
    """Scene ``index`` of the dataset (condition ``conditions[index % len(conditions)]``)."""
    from vobench.synth.scene import make_scene

    return make_scene(seed, index, conditions[index % len(conditions)], frames, size)


def render_scene(task) -> tuple:
    """Render and write one scene's images; returns ``(index, table records)``.

    ``task = (root, seed, index, conditions, frames, size)``; runs in a worker process.
    """
    import cv2

    from vobench.synth.render import shadow_map
    from vobench.synth.scene import render_image
    from vobench.synth.writer import scene_records, write_image

    cv2.setNumThreads(1)
    root, seed, index, conditions, frames, size = task
    scene = build_scene(seed, index, conditions, frames, size)
    rec = scene_records(scene)
    smap = shadow_map(scene.world, scene.lighting.sun_dir) if scene.lighting.sun > 0 else None
    cams = {c.channel: c for c in scene.rig}
    for ch, t_us, frame, rel, _key in rec["frames"]:
        write_image(Path(root), rel, render_image(scene, cams[ch], t_us, frame, smap))
    return index, rec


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


def generate(out_dir, scenes: int = DEFAULTS["scenes"], frames: int = DEFAULTS["frames"],
             size=DEFAULTS["size"], conditions=DEFAULTS["conditions"], seed: int = DEFAULTS["seed"],
             workers: int = 1, progress: bool = True, overwrite: bool = True) -> Path:
    """Render a synthetic dataset into ``out_dir`` (the dataset root) and return that path.

    Args:
        out_dir: dataset root (created; an existing synthetic dataset there is replaced, and so
            is the partial output of a killed render: only its folders, no manifest).
        scenes: number of scenes (>= 1). Scene ``i`` has condition ``conditions[i % len]``.
        frames: camera frames per camera per scene before dropped sweeps (>= 2; 12 per second,
            a keyframe every 6th).
        size: ``(H, W)`` image size in pixels (>= 16 x 32).
        conditions: names among ``day``, ``rain``, ``night`` (a comma-separated string is accepted).
        seed: dataset seed; with the other arguments it fixes the output bit for bit.
        workers: processes rendering scenes in parallel (does not change the output).
        progress: show a tqdm bar over camera frames.
        overwrite: allow replacing an existing synthetic dataset in ``out_dir``.

    Raises:
        ConfigError: bad arguments, or ``out_dir`` holds something that is not a synthetic dataset.
    """
    from tqdm import tqdm

    from vobench.synth import writer

    conditions = _parse_conditions(conditions)
    h, w = (int(size[0]), int(size[1]))
    if scenes < 1 or frames < 2 or h < 16 or w < 32 or workers < 1:
        raise ConfigError(f"need scenes >= 1, frames >= 2, size >= 16x32 and workers >= 1; got scenes={scenes}, "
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
    tasks = [(str(root), int(seed), i, conditions, int(frames), (h, w)) for i in range(scenes)]
    records = {}
    per_scene = 6 * frames
    with tqdm(total=scenes * per_scene, unit="img", desc="vobench synth", disable=not progress) as bar:
        if workers == 1:
            results = map(render_scene, tasks)
            pool = None
        else:
            pool = mp.get_context("spawn").Pool(min(workers, scenes))
            results = pool.imap_unordered(render_scene, tasks)
        try:
            for index, rec in results:
                records[index] = rec
                bar.update(per_scene)
        finally:
            if pool is not None:
                pool.close()
                pool.join()
    scene_objs = [build_scene(seed, i, conditions, frames, (h, w)) for i in range(scenes)]
    by_cond = {}
    for s in scene_objs:
        by_cond.setdefault(s.condition, []).append(s.name)
    splits = writer.stratified_splits(by_cond)
    manifest = {"generator": "vobench.synth", "format_version": 1, "scenes": scenes, "frames": frames,
                "size": [h, w], "conditions": list(conditions), "seed": int(seed),
                "scene_conditions": {s.name: s.condition for s in scene_objs}}
    writer.write_tables(root, [records[i] for i in range(scenes)], splits, manifest, scene_objs)
    n_img = sum(len(r["sample_data"]) for r in records.values())
    if progress:
        logging.getLogger(__name__).info("vobench synth: %d scenes, %d images (%dx%d) -> %s", scenes, n_img, h, w, root)
    return root
