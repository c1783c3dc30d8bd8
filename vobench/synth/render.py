"""Scene radiance of one camera frame: exact ray casting of the box-and-plane city, procedural
textures of world coordinates, and physically motivated lighting (sun + sky + shadows by day,
street lamps, lit windows and headlights by night, wet-road reflections in rain).

Ray casting is done column by column for a *level* virtual camera (same centre, yaw of the
real camera, no pitch/roll): in a level camera every image column is a vertical plane of rays, so
one 2-D slab test per (column, box) decides which boxes a column meets, and a vectorised test
per (row, column, candidate box) picks the visible surface. The real camera's pitch and roll
(extrinsic tilt + suspension) are a pure rotation about the same centre, i.e. a homography
between the two images; the *surface identity* (which box face, ground or sky) is looked up
through it with nearest-neighbour sampling, and every real pixel is then intersected exactly
with its own surface plane. Textures are functions of the exact world point, band-limited by
the pixel footprint, so they are stable from frame to frame (what a feature tracker needs),
and silhouettes are exact to the level grid (~1 px).

Units: metres, radians; radiance in relative linear units (a white Lambertian surface under
the standard daylight sun is ~1). Frames: world z up; camera x right, y down, z forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vobench import geometry
from vobench.synth.world import BUILDING, CAR, LAMP_HEAD, PARKING_EDGE, PAVEMENT_EDGE, POLE, World

__all__ = [
    "CHANNELS",
    "FIRE_OFFSETS_US",
    "CameraModel",
    "camera_rig",
    "SurfaceHits",
    "trace",
    "fbm",
    "box_pulse",
    "shadow_map",
    "radiance",
]

#: nuScenes camera channels, in the dataset's usual order.
CHANNELS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")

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


# ------------------------------------------------------------------------- procedural textures
_HASH_X, _HASH_Y = np.uint32(0x8DA6B343), np.uint32(0xD8163841)


def _as_u32(i) -> np.ndarray:
    """Integer-valued array -> uint32 with two's-complement wrap (the lattice index's low bits)."""
    return np.asarray(i).astype(np.int64).astype(np.uint32)


def _finalise(h) -> np.ndarray:
    """Murmur-style uint32 finaliser -> float32 in [0, 1)."""
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def _hash(ix, iy, seed) -> np.ndarray:
    """Integer lattice hash -> float32 in [0, 1) (a murmur-style finaliser on uint32)."""
    return _finalise((_as_u32(ix) * _HASH_X) ^ (_as_u32(iy) * _HASH_Y) ^ np.uint32(seed & 0xFFFFFFFF))


def _value_noise(x, y, seed) -> np.ndarray:
    """Smooth value noise in [0, 1) on the unit lattice (bilinear with smoothstep weights)."""
    fx, fy = np.floor(x), np.floor(y)
    tx, ty = (x - fx).astype(np.float32), (y - fy).astype(np.float32)
    tx = tx * tx * (3 - 2 * tx)
    ty = ty * ty * (3 - 2 * ty)
    # the four corners share their x and y hash terms (same values as _hash at each corner)
    ux, uy = _as_u32(fx), _as_u32(fy)
    hx0, hx1 = ux * _HASH_X, (ux + np.uint32(1)) * _HASH_X
    s = np.uint32(seed & 0xFFFFFFFF)
    hy0, hy1 = (uy * _HASH_Y) ^ s, ((uy + np.uint32(1)) * _HASH_Y) ^ s
    a, b = _finalise(hx0 ^ hy0), _finalise(hx1 ^ hy0)
    c, d = _finalise(hx0 ^ hy1), _finalise(hx1 ^ hy1)
    return a + (b - a) * tx + (c - a) * ty + (a - b - c + d) * tx * ty


def fbm(x, y, footprint, seed: int, base: float, octaves: int) -> np.ndarray:
    """Fractal value noise (mean ~0.5, in [0, 1]) of world coordinates, band-limited.

    Octave ``k`` has wavelength ``base / 2**k`` (m) and amplitude ``0.5**k``. An octave whose
    wavelength is below ~2 pixel footprints is faded to its mean, so distant texture averages
    out instead of aliasing (what mip-mapping does for image textures).
    """
    out = np.zeros(np.shape(x), dtype=np.float32)
    total = 0.0
    for k in range(octaves):
        wl = base / 2**k
        amp = 0.5**k
        fade = np.clip((wl / np.maximum(footprint, 1e-6) - 2.0) * 0.5, 0.0, 1.0).astype(np.float32)
        if not np.any(fade > 0):
            out += np.float32(amp * 0.5)
        else:
            n = _value_noise(x / wl, y / wl, seed + 7919 * k)
            out += np.float32(amp) * (0.5 + fade * (n - 0.5))
        total += amp
    return out / np.float32(total)


def box_pulse(x, width, period: float, start: float, length: float) -> np.ndarray:
    """Coverage in [0, 1] of a periodic pulse (``[start, start + length)`` in every ``period``)
    over a box filter of ``width`` centred at ``x``: exact anti-aliasing of stripes, dashes,
    windows and tiles (it tends to the duty cycle when the filter spans many periods)."""
    w = np.maximum(np.asarray(width, dtype=np.float32), np.float32(1e-6))

    def integral(u):
        q = np.floor((u - start) / period)
        return q * length + np.clip(u - start - q * period, 0.0, length)

    return ((integral(x + w / 2) - integral(x - w / 2)) / w).astype(np.float32)


def _band(x, width, lo: float, hi: float) -> np.ndarray:
    """Box-filtered coverage of the interval ``[lo, hi]`` (non-periodic)."""
    w = np.maximum(np.asarray(width, dtype=np.float32), np.float32(1e-6))
    return (np.clip(np.minimum(x + w / 2, hi) - np.maximum(x - w / 2, lo), 0.0, None) / w).astype(np.float32)


# ------------------------------------------------------------------------------ ray casting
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


_FACADE_SIGNS = np.array([[0.7, 0.1, 0.05], [0.05, 0.2, 0.6], [0.8, 0.8, 0.75], [0.1, 0.45, 0.15], [0.75, 0.55, 0.05]],
                         dtype=np.float32)
_MAX_RANGE = 600.0  # m; beyond this everything is fog
_CANDIDATES = 10  # boxes kept per column (nearest first)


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


# --------------------------------------------------------------------------------- materials
def shadow_map(world: World, sun_dir, resolution: float = 0.25):
    """Top-down ground shadow raster of all boxes for a fixed sun direction (unit, toward the sun).

    Returns ``(mask float32 (Hm, Wm) in [0, 1] = lit fraction, origin (2,), resolution)``. Each
    box casts the convex hull of its footprint and its top outline shifted along ``-sun`` by
    ``z / tan(elevation)``; a 1-cell blur gives a penumbra.
    """
    sun = np.asarray(sun_dir, dtype=np.float64)
    if sun[2] <= 0.02 or len(world.boxes) == 0:
        return None
    shift = -sun[:2] / sun[2]
    b = world.boxes
    lo = np.minimum(b[:, :2].min(0), (b[:, :2] + shift * b[:, 5:6]).min(0)) - 5
    hi = np.maximum(b[:, 3:5].max(0), (b[:, 3:5] + shift * b[:, 5:6]).max(0)) + 5
    size = np.ceil((hi - lo) / resolution).astype(int)
    size = np.minimum(size, 8000)
    res = float(max((hi - lo).max() / 8000, resolution))
    size = np.ceil((hi - lo) / res).astype(int) + 1
    mask = np.full((size[1], size[0]), 255, dtype=np.uint8)
    for x0, y0, z0, x1, y1, z1 in b:
        fp = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        pts = np.concatenate([fp + shift * z0, fp + shift * z1])
        hull = cv2.convexHull(np.round((pts - lo) / res * 16).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 0, lineType=cv2.LINE_AA, shift=4)
    mask = cv2.GaussianBlur(mask, (0, 0), 0.8).astype(np.float32) / 255.0
    return mask, lo, res


def _sample_map(smap, xy) -> np.ndarray:
    mask, lo, res = smap
    q = ((xy - lo) / res).astype(np.float32)
    out = cv2.remap(mask, q[:, 0].reshape(-1, 1), q[:, 1].reshape(-1, 1), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=1.0)
    return out.ravel()


def _ground_albedo(world: World, p, fp, wet: float):
    """Albedo (N, 3) of ground points ``p`` (N, 3) with footprints ``fp`` (m), and a road mask."""
    n = p.shape[0]
    x, y = p[:, 0], p[:, 1]
    seed = world.seed
    st = world.streets
    along = np.where(st[None, :, 0] == 0, x[:, None], y[:, None])
    lat = np.where(st[None, :, 0] == 0, y[:, None], x[:, None]) - st[None, :, 1]
    inside = (along >= st[None, :, 2]) & (along <= st[None, :, 3])
    alat = np.abs(lat)
    on_road = inside & (alat <= PARKING_EDGE)
    on_band = inside & (alat <= PAVEMENT_EDGE)
    road_any = on_road.any(1)
    band_any = on_band.any(1)
    # asphalt: aggregate speckle + tar patches
    grain = fbm(x, y, fp, seed + 11, 0.6, 4)
    patches = fbm(x, y, fp, seed + 13, 9.0, 2)
    cracks = fbm(x * 3.0, y * 3.0, fp * 3.0, seed + 15, 1.0, 3)
    asphalt = 0.085 * (0.35 + 1.3 * grain) * (0.7 + 0.6 * patches) * (1.0 - 0.6 * np.clip((cracks - 0.62) * 8, 0, 1))
    # repair patches: rectangles of newer (darker) or older (paler) asphalt with sharp edges,
    # at most one per 5 m x 3 m cell of the world grid
    cell_x, cell_y = np.floor(x / 5.0), np.floor(y / 3.0)
    h1 = _hash(cell_x, cell_y, seed + 21)
    h2 = _hash(cell_x, cell_y, seed + 22)
    patch = _band(x - 5.0 * cell_x, fp, 0.4, 0.9 + 3.6 * h2) * _band(y - 3.0 * cell_y, fp, 0.3, 1.2 + 1.5 * h1) * (h1 < 0.35)
    asphalt = asphalt * (1.0 + patch * np.where(h2 > 0.5, -0.4, 0.45))
    # pavement: 0.6 m tiles with dark joints and per-tile tone
    ref = np.argmax(on_band, axis=1)
    a_ref = np.take_along_axis(along, ref[:, None], 1)[:, 0]
    l_ref = np.take_along_axis(lat, ref[:, None], 1)[:, 0]
    tile = 0.6
    joints = box_pulse(a_ref, fp, tile, 0.0, 0.04) + box_pulse(l_ref, fp, tile, 0.0, 0.04)
    tone = _hash(np.floor(a_ref / tile), np.floor(l_ref / tile), seed + 17)
    tone_fade = np.clip(tile / np.maximum(fp, 1e-6) - 1.0, 0, 1).astype(np.float32)
    paving = (0.26 + 0.12 * ((tone - 0.5) * tone_fade)) * (1.0 - 0.5 * np.clip(joints, 0, 1)) * (0.8 + 0.4 * grain)
    kerb = _band(np.abs(l_ref), fp, PARKING_EDGE - 0.05, PARKING_EDGE + 0.22)
    paving = paving * (1 - kerb) + 0.42 * kerb
    # bare ground between buildings
    dirt = 0.11 * (0.5 + fbm(x, y, fp, seed + 19, 3.0, 3))
    grey = np.where(road_any, asphalt, np.where(band_any, paving, dirt)).astype(np.float32)
    albedo = np.repeat(grey[:, None], 3, axis=1)
    albedo[~band_any] *= np.array([0.9, 1.0, 0.7], np.float32)
    # markings: only on a street's carriageway and away from any other street's band
    count_band = on_band.sum(1)
    own = on_road & (count_band[:, None] == 1)
    cov = np.zeros(n, np.float32)
    yellow = np.zeros(n, np.float32)
    for s in range(st.shape[0]):
        idx = np.flatnonzero(own[:, s])
        if idx.size == 0:
            continue
        a, l, f = along[idx, s], lat[idx, s], fp[idx]
        al = np.abs(l)
        c = _band(al, f, 0.10, 0.25)  # double centre line
        yellow[idx] = np.maximum(yellow[idx], c)
        lane = _band(al, f, 3.5 - 0.075, 3.5 + 0.075) * box_pulse(a, f, 9.0, 0.0, 3.0)  # dashed
        edge = _band(al, f, 6.85, 7.0)
        m = np.maximum(lane, edge)
        # zebra crossings on both arms of every intersection on this street
        if len(world.streets):
            cr = np.asarray([c_ for c_ in _crossings_of(world, s)])
            if cr.size:
                da = np.min(np.abs(a[:, None] - cr[None, :]), axis=1)
                zebra = _band(da, f, PAVEMENT_EDGE + 1.0, PAVEMENT_EDGE + 4.0) * box_pulse(l, f, 1.2, 0.2, 0.6) * (al < 6.8)
                stop = _band(da, f, PAVEMENT_EDGE + 4.8, PAVEMENT_EDGE + 5.2) * (al < 6.8)
                m = np.maximum(m, np.maximum(zebra, stop))
        cov[idx] = np.maximum(cov[idx], m)
    wear = 0.75 + 0.25 * grain
    paint = np.array([0.62, 0.62, 0.6], np.float32) * wear[:, None]
    ypaint = np.array([0.55, 0.42, 0.08], np.float32) * wear[:, None]
    albedo = albedo * (1 - cov - yellow)[:, None] + paint * cov[:, None] + ypaint * yellow[:, None]
    if wet > 0:
        # water darkens porous surfaces (it fills the pores: less diffuse scattering)
        albedo *= np.float32(1.0 - 0.45 * wet)
    return albedo, road_any


def _crossings_of(world: World, s: int):
    st = world.streets[s]
    cr = world.crossings
    if cr.size == 0:
        return []
    if st[0] == 0:
        sel = np.abs(cr[:, 1] - st[1]) < 1.0
        return cr[sel, 0]
    sel = np.abs(cr[:, 0] - st[1]) < 1.0
    return cr[sel, 1]


def _box_albedo(world: World, hits: SurfaceHits, idx, fp, lit_fraction: float):
    """Albedo (n, 3), emission (n, 3) and glass mask (n,) of box pixels ``idx``."""
    code = hits.surface[idx] - 1
    k, face = code // 3, code % 3
    p = hits.points[idx].astype(np.float32)  # texture coordinates: float32 is ~0.1 mm at 1 km
    kind = world.kind[k]
    base = world.albedo[k]
    albedo = base.copy()
    emission = np.zeros_like(albedo)
    glass = np.zeros(idx.size, np.float32)
    h = np.where(face == 0, p[:, 1], p[:, 0])  # horizontal coordinate on vertical faces
    z = p[:, 2]
    seeds = world.box_seed[k].astype(np.int64)
    # ---- buildings
    b = np.flatnonzero((kind == BUILDING) & (face < 2))
    if b.size:
        hb, zb, f = h[b], z[b], fp[b]
        fac = world.facade[k[b]]
        floor_h, pitch, ww, wh = fac[:, 0], fac[:, 1], fac[:, 2], fac[:, 3]
        noise = fbm(hb, zb, f, world.seed + 23, 1.5, 3)
        stain = fbm(hb * 0.3, zb, f, world.seed + 29, 6.0, 2)
        wall = 0.6 + 0.7 * noise - 0.25 * stain
        # stone / cladding blocks: staggered courses, a tone per block and dark mortar joints
        # (course height 0.45, 0.7 or 0.95 m per building; blocks twice as long as high)
        blk_h = (0.45 + 0.25 * ((seeds[b] // 13) % 3)).astype(np.float32)
        blk_w = 2.0 * blk_h
        course = np.floor(zb / blk_h)
        hs = hb + 0.5 * blk_w * (course % 2)
        joints = _periodic(zb, f, blk_h, 0.05 / blk_h) + _periodic(hs, f, blk_w, 0.04 / blk_w)
        tone = _hash(np.floor(hs / blk_w), course, world.seed + 39)
        tone_fade = np.clip(blk_h / np.maximum(f, 1e-6) - 1.0, 0, 1)
        wall = wall * (1.0 + 0.7 * (tone - 0.5) * tone_fade) * (1.0 - 0.55 * np.clip(joints, 0, 1))
        has_win = pitch > 0
        pitch_s = np.where(has_win, pitch, 1.0)
        # per-building phase so windows of neighbours do not line up
        phase = (seeds[b] % 997) / 997.0 * pitch_s
        wx = _periodic(hb + phase, f, pitch_s, ww)
        wz = _periodic(zb, f, floor_h, wh, start=0.3 * floor_h)
        shop = zb < floor_h
        wx = np.where(shop, _periodic(hb + phase, f, pitch_s * 2.0, 0.8), wx)
        wz = np.where(shop, _band(zb, f, 0.4, 0.85 * floor_h), wz)
        win = np.where(has_win, wx * wz, 0.0).astype(np.float32)
        # window sills (light stone) with the shadow band they cast just below
        sill_z = 0.3 * floor_h
        sill = wx * _periodic(zb, f, floor_h, 0.07 / floor_h, start=sill_z - 0.07) * has_win * (~shop)
        under = wx * _periodic(zb, f, floor_h, 0.12 / floor_h, start=sill_z - 0.19) * has_win * (~shop)
        wall = wall * (1.0 + 0.7 * sill - 0.4 * under)
        slab = np.where(has_win, _periodic(zb, f, floor_h, 0.18 / floor_h, start=0.0), 0.0).astype(np.float32)
        wall = wall * (1.0 + 0.25 * slab)
        cell = _hash(np.floor((hb + phase) / pitch_s), np.floor(zb / floor_h), world.seed + 31)
        # mullions: each window is two panes with a light frame between them
        mull = _periodic(hb + phase + 0.5 * pitch_s * (1 - ww), f, pitch_s, 0.06 / pitch_s, start=0.5 * pitch_s * ww - 0.03)
        win = win * (1 - 0.8 * mull * (~shop))
        # curtains / blinds drawn to a random height in each window
        blind_h = _hash(np.floor((hb + phase) / pitch_s), np.floor(zb / floor_h), world.seed + 33)
        zin = np.mod(zb - 0.3 * floor_h, floor_h) / np.maximum(wh * floor_h, 1e-3)
        blind = np.where(zin > 1 - blind_h, 0.25 + 0.35 * cell, 0.02 + 0.06 * cell).astype(np.float32)
        # shop signs: a band above the shopfront with a high-contrast lettering pattern
        sign_band = _band(zb, f, floor_h - 0.15 - 0.7, floor_h - 0.15) * has_win
        letters = _hash(np.floor(hb / 0.45), np.floor(zb / 0.35), world.seed + 35) > 0.45
        letter_fade = np.clip(0.45 / np.maximum(f, 1e-6) - 1.0, 0, 1)
        sign_val = 0.5 + (letters - 0.5) * letter_fade
        a = base[b] * wall[:, None]
        a = a * (1 - win)[:, None] + (blind[:, None] * np.array([0.9, 0.95, 1.0], np.float32)) * win[:, None]
        sign_col = _FACADE_SIGNS[(seeds[b] // 7) % len(_FACADE_SIGNS)]
        a = a * (1 - sign_band)[:, None] + (sign_col * sign_val[:, None]) * sign_band[:, None]
        albedo[b] = a
        glass[b] = win * (1 - sign_band)
        if lit_fraction > 0:
            lit = (_hash(np.floor((hb + phase) / pitch_s), np.floor(zb / floor_h), world.seed + 37) < lit_fraction)
            warm = np.array([1.0, 0.75, 0.45], np.float32) * (0.5 + cell[:, None])
            emission[b] = warm * (win * lit)[:, None]
    # roofs
    r = np.flatnonzero((kind == BUILDING) & (face == 2))
    albedo[r] = np.float32(0.18)
    # ---- cars: paint, glass band, dark wheels/bumpers
    c = np.flatnonzero(kind == CAR)
    if c.size:
        bx = world.boxes[k[c]]
        zc = z[c]
        height = bx[:, 5]
        win_band = (zc > 0.62 * height) & (face[c] < 2)
        low = zc < 0.45
        length_axis = np.where(bx[:, 3] - bx[:, 0] > bx[:, 4] - bx[:, 1], 0, 1)
        along = np.where(length_axis == 0, hits.points[idx[c], 0], hits.points[idx[c], 1])
        a0 = np.where(length_axis == 0, bx[:, 0], bx[:, 1])
        a1 = np.where(length_axis == 0, bx[:, 3], bx[:, 4])
        rel = (along - a0) / (a1 - a0)
        wheel = low & (((rel > 0.12) & (rel < 0.3)) | ((rel > 0.7) & (rel < 0.88)))
        shade = np.where(win_band, 0.03, np.where(wheel, 0.02, np.where(low, 0.5, 1.0))).astype(np.float32)
        albedo[c] = np.where((win_band | wheel)[:, None], shade[:, None], base[c] * shade[:, None])
        glass[c] = win_band.astype(np.float32)
    # ---- lamp heads glow when the lamps are on (emission set by the caller's lighting)
    return albedo, emission, glass, kind


def _periodic(x, fp, period, duty, start=0.0):
    """:func:`box_pulse` with per-element period (duty = fraction of the period)."""
    w = np.maximum(np.asarray(fp, dtype=np.float32), np.float32(1e-6))
    period = np.asarray(period, dtype=np.float32)
    length = np.asarray(duty, dtype=np.float32) * period
    start = np.asarray(start, dtype=np.float32)

    def integral(u):
        q = np.floor((u - start) / period)
        return q * length + np.clip(u - start - q * period, 0.0, length)

    return ((integral(x + w / 2) - integral(x - w / 2)) / w).astype(np.float32)


def _sky(lighting, dirs) -> np.ndarray:
    """Sky radiance (n, 3) in unit world directions ``dirs`` (n, 3)."""
    up = np.clip(dirs[:, 2], -1.0, 1.0).astype(np.float32)
    t = np.clip(up, 0.0, 1.0) ** 0.5
    sky = lighting.sky_horizon[None] * (1 - t[:, None]) + lighting.sky_zenith[None] * t[:, None]
    if lighting.cloud_cover > 0:
        with np.errstate(divide="ignore", invalid="ignore"):
            q = dirs[:, :2] / np.maximum(up[:, None], 0.03) * 1000.0
        cl = fbm(q[:, 0], q[:, 1], np.full(len(q), 20.0), lighting.seed + 41, 900.0, 3)
        cloud = np.clip((cl - (1 - lighting.cloud_cover)) * 3.0, 0, 1) * (up > 0)
        sky = sky * (1 - cloud[:, None]) + lighting.cloud_colour[None] * cloud[:, None]
    if lighting.sun > 0:
        cosang = dirs @ lighting.sun_dir
        halo = np.exp((cosang - 1.0) * 300.0).astype(np.float32) * 3.0 + (cosang > 0.99996) * 400.0
        sky = sky + halo[:, None] * lighting.sun_colour[None] * np.float32(lighting.sun)
    return sky.astype(np.float32)


def radiance(world: World, hits: SurfaceHits, lighting, ego_pose=None, smap=None, reflection=None) -> np.ndarray:
    """Linear scene radiance ``(H, W, 3)`` float32 of a traced frame under ``lighting``.

    Args:
        world: the scene.
        hits: :func:`trace` output.
        lighting: a :class:`vobench.synth.conditions.Lighting`.
        ego_pose: ``(4, 4)`` world <- ego at this frame (headlights are mounted on the ego).
        smap: :func:`shadow_map` for ``lighting.sun_dir`` (None: no sun shadows).
        reflection: optional ``(H, W, 3)`` radiance seen in the mirror direction (wet road).
    """
    h, w = hits.shape
    n = h * w
    out = np.zeros((n, 3), dtype=np.float32)
    surf = hits.surface
    ray_len = np.linalg.norm(hits.rays, axis=1)
    dist = np.where(np.isfinite(hits.depth), hits.depth * ray_len, np.inf)
    unit = (hits.rays / ray_len[:, None]).astype(np.float32)
    # pixel footprint on the surface (m): range / focal, stretched by the incidence angle
    focal = np.float32(1.0) / lighting.pixel_angle
    cos_inc = np.abs(np.sum(unit * hits.normals, axis=1))
    fp = np.where(np.isfinite(dist), dist / focal / np.maximum(cos_inc, 0.12), 1e3)
    albedo = np.zeros((n, 3), np.float32)
    emission = np.zeros((n, 3), np.float32)
    glass = np.zeros(n, np.float32)
    g = np.flatnonzero(surf == 0)
    road = np.zeros(n, bool)
    if g.size:
        albedo[g], road[g] = _ground_albedo(world, hits.points[g].astype(np.float32), fp[g].astype(np.float32),
                                            lighting.wet)
    b = np.flatnonzero(surf > 0)
    kind = np.full(n, -1)
    if b.size:
        albedo[b], emission[b], glass[b], kind[b] = _box_albedo(world, hits, b, fp[b].astype(np.float32),
                                                                lighting.window_lit_fraction)
    solid = surf >= 0
    nrm = hits.normals
    # ---- sun + sky
    irr = np.zeros((n, 3), np.float32)
    if lighting.sun > 0:
        ndl = np.clip(nrm @ lighting.sun_dir.astype(np.float32), 0, None)
        if smap is not None and g.size:
            ndl[g] *= _sample_map(smap, hits.points[g, :2])
        irr += (lighting.sun * ndl)[:, None] * lighting.sun_colour[None]
    sky_w = (0.55 + 0.45 * nrm[:, 2]).astype(np.float32)
    irr += lighting.sky * sky_w[:, None] * lighting.sky_colour[None]
    # ---- street lamps (point lights, downward cosine lobe, inverse-square)
    solid_idx = np.flatnonzero(solid)
    if (lighting.lamp_intensity > 0 and len(world.lamps)) or (lighting.headlights and ego_pose is not None):
        # float32 relative to the camera centre: light transport needs ~1e-4 relative precision only
        rel = (hits.points[solid_idx] - hits.centre).astype(np.float32)
        px, py, pz = rel[:, 0], rel[:, 1], rel[:, 2]
        nrm_s = nrm[solid_idx]
        nx, ny, nz = nrm_s[:, 0], nrm_s[:, 1], nrm_s[:, 2]
    if lighting.lamp_intensity > 0 and len(world.lamps):
        e = np.zeros(solid_idx.size, np.float32)
        # lamps farther than ~45 m add < 1 % of a near lamp's light: use the 10 nearest
        near = np.argsort(np.linalg.norm(world.lamps[:, :2] - hits.centre[:2], axis=1), kind="stable")[:10]
        for lp in (world.lamps[near] - hits.centre).astype(np.float32):
            dx, dy, dz = lp[0] - px, lp[1] - py, lp[2] - pz
            r2 = np.maximum(dx * dx + dy * dy + dz * dz, np.float32(0.25))
            inv_r = 1.0 / np.sqrt(r2)
            cos_n = np.maximum((dx * nx + dy * ny + dz * nz) * inv_r, 0)
            lobe = np.maximum(dz * inv_r, 0)  # emitted mostly downwards: lobe ** 1.5
            e += lobe * np.sqrt(lobe) * cos_n * inv_r * inv_r
        irr[solid_idx] += (np.float32(lighting.lamp_intensity) * e)[:, None] * lighting.lamp_colour[None]
    # ---- headlights: two forward cones on the ego vehicle
    if lighting.headlights and ego_pose is not None:
        T = np.asarray(ego_pose)
        e = np.zeros(solid_idx.size, np.float32)
        cos_cut = np.float32(np.cos(np.radians(24)))
        for side in (-0.75, 0.75):
            src = (T[:3, :3] @ np.array([3.7, side, 0.7]) + T[:3, 3] - hits.centre).astype(np.float32)
            axis = T[:3, :3] @ np.array([1.0, 0.0, -0.06])
            axis = (axis / np.linalg.norm(axis)).astype(np.float32)
            dx, dy, dz = px - src[0], py - src[1], pz - src[2]
            r2 = np.maximum(dx * dx + dy * dy + dz * dz, np.float32(0.25))
            inv_r = 1.0 / np.sqrt(r2)
            cos_a = (dx * axis[0] + dy * axis[1] + dz * axis[2]) * inv_r
            cone = np.clip((cos_a - cos_cut) / (1 - cos_cut), 0, 1) ** np.float32(1.2)
            cos_n = np.maximum(-(dx * nx + dy * ny + dz * nz) * inv_r, 0)
            e += cone * cos_n * inv_r * inv_r
        irr[solid_idx] += np.float32(lighting.headlight_intensity) * e[:, None] * np.array([1.0, 0.97, 0.9], np.float32)
    out = albedo * irr + emission * lighting.emission_scale
    # lamp heads glow
    if lighting.lamp_intensity > 0:
        lamp_pix = kind == LAMP_HEAD
        out[lamp_pix & (nrm[:, 2] < -0.5)] = lighting.lamp_colour * lighting.lamp_glow
        out[lamp_pix & (nrm[:, 2] >= -0.5)] *= 0.5
    # ---- specular reflection: glass always (sky mirror), wet ground in rain (Fresnel, Schlick)
    cos_v = np.clip(cos_inc, 0, 1)
    fresnel = (0.02 + 0.98 * (1 - cos_v) ** 5).astype(np.float32)
    if b.size:
        # glass mirrors the sky (gradient only: clouds and sun are not worth their cost here)
        up = np.clip(unit[b, 2] - 2 * np.sum(unit[b] * nrm[b], axis=1) * nrm[b, 2], 0, 1)[:, None] ** 0.5
        sky_refl = lighting.sky_horizon[None] * (1 - up) + lighting.sky_zenith[None] * up
        out[b] += (glass[b] * np.maximum(fresnel[b], 0.06))[:, None] * sky_refl * 0.5
    if lighting.wet > 0 and g.size:
        gm = road[g] | True
        if reflection is not None:
            refl = reflection.reshape(n, 3)[g]
        else:
            mirror = unit[g] * np.array([1, 1, -1], np.float32)
            refl = _sky(lighting, mirror)
        puddle = fbm(hits.points[g, 0], hits.points[g, 1], fp[g], world.seed + 43, 4.0, 2)
        wetness = lighting.wet * np.clip(0.35 + 1.6 * (puddle - 0.45), 0.25, 1.0)
        out[g] += ((fresnel[g] * wetness * gm)[:, None] * refl).astype(np.float32)
        if lighting.lamp_intensity > 0 and len(world.lamps):
            # glossy highlight of each lamp on the wet surface (Blinn-Phong lobe)
            rel_g = (hits.points[g] - hits.centre).astype(np.float32)
            vx, vy, vz = -unit[g, 0], -unit[g, 1], -unit[g, 2]
            spec = np.zeros(len(g), np.float32)
            near6 = np.argsort(np.linalg.norm(world.lamps[:, :2] - hits.centre[:2], axis=1), kind="stable")[:6]
            for lp in (world.lamps[near6] - hits.centre).astype(np.float32):
                dx, dy, dz = lp[0] - rel_g[:, 0], lp[1] - rel_g[:, 1], lp[2] - rel_g[:, 2]
                r2 = dx * dx + dy * dy + dz * dz
                inv_r = 1.0 / np.sqrt(r2)
                hx, hy, hz = dx * inv_r + vx, dy * inv_r + vy, dz * inv_r + vz
                cos_h = np.clip(hz / np.sqrt(hx * hx + hy * hy + hz * hz), 0, 1)
                c2 = cos_h * cos_h
                c4 = c2 * c2
                c12 = c4 * c4 * c4  # cos_h ** 60 by repeated squaring
                c60 = c12 * c12
                c60 = c60 * c60 * c12
                spec += c60 / np.maximum(r2, np.float32(1.0)) * np.float32(40.0)
            out[g] += (lighting.lamp_intensity * wetness * spec)[:, None] * lighting.lamp_colour[None]
    # ---- sky
    s = np.flatnonzero(surf < 0)
    if s.size:
        out[s] = _sky(lighting, unit[s])
    # ---- aerial perspective: fog extinction and in-scatter
    if np.isfinite(lighting.fog_distance):
        trans = np.exp(-np.where(np.isfinite(dist), dist, 1e5) / lighting.fog_distance).astype(np.float32)
        sky_part = surf < 0
        trans[sky_part] = np.maximum(trans[sky_part], lighting.sky_fog_floor)
        out = out * trans[:, None] + lighting.fog_colour[None] * (1 - trans)[:, None]
    return out.reshape(h, w, 3)
