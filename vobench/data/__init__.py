"""Dataset readers (nuScenes on-disk layout, KITTI odometry) and the synthetic world."""

from vobench.data.base import CONDITIONS, CameraStream, Sequence, load_image, scale_intrinsics, synchronise

__all__ = ["CONDITIONS", "CameraStream", "Sequence", "load_image", "scale_intrinsics", "synchronise"]
