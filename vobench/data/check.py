"""Validate a nuScenes-layout or KITTI odometry folder and list **every** problem found.

:func:`check_dataset` walks the whole folder the way the readers do, but records each problem
(one line naming the file, record or token) instead of raising at the first one:

* nuScenes layout: missing tables (then nothing else can be checked), invalid JSON, dangling
  tokens (sample -> scene, calibrated_sensor -> sensor, sample_data -> sample / ego_pose /
  calibrated_sensor / prev / next), duplicate tokens, chains that leave their scene or loop,
  frames of a scene that its chain never reaches, scenes without camera frames, cameras missing
  from a scene, non-increasing timestamps, calibrations changing mid-scene, bad intrinsics;
* KITTI: unreadable ``calib.txt``, ``times.txt`` shorter than the image list, image_0/image_1
  name mismatches, pose files with fewer rows than images, empty sequences;
* images (both): missing files, unreadable headers, size different from the table's
  ``height``/``width`` (nuScenes) or from the sequence's first image (KITTI), truncated JPEG/PNG
  (end marker absent). With ``deep=True`` every image is also fully decoded with OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from vobench.data.conditions import condition_from_description
from vobench.data.images import check_image, validate_sequence
from vobench.errors import DataError, VobenchError

__all__ = ["CheckReport", "check_dataset", "check_image", "validate_sequence"]


@dataclass
class CheckReport:
    """Result of :func:`check_dataset`.

    Attributes:
        kind: ``"nuscenes"`` or ``"kitti"`` (``None`` when the folder matched neither).
        version: nuScenes version folder name, ``"odometry"`` for KITTI.
        scenes: one dict per scene/sequence: ``name, description, condition, cameras`` (channel ->
            number of frames the reader yields).
        problems: one line per problem, all of them.
    """

    kind: str | None
    version: str | None
    root: str
    scenes: list = field(default_factory=list)
    problems: list = field(default_factory=list)
    images_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_json(self) -> dict:
        """The ``vobench data check --json`` object."""
        return {"kind": self.kind, "version": self.version, "scenes": self.scenes, "problems": self.problems}

    def summary(self) -> str:
        """A readable table: one row per scene with frames per camera, then the problems."""
        lines = [f"{self.kind or '?'} dataset at {self.root} (version {self.version or '?'}): "
                 f"{len(self.scenes)} scene(s), {self.images_checked} image(s) checked"]
        channels = []
        for s in self.scenes:
            channels += [c for c in s["cameras"] if c not in channels]
        if self.scenes:
            short = [c.replace("CAM_", "") for c in channels]
            width = max(8, *(len(s["name"]) for s in self.scenes))
            head = f"{'scene':<{width}}  {'cond':<5} " + " ".join(f"{c:>11}" for c in short) + "  description"
            lines += [head, "-" * len(head)]
            for s in self.scenes:
                counts = " ".join(f"{s['cameras'].get(c, 0):>11d}" for c in channels)
                lines.append(f"{s['name']:<{width}}  {s['condition']:<5} {counts}  {s['description'][:50]}")
            conds = {c: sum(s["condition"] == c for s in self.scenes) for c in ("day", "rain", "night")}
            lines.append("conditions: " + ", ".join(f"{k} {v}" for k, v in conds.items()))
        if self.problems:
            lines.append(f"{len(self.problems)} problem(s):")
            lines += [f"  - {p}" for p in self.problems]
        else:
            lines.append("no problems found")
        return "\n".join(lines)


def _images(paths, sizes, deep, report, bar):
    for path, hw in zip(paths, sizes):
        msg = check_image(path, hw, deep)
        report.images_checked += 1
        if bar is not None:
            bar.update(1)
        if msg:
            report.problems.append(msg)


def _check_nuscenes(path, version, deep, progress) -> CheckReport:
    from vobench.data.nuscenes import REQUIRED_TABLES, NuScenes, find_version_dirs

    path = Path(path)
    report = CheckReport("nuscenes", version, str(path))
    vdir = path if (path / "scene.json").is_file() and version in (None, path.name) else None
    if vdir is None:
        dirs = find_version_dirs(path)
        if version is not None:
            vdir = path / version
        elif len(dirs) == 1:
            vdir = dirs[0]
    if vdir is not None:
        report.version = vdir.name
        missing = [t for t in REQUIRED_TABLES if not (vdir / f"{t}.json").is_file()]
        if missing:
            report.problems += [f"{vdir / (t + '.json')}: table missing" for t in missing]
            return report
    try:
        ds = NuScenes(path, version=version)
    except VobenchError as exc:
        report.problems.append(str(exc))
        return report
    report.version = ds.version
    report.problems += ds.problems
    from tqdm import tqdm

    bar = tqdm(total=len(ds._sd_token), desc="images", unit="img", disable=not progress, leave=False)
    try:
        for name in ds.sequence_names():
            idx = ds._scene_idx(name)
            rec = ds._scenes[idx]
            description = str(rec.get("description", ""))
            counts = {}
            found_rows = ds.scene_rows(name)
            for ch in ds.camera_channels:
                rows = ds._walk(idx, ch, report.problems)
                counts[ch] = 0
                if len(rows) == 0:
                    continue
                unreached = found_rows[ch] - len(rows)
                if unreached > 0:
                    report.problems.append(f"{ds._table('sample_data')}: scene {name} {ch}: {unreached} frame(s) "
                                           f"of the scene are not reached by the prev/next chain")
                stream = ds._stream(idx, ch, rows, report.problems)
                if stream is not None:
                    counts[ch] = len(stream)
                files = [ds.root / (f.decode() if isinstance(f, bytes) else f) for f in ds._sd_file[rows]]
                hw = [tuple(int(v) for v in x) if x[0] > 0 else None for x in ds._sd_hw[rows]]
                _images(files, hw, deep, report, bar)
            if not any(found_rows.values()):
                report.problems.append(f"{ds._table('scene')}: scene {name} (token {rec.get('token')}) is empty: "
                                       f"no camera frames")
            elif any(found_rows.values()):
                for ch in ds.camera_channels:
                    if found_rows[ch] == 0:
                        report.problems.append(f"{ds._table('sample_data')}: scene {name}: no {ch} frames")
            report.scenes.append({"name": name, "description": description,
                                  "condition": condition_from_description(description)[0], "cameras": counts})
    finally:
        bar.close()
    return report


def _check_kitti(path, deep, progress) -> CheckReport:
    from tqdm import tqdm

    from vobench.data.base import read_image_size
    from vobench.data.kitti import KittiOdometry, _list_images, read_calib, read_times
    from vobench.formats import read_kitti

    report = CheckReport("kitti", "odometry", str(path))
    try:
        ds = KittiOdometry(path)
    except VobenchError as exc:
        report.problems.append(str(exc))
        return report
    for name in ds.sequence_names():
        folder = ds.root / "sequences" / name
        counts = {}
        try:
            calib = read_calib(folder / "calib.txt")
        except VobenchError as exc:
            report.problems.append(str(exc))
            calib = {}
        lists = {}
        for cam in ("image_0", "image_1"):
            d = folder / cam
            if d.is_dir():
                lists[cam] = _list_images(d)
                counts[cam] = len(lists[cam])
            elif cam == "image_0":
                report.problems.append(f"{d}: camera 0 image folder not found")
        n = len(lists.get("image_0", []))
        if "image_0" in lists and n == 0:
            report.problems.append(f"{folder / 'image_0'}: empty sequence (no images)")
        if "image_1" in lists:
            names0 = {p.name for p in lists.get("image_0", [])}
            names1 = {p.name for p in lists["image_1"]}
            if names0 != names1:
                report.problems.append(f"{folder / 'image_1'}: {len(names1 - names0)} image(s) without an image_0 "
                                       f"partner, {len(names0 - names1)} image_0 frame(s) without image_1")
            if "P1" not in calib and calib:
                report.problems.append(f"{folder / 'calib.txt'}: no P1 row for image_1")
        times = folder / "times.txt"
        if not times.is_file():
            report.problems.append(f"{times}: timestamps file not found")
        else:
            try:
                t = read_times(times, n)
                if len(t) < n:
                    report.problems.append(f"{times}: {len(t)} timestamps for {n} images")
            except DataError as exc:
                report.problems.append(str(exc))
        poses = ds.pose_path(name)
        if poses.is_file():
            try:
                rows = len(read_kitti(poses))
                if rows < n:
                    report.problems.append(f"{poses}: {rows} pose rows for {n} images")
            except VobenchError as exc:
                report.problems.append(str(exc))
        bar = tqdm(total=sum(len(v) for v in lists.values()), desc=f"images {name}", unit="img",
                   disable=not progress, leave=False)
        try:
            for cam, files in lists.items():
                if not files:
                    continue
                try:
                    hw = read_image_size(files[0])
                except DataError as exc:
                    report.problems.append(str(exc))
                    hw = None
                _images(files, [hw] * len(files), deep, report, bar)
        finally:
            bar.close()
        report.scenes.append({"name": name, "description": f"KITTI odometry sequence {name}", "condition": "day",
                              "cameras": counts})
    return report


def check_dataset(path, version: str | None = None, deep: bool = False, progress: bool = False) -> CheckReport:
    """Check the dataset folder ``path`` (nuScenes layout or KITTI); never raises on bad data.

    Args:
        version: nuScenes version folder when the root holds several.
        deep: decode every image fully (slow on a full dataset) instead of the header checks.
        progress: show a tqdm bar over the images.
    """
    from vobench.data.open import detect_kind

    try:
        kind = detect_kind(path)
    except DataError as exc:
        return CheckReport(None, None, str(path), problems=[str(exc)])
    if kind == "kitti":
        return _check_kitti(path, deep, progress)
    return _check_nuscenes(path, version, deep, progress)
