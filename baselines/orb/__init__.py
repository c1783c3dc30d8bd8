"""Monocular feature-based visual odometry with OpenCV (the paper's "ORB-SLAM" baseline).

Pipeline (one camera of a :class:`vobench.data.Sequence`, any resolution):

1. **Features**: ORB keypoints (oriented-FAST corners ranked by the Harris score, OpenCV's ORB
   detector) spread over the image by a grid: each cell keeps its strongest corners up to an
   equal share of ``max_features``; cells short of corners are re-detected with a lower FAST
   threshold (ORB-SLAM's per-cell fallback). New corners are never placed within
   ``min_feature_distance_px`` of an existing track.
2. **Tracking**: pyramidal Lucas-Kanade (KLT, 11x11, 3 levels) frame to frame with a
   forward-backward check, re-detection at keyframes when the tracks thin out. KLT was chosen
   over descriptor matching because (a) it localises corners to sub-pixel accuracy, which the
   small baselines of 10-12 Hz driving video need, (b) tracks carry identities across frames,
   which is what the relative-scale propagation below needs, and (c) it costs a detection only
   at keyframes, so 1600x900 runs in real time on one core (``benchmarks/orb.py``).
3. **Two-view geometry** keyframe -> frame: ``cv2.findEssentialMat`` with the camera's K
   (MAGSAC++ through OpenCV's USAC, prob 0.999, threshold ~1 px scaled with resolution),
   ``cv2.recoverPose``, and
   triangulation of the inliers (positive depth in both views, reprojection error, parallax).
4. **Static vehicle**: a frame whose median pixel displacement from the keyframe is below
   ``static_parallax_px`` holds the keyframe pose (no E is estimated from noise) and keeps the
   keyframe. A frame whose rotation-compensated displacement is below
   ``min_translation_parallax_px`` (the image motion is nearly all rotation, so E's translation
   direction is noise) gets E's rotation and a translation continuing the last motion (speed
   prior x elapsed time along the last direction; zero if the vehicle was last seen static).
5. **Initialisation** (ORB-SLAM monocular rule): at least ``min_init_matches`` tracks and E
   inliers, at least ``min_init_points`` triangulated points with positive depth, median
   parallax at least ``min_init_parallax_deg``. The first baseline defines the unit of length.
6. **Relative scale**: each keyframe stores its triangulated points (in its camera frame, in the
   trajectory's unit). The next two-view step triangulates with a unit baseline; the step is
   scaled by the median ratio of the two distance estimates of the points both saw, so the
   trajectory keeps one (unknown) scale and the speed profile survives, as in a real monocular
   VO. With fewer than ``min_scale_points`` common points the last speed (per frame) is assumed
   and the step is counted in ``info["scale_fallbacks"]``.
7. **Tracking loss**: fewer than ``lost_min_inliers`` tracks or E inliers: the frame is lost
   (not estimated) and initialisation restarts from it. A re-initialised segment is chained to
   the last tracked pose by a constant-velocity extrapolation over the gap (the anchor pose,
   which is not reported), and its unit baseline is scaled to the previous segment's median
   per-frame speed times the frame gap. ``info["reinitialisations"]`` counts them.

Frames: the estimate is ``world <- vehicle`` with the world = the vehicle frame at the first
tracked frame. Camera motions are chained in the camera frame,
``T_world_cam_k = T_world_cam_ref @ T_ref<-k``, and mapped to the vehicle with the extrinsic's
**rotation** only: ``T_world_vehicle = T_world_cam @ inv([R_vc | 0])``. The lever arm of
``T_vehicle_camera`` is in metres while a monocular trajectory has an unknown unit, so adding it
would mix scales; the camera centre stands in for the vehicle origin (exact for KITTI, where
the vehicle frame is camera 0). The global scale is left to the evaluator's Sim(3) alignment.
No ground truth is used anywhere in this module.

Layout: :mod:`~baselines.orb.config` (:class:`OrbConfig`), :mod:`~baselines.orb.twoview`
(:func:`two_view_geometry`), :mod:`~baselines.orb.frontend` (:class:`KltOrbTracker`),
:mod:`~baselines.orb.backend` (:class:`MonoVO`, :func:`track_frames`), :mod:`~baselines.orb.method`
(:func:`run_sequence`, :func:`camera_to_vehicle`); every name is re-exported here.
"""

from __future__ import annotations

from baselines.orb.backend import MonoVO, track_frames
from baselines.orb.config import OrbConfig
from baselines.orb.frontend import KltOrbTracker
from baselines.orb.method import camera_to_vehicle, run_sequence
from baselines.orb.twoview import TwoViewResult, two_view_geometry

__all__ = [
    "OrbConfig",
    "run_sequence",
    "TwoViewResult",
    "two_view_geometry",
    "KltOrbTracker",
    "MonoVO",
    "track_frames",
    "camera_to_vehicle",
]
