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
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from vobench import geometry
from vobench.errors import ConfigError, DataError
from vobench.methods import MethodResult
from vobench.trajectory import Trajectory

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


@dataclass
class OrbConfig:
    """Settings of the ORB/KLT monocular VO. Pixel thresholds are given for an image
    ``reference_width`` pixels wide and scaled by ``max(W / reference_width, min_pixel_scale)``.

    The tracking defaults (``klt_window`` 15, ``max_features`` 1500, ``fb_threshold_px`` 1) were
    chosen on the **val** split of the default synthetic data only (12 scenes; ``python
    benchmarks/orb_synthetic.py --split val --orb JSON``), by the fewest NR and then the lowest
    RMS over sequences of the Sim(3) translation RPE: 0.458 m, no NR, against 0.552 m and 1 NR for
    the previous defaults (11, 3000, 2), which had been chosen with the test split in view. The
    grid (klt_window 7/11/15/21 x max_features 1500/3000 x fb_threshold_px 1/2, plus three points
    around the choice) and every val figure are in ``benchmarks/orb_val_choice.md``; neighbouring
    settings differ by a few centimetres on 12 sequences, which this split does not resolve.
    Large windows drift with the patch under forward motion (21x21: 0.54-0.61 m on val).

    Attributes:
        size: processing size ``(H, W)``; None = the camera's native resolution.
        max_features: target number of tracked features.
        grid_rows, grid_cols: bucketing grid; each cell holds at most ``max_features / cells``.
        fast_threshold: FAST threshold of the ORB detector (grey levels).
        min_fast_threshold: lower FAST threshold retried in cells left short of corners.
        min_feature_distance_px: no new corner closer than this to a live track.
        redetect_fraction: a new keyframe (and a feature top-up) is made when fewer than this
            fraction of the keyframe's tracks survive.
        klt_window: KLT window side (pixels).
        klt_levels: KLT pyramid levels above the base image.
        fb_threshold_px: max forward-backward KLT error of a kept track.
        reference_width: image width the pixel thresholds refer to.
        min_pixel_scale: floor of the pixel-threshold scale (KLT precision does not shrink below
            a fraction of a pixel at low resolution).
        ransac_method: ``"RANSAC"`` or an OpenCV USAC variant (``"USAC_MAGSAC"``, ...). Default
            MAGSAC++ (not re-chosen on val): with the former tracking defaults (11, 3000, 2), on
            the real KITTI 06 excerpt translation RPE
            0.0084 m against 0.0396 m for plain RANSAC and 0.0086 m for USAC_ACCURATE (APE after
            Sim(3) 0.015 / 0.140 / 0.018 m); on the 42 synthetic training scenes 0.387 m (1 NR)
            against 0.482 m (3 NR) and 0.411 m (3 NR).
        ransac_prob: RANSAC confidence.
        ransac_threshold_px: RANSAC epipolar distance threshold.
        max_reprojection_px: max reprojection error of a triangulated point (both views).
        min_triangulation_angle_deg: min ray angle of a triangulated point used for scale.
        static_parallax_px: median displacement below which the vehicle is taken as static.
        keyframe_parallax_px: median displacement from the keyframe at which a tracked frame
            becomes the next keyframe (smaller steps are estimated but keep the keyframe).
        min_translation_parallax_px: below this rotation-compensated median displacement the
            translation direction of E is unobservable (a "weak translation" frame).
        min_init_matches: tracks and E inliers needed to initialise (ORB-SLAM: 100).
        min_init_points: triangulated points with positive depth needed (ORB-SLAM: 50).
        min_init_parallax_deg: median parallax of those points needed (ORB-SLAM: 1 deg).
        lost_min_inliers: tracking is lost below this many tracks / E inliers (ORB-SLAM: 30).
        min_scale_points: common triangulated points needed for the relative scale.
        max_scale_ratio: a relative-scale step larger than this factor (or smaller than its
            inverse) against the previous speed is clipped to it and counted as an outlier step.
        min_tracked_fraction: NR when fewer than this fraction of the frames are estimated.
        progress: show a tqdm progress bar over the frames.
    """

    size: tuple[int, int] | None = None
    max_features: int = 1500
    grid_rows: int = 6
    grid_cols: int = 12
    fast_threshold: int = 20
    min_fast_threshold: int = 7
    min_feature_distance_px: float = 8.0
    redetect_fraction: float = 0.7
    klt_window: int = 15
    klt_levels: int = 3
    fb_threshold_px: float = 1.0
    reference_width: float = 1280.0
    min_pixel_scale: float = 0.5
    ransac_method: str = "USAC_MAGSAC"
    ransac_prob: float = 0.999
    ransac_threshold_px: float = 1.0
    max_reprojection_px: float = 2.0
    min_triangulation_angle_deg: float = 0.5
    static_parallax_px: float = 1.5
    keyframe_parallax_px: float = 1.5
    min_translation_parallax_px: float = 0.5
    min_init_matches: int = 100
    min_init_points: int = 50
    min_init_parallax_deg: float = 1.0
    lost_min_inliers: int = 30
    min_scale_points: int = 10
    max_scale_ratio: float = 4.0
    min_tracked_fraction: float = 0.5
    progress: bool = False

    def __post_init__(self):
        if self.size is not None:
            try:
                h, w = (int(v) for v in self.size)
            except (TypeError, ValueError):
                raise ConfigError(f"OrbConfig.size must be (H, W) or None, got {self.size!r}") from None
            if h < 16 or w < 16:
                raise ConfigError(f"OrbConfig.size {self.size!r} is too small (need at least 16x16)")
            self.size = (h, w)
        positive = ["max_features", "grid_rows", "grid_cols", "klt_window", "fb_threshold_px",
                    "reference_width", "min_pixel_scale", "ransac_threshold_px", "max_reprojection_px",
                    "static_parallax_px", "min_init_matches", "min_init_points", "lost_min_inliers",
                    "min_scale_points", "fast_threshold", "min_fast_threshold"]
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"OrbConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < self.ransac_prob < 1.0:
            raise ConfigError(f"OrbConfig.ransac_prob must be in (0, 1), got {self.ransac_prob}")
        if not 0.0 <= self.min_tracked_fraction <= 1.0:
            raise ConfigError(f"OrbConfig.min_tracked_fraction must be in [0, 1], got {self.min_tracked_fraction}")
        if self.max_scale_ratio <= 1.0:
            raise ConfigError(f"OrbConfig.max_scale_ratio must be > 1, got {self.max_scale_ratio}")
        if self.keyframe_parallax_px < self.static_parallax_px:
            raise ConfigError("OrbConfig.keyframe_parallax_px must be >= static_parallax_px")
        _ransac_flag(self.ransac_method)

    def pixel_scale(self, width: int) -> float:
        """Factor applied to every ``*_px`` threshold for an image ``width`` pixels wide."""
        return max(width / self.reference_width, self.min_pixel_scale)


def _ransac_flag(name: str) -> int:
    import cv2

    allowed = ("RANSAC", "LMEDS", "USAC_DEFAULT", "USAC_FAST", "USAC_ACCURATE", "USAC_MAGSAC", "USAC_PROSAC")
    if name not in allowed or not hasattr(cv2, name):
        raise ConfigError(f"OrbConfig.ransac_method {name!r} is not one of {', '.join(allowed)}")
    return int(getattr(cv2, name))


# ---------------------------------------------------------------------- two-view geometry
@dataclass
class TwoViewResult:
    """Relative pose of a frame ``cur`` in a keyframe ``ref`` from ``n`` correspondences.

    Attributes:
        ok: an essential matrix and a pose were found.
        reason: why not (empty when ok).
        R_ref_cur: ``(3, 3)`` rotation ref <- cur.
        t_ref_cur: ``(3,)`` unit-norm position of the cur camera centre in the ref frame.
        inliers: ``(n,)`` bool, RANSAC inliers of the essential matrix.
        points_ref: ``(n, 3)`` triangulated points in the ref camera frame (unit baseline), NaN
            where not ``valid``.
        valid: ``(n,)`` bool, inliers triangulated in front of both cameras within the
            reprojection threshold and with a ray angle of at least ``min_angle_deg``.
        parallax_deg: ``(n,)`` ray angle at each inlier triangulated in front of both cameras
            within the reprojection threshold (degrees; any angle), NaN elsewhere.
        translation_parallax_px: median displacement of the inliers after removing the rotation
            (warping ref pixels by ``K R_cur_ref K^-1``): the image motion due to translation.
    """

    ok: bool
    reason: str = ""
    R_ref_cur: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_ref_cur: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    points_ref: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    parallax_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    translation_parallax_px: float = 0.0

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())

    @property
    def n_valid(self) -> int:
        return int(self.valid.sum())

    @property
    def median_parallax_deg(self) -> float:
        """Median ray angle of the points in front of both cameras (degrees; 0 when none)."""
        angles = self.parallax_deg[np.isfinite(self.parallax_deg)]
        return float(np.median(angles)) if angles.size else 0.0


def two_view_geometry(p_ref, p_cur, K, threshold_px: float = 1.0, prob: float = 0.999, method: str = "RANSAC",
                      max_reprojection_px: float = 2.0, min_angle_deg: float = 0.0) -> TwoViewResult:
    """Essential matrix, relative pose and triangulation between a keyframe and a frame.

    Args:
        p_ref, p_cur: ``(n, 2)`` pixel positions of the same points in ref and cur.
        K: ``(3, 3)`` intrinsics of both images (pixels).
        threshold_px: RANSAC epipolar threshold (pixels); ``prob`` its confidence.
        method: ``RANSAC`` or a USAC variant name (see :class:`OrbConfig`).
        max_reprojection_px: triangulated points reprojecting farther than this are not valid.
        min_angle_deg: triangulated points with a smaller ray angle are not valid.

    Returns:
        :class:`TwoViewResult`; ``R_ref_cur``, ``t_ref_cur`` give ``T_ref<-cur`` with a unit
        baseline (``X_ref = R_ref_cur X_cur + t_ref_cur``).
    """
    import cv2

    p_ref = np.ascontiguousarray(p_ref, dtype=np.float64).reshape(-1, 2)
    p_cur = np.ascontiguousarray(p_cur, dtype=np.float64).reshape(-1, 2)
    K = np.asarray(K, dtype=np.float64)
    n = p_ref.shape[0]
    if n < 8:
        return TwoViewResult(False, f"{n} correspondences (need at least 8)")
    E, mask = cv2.findEssentialMat(p_ref, p_cur, K, method=_ransac_flag(method), prob=prob, threshold=threshold_px)
    if E is None or mask is None or E.shape[0] < 3:
        return TwoViewResult(False, "no essential matrix found")
    E = E[:3]  # several solutions may be stacked; OpenCV ranks the best first
    # recoverPose picks the decomposition of E by cheirality; its mask also drops points farther
    # than 50 baselines, which are still good inliers (they fix the rotation), so the RANSAC mask
    # is kept as the inlier set
    n_good, R_cr, t_cr, _ = cv2.recoverPose(E, p_ref, p_cur, K, mask=mask.copy())
    inliers = mask.reshape(-1) > 0
    if n_good < 5:
        return TwoViewResult(False, f"only {int(n_good)} points pass the cheirality check", inliers=inliers)
    t_cr = t_cr.reshape(3) / max(np.linalg.norm(t_cr), 1e-12)
    R_rc = R_cr.T
    t_rc = -R_rc @ t_cr

    # triangulate the inliers: ref camera P1 = K [I | 0], cur camera P2 = K [R_cr | t_cr]
    idx = np.flatnonzero(inliers)
    P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = K @ np.hstack([R_cr, t_cr[:, None]])
    Xh = cv2.triangulatePoints(P1, P2, p_ref[idx].T, p_cur[idx].T)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (Xh[:3] / Xh[3]).T
        X_cur = X @ R_cr.T + t_cr
        proj_ref = X @ K.T
        proj_cur = X_cur @ K.T
        err_ref = np.linalg.norm(proj_ref[:, :2] / proj_ref[:, 2:] - p_ref[idx], axis=1)
        err_cur = np.linalg.norm(proj_cur[:, :2] / proj_cur[:, 2:] - p_cur[idx], axis=1)
        ray_ref = X
        ray_cur = X - t_rc  # from the cur camera centre, in the ref frame
        cos = np.sum(ray_ref * ray_cur, axis=1) / (np.linalg.norm(ray_ref, axis=1) * np.linalg.norm(ray_cur, axis=1))
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        front = (np.isfinite(X).all(axis=1) & (X[:, 2] > 0) & (X_cur[:, 2] > 0)
                 & (err_ref < max_reprojection_px) & (err_cur < max_reprojection_px))
        good = front & (angle >= min_angle_deg)
    points = np.full((n, 3), np.nan)
    points[idx[good]] = X[good]
    valid = np.zeros(n, bool)
    valid[idx[good]] = True
    parallax = np.full(n, np.nan)
    parallax[idx[front]] = angle[front]

    # image motion left after removing the rotation (the infinite homography K R K^-1)
    H = K @ R_cr @ np.linalg.inv(K)
    q = np.c_[p_ref[idx], np.ones(idx.size)] @ H.T
    residual = np.linalg.norm(q[:, :2] / q[:, 2:] - p_cur[idx], axis=1)
    return TwoViewResult(True, "", R_rc, t_rc, inliers, points, valid, parallax, float(np.median(residual)))


# ---------------------------------------------------------------------- front end
class KltOrbTracker:
    """Grid-bucketed ORB corners tracked frame to frame by pyramidal KLT.

    Interface used by :class:`MonoVO` (any object with the same three methods can drive it,
    e.g. exact synthetic correspondences in the tests):

    * ``start(image) -> (ids, pts)``: drop all tracks, detect fresh ones on ``image``;
    * ``track(image) -> (ids, pts)``: follow the live tracks into ``image``;
    * ``top_up() -> (ids, pts)``: add corners on the last image in cells short of tracks.

    ``ids`` are ``(n,)`` int64 (unique, increasing), ``pts`` ``(n, 2)`` float32 pixels.
    """

    def __init__(self, config: OrbConfig, image_hw):
        import cv2

        self.config = config
        self.h, self.w = int(image_hw[0]), int(image_hw[1])
        s = config.pixel_scale(self.w)
        self.fb_threshold = config.fb_threshold_px * s
        self.min_distance = max(config.min_feature_distance_px * s, 1.0)
        self.cells = config.grid_rows * config.grid_cols
        self.per_cell = int(math.ceil(config.max_features / self.cells))
        border = max(config.klt_window // 2, 4)
        kw = dict(nfeatures=4 * config.max_features, scaleFactor=1.2, nlevels=1, edgeThreshold=border,
                  patchSize=border, scoreType=cv2.ORB_HARRIS_SCORE)
        self._orb = cv2.ORB_create(fastThreshold=config.fast_threshold, **kw)
        self._orb_low = cv2.ORB_create(fastThreshold=config.min_fast_threshold, **kw)
        self._lk = dict(winSize=(config.klt_window, config.klt_window), maxLevel=config.klt_levels,
                        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01))
        self.image = None
        self.ids = np.zeros(0, np.int64)
        self.pts = np.zeros((0, 2), np.float32)
        self._next_id = 0

    def _cell(self, pts) -> np.ndarray:
        r = np.clip((pts[:, 1] * self.config.grid_rows / self.h).astype(np.int64), 0, self.config.grid_rows - 1)
        c = np.clip((pts[:, 0] * self.config.grid_cols / self.w).astype(np.int64), 0, self.config.grid_cols - 1)
        return r * self.config.grid_cols + c

    def _detect(self, detector, free_cells, occupied) -> tuple:
        kps = detector.detect(self.image, None)
        if not kps:
            return np.zeros((0, 2), np.float32), np.zeros(0)
        xy = np.array([k.pt for k in kps], np.float32)
        resp = np.array([k.response for k in kps])
        bins = (xy / self.min_distance).astype(np.int64)
        keep = ~occupied[np.clip(bins[:, 1], 0, occupied.shape[0] - 1), np.clip(bins[:, 0], 0, occupied.shape[1] - 1)]
        keep &= free_cells[self._cell(xy)] > 0
        return xy[keep], resp[keep]

    def top_up(self):
        """Add the strongest new corners in every grid cell holding fewer than its share."""
        count = np.bincount(self._cell(self.pts), minlength=self.cells)
        free = np.maximum(self.per_cell - count, 0)
        if free.sum() == 0 or self.image is None:
            return self.ids, self.pts
        # occupancy at the resolution of the minimum distance, dilated by one bin
        occ = np.zeros((int(self.h / self.min_distance) + 2, int(self.w / self.min_distance) + 2), bool)
        if len(self.pts):
            b = (self.pts / self.min_distance).astype(np.int64)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    occ[np.clip(b[:, 1] + dy, 0, occ.shape[0] - 1), np.clip(b[:, 0] + dx, 0, occ.shape[1] - 1)] = True
        xy, resp = self._detect(self._orb, free, occ)
        cell = self._cell(xy)
        have = np.bincount(cell, minlength=self.cells)
        if np.any(have < free):  # ORB-SLAM's fallback: retry short cells with a lower FAST threshold
            xy2, resp2 = self._detect(self._orb_low, np.where(have < free, free, 0), occ)
            # the low-threshold pass re-finds the strong corners too: keep one copy (prefer pass 1)
            short = (have < free)[self._cell(xy2)] if len(xy2) else np.zeros(0, bool)
            xy = np.concatenate([xy[~(have < free)[cell]], xy2[short]])
            resp = np.concatenate([resp[~(have < free)[cell]], resp2[short]])
            cell = self._cell(xy)
        if len(xy) == 0:
            return self.ids, self.pts
        order = np.lexsort((-resp, cell))
        cell_sorted = cell[order]
        first = np.searchsorted(cell_sorted, cell_sorted, side="left")
        rank = np.arange(len(order)) - first
        new = xy[order[rank < free[cell_sorted]]]
        new_ids = np.arange(self._next_id, self._next_id + len(new), dtype=np.int64)
        self._next_id += len(new)
        self.ids = np.concatenate([self.ids, new_ids])
        self.pts = np.concatenate([self.pts, new.astype(np.float32)])
        return self.ids, self.pts

    def start(self, image):
        self.image = image
        self.ids = np.zeros(0, np.int64)
        self.pts = np.zeros((0, 2), np.float32)
        return self.top_up()

    def track(self, image):
        import cv2

        prev, self.image = self.image, image
        if prev is None or len(self.pts) == 0:
            self.ids = np.zeros(0, np.int64)
            self.pts = np.zeros((0, 2), np.float32)
            return self.ids, self.pts
        p0 = self.pts.reshape(-1, 1, 2)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, image, p0, None, **self._lk)
        back, st_b, _ = cv2.calcOpticalFlowPyrLK(image, prev, p1, None, **self._lk)
        p1 = p1.reshape(-1, 2)
        fb = np.linalg.norm(back.reshape(-1, 2) - self.pts, axis=1)
        keep = ((st.reshape(-1) == 1) & (st_b.reshape(-1) == 1) & (fb < self.fb_threshold)
                & (p1[:, 0] >= 0) & (p1[:, 0] <= self.w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= self.h - 1))
        self.ids = self.ids[keep]
        self.pts = p1[keep]
        return self.ids, self.pts


# ---------------------------------------------------------------------- back end
def _pose(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


class MonoVO:
    """Keyframe-based monocular VO state machine (initialising / tracking) over a frame stream.

    ``step(k, image)`` processes frame ``k``; the results accumulate in :attr:`poses`
    (frame index -> ``T_world_cam`` ``(4, 4)`` with the world = the first tracked camera frame,
    in the trajectory's own unit) and the counters of :meth:`info`.
    """

    INIT, TRACKING = "initialising", "tracking"

    def __init__(self, K, image_hw, config: OrbConfig, frontend=None, timestamps=None):
        self.K = np.asarray(K, dtype=np.float64)
        # frame times (s): speeds, the scale prior and extrapolations use time, not frame counts
        # (nuScenes cameras fire at irregular 50/100 ms gaps); frame indices when not given
        self.timestamps = None if timestamps is None else np.asarray(timestamps, dtype=np.float64)
        self.config = config
        w = int(image_hw[1])
        s = config.pixel_scale(w)
        self.threshold = config.ransac_threshold_px * s
        self.max_reproj = config.max_reprojection_px * s
        self.static_px = config.static_parallax_px * s
        self.keyframe_px = config.keyframe_parallax_px * s
        self.weak_px = config.min_translation_parallax_px * s
        self.frontend = frontend if frontend is not None else KltOrbTracker(config, image_hw)
        self.state = self.INIT
        self.initialised = False
        self.poses: dict[int, np.ndarray] = {}
        self.kinds: dict[int, str] = {}
        # keyframe (reference) state
        self.ref_k = -1
        self.ref_pose = np.eye(4)
        self.ref_ids = np.zeros(0, np.int64)
        self.ref_pts = np.zeros((0, 2))
        self.ref_point_ids = np.zeros(0, np.int64)  # ids of the keyframe's triangulated points
        self.ref_points = np.zeros((0, 3))  # their positions in the keyframe camera frame
        self.pending_static: list[int] = []
        self.init_observations: list = []  # (k, ids, p_ref, p_cur) of frames that failed to initialise
        self.anchored = False  # True when ref_pose is an extrapolated re-initialisation anchor
        # motion history for scale fallbacks and re-initialisation
        self.velocity = np.zeros(6)  # twist per second of the last estimated step (camera frame)
        self.direction = np.array([0.0, 0.0, 1.0])  # unit translation of the last step (camera frame)
        self.moving = False  # False after a static frame: a weak-translation frame then gets none
        self.last_k = -1
        self.speeds: list[float] = []
        self.segment_speeds: list[float] = []
        # counters
        self.inliers: list[int] = []
        self.n = dict(static=0, weak_translation=0, keyframes=0, losses=0, reinitialisations=0,
                      scale_fallbacks=0, scale_clipped=0, init_attempts=0, backfilled=0,
                      direction_flips=0)
        self.last_failure = ""

    # -- keyframe bookkeeping
    def _set_reference(self, k, pose, points_ids=None, points=None, top_up=True):
        if top_up:
            ids, pts = self.frontend.top_up()
        else:
            ids, pts = self.frontend.ids, self.frontend.pts
        self.ref_k, self.ref_pose = k, pose
        self.ref_ids, self.ref_pts = np.array(ids), np.array(pts, dtype=np.float64)
        if points_ids is not None:
            self.ref_point_ids, self.ref_points = points_ids, points
        self.n["keyframes"] += 1

    def _restart(self, k, image, anchored: bool):
        ids, pts = self.frontend.start(image)
        self.ref_k = k
        self.ref_ids, self.ref_pts = np.array(ids), np.array(pts, dtype=np.float64)
        self.ref_point_ids, self.ref_points = np.zeros(0, np.int64), np.zeros((0, 3))
        self.pending_static = []
        self.init_observations = []
        self.anchored = anchored
        if anchored:  # constant-velocity extrapolation of the last motion over the gap
            self.ref_pose = self.poses[self.last_k] @ geometry.se3_exp(self.velocity * self._dt(self.last_k, k))
        else:
            self.ref_pose = np.eye(4)

    def _time(self, k) -> float:
        return float(k if self.timestamps is None else self.timestamps[k])

    def _dt(self, j, k) -> float:
        """Time from frame ``j`` to frame ``k`` (s; frames when no timestamps), at least 1e-6."""
        return max(self._time(k) - self._time(j), 1e-6)

    def _speed_prior(self) -> float:
        """Median speed (trajectory units per second) of the last steps of the segment."""
        return float(np.median(self.segment_speeds[-5:])) if self.segment_speeds else 1.0

    def _common(self, ids, pts):
        _, i_ref, i_cur = np.intersect1d(self.ref_ids, ids, assume_unique=True, return_indices=True)
        return self.ref_pts[i_ref], np.asarray(pts, dtype=np.float64)[i_cur], ids[i_cur]

    def _two_view(self, p_ref, p_cur):
        c = self.config
        return two_view_geometry(p_ref, p_cur, self.K, self.threshold, c.ransac_prob, c.ransac_method,
                                 self.max_reproj, c.min_triangulation_angle_deg)

    def _record(self, k, pose, kind):
        self.poses[k] = pose
        self.kinds[k] = kind

    def _accept_motion(self, k, tv, ids_c, scale, kind):
        """Commit frame ``k`` at ``ref_pose @ T_ref<-k`` (translation ``scale`` x unit)."""
        T_rc = _pose(tv.R_ref_cur, scale * tv.t_ref_cur)
        pose = self.ref_pose @ T_rc
        self._record(k, pose, kind)
        gap = self._dt(self.ref_k, k)
        self.velocity = geometry.se3_log(T_rc) / gap
        self.direction = tv.t_ref_cur.copy()
        self.moving = True
        self.last_k = k
        self.speeds.append(scale / gap)
        self.inliers.append(tv.n_inliers)
        return pose, T_rc

    def _new_keyframe(self, k, pose, tv, ids_c, scale):
        # triangulated points moved into the new keyframe's frame: X_cur = R_rc^T (X_ref - t_rc)
        X_ref = scale * tv.points_ref[tv.valid]
        X_cur = (X_ref - scale * tv.t_ref_cur) @ tv.R_ref_cur
        self._set_reference(k, pose, ids_c[tv.valid], X_cur)

    # -- per frame
    def step(self, k: int, image) -> str:
        """Process frame ``k``; returns what happened (``origin``, ``static``, ``init``,
        ``motion``, ``weak_translation``, ``lost``, ``waiting``)."""
        if self.ref_k < 0:
            self._restart(k, image, anchored=False)
            self.pending_static = [k]  # the origin frame is output if initialisation succeeds
            return "origin"
        ids, pts = self.frontend.track(image)
        p_ref, p_cur, ids_c = self._common(ids, pts)
        if self.state == self.INIT:
            return self._step_init(k, image, p_ref, p_cur, ids_c)
        return self._step_tracking(k, image, p_ref, p_cur, ids_c)

    def _step_init(self, k, image, p_ref, p_cur, ids_c) -> str:
        c = self.config
        if len(ids_c) < c.min_init_matches:
            self.last_failure = f"{len(ids_c)} tracks < min_init_matches={c.min_init_matches}"
            self._restart(k, image, anchored=self.last_k >= 0)
            if not self.anchored:
                self.pending_static = [k]
            return "waiting"
        disp = float(np.median(np.linalg.norm(p_cur - p_ref, axis=1)))
        if disp < self.static_px:
            if not self.anchored:
                self.pending_static.append(k)
            return "waiting"
        self.n["init_attempts"] += 1
        self.init_observations.append((k, ids_c, p_ref, p_cur))
        tv = self._two_view(p_ref, p_cur)
        if not tv.ok:
            self.last_failure = tv.reason
            return "waiting"
        checks = [
            (tv.n_inliers >= c.min_init_matches, f"{tv.n_inliers} E inliers < {c.min_init_matches}"),
            (tv.n_valid >= c.min_init_points, f"{tv.n_valid} triangulated points < {c.min_init_points}"),
            (tv.median_parallax_deg >= c.min_init_parallax_deg,
             f"median parallax {tv.median_parallax_deg:.2f} deg < {c.min_init_parallax_deg}"),
            (tv.translation_parallax_px >= self.static_px,
             f"translation parallax {tv.translation_parallax_px:.2f} px < {self.static_px:.2f}"),
        ]
        for passed, why in checks:
            if not passed:
                self.last_failure = why
                return "waiting"
        if self.anchored:
            # continue with the previous segment's speed: unit baseline -> median speed x gap
            speed = float(np.median(self.segment_speeds)) if self.segment_speeds else 1.0
            scale = speed * self._dt(self.ref_k, k)
            self.n["reinitialisations"] += 1
        else:
            scale = 1.0
            self._commit_pending_static()
        self.segment_speeds = []
        self.init_observations.pop()  # frame k itself
        self._init_k = k
        self._backfill(tv, ids_c, scale)
        pose, _ = self._accept_motion(k, tv, ids_c, scale, "init")
        self.segment_speeds.append(scale / self._dt(self.ref_k, k))
        self.state = self.TRACKING
        self.initialised = True
        self.anchored = False
        self._new_keyframe(k, pose, tv, ids_c, scale)
        return "init"

    def _backfill(self, tv, ids_c, scale):
        """Estimate the frames between the initialisation pair (they moved too little to
        initialise) against the new map: PnP (RANSAC, then Levenberg-Marquardt) of the map points
        seen in frame j, started from a constant-speed interpolation of the initialisation
        motion. A two-view E per such short baseline is noise, the map (from the full baseline) is not."""
        import cv2

        X = scale * tv.points_ref[tv.valid]
        ids_map = ids_c[tv.valid]
        t_init = self._dt(self.ref_k, self._init_k)
        rotvec_init = geometry.so3_log(tv.R_ref_cur)
        for j, ids_j, p_ref, p_cur in self.init_observations:
            _, i_map, i_j = np.intersect1d(ids_map, ids_j, assume_unique=True, return_indices=True)
            if len(i_map) < max(self.config.min_scale_points, 6):
                continue
            f = self._dt(self.ref_k, j) / t_init
            # guess T_ref<-j, then PnP solves T_j<-ref (object points in the ref frame)
            R_guess, t_guess = geometry.so3_exp(f * rotvec_init), f * scale * tv.t_ref_cur
            rvec0 = geometry.so3_log(R_guess.T).reshape(3, 1)
            tvec0 = (-R_guess.T @ t_guess).reshape(3, 1)
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                X[i_map], p_cur[i_j].astype(np.float64), self.K, None, rvec0.copy(), tvec0.copy(),
                useExtrinsicGuess=True, iterationsCount=100, reprojectionError=2.0 * self.threshold,
                confidence=self.config.ransac_prob, flags=cv2.SOLVEPNP_ITERATIVE)
            if not ok or inl is None or len(inl) < self.config.min_scale_points:
                continue
            R_jr = geometry.so3_exp(np.asarray(rvec, dtype=np.float64).reshape(3))
            T_rj = _pose(R_jr.T, -R_jr.T @ np.asarray(tvec, dtype=np.float64).reshape(3))
            self._record(j, self.ref_pose @ T_rj, "init_backfill")
            self.inliers.append(int(len(inl)))
            self.n["backfilled"] += 1
        self.init_observations = []

    def _commit_pending_static(self):
        for j in self.pending_static:
            self._record(j, self.ref_pose.copy(), "origin" if j == self.ref_k else "static")
        self.n["static"] += max(len(self.pending_static) - 1, 0)
        if self.pending_static:
            self.last_k = self.pending_static[-1]
        self.pending_static = []

    def finish(self):
        """End of the stream: a first segment that never initialised but was static throughout
        (at least two frames with enough tracks and no parallax) is output as held poses."""
        if self.state == self.INIT and not self.anchored and len(self.pending_static) >= 2:
            self._commit_pending_static()

    def _lose(self, k, image, why) -> str:
        self.n["losses"] += 1
        self.last_failure = why
        self.state = self.INIT
        self._restart(k, image, anchored=True)
        return "lost"

    def _step_tracking(self, k, image, p_ref, p_cur, ids_c) -> str:
        c = self.config
        if len(ids_c) < c.lost_min_inliers:
            return self._lose(k, image, f"{len(ids_c)} tracks < lost_min_inliers={c.lost_min_inliers}")
        disp = float(np.median(np.linalg.norm(p_cur - p_ref, axis=1)))
        few_tracks = len(ids_c) < c.redetect_fraction * len(self.ref_ids)
        if disp < self.static_px:
            # static vehicle: hold the keyframe pose; refresh the keyframe only if tracks thin out
            self._record(k, self.ref_pose.copy(), "static")
            self.velocity = np.zeros(6)
            self.moving = False
            self.last_k = k
            self.n["static"] += 1
            if few_tracks:
                keep = np.isin(self.ref_point_ids, ids_c)
                self._set_reference(k, self.ref_pose, self.ref_point_ids[keep], self.ref_points[keep])
            return "static"
        tv = self._two_view(p_ref, p_cur)
        if not tv.ok or tv.n_inliers < c.lost_min_inliers:
            return self._lose(k, image, tv.reason or f"{tv.n_inliers} E inliers < lost_min_inliers={c.lost_min_inliers}")
        flipped = self.moving and float(tv.t_ref_cur @ self.direction) < 0.0
        if flipped:
            # E's translation reversed against the last motion while moving: the two-fold
            # ambiguity of a weak baseline, not a vehicle that reverses between two frames
            self.n["direction_flips"] += 1
        if tv.translation_parallax_px < self.weak_px or flipped:
            # the translation direction is unobservable (image motion almost all rotation): keep
            # E's rotation; the translation continues the last motion (speed prior x time along
            # the last direction), or is zero when the vehicle was last seen static
            t = (self._speed_prior() * self._dt(self.ref_k, k) if self.moving else 0.0) * self.direction
            T_rc = _pose(tv.R_ref_cur, t)
            pose = self.ref_pose @ T_rc
            self._record(k, pose, "weak_translation")
            self.velocity = geometry.se3_log(T_rc) / self._dt(self.ref_k, k)
            self.last_k = k
            self.inliers.append(tv.n_inliers)
            self.n["weak_translation"] += 1
            if few_tracks:
                keep = np.isin(self.ref_point_ids, ids_c)
                X = (self.ref_points[keep] - t) @ tv.R_ref_cur  # X_cur = R_rc^T (X_ref - t_rc)
                self._set_reference(k, pose, self.ref_point_ids[keep], X)
            return "weak_translation"
        scale = self._relative_scale(k, tv, ids_c)
        pose, _ = self._accept_motion(k, tv, ids_c, scale, "motion")
        self.segment_speeds.append(scale / self._dt(self.ref_k, k))
        if disp >= self.keyframe_px or few_tracks:
            self._new_keyframe(k, pose, tv, ids_c, scale)
        return "motion"

    def _relative_scale(self, k, tv, ids_c) -> float:
        """Scale of the unit-baseline step: median ratio of the keyframe's stored distances to the
        new unit-baseline distances of the points both triangulated."""
        c = self.config
        prior = self._speed_prior() * self._dt(self.ref_k, k)
        _, i_old, i_new = np.intersect1d(self.ref_point_ids, ids_c[tv.valid], assume_unique=True, return_indices=True)
        if len(i_old) < c.min_scale_points:
            self.n["scale_fallbacks"] += 1
            return prior
        d_old = np.linalg.norm(self.ref_points[i_old], axis=1)
        d_new = np.linalg.norm(tv.points_ref[tv.valid][i_new], axis=1)
        scale = float(np.exp(np.median(np.log(d_old / d_new))))
        lo, hi = prior / c.max_scale_ratio, prior * c.max_scale_ratio
        if not lo <= scale <= hi:
            self.n["scale_clipped"] += 1
            scale = float(np.clip(scale, lo, hi))
        return scale

    def info(self) -> dict:
        out = dict(self.n)
        out["mean_inliers"] = float(np.mean(self.inliers)) if self.inliers else 0.0
        return out


def track_frames(images, K, image_hw, config: OrbConfig, frontend=None, total: int | None = None,
                 timestamps=None):
    """Run :class:`MonoVO` over an iterable of greyscale images ``(H, W)`` uint8.

    Returns:
        the :class:`MonoVO` (``.poses``: frame index -> ``T_world_cam`` ``(4, 4)``).
    """
    from tqdm import tqdm

    vo = MonoVO(K, image_hw, config, frontend, timestamps)
    for k, image in enumerate(tqdm(images, total=total, disable=not config.progress, desc="orb", unit="frame")):
        vo.step(k, image)
    vo.finish()
    return vo


# ---------------------------------------------------------------------- sequence entry point
def _check_intrinsics(stream, K):
    if K is None:
        raise DataError(f"camera {stream.channel}: no intrinsics (K) given; monocular VO needs them")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] == 0:
        raise DataError(f"camera {stream.channel}: intrinsics must be a finite (3, 3) K with fx, fy > 0, got {K!r}")
    return K


def camera_to_vehicle(cam_poses, T_vehicle_camera) -> np.ndarray:
    """Map camera poses ``(N, 4, 4)`` (world = first camera frame, unknown unit) to ``world <- vehicle``
    with the world = the vehicle frame at the first pose.

    ``T_world_vehicle = [R_vc | 0] @ T_cam0_cam @ inv([R_vc | 0])``: the extrinsic's rotation only,
    because its lever arm is in metres and the monocular trajectory is not (the camera centre
    stands in for the vehicle origin; exact when the lever arm is zero, as for KITTI).
    """
    R = _pose(np.asarray(T_vehicle_camera, dtype=np.float64)[:3, :3], np.zeros(3))
    cam = np.asarray(cam_poses, dtype=np.float64)
    cam0 = geometry.compose(geometry.inverse(cam[:1]), cam)  # re-anchor at the first pose
    return geometry.compose(geometry.compose(R, cam0), geometry.inverse(R))


def run_sequence(sequence, config: OrbConfig | None = None, camera: str | None = None) -> MethodResult:
    """Monocular VO on one camera of ``sequence``.

    Args:
        sequence: a :class:`vobench.data.Sequence`.
        config: :class:`OrbConfig` (defaults when None).
        camera: channel name; None = ``sequence.default_camera``.

    Returns:
        :class:`MethodResult` with ``estimate`` = world <- vehicle poses (world = vehicle at the
        first tracked frame, unknown scale) at the camera's timestamps of the tracked frames, or
        status ``NR`` with a reason (fewer than 2 frames, never initialised -- also when every
        frame it saw was static, since a trajectory without translation has no scale to align --,
        or fewer than ``min_tracked_fraction`` of the frames tracked).

    Raises:
        DataError: missing/invalid intrinsics, or an image that cannot be read (names the file).
    """
    import cv2

    config = config or OrbConfig()
    stream = sequence.camera(camera)
    n_frames = len(stream)
    if n_frames < 2:
        return MethodResult(None, "NR", f"camera {stream.channel} has {n_frames} frame(s); monocular VO needs at least 2",
                            n_frames, 0, {"camera": stream.channel})
    size = config.size or tuple(int(v) for v in stream.image_size)
    K = _check_intrinsics(stream, stream.intrinsics if config.size is None else
                          (None if stream.intrinsics is None else stream.intrinsics_at(size)))
    T_vc = np.asarray(stream.T_vehicle_camera, dtype=np.float64)

    def images():
        for k in range(n_frames):
            img = stream.image(k, size=size, gray=True)
            if img.shape[:2] != tuple(size):  # a native frame of another size: resize to the K we use
                img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)
            yield img

    t0 = time.perf_counter()
    vo = track_frames(images(), K, size, config, total=n_frames, timestamps=stream.timestamps)
    elapsed = time.perf_counter() - t0
    idx = np.array(sorted(vo.poses), dtype=np.int64)
    info = vo.info()
    info.update(camera=stream.channel, size=list(size), frames_static_or_held=info.pop("static"),
                fraction_tracked=len(idx) / n_frames, seconds=elapsed, fps=n_frames / elapsed if elapsed > 0 else 0.0,
                unit="first initialisation baseline", config=asdict(config))
    info["initialised"] = vo.initialised
    if len(idx) == 0:
        return MethodResult(None, "NR", f"never initialised on {stream.channel} ({vo.last_failure or 'no parallax'})",
                            n_frames, 0, info)
    if not vo.initialised:
        # only held poses of a static start: no translation, so no scale and no Sim(3) alignment
        return MethodResult(None, "NR", f"never initialised on {stream.channel}: the {len(idx)} frames it saw "
                            f"as static hold the origin pose and nothing moved them "
                            f"({vo.last_failure or 'no parallax in any frame'})", n_frames, 0, info)
    if len(idx) < config.min_tracked_fraction * n_frames:
        return MethodResult(None, "NR",
                            f"tracked {len(idx)} of {n_frames} frames ({100 * len(idx) / n_frames:.0f} %) < "
                            f"min_tracked_fraction={config.min_tracked_fraction} (last failure: {vo.last_failure})",
                            n_frames, int(len(idx)), info)
    vehicle = camera_to_vehicle(np.stack([vo.poses[k] for k in idx]), T_vc)
    est = Trajectory(vehicle, np.asarray(stream.timestamps, dtype=np.float64)[idx], frame="world<-vehicle",
                     name=f"orb {sequence.name} {stream.channel}")
    return MethodResult(est, "complete", "", n_frames, int(len(idx)), info)
