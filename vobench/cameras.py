"""The camera rig's channel names, in one place (readers, the synthetic renderer, MC-Fusion).

nuScenes order: CAM_FRONT first (the reference camera of the fused estimate and the default
camera of single-camera methods), then clockwise as seen from above.
"""

from __future__ import annotations

__all__ = ["NUSCENES_CAMERAS"]

#: the six nuScenes cameras (and the synthetic rig's), CAM_FRONT first, then clockwise
NUSCENES_CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")
