"""The front end: ORB corners on a grid tracked by pyramidal KLT (steps 1-2 of the pipeline)."""

from __future__ import annotations

import math

import numpy as np

from baselines.orb.config import OrbConfig

__all__ = ["KltOrbTracker"]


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
