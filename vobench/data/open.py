"""``open_dataset(path)``: open a nuScenes-layout or KITTI odometry folder, detecting which it is."""

from __future__ import annotations

from pathlib import Path

from vobench.errors import DataError

__all__ = ["open_dataset", "detect_kind"]


def detect_kind(path) -> str:
    """``"nuscenes"`` or ``"kitti"`` for a dataset folder.

    nuScenes layout: ``path`` (or one of its sub-folders, the version folder) holds ``scene.json``.
    KITTI odometry: ``path`` holds ``sequences/XX/`` with ``image_0/`` or ``calib.txt``.

    Raises:
        DataError: the folder does not exist or matches neither layout.
    """
    from vobench.data.kitti import is_kitti_root
    from vobench.data.nuscenes import find_version_dirs

    path = Path(path)
    if not path.is_dir():
        raise DataError(f"{path}: dataset folder not found")
    if is_kitti_root(path):
        return "kitti"
    if (path / "scene.json").is_file() or find_version_dirs(path):
        return "nuscenes"
    raise DataError(
        f"{path}: neither a nuScenes layout (a version folder such as v1.0-mini/ holding scene.json) "
        f"nor a KITTI odometry folder (sequences/XX/image_0)"
    )


def open_dataset(path, version: str | None = None, **kwargs):
    """Open the dataset folder ``path``; returns a :class:`vobench.data.base.Dataset`.

    Args:
        path: nuScenes root (holding ``v1.0-*/``, ``samples/``, ``sweeps/``), a nuScenes version
            folder, or a KITTI odometry root (holding ``sequences/`` and ``poses/``).
        version: nuScenes version folder name when the root holds several.
        kwargs: passed to the reader (:class:`~vobench.data.nuscenes.NuScenes` /
            :class:`~vobench.data.kitti.KittiOdometry`).

    Example: ``open_dataset("/work/shared/data/kitti").sequence("06")``.
    """
    kind = detect_kind(path)
    if kind == "kitti":
        from vobench.data.kitti import KittiOdometry

        if version not in (None, "odometry"):
            raise DataError(f"{path}: KITTI odometry folder has no version {version!r}")
        return KittiOdometry(path, **kwargs)
    from vobench.data.nuscenes import NuScenes

    return NuScenes(path, version=version, **kwargs)
