"""KITTI odometry reader: ``sequences/XX/{image_0,image_1,calib.txt,times.txt}`` + ``poses/XX.txt``.

Layout (the official ``data_odometry_*`` archives unpacked into one folder ``ROOT``)::

    ROOT/sequences/06/image_0/000000.png ...   left greyscale camera (camera 0)
    ROOT/sequences/06/image_1/000000.png ...   right greyscale camera (optional)
    ROOT/sequences/06/calib.txt                rows "P0: 12 numbers" .. "P3:", optionally "Tr:"
    ROOT/sequences/06/times.txt                one time in seconds per frame
    ROOT/poses/06.txt                          ground truth (only sequences 00-10)

Frames and conventions:

* ``poses/XX.txt`` row ``k`` is the row-major 3x4 ``[R | t]`` of ``T_world_cam0`` (camera 0 at
  frame ``k`` into the world, world = camera 0 at frame 0), i.e. exactly vobench's
  ``world <- body`` with body = camera 0. The **vehicle frame is camera 0** here, so the
  ``ego_poses`` of every stream are these poses and ``T_vehicle_camera`` of ``image_0`` is identity.
* ``K`` is ``P0[:, :3]`` (rectified images, no distortion). ``P1 = K [I | t1]`` with
  ``t1 = K^-1 P1[:, 3] = (-b, 0, 0)`` (``P1[0, 3] = -fx b``), so camera 1 sits ``b`` metres to
  the right of camera 0: ``T_cam0_cam1 = [I | (b, 0, 0)]``.
* When a pose file has more rows than the sequence has images (a partial image download, as in
  the excerpt under ``shared/data/kitti``: 51 images, 1101 pose rows), rows ``0 .. n_images-1``
  are used (the poses are indexed by frame number) and ``Sequence.flags["groundtruth_rows"]``
  records the file's row count. Fewer rows than images is an error.
* Sequences without a pose file (the test set 11-21) get ``ego_poses = None``;
  ``Sequence.has_groundtruth`` is False and ``Sequence.groundtruth`` is None. Methods can still
  run on them (images, timestamps and calibration are all there).
* Condition: always ``"day"`` (KITTI was recorded in daylight, dry).

Splits: ``train`` = sequences with ground truth present (officially 00-10), ``test`` = those
without (officially 11-21); a ``ROOT/vobench_splits.json`` (split name -> list of sequence
names, the same format as for the nuScenes layout) adds or overrides splits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vobench.data.base import CameraStream, Dataset, Sequence, read_image_size
from vobench.data.conditions import condition_from_description
from vobench.errors import ConfigError, DataError, FileFormatError
from vobench.formats import read_kitti
from vobench.trajectory import Trajectory

__all__ = ["KittiOdometry", "read_calib", "is_kitti_root", "KITTI_CAMERAS"]

#: Greyscale cameras read (colour image_2/image_3 are not used by the benchmark).
KITTI_CAMERAS = ("image_0", "image_1")
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def is_kitti_root(path) -> bool:
    """True when ``path`` holds a ``sequences/`` folder with at least one ``XX/image_0`` or ``calib.txt``."""
    seqs = Path(path) / "sequences"
    if not seqs.is_dir():
        return False
    return any((d / "image_0").is_dir() or (d / "calib.txt").is_file() for d in seqs.iterdir() if d.is_dir())


def read_times(path, n: int | None = None) -> np.ndarray:
    """A KITTI ``times.txt``: one finite, strictly increasing number of seconds per line (the
    first ``n`` lines are checked when ``n`` is given; ``vobench data check`` and the reader share it).

    Raises:
        DataError: not numbers, non-finite, or not increasing (names the file and the line).
    """
    path = Path(path)
    try:
        times = np.loadtxt(path, dtype=np.float64, ndmin=1)
    except ValueError as exc:
        raise DataError(f"{path}: expected one number (seconds) per line ({exc})") from None
    used = times if n is None else times[:n]
    bad = np.flatnonzero(~np.isfinite(used) | (np.abs(used) > 1e12))
    if len(bad):
        raise DataError(f"{path}:{bad[0] + 1}: timestamp {used[bad[0]]!r} is not a finite number of seconds")
    steps = np.flatnonzero(np.diff(used) <= 0)
    if len(steps):
        raise DataError(f"{path}:{steps[0] + 2}: timestamps not strictly increasing ({used[steps[0]]!r} then "
                        f"{used[steps[0] + 1]!r})")
    return times


def read_calib(path) -> dict:
    """Parse a KITTI ``calib.txt`` into ``{"P0": (3, 4), ..., "Tr": (3, 4)}`` float64 arrays.

    Raises:
        FileFormatError: a row is not ``NAME: 12 numbers`` (names file and line), or P0 is missing.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: calibration file not found")
    out = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        name, sep, rest = line.partition(":")
        try:
            values = np.array(rest.split(), dtype=np.float64)
        except ValueError:
            values = np.zeros(0)
        if not sep or values.size != 12 or not np.all(np.isfinite(values)):
            raise FileFormatError(path, number, f"expected 'NAME: 12 numbers' (a 3x4 matrix), got {line[:60]!r}")
        out[name.strip()] = values.reshape(3, 4)
    if "P0" not in out:
        raise FileFormatError(path, None, "no P0 row (camera 0 projection matrix)")
    return out


def _list_images(folder: Path) -> list:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)


class KittiOdometry(Dataset):
    """A KITTI odometry folder (see the module docstring for layout and frames).

    Args:
        root: the folder holding ``sequences/`` (and ``poses/``).
        stereo: also expose ``image_1`` (when present) as a second camera.
    """

    kind = "kitti"
    version = "odometry"
    checks_frames = True

    def __init__(self, root, stereo: bool = True):
        self.root = Path(root)
        self.stereo = bool(stereo)
        seqs = self.root / "sequences"
        if not seqs.is_dir():
            raise DataError(f"{self.root}: not a KITTI odometry folder (no sequences/ folder)")
        self._names = sorted(d.name for d in seqs.iterdir() if d.is_dir())
        if not self._names:
            raise DataError(f"{seqs}: no sequence folders")
        self._custom = self._read_custom_splits()

    # ------------------------------------------------------------------ splits
    def _read_custom_splits(self) -> dict:
        from vobench.data.splits import read_split_file

        path = self.root / "vobench_splits.json"
        return read_split_file(path) if path.is_file() else {}

    def pose_path(self, name: str) -> Path:
        return self.root / "poses" / f"{name}.txt"

    def split_names(self) -> list:
        return sorted(set(self._custom) | {"train", "test"})

    def split_of(self, name: str) -> str | None:
        for split, names in self._custom.items():
            if name in names:
                return split
        return "train" if self.pose_path(name).is_file() else "test"

    def sequence_names(self, split: str | None = None) -> list:
        if split is None:
            return list(self._names)
        if split in self._custom:
            wanted = set(self._custom[split])
            return [n for n in self._names if n in wanted]
        if split == "train":
            return [n for n in self._names if self.pose_path(n).is_file()]
        if split == "test":
            return [n for n in self._names if not self.pose_path(n).is_file()]
        raise ConfigError(f"unknown KITTI split {split!r}; known: {', '.join(self.split_names())}")

    def condition_of(self, name: str) -> str:
        return "day"

    def camera_names(self) -> tuple:
        return KITTI_CAMERAS

    def identity_files(self) -> list:
        files = [self.root / "vobench_splits.json"] if (self.root / "vobench_splits.json").is_file() else []
        for name in self._names:
            folder = self.root / "sequences" / name
            files += [f for f in (folder / "times.txt", folder / "calib.txt", self.pose_path(name)) if f.is_file()]
        return files

    # ------------------------------------------------------------------ sequences
    def sequence(self, name: str) -> Sequence:  # noqa: C901 - one check per file
        """Sequence ``name`` (e.g. ``"06"``) with ``image_0`` (and ``image_1``) streams; lazy.

        Raises:
            DataError: unknown sequence, missing ``image_0``/``times.txt``/``calib.txt``, frame
                counts that disagree, or a pose file with fewer rows than images.
        """
        name = str(name)
        folder = self.root / "sequences" / name
        if not folder.is_dir():
            raise DataError(f"{folder}: no such KITTI sequence; sequences here: {', '.join(self._names)}")
        calib = read_calib(folder / "calib.txt")
        times_path = folder / "times.txt"
        if not times_path.is_file():
            raise DataError(f"{times_path}: timestamps file not found")
        times = read_times(times_path)

        cam0 = folder / "image_0"
        if not cam0.is_dir():
            raise DataError(f"{cam0}: camera 0 image folder not found")
        images0 = _list_images(cam0)
        n = len(images0)
        if n == 0:
            raise DataError(f"{cam0}: empty sequence (no images)")
        if times.shape[0] < n:
            raise DataError(f"{times_path}: {times.shape[0]} timestamps for {n} images in {cam0}")
        # times.txt may be the full official file while only a prefix of images is present.
        times = times[:n]

        flags = condition_from_description("")[1]
        gt = None
        pose_path = self.pose_path(name)
        if pose_path.is_file():
            full = read_kitti(pose_path, name=name)
            if len(full) < n:
                raise DataError(f"{pose_path}: {len(full)} pose rows for {n} images in {cam0}")
            flags["groundtruth_rows"] = len(full)
            gt = Trajectory(full.poses[:n], times, frame="world<-vehicle", name=name)

        k0 = calib["P0"][:, :3].copy()
        size0 = read_image_size(images0[0])
        cameras = {
            "image_0": CameraStream(
                channel="image_0", timestamps=times, image_paths=tuple(images0), intrinsics=k0,
                image_size=size0, T_vehicle_camera=np.eye(4), ego_poses=gt,
                is_key_frame=np.ones(n, dtype=bool),
            )
        }
        cam1 = folder / "image_1"
        if self.stereo and cam1.is_dir() and "P1" in calib:
            images1 = _list_images(cam1)
            if [p.name for p in images1] != [p.name for p in images0]:
                raise DataError(f"{cam1}: {len(images1)} images whose names differ from image_0's {n}")
            p1 = calib["P1"]
            k1 = p1[:, :3].copy()
            t1 = np.linalg.solve(k1, p1[:, 3])  # (-b, 0, 0): camera 1 <- camera 0 translation
            t_cam0_cam1 = np.eye(4)
            t_cam0_cam1[:3, 3] = -t1 + 0.0  # + 0.0 turns -0.0 into 0.0
            cameras["image_1"] = CameraStream(
                channel="image_1", timestamps=times, image_paths=tuple(images1), intrinsics=k1,
                image_size=read_image_size(images1[0]), T_vehicle_camera=t_cam0_cam1, ego_poses=gt,
                is_key_frame=np.ones(n, dtype=bool),
            )
        return Sequence(
            name=name, dataset="kitti", cameras=cameras, default_camera="image_0",
            description=f"KITTI odometry sequence {name}", condition="day", flags=flags,
            split=self.split_of(name),
        )

    def __repr__(self) -> str:
        return f"KittiOdometry({str(self.root)!r}, {len(self._names)} sequences)"
