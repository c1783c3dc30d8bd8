"""Exact ray casting of the box-and-plane city for one camera frame (:func:`trace`): a level virtual
camera cast column by column, looked up through the tilt homography, every pixel intersected with
its own surface plane (see :mod:`vobench.synth.render`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def _cast_level(world: World, centre, r_wl, k_l, shape, candidates: np.ndarray, no_ground: bool = False) -> np.ndarray:
    """Surface code ``(H_l, W_l)`` of a level camera (see :class:`SurfaceHits`)."""
    hl, wl = shape
    boxes = world.boxes[candidates]
    xu = (np.arange(wl) - k_l[0, 2]) / k_l[0, 0]
    dirs = r_wl[:2, 0][None, :] * xu[:, None] + r_wl[:2, 2][None, :]  # (W_l, 2) horizontal ray per column
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t0 = (boxes[None, :, 0:2] - centre[None, None, :2]) * inv[:, None, :]  # (W, K, 2)
        t1 = (boxes[None, :, 3:5] - centre[None, None, :2]) * inv[:, None, :]
    tmin, tmax = np.minimum(t0, t1), np.maximum(t0, t1)
    enter_axis = (tmin[..., 1] > tmin[..., 0]).astype(np.int64)  # 0: x-face, 1: y-face
    t_enter = np.max(tmin, axis=-1)
    t_exit = np.min(tmax, axis=-1)
    valid = (t_exit > np.maximum(t_enter, 0.0)) & (t_enter < _MAX_RANGE) & np.isfinite(t_enter)
    t_enter = np.where(valid, np.maximum(t_enter, 0.0), np.inf)
    n_keep = min(_CANDIDATES, boxes.shape[0])
    n_valid = int(np.max(np.sum(np.isfinite(t_enter), axis=1))) if t_enter.size else 0
    n_keep = min(n_keep, n_valid)
    order = np.argsort(t_enter, axis=1, kind="stable")[:, :n_keep]  # (W, n), nearest first
    te = np.take_along_axis(t_enter, order, 1).astype(np.float32)
    tx = np.take_along_axis(t_exit, order, 1).astype(np.float32)
    ax = np.take_along_axis(enter_axis, order, 1)
    z0, z1 = boxes[order, 2].astype(np.float32), boxes[order, 5].astype(np.float32)
    codes = (1 + 3 * candidates[order] + ax).astype(np.int32)  # wall code per (column, candidate)
    top_codes = (1 + 3 * candidates[order] + 2).astype(np.int32)
    m = ((np.arange(hl) - k_l[1, 2]) / k_l[1, 1]).astype(np.float32)[:, None]  # (H, 1) downward slope
    cz = np.float32(centre[2])
    # background: ground below the horizon, sky above
    ground = (m[:, 0] > 0) & (not no_ground)
    code = np.broadcast_to(np.where(ground, 0, -1).astype(np.int32)[:, None], (hl, wl)).copy()
    # painter's order: footprints are disjoint, so along a column's ray the boxes' [enter, exit]
    # intervals are disjoint and sorted by entry; drawing far to near leaves the nearest hit
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_m = np.where(m != 0, 1.0 / m, np.inf).astype(np.float32)
        for j in range(n_keep - 1, -1, -1):
            tej = te[:, j][None]
            fin = np.isfinite(tej)
            if not fin.any():
                continue
            z_enter = cz - tej * m
            wall = (z_enter >= z0[:, j][None]) & (z_enter <= z1[:, j][None]) & fin
            code = np.where(wall, codes[:, j][None], code)
            above = cz > z1[:, j]
            below = cz < z0[:, j]
            if above.any() or below.any():
                # ray descending onto the top of a low box, or rising into the underside of a high one
                t_cap = np.where(above[None], (cz - z1[:, j][None]) * inv_m, (cz - z0[:, j][None]) * inv_m)
                cap = (above[None] & (m > 0) | below[None] & (m < 0)) & (t_cap >= tej) & (t_cap <= tx[:, j][None]) & ~wall & fin
                code = np.where(cap, top_codes[:, j][None], code)
    return code.astype(np.int32)


def trace(world: World, T_world_cam, K, size, no_ground: bool = False) -> SurfaceHits:
    """Cast every pixel of a camera with pose ``T_world_cam`` (4, 4), intrinsics ``K`` at ``size``.

    Returns exact world intersection points (see the module docstring for the method).
    ``no_ground`` makes the ground plane transparent (used for the mirror view of a wet road).
    """
    h, w = int(size[0]), int(size[1])
    T = np.asarray(T_world_cam, dtype=np.float64)
    r_wc, centre = T[:3, :3], T[:3, 3]
    fwd = r_wc[:, 2].copy()
    fwd[2] = 0.0
    fwd /= np.linalg.norm(fwd)
    r_wl = np.column_stack([[fwd[1], -fwd[0], 0.0], [0.0, 0.0, -1.0], fwd])  # level: x right, y down, z fwd
    # pixel rays of the real camera
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(h * w)], axis=1)
    rays_cam = pix @ np.linalg.inv(K).T  # camera z = 1
    rays = rays_cam @ r_wc.T  # world
    # the same rays in the level camera (K_l = K shifted so the whole image fits)
    lev = rays @ r_wl  # level camera coordinates
    ul = K[0, 0] * lev[:, 0] / lev[:, 2] + K[0, 2]
    vl = K[1, 1] * lev[:, 1] / lev[:, 2] + K[1, 2]
    u0, v0 = np.floor(ul.min()) - 1, np.floor(vl.min()) - 1
    wl, hl = int(np.ceil(ul.max() - u0)) + 2, int(np.ceil(vl.max() - v0)) + 2
    k_l = K.copy()
    k_l[0, 2] -= u0
    k_l[1, 2] -= v0
    # candidate boxes: within range and not entirely behind the camera
    bx = world.boxes
    nearest = np.stack([np.clip(centre[0], bx[:, 0], bx[:, 3]), np.clip(centre[1], bx[:, 1], bx[:, 4])], 1)
    dist = np.hypot(nearest[:, 0] - centre[0], nearest[:, 1] - centre[1])
    corners = np.stack([bx[:, [0, 1]], bx[:, [3, 1]], bx[:, [0, 4]], bx[:, [3, 4]]], 1) - centre[None, None, :2]
    half_fov_cos = np.min(lev[:, 2] / np.linalg.norm(lev[:, [0, 2]], axis=1))
    cosang = (corners @ fwd[:2]) / np.maximum(np.linalg.norm(corners, axis=2), 1e-9)
    in_view = (cosang.max(axis=1) > half_fov_cos - 0.35) | (dist < 3.0)
    candidates = np.flatnonzero((dist < _MAX_RANGE) & in_view)
    if candidates.size == 0:
        candidates = np.array([0]) if len(bx) else np.zeros(0, dtype=np.int64)
    if candidates.size:
        code_l = _cast_level(world, centre, r_wl, k_l, (hl, wl), candidates, no_ground)
        iu = np.clip(np.rint(ul - u0).astype(np.int64), 0, wl - 1)
        iv = np.clip(np.rint(vl - v0).astype(np.int64), 0, hl - 1)
        surface = code_l[iv, iu]
    else:
        surface = np.where((rays[:, 2] < 0) & (not no_ground), 0, -1).astype(np.int32)
    # exact intersection of each real ray with its surface's plane
    k = np.maximum(surface - 1, 0) // 3
    face = np.maximum(surface - 1, 0) % 3
    is_box = surface > 0
    lo = bx[k, face] if len(bx) else np.zeros(h * w)
    hi = bx[k, face + 3] if len(bx) else np.zeros(h * w)
    c_axis = centre[face]
    plane = np.where(c_axis < lo, lo, hi)
    ray_axis = np.take_along_axis(rays, face[:, None], 1)[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_box = (plane - c_axis) / ray_axis
        t_ground = -centre[2] / rays[:, 2]
    depth = np.where(is_box, t_box, np.where(surface == 0, t_ground, np.inf))
    bad = ~(depth > 0) & (surface >= 0)
    # rare grazing misses of the nearest-neighbour lookup: treat as sky (they are sub-pixel slivers)
    depth[bad] = np.inf
    surface = np.where(bad, -1, surface).astype(np.int32)
    finite = np.isfinite(depth)
    points = centre + rays * np.where(finite, depth, 1e4)[:, None]
    normals = np.zeros((h * w, 3), dtype=np.float32)
    normals[surface == 0, 2] = 1.0
    box_pix = np.flatnonzero(surface > 0)
    sgn = np.where(centre[face[box_pix]] < lo[box_pix], -1.0, 1.0).astype(np.float32)
    normals[box_pix, face[box_pix]] = sgn
    sky = surface < 0
    normals[sky] = (-rays[sky] / np.linalg.norm(rays[sky], axis=1, keepdims=True)).astype(np.float32)
    return SurfaceHits(surface, depth, points, rays, normals, centre, (h, w))
