"""Settings of the ORB/KLT monocular VO (:class:`OrbConfig`)."""

from __future__ import annotations

from dataclasses import dataclass

from vobench.errors import ConfigError

__all__ = ["OrbConfig"]


@dataclass
class OrbConfig:
    """Settings of the ORB/KLT monocular VO. Pixel thresholds are given for an image
    ``reference_width`` pixels wide and scaled by ``max(W / reference_width, min_pixel_scale)``.

    The tracking and initialisation defaults (``klt_window`` 27, ``fb_threshold_px`` 2,
    ``min_init_matches`` 60, ``min_init_points`` 30) were chosen on the **val** split of the default
    synthetic data (v2, 180x320) only (``benchmarks/orb_val_choice.md``; how, and what they
    replaced: ``benchmarks/history.md``).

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
            MAGSAC++ (not re-chosen on val; the comparison with RANSAC and USAC_ACCURATE is in
            ``benchmarks/history.md``).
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
    klt_window: int = 27
    klt_levels: int = 3
    fb_threshold_px: float = 2.0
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
    min_init_matches: int = 60
    min_init_points: int = 30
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
