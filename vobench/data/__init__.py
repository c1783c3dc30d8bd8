"""Dataset readers (nuScenes on-disk layout, KITTI odometry) and the synthetic world.

``open_dataset(path)`` detects the layout; every reader yields :class:`Sequence` objects.
"""

from vobench.data.base import (
    CONDITIONS,
    CameraStream,
    Dataset,
    Sequence,
    load_image,
    read_image_size,
    scale_intrinsics,
    synchronise,
)
from vobench.data.open import detect_kind, open_dataset

__all__ = [
    "CONDITIONS",
    "CameraStream",
    "Dataset",
    "Sequence",
    "load_image",
    "read_image_size",
    "scale_intrinsics",
    "synchronise",
    "open_dataset",
    "detect_kind",
]
