"""Exact ray casting of the box-and-plane city for one camera frame (:func:`trace`): a level virtual
camera cast column by column, looked up through the tilt homography, every pixel intersected with
its own surface plane (see :mod:`vobench.synth.render`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from vobench.synth.world import World

__all__ = ["SurfaceHits", "trace"]

_MAX_RANGE = 600.0  # m; beyond this everything is fog
_CANDIDATES = 10  # boxes kept per column (nearest first)


@dataclass(frozen=True, eq=False)
class SurfaceHits:
    """What every pixel of one camera frame sees (flattened, ``N = H * W``).

    Attributes:
        surface: ``(N,)`` int: -1 sky, 0 ground, ``1 + 3 k + f`` face ``f`` of box ``k``
            (f = 0: plane x = const, 1: y = const, 2: z = const).
        depth: ``(N,)`` float64 camera-frame z (m); inf for sky.
        points: ``(N, 3)`` float64 world points (sky: camera centre + 1e4 * ray).
        rays: ``(N, 3)`` float64 world ray directions scaled so their camera z is 1.
        normals: ``(N, 3)`` float32 world unit normals facing the camera (sky: -ray).
        centre: ``(3,)`` camera centre in the world.
        shape: ``(H, W)``.
    """

    surface: np.ndarray
    depth: np.ndarray
    points: np.ndarray
    rays: np.ndarray
    normals: np.ndarray
    centre: np.ndarray
    shape: tuple


@njit(cache=True, error_model="numpy")
def _pixel_rays(k_inv, r_wc, r_wl, k, h, w, rays, ul, vl):
    """World rays (camera z = 1) of every pixel into ``rays`` (N, 3), their level-camera image
    coordinates into ``ul, vl`` (N,); returns the level image's bounds ``(u_min, u_max, v_min, v_max)``
    and the cosine of the widest horizontal angle off the level camera's axis."""
    u_min, u_max, v_min, v_max, cos_min = np.inf, -np.inf, np.inf, -np.inf, np.inf
    for r in range(h):
        for c in range(w):
            i = r * w + c
            cx = k_inv[0, 0] * c + k_inv[0, 1] * r + k_inv[0, 2]
            cy = k_inv[1, 0] * c + k_inv[1, 1] * r + k_inv[1, 2]
            cz = k_inv[2, 0] * c + k_inv[2, 1] * r + k_inv[2, 2]
            for a in range(3):
                rays[i, a] = r_wc[a, 0] * cx + r_wc[a, 1] * cy + r_wc[a, 2] * cz
            lx = rays[i, 0] * r_wl[0, 0] + rays[i, 1] * r_wl[1, 0] + rays[i, 2] * r_wl[2, 0]
            ly = rays[i, 0] * r_wl[0, 1] + rays[i, 1] * r_wl[1, 1] + rays[i, 2] * r_wl[2, 1]
            lz = rays[i, 0] * r_wl[0, 2] + rays[i, 1] * r_wl[1, 2] + rays[i, 2] * r_wl[2, 2]
            ul[i] = k[0, 0] * lx / lz + k[0, 2]
            vl[i] = k[1, 1] * ly / lz + k[1, 2]
            u_min, u_max = min(u_min, ul[i]), max(u_max, ul[i])
            v_min, v_max = min(v_min, vl[i]), max(v_max, vl[i])
            cos_min = min(cos_min, lz / np.sqrt(lx * lx + lz * lz))
    return u_min, u_max, v_min, v_max, cos_min


@njit(cache=True, error_model="numpy")
def _column_candidates(boxes, cand, centre, dir_x, dir_y, n_max):
    """Per level column ``j`` (horizontal ray ``(dir_x[j], dir_y[j])`` from ``centre``), the boxes
    ``cand`` its ray meets within range, nearest entry first (at most ``n_max``, ties in ``cand``
    order): returns their count ``(W,)``, entry and exit ray parameters ``(W, n_max)`` float32,
    entered face axis (0: x, 1: y) and box index ``(W, n_max)``."""
    wl = dir_x.shape[0]
    count = np.zeros(wl, np.int64)
    t_in = np.full((wl, n_max), np.inf, np.float32)
    t_out = np.full((wl, n_max), np.inf, np.float32)
    axis = np.zeros((wl, n_max), np.int64)
    box = np.zeros((wl, n_max), np.int64)
    t_in64 = np.empty(n_max)
    for j in range(wl):
        inv_x, inv_y = 1.0 / dir_x[j], 1.0 / dir_y[j]
        n = 0
        for q in range(cand.shape[0]):
            b = cand[q]
            tx0, tx1 = (boxes[b, 0] - centre[0]) * inv_x, (boxes[b, 3] - centre[0]) * inv_x
            ty0, ty1 = (boxes[b, 1] - centre[1]) * inv_y, (boxes[b, 4] - centre[1]) * inv_y
            if np.isnan(tx0) or np.isnan(tx1) or np.isnan(ty0) or np.isnan(ty1):
                continue  # a ray along a face's plane: no valid entry (as numpy's NaN-propagating min/max)
            tmin_x, tmax_x = min(tx0, tx1), max(tx0, tx1)
            tmin_y, tmax_y = min(ty0, ty1), max(ty0, ty1)
            t_enter, t_exit = max(tmin_x, tmin_y), min(tmax_x, tmax_y)
            if not (t_exit > max(t_enter, 0.0) and t_enter < _MAX_RANGE and np.isfinite(t_enter)):
                continue
            t_enter = max(t_enter, 0.0)
            if n == n_max and t_enter >= t_in64[n - 1]:
                continue
            # insertion into the sorted list (strictly greater moves: equal entries keep their order)
            p = n if n < n_max else n_max - 1
            while p > 0 and t_in64[p - 1] > t_enter:
                if p < n_max:
                    t_in64[p], t_out[j, p], axis[j, p], box[j, p] = (t_in64[p - 1], t_out[j, p - 1],
                                                                      axis[j, p - 1], box[j, p - 1])
                p -= 1
            t_in64[p], t_out[j, p] = t_enter, np.float32(t_exit)
            axis[j, p], box[j, p] = 1 if tmin_y > tmin_x else 0, b
            n = min(n + 1, n_max)
        count[j] = n
        for p in range(n):
            t_in[j, p] = np.float32(t_in64[p])
    return count, t_in, t_out, axis, box


@njit(cache=True, error_model="numpy")
def _surfaces(boxes, centre, rays, ul, vl, u0, v0, wl, hl, cy, fy, count, t_in, t_out, axis, box, no_ground,
              no_boxes, surface, depth, points, normals):
    """Surface code of every pixel (nearest-neighbour lookup of its level-camera pixel ``ul - u0,
    vl - v0``, cast along that level column's candidates, nearest first), then the exact
    intersection of its own ray with that surface's plane: fills ``surface, depth, points, normals``.
    ``no_boxes``: an empty world, whose ground is exactly where the pixel's own ray descends."""
    cz = np.float32(centre[2])
    for i in range(rays.shape[0]):
        iu = min(max(np.int64(np.rint(ul[i] - u0)), 0), wl - 1)
        iv = min(max(np.int64(np.rint(vl[i] - v0)), 0), hl - 1)
        m = np.float32((iv - cy) / fy)  # downward slope of the level row
        code = 0 if ((rays[i, 2] < 0 if no_boxes else m > 0) and not no_ground) else -1
        inv_m = np.float32(1) / m if m != 0 else np.float32(np.inf)
        for p in range(count[iu]):
            te, b = t_in[iu, p], box[iu, p]
            z0, z1 = np.float32(boxes[b, 2]), np.float32(boxes[b, 5])
            z_enter = cz - te * m
            if z_enter >= z0 and z_enter <= z1:
                code = 1 + 3 * b + axis[iu, p]
                break
            # ray descending onto the top of a low box, or rising into the underside of a high one
            above, below = cz > z1, cz < z0
            if (above and m > 0) or (below and m < 0):
                t_cap = (cz - z1) * inv_m if above else (cz - z0) * inv_m
                if t_cap >= te and t_cap <= t_out[iu, p]:
                    code = 1 + 3 * b + 2
                    break
        # exact intersection of the pixel's own ray with its surface's plane
        d = np.inf
        sgn = 1.0
        face = 0
        if code > 0:
            b, face = (code - 1) // 3, (code - 1) % 3
            lo, hi = boxes[b, face], boxes[b, face + 3]
            plane = lo if centre[face] < lo else hi
            sgn = -1.0 if centre[face] < lo else 1.0
            d = (plane - centre[face]) / rays[i, face]
        elif code == 0:
            d = -centre[2] / rays[i, 2]
        if code >= 0 and not d > 0:
            # rare grazing misses of the nearest-neighbour lookup: sky (they are sub-pixel slivers)
            code, d = -1, np.inf
        surface[i], depth[i] = code, d
        scale = d if np.isfinite(d) else 1e4
        for a in range(3):
            points[i, a] = centre[a] + rays[i, a] * scale
            normals[i, a] = 0.0
        if code == 0:
            normals[i, 2] = 1.0
        elif code > 0:
            normals[i, face] = sgn
        else:
            norm = np.sqrt(rays[i, 0] ** 2 + rays[i, 1] ** 2 + rays[i, 2] ** 2)
            for a in range(3):
                normals[i, a] = np.float32(-rays[i, a] / norm)


def trace(world: World, T_world_cam, K, size, no_ground: bool = False) -> SurfaceHits:
    """Cast every pixel of a camera with pose ``T_world_cam`` (4, 4), intrinsics ``K`` at ``size``.

    Returns exact world intersection points (see the module docstring for the method).
    ``no_ground`` makes the ground plane transparent (used for the mirror view of a wet road).
    """
    h, w = int(size[0]), int(size[1])
    T = np.asarray(T_world_cam, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    r_wc, centre = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
    fwd = r_wc[:, 2].copy()
    fwd[2] = 0.0
    fwd /= np.linalg.norm(fwd)
    r_wl = np.column_stack([[fwd[1], -fwd[0], 0.0], [0.0, 0.0, -1.0], fwd])  # level: x right, y down, z fwd
    # pixel rays of the real camera, and the same rays in the level camera (K_l = K shifted so the
    # whole image fits)
    n = h * w
    rays, ul, vl = np.empty((n, 3)), np.empty(n), np.empty(n)
    u_min, u_max, v_min, v_max, half_fov_cos = _pixel_rays(np.linalg.inv(K), r_wc, r_wl, K, h, w, rays, ul, vl)
    u0, v0 = np.floor(u_min) - 1, np.floor(v_min) - 1
    wl, hl = int(np.ceil(u_max - u0)) + 2, int(np.ceil(v_max - v0)) + 2
    k_l = K.copy()
    k_l[0, 2] -= u0
    k_l[1, 2] -= v0
    # candidate boxes: within range and not entirely behind the camera
    bx = np.ascontiguousarray(world.boxes, dtype=np.float64)
    nearest = np.stack([np.clip(centre[0], bx[:, 0], bx[:, 3]), np.clip(centre[1], bx[:, 1], bx[:, 4])], 1)
    dist = np.hypot(nearest[:, 0] - centre[0], nearest[:, 1] - centre[1])
    corners = np.stack([bx[:, [0, 1]], bx[:, [3, 1]], bx[:, [0, 4]], bx[:, [3, 4]]], 1) - centre[None, None, :2]
    cosang = (corners @ fwd[:2]) / np.maximum(np.linalg.norm(corners, axis=2), 1e-9)
    in_view = (cosang.max(axis=1, initial=-np.inf) > half_fov_cos - 0.35) | (dist < 3.0)
    candidates = np.flatnonzero((dist < _MAX_RANGE) & in_view)
    if candidates.size == 0 and len(bx):
        candidates = np.array([0])
    # one horizontal ray per level column, and the boxes it meets, nearest first
    xu = (np.arange(wl) - k_l[0, 2]) / k_l[0, 0]
    boxes = bx if len(bx) else np.zeros((1, 6))
    count, t_in, t_out, axis, box = _column_candidates(boxes, candidates.astype(np.int64), centre,
                                                       r_wl[0, 0] * xu + r_wl[0, 2], r_wl[1, 0] * xu + r_wl[1, 2],
                                                       _CANDIDATES)
    surface, depth = np.empty(n, np.int32), np.empty(n)
    points, normals = np.empty((n, 3)), np.empty((n, 3), np.float32)
    _surfaces(boxes, centre, rays, ul, vl, u0, v0, wl, hl, k_l[1, 2], k_l[1, 1], count, t_in, t_out, axis, box,
              bool(no_ground), len(bx) == 0, surface, depth, points, normals)
    return SurfaceHits(surface, depth, points, rays, normals, centre, (h, w))
