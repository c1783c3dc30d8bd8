"""Two-view geometry keyframe -> frame: essential matrix, relative pose, triangulation (step 3 of the pipeline)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from baselines.orb.config import _ransac_flag

__all__ = ["TwoViewResult", "two_view_geometry"]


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
