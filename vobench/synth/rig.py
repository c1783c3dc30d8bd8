"""The six-camera rig of the synthetic world: nuScenes scene-0061's extrinsics and fields of view, firing delays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vobench import geometry
from vobench.cameras import NUSCENES_CAMERAS

__all__ = ["CHANNELS", "FIRE_OFFSETS_US", "CameraModel", "camera_rig"]

#: nuScenes camera channels, in the dataset's usual order (the one tuple, :mod:`vobench.cameras`).
CHANNELS = NUSCENES_CAMERAS

#: Firing delay of each camera after the keyframe (lidar) time, microseconds (as in scene-0061:
#: FL ~3, F ~11, FR ~19, BR ~26, B ~36, BL ~46 ms).
FIRE_OFFSETS_US = {
    "CAM_FRONT_LEFT": 3000, "CAM_FRONT": 11000, "CAM_FRONT_RIGHT": 19000,
    "CAM_BACK_RIGHT": 26000, "CAM_BACK": 36000, "CAM_BACK_LEFT": 46000,
}

# Real calibration of the six cameras of nuScenes log n015-2018-07-24-11-22-45+0800 (scene-0061):
# translation (m, ego frame), rotation quaternion w,x,y,z (ego <- camera), and fx, cx, cy in pixels
# of the native 1600x900 image. The synthetic rig uses these extrinsics and the same intrinsic
# *ratios* (fx/W, cx/W, cy/H), i.e. the same fields of view (~65 deg horizontal, ~70 deg
# diagonal; back camera ~90 / ~97 deg, the "110 deg" lens after undistortion and cropping).
_REAL_RIG = {
    "CAM_FRONT": ([1.70079118954, 0.0159456324149, 1.51095763913],
                  [0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755],
                  (1266.417203046554, 816.2670197447984, 491.50706579294757)),
    "CAM_FRONT_RIGHT": ([1.5508477543, -0.493404796419, 1.49574800619],
                        [0.2060347966337182, -0.2026940577919598, 0.6824507824531167, -0.6713610884174485],
                        (1260.8474446004698, 807.968244525554, 495.3344268742088)),
    "CAM_BACK_RIGHT": ([1.0148780988, -0.480568219723, 1.56239545128],
                       [0.12280980120078765, -0.132400842670559, -0.7004305821388234, 0.690496031265798],
                       (1259.5137405846733, 807.2529053838625, 501.19579884916527)),
    "CAM_BACK": ([0.0283260309358, 0.00345136761476, 1.57910346144],
                 [0.5037872666382278, -0.49740249788611096, -0.4941850223835201, 0.5045496097725578],
                 (809.2209905677063, 829.2196003259838, 481.77842384512485)),
    "CAM_BACK_LEFT": ([1.03569100218, 0.484795032713, 1.59097014818],
                      [0.6924185592174665, -0.7031619420114925, -0.11648342771943819, 0.11203317912370753],
                      (1256.7414812095406, 792.1125740759628, 492.7757465151356)),
    "CAM_FRONT_LEFT": ([1.52387798135, 0.494631336551, 1.50932822144],
                       [0.6757265034669446, -0.6736266522251881, 0.21214015046209478, -0.21122827103904068],
                       (1272.5979470598488, 826.6154927353808, 479.75165386361925)),
}
_REAL_HW = (900, 1600)


@dataclass(frozen=True, eq=False)
class CameraModel:
    """One pinhole camera of the rig.

    Attributes:
        channel: nuScenes channel name.
        K: ``(3, 3)`` intrinsics at ``size`` (pixels; non-square when ``size`` is not 16:9,
            exactly as a real 1600x900 image resized to ``size``).
        size: ``(H, W)`` pixels.
        T_ego_cam: ``(4, 4)`` extrinsic ego <- camera.
        translation: ``(3,)`` m and rotation_wxyz ``(4,)``: the extrinsic as nuScenes stores it.
    """

    channel: str
    K: np.ndarray
    size: tuple
    T_ego_cam: np.ndarray
    translation: np.ndarray
    rotation_wxyz: np.ndarray


def camera_rig(size) -> tuple:
    """The six cameras at image size ``(H, W)``, in :data:`CHANNELS` order."""
    h, w = int(size[0]), int(size[1])
    sy, sx = h / _REAL_HW[0], w / _REAL_HW[1]
    rig = []
    for ch in CHANNELS:
        t, q, (f, cx, cy) = _REAL_RIG[ch]
        k = np.array([[f * sx, 0.0, (cx + 0.5) * sx - 0.5], [0.0, f * sy, (cy + 0.5) * sy - 0.5], [0.0, 0.0, 1.0]])
        t, q = np.array(t, dtype=np.float64), np.array(q, dtype=np.float64)
        rig.append(CameraModel(ch, k, (h, w), geometry.poses_from_translation_quat_wxyz(t, q), t, q))
    return tuple(rig)
