"""The back end: keyframes, initialisation, relative scale, static frames and tracking loss (steps 4-7)."""

from __future__ import annotations

import numpy as np

from baselines.orb.config import OrbConfig
from baselines.orb.frontend import KltOrbTracker
from baselines.orb.twoview import two_view_geometry
from vobench import geometry

__all__ = ["MonoVO", "track_frames"]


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
        T_rc = geometry.make_poses(tv.R_ref_cur, scale * tv.t_ref_cur)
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
            T_rj = geometry.make_poses(R_jr.T, -R_jr.T @ np.asarray(tvec, dtype=np.float64).reshape(3))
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
            return self._lose(k, image,
                              tv.reason or f"{tv.n_inliers} E inliers < lost_min_inliers={c.lost_min_inliers}")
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
            T_rc = geometry.make_poses(tv.R_ref_cur, t)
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
