"""The sequence interface every dataset reader (nuScenes layout, KITTI) produces.

A :class:`Sequence` is one scene (nuScenes) or one odometry sequence (KITTI). It holds one
:class:`CameraStream` per camera. Each stream carries its own frame timestamps, image paths,
intrinsics, the fixed extrinsic ``T_vehicle_camera`` and the ego (vehicle) pose at each of its
frames, so streams need not be index-aligned (nuScenes cameras have different frame counts);
:func:`synchronise` provides a nearest-timestamp alignment of the cameras (a utility: MC-Fusion runs
each camera on its own clock, :mod:`vobench.clocks`).

Frames: ``world <- vehicle`` for ego poses (nuScenes ``ego_pose``; for KITTI the vehicle frame
*is* camera 0), ``vehicle <- camera`` for extrinsics (nuScenes ``calibrated_sensor``). All
geometry float64, timestamps in seconds.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from threading import Lock

import numpy as np

from vobench.data.splits import DEFAULT_MIN_PATH_LENGTH
from vobench.errors import DataError
from vobench.trajectory import Trajectory

__all__ = [
    "CONDITIONS",
    "CameraStream",
    "Sequence",
    "Dataset",
    "read_image_size",
    "scale_intrinsics",
    "load_image",
    "ImageCache",
    "IMAGE_CACHE",
    "synchronise",
]

#: Condition labels, in the order tables show them.
CONDITIONS = ("day", "rain", "night")


def scale_intrinsics(k, native_hw, target_hw) -> np.ndarray:
    """Intrinsics ``(3, 3)`` for an image resized from ``native_hw`` to ``target_hw`` (both (H, W)).

    Pixel-centre convention: ``u' = (u + 0.5) * sx - 0.5`` (what ``cv2.resize`` does), so
    ``fx' = fx sx``, ``cx' = (cx + 0.5) sx - 0.5``; likewise for y.
    """
    k = np.asarray(k, dtype=np.float64)
    sy = target_hw[0] / native_hw[0]
    sx = target_hw[1] / native_hw[1]
    out = k.copy()
    out[0, 0] *= sx
    out[0, 1] *= sx
    out[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
    out[1, 1] *= sy
    out[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
    return out


class ImageCache:
    """A bounded LRU cache of decoded, resized images keyed by ``(path, size, gray)``.

    Repeated epochs over the same frames then decode each JPEG once. ``max_bytes`` bounds memory.
    """

    def __init__(self, max_bytes: int = 2 << 30):
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict = OrderedDict()
        self._bytes = 0
        self._lock = Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key):
        with self._lock:
            img = self._items.get(key)
            if img is not None:
                self._items.move_to_end(key)
                self.hits += 1
            else:
                self.misses += 1
            return img

    def put(self, key, img: np.ndarray) -> None:
        if img.nbytes > self.max_bytes:
            return
        with self._lock:
            if key in self._items:
                return
            self._items[key] = img
            self._bytes += img.nbytes
            while self._bytes > self.max_bytes:
                _, old = self._items.popitem(last=False)
                self._bytes -= old.nbytes

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0


#: Process-wide cache used by :func:`load_image` when ``cache=True``.
IMAGE_CACHE = ImageCache()


def load_image(path, size=None, gray: bool = False, cache: bool = False, expect_hw=None) -> np.ndarray:
    """Decode an image file; optionally resize to ``size = (H, W)`` (INTER_AREA) and convert to grey.

    Returns:
        ``(H, W, 3)`` uint8 **RGB**, or ``(H, W)`` uint8 when ``gray``. The array is read-only
        when it comes from the cache.

    ``expect_hw``: the native ``(H, W)`` the file must have (a stream's table size).

    Raises:
        DataError: the file is missing, truncated (no JPEG/PNG end marker: libjpeg would fill
            the rest grey), cannot be decoded, or is not ``expect_hw`` (names the file).
    """
    import cv2

    key = (str(path), None if size is None else (int(size[0]), int(size[1])), bool(gray))
    if cache:
        hit = IMAGE_CACHE.get(key)
        if hit is not None:
            return hit
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: image file not found")
    flag = cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR
    img = cv2.imread(str(p), flag)
    if img is None:
        raise DataError(f"{p}: cannot decode image (corrupt or not an image)")
    truncated = _truncation(p)
    if truncated:  # libjpeg decoded it with a grey filler ("Premature end of JPEG file")
        raise DataError(f"{p}: {truncated}")
    if expect_hw is not None and tuple(img.shape[:2]) != tuple(int(v) for v in expect_hw):
        raise DataError(f"{p}: image is {img.shape[0]}x{img.shape[1]}, expected {int(expect_hw[0])}x"
                        f"{int(expect_hw[1])} (HxW: the table's size / the stream's other frames)")
    if not gray:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if size is not None and tuple(img.shape[:2]) != key[1]:
        img = cv2.resize(img, (key[1][1], key[1][0]), interpolation=cv2.INTER_AREA)
    if cache:
        img.flags.writeable = False
        IMAGE_CACHE.put(key, img)
    return img


def _truncation(p: Path) -> str | None:
    """'truncated JPEG ...' / 'truncated PNG ...' when the file lacks its format's end marker."""
    with open(p, "rb") as fh:
        head = fh.read(8)
        fh.seek(max(p.stat().st_size - 12, 0))
        tail = fh.read()
    if head[:3] == b"\xff\xd8\xff" and not tail.rstrip(b"\0").endswith(b"\xff\xd9"):
        return "truncated JPEG (no end-of-image marker)"
    if head[:8] == b"\x89PNG\r\n\x1a\n" and b"IEND" not in tail:
        return "truncated PNG (no IEND chunk)"
    return None


@dataclass(frozen=True, eq=False)
class CameraStream:
    """One camera's frames in one sequence.

    Attributes:
        channel: camera name (``CAM_FRONT`` ..., or ``image_0`` / ``image_1`` for KITTI).
        timestamps: ``(F,)`` frame times in seconds (float64, strictly increasing).
        image_paths: ``F`` image files.
        intrinsics: ``(3, 3)`` pinhole K in pixels at the native ``image_size``.
        image_size: native ``(H, W)`` in pixels.
        T_vehicle_camera: ``(4, 4)`` extrinsic, vehicle <- camera (camera: x right, y down, z forward).
        ego_poses: ``F`` poses world <- vehicle at the frame times, or ``None`` when the dataset
            has no ground truth for this sequence (KITTI test sequences 11-21).
        is_key_frame: ``(F,)`` bool (nuScenes 2 Hz keyframes; all True for KITTI).
    """

    channel: str
    timestamps: np.ndarray
    image_paths: tuple
    intrinsics: np.ndarray
    image_size: tuple
    T_vehicle_camera: np.ndarray
    ego_poses: Trajectory | None
    is_key_frame: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.image_paths)

    @property
    def has_groundtruth(self) -> bool:
        return self.ego_poses is not None

    def camera_trajectory(self) -> Trajectory:
        """world <- camera poses at the frame times (``T_world_vehicle @ T_vehicle_camera``).

        Raises:
            DataError: the stream has no ground-truth ego poses.
        """
        if self.ego_poses is None:
            raise DataError(f"camera {self.channel}: no ground-truth poses in this sequence")
        return self.ego_poses.transform(self.T_vehicle_camera, right=True).replace(frame="world<-camera")

    def intrinsics_at(self, size=None) -> np.ndarray:
        """K for images resized to ``size = (H, W)`` (native when None)."""
        return self.intrinsics.copy() if size is None else scale_intrinsics(self.intrinsics, self.image_size, size)

    def image(self, k: int, size=None, gray: bool = False, cache: bool = False) -> np.ndarray:
        """Decode frame ``k`` (lazily); see :func:`load_image`.

        Raises:
            DataError: the file is missing, truncated or undecodable, or its native size is not
                the stream's :attr:`image_size` (names the file).
        """
        return load_image(self.image_paths[k], size=size, gray=gray, cache=cache, expect_hw=self.image_size)


@dataclass(frozen=True, eq=False)
class Sequence:
    """One scene / odometry sequence with all its cameras.

    Attributes:
        name: ``scene-0061`` or KITTI ``06``.
        dataset: ``nuscenes`` or ``kitti``.
        cameras: channel -> :class:`CameraStream`, in the dataset's camera order.
        default_camera: the camera single-camera methods use (``CAM_FRONT`` / ``image_0``).
        description: free text (nuScenes scene description).
        condition: one of :data:`CONDITIONS`.
        flags: extra condition flags, e.g. ``{"after_rain": True}``.
        split: official split name when known (``train``, ``val``, ``test``, ...).
    """

    name: str
    dataset: str
    cameras: dict
    default_camera: str
    description: str = ""
    condition: str = "day"
    flags: dict = field(default_factory=dict)
    split: str | None = None

    def camera(self, channel: str | None = None) -> CameraStream:
        channel = channel or self.default_camera
        if channel not in self.cameras:
            raise DataError(
                f"sequence {self.name}: no camera {channel!r}; cameras are {', '.join(self.cameras)}"
            )
        return self.cameras[channel]

    @property
    def has_groundtruth(self) -> bool:
        """False for sequences without ground truth (KITTI 11-21): :attr:`groundtruth` is then None."""
        return self.camera().ego_poses is not None

    @property
    def groundtruth(self) -> Trajectory | None:
        """Ground truth methods are scored against: world <- vehicle at the default camera's frames
        (for KITTI that is camera 0's pose, the official ground truth); ``None`` when the sequence
        has none (methods still run: they only need images, timestamps and calibration)."""
        stream = self.camera()
        if stream.ego_poses is None:
            return None
        return stream.ego_poses.replace(name=self.name)

    def __len__(self) -> int:
        """Frames of the default camera."""
        return len(self.camera())


class Dataset:
    """A dataset folder opened by :func:`vobench.data.open_dataset`.

    Subclasses set :attr:`kind` (``"nuscenes"`` / ``"kitti"``), :attr:`version` and :attr:`root`
    and implement :meth:`sequence_names`, :meth:`sequence` and :meth:`split_names`.
    """

    kind: str = ""
    version: str = ""
    root: Path
    #: :meth:`sequences` checks every frame file by default (the on-disk readers)
    checks_frames: bool = False

    def sequence_names(self, split: str | None = None) -> list:
        """Names of the sequences of ``split`` present in this folder (all when ``None``), in
        dataset order. Raises :class:`vobench.errors.ConfigError` for an unknown split."""
        raise NotImplementedError

    def sequence(self, name: str) -> Sequence:
        """The :class:`Sequence` called ``name`` (lazy: no image is decoded)."""
        raise NotImplementedError

    def split_names(self) -> list:
        """The split names :meth:`sequence_names` accepts."""
        raise NotImplementedError

    def condition_of(self, name: str) -> str:
        """The condition of sequence ``name`` without reading its frames (so a sequence that fails
        to load is still reported under its condition); ``"unknown"`` when it cannot be told."""
        return "unknown"

    def camera_names(self) -> tuple:
        """The camera channels this dataset can have (for up-front checks of a requested camera)."""
        return ()

    def identity_files(self) -> list:
        """The files whose content defines the dataset's frames and poses (tables, manifests):
        hashed into a run's data identity, so results of changed data are never taken as current."""
        return []

    def sequences(self, split: str | None = None, drop_static: bool = True,
                  min_path_length: float = DEFAULT_MIN_PATH_LENGTH, validate: bool | None = None):
        """Iterate over the :class:`Sequence` objects of ``split``.

        ``drop_static`` (default on) applies the paper's protocol ("static scenes removed"): a
        sequence whose ground-truth ego path (default camera frames) is shorter than
        ``min_path_length`` metres is skipped (see :func:`vobench.data.splits.is_static`);
        sequences without ground truth are kept. ``drop_static=False`` yields every sequence.

        ``validate`` (default: :attr:`checks_frames`, on for the nuScenes and KITTI readers):
        each sequence's frames get the checks of ``vobench data check``
        (:func:`vobench.data.images.validate_sequence`: missing, truncated or wrongly sized images)
        before it is yielded, so training never computes a number from corrupt input; its
        records are checked by :meth:`sequence` itself.

        Raises:
            DataError: a sequence with a problem (names the file and record).
        """
        from vobench.data.images import validate_sequence
        from vobench.data.splits import is_static

        for name in self.sequence_names(split):
            seq = self.sequence(name)
            if drop_static and is_static(seq, min_path_length):
                continue
            if self.checks_frames if validate is None else validate:
                problems = validate_sequence(seq)
                if problems:
                    raise DataError(f"sequence {name}: {problems[0]}" + (
                        f" (and {len(problems) - 1} more problem(s) in its frames)" if len(problems) > 1 else ""))
            yield seq

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r}, version={self.version!r})"


def read_image_size(path) -> tuple:
    """Native ``(H, W)`` of an image from its header only (no decode; Pillow, a matplotlib dependency).

    Raises:
        DataError: missing file or unreadable header (names the file).
    """
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: image file not found")
    try:
        with Image.open(p) as im:
            w, h = im.size
    except (UnidentifiedImageError, OSError) as exc:
        raise DataError(f"{p}: not a readable image ({exc})") from None
    return int(h), int(w)


def synchronise(sequence: Sequence, reference: str | None = None, max_diff: float = 0.05):
    """Nearest-timestamp frame indices of every camera for each frame of the ``reference`` camera.

    Returns:
        ``(ref_times (F,), indices)`` where ``indices[channel]`` is an int array ``(F,)`` giving,
        for each reference frame, the nearest frame of that camera, or ``-1`` where the nearest is
        farther than ``max_diff`` seconds (a missing frame: dropped sweeps, a shorter stream).
        Reference frames are never dropped here; consumers mask the ``-1`` entries (MC-Fusion
        treats them as missing cameras). A camera frame that is nobody's nearest is unused.

    What this alignment drops or duplicates (measured on the nuScenes timing: frames on a 50 ms
    grid with gaps 100/100/50 ms, cameras firing 3..46 ms after the lidar tick):

    * a reference frame whose partner sweep was dropped gets ``-1`` for that camera when the
      neighbours are farther than ``max_diff`` (default 50 ms);
    * a camera whose firing offset differs from the reference's by more than ~25 ms (e.g.
      CAM_BACK_LEFT, +35 ms after CAM_FRONT) can be nearest to two consecutive reference frames
      around a 50 ms gap: that frame index then appears twice and its neighbour is unused;
    * frames of other cameras before the first / after the last reference frame are unused.
    Ties go to the earlier frame.
    """
    ref = sequence.camera(reference)
    ref_t = ref.timestamps
    out = {}
    for channel, stream in sequence.cameras.items():
        t = stream.timestamps
        if len(t) == 0:
            out[channel] = np.full(len(ref_t), -1, dtype=np.int64)
            continue
        idx = np.clip(np.searchsorted(t, ref_t), 1, max(len(t) - 1, 1))
        lower = np.maximum(idx - 1, 0)
        upper = np.minimum(idx, len(t) - 1)
        pick = np.where(np.abs(t[upper] - ref_t) < np.abs(ref_t - t[lower]), upper, lower)
        pick = np.where(np.abs(t[pick] - ref_t) <= max_diff, pick, -1)
        out[channel] = pick.astype(np.int64)
    return ref_t, out

