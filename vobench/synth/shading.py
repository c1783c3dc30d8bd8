"""Materials of a traced frame: ground and facade albedo, emission and glass (procedural textures of
the exact world points, band-limited by the pixel footprint), the view geometry of every pixel and
the sun's ground shadow raster. Nothing here depends on the light: a route's materials are the same
under every condition. Light transport is :mod:`vobench.synth.lighting`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from vobench.synth.raycast import SurfaceHits
from vobench.synth.textures import _band_s, _box_pulse_s, _fbm_s, _hash_s, _periodic_s, _seed_s, fbm
from vobench.synth.world import BUILDING, CAR, PARKING_EDGE, PAVEMENT_EDGE, World

__all__ = ["shadow_map", "sample_shadow_map", "Materials", "materials", "materials_under", "view_geometry"]

_FACADE_SIGNS = np.array([[0.7, 0.1, 0.05], [0.05, 0.2, 0.6], [0.8, 0.8, 0.75], [0.1, 0.45, 0.15], [0.75, 0.55, 0.05]],
                         dtype=np.float32)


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


def sample_shadow_map(smap, xy) -> np.ndarray:
    mask, lo, res = smap
    q = ((xy - lo) / res).astype(np.float32)
    out = cv2.remap(mask, q[:, 0].reshape(-1, 1), q[:, 1].reshape(-1, 1), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=1.0)
    return out.ravel()


# float32 constants of the material kernels (numpy's float32 rounding of the Python literals it met)
_F = np.float32
_PAINT = np.array([0.62, 0.62, 0.6], np.float32)
_YELLOW_PAINT = np.array([0.55, 0.42, 0.08], np.float32)
_DIRT_TINT = np.array([0.9, 1.0, 0.7], np.float32)
_BLIND_TINT = np.array([0.9, 0.95, 1.0], np.float32)
_WARM = np.array([1.0, 0.75, 0.45], np.float32)
# street cross-section limits (m from the centre line) met as float64
_KERB_LO, _KERB_HI = PARKING_EDGE - 0.05, PARKING_EDGE + 0.22
_LANE_LO, _LANE_HI = 3.5 - 0.075, 3.5 + 0.075
_ZEBRA_LO, _ZEBRA_HI = PAVEMENT_EDGE + 1.0, PAVEMENT_EDGE + 4.0
_STOP_LO, _STOP_HI = PAVEMENT_EDGE + 4.8, PAVEMENT_EDGE + 5.2


@njit(cache=True, error_model="numpy", inline="always")
def _ground_pixel(xi, yi, f, streets, cross, n_cross, seed, wet_scale, albedo, i):
    """Albedo of the ground point ``xi, yi`` (float32, m) with footprint ``f`` (float32, m) into
    ``albedo[i]``; returns whether it is on a carriageway. ``cross[s, :n_cross[s]]``: crossings along
    street ``s``; ``wet_scale`` (float32) darkens everything (1: dry). Its fBm textures are computed
    here, one pixel at a time: most of their octaves are finer than a ground pixel's footprint and
    skipped, which a whole-array pass (as for the walls) could not do."""
    n_st = streets.shape[0]
    # which streets' carriageway (road) and band (road + parking + pavement) the point is on
    road_any, band_any, n_band, ref, own = False, False, 0, -1, -1
    for s in range(n_st):
        along = xi if streets[s, 0] == 0 else yi
        lat = (yi if streets[s, 0] == 0 else xi) - streets[s, 1]
        if along >= streets[s, 2] and along <= streets[s, 3]:
            alat = abs(lat)
            if alat <= PARKING_EDGE:
                road_any = True
            if alat <= PAVEMENT_EDGE:
                band_any = True
                n_band += 1
                if ref < 0:
                    ref = s
    if n_band == 1 and road_any:
        own = ref  # markings: on one street's carriageway, away from any other street's band
    if ref < 0:
        ref = 0
    a_ref = xi if streets[ref, 0] == 0 else yi
    l_ref = (yi if streets[ref, 0] == 0 else xi) - streets[ref, 1]
    grain = _fbm_s(xi, yi, f, seed + 11, 0.6, 4)
    if road_any:
        # asphalt: aggregate speckle + tar patches + cracks
        patches = _fbm_s(xi, yi, f, seed + 13, 9.0, 2)
        cracks = _fbm_s(xi * _F(3), yi * _F(3), f * _F(3), seed + 15, 1.0, 3)
        asphalt = (_F(0.085) * (_F(0.35) + _F(1.3) * grain) * (_F(0.7) + _F(0.6) * patches)
                   * (_F(1) - _F(0.6) * min(max((cracks - _F(0.62)) * _F(8), _F(0)), _F(1))))
        # repair patches: rectangles of newer (darker) or older (paler) asphalt with sharp edges,
        # at most one per 5 m x 3 m cell of the world grid
        cell_x, cell_y = np.floor(xi / _F(5)), np.floor(yi / _F(3))
        h1 = _hash_s(cell_x, cell_y, _seed_s(seed + 21))
        h2 = _hash_s(cell_x, cell_y, _seed_s(seed + 22))
        patch = (_band_s(xi - _F(5) * cell_x, f, _F(0.4), _F(0.9) + _F(3.6) * h2)
                 * _band_s(yi - _F(3) * cell_y, f, _F(0.3), _F(1.2) + _F(1.5) * h1) * _F(h1 < _F(0.35)))
        grey = _F(asphalt * (1.0 + patch * (-0.4 if h2 > _F(0.5) else 0.45)))
    elif band_any:
        # pavement: 0.6 m tiles with dark joints and per-tile tone, kerb stones
        joints = _box_pulse_s(a_ref, f, _F(0.6), _F(0), _F(0.04)) + _box_pulse_s(l_ref, f, 0.6, 0.0, 0.04)
        tone = _hash_s(np.floor(a_ref / _F(0.6)), np.floor(l_ref / 0.6), _seed_s(seed + 17))
        tone_fade = min(max(_F(0.6) / max(f, _F(1e-6)) - _F(1), _F(0)), _F(1))
        paving = ((_F(0.26) + _F(0.12) * ((tone - _F(0.5)) * tone_fade))
                  * (_F(1) - _F(0.5) * min(max(joints, _F(0)), _F(1))) * (_F(0.8) + _F(0.4) * grain))
        kerb = _band_s(abs(l_ref), f, _KERB_LO, _KERB_HI)
        grey = paving * (_F(1) - kerb) + _F(0.42) * kerb
    else:
        # bare ground between buildings
        grey = _F(0.11) * (_F(0.5) + _fbm_s(xi, yi, f, seed + 19, 3.0, 3))
    cov, yellow = _F(0), _F(0)
    if own >= 0:
        a, al = a_ref, abs(l_ref)
        yellow = _band_s(al, f, 0.10, 0.25)  # double centre line
        lane = _band_s(al, f, _LANE_LO, _LANE_HI) * _box_pulse_s(a, f, _F(9), _F(0), _F(3))  # dashed
        m = max(lane, _band_s(al, f, 6.85, 7.0))  # and the edge line
        # zebra crossings and stop lines on both arms of every intersection on this street
        if n_cross[own]:
            da = np.inf
            for c in range(n_cross[own]):
                da = min(da, abs(a - cross[own, c]))
            zebra = (_band_s(da, f, _ZEBRA_LO, _ZEBRA_HI) * _box_pulse_s(l_ref, f, 1.2, 0.2, 0.6)
                     * _F(al < 6.8))
            stop = _band_s(da, f, _STOP_LO, _STOP_HI) * _F(al < 6.8)
            m = max(m, max(zebra, stop))
        cov = m
    wear = _F(0.75) + _F(0.25) * grain
    keep = _F(1) - cov - yellow
    for ch in range(3):
        g = grey * _DIRT_TINT[ch] if not band_any else grey
        albedo[i, ch] = (g * keep + _PAINT[ch] * wear * cov + _YELLOW_PAINT[ch] * wear * yellow) * wet_scale
    return road_any


def _crossings_of(world: World, s: int):
    st = world.streets[s]
    cr = world.crossings
    if cr.size == 0:
        return np.zeros(0)
    if st[0] == 0:
        sel = np.abs(cr[:, 1] - st[1]) < 1.0
        return cr[sel, 0]
    sel = np.abs(cr[:, 0] - st[1]) < 1.0
    return cr[sel, 1]


@njit(cache=True, error_model="numpy", inline="always")
def _facade_pixel(hb, zb, fi, k, base, facade, box_seed, wseed, lit_fraction, tex, j, albedo, emission, glass,
                  lit_rank, window_emission, i):
    """Albedo, emission and glass of a point of building ``k``'s wall into row ``i`` of the outputs:
    horizontal ``hb`` and height ``zb`` on the wall (float32, m), footprint ``fi`` (float32, m), its
    fBm textures ``tex[:, j]`` (:func:`_facade_textures`); also its window's rank (lit when below the
    lit fraction) and the emission it has when lit."""
    s_tone, s_cell, s_blind = _seed_s(wseed + 39), _seed_s(wseed + 31), _seed_s(wseed + 33)
    s_letters, s_lit = _seed_s(wseed + 35), _seed_s(wseed + 37)
    seed = np.int64(box_seed[k])
    floor_h, pitch, ww, wh = facade[k, 0], facade[k, 1], facade[k, 2], facade[k, 3]
    noise, stain = tex[0, j], tex[1, j]
    wall = _F(0.6) + _F(0.7) * noise - _F(0.25) * stain
    # stone / cladding blocks: staggered courses, a tone per block and dark mortar joints
    # (course height 0.45, 0.7 or 0.95 m per building; blocks twice as long as high)
    blk_h = _F(0.45 + 0.25 * ((seed // 13) % 3))
    blk_w = _F(2) * blk_h
    course = np.floor(zb / blk_h)
    hs = hb + _F(0.5) * blk_w * (course % _F(2))
    joints = (_periodic_s(zb, fi, blk_h, _F(0.05) / blk_h, _F(0))
              + _periodic_s(hs, fi, blk_w, _F(0.04) / blk_w, _F(0)))
    tone = _hash_s(np.floor(hs / blk_w), course, s_tone)
    tone_fade = min(max(blk_h / max(fi, _F(1e-6)) - _F(1), _F(0)), _F(1))
    wall = wall * (_F(1) + _F(0.7) * (tone - _F(0.5)) * tone_fade) * (_F(1) - _F(0.55) * min(max(joints, _F(0)), _F(1)))
    has_win = pitch > 0
    pitch_s = pitch if has_win else _F(1)
    # per-building phase so windows of neighbours do not line up
    phase = (seed % 997) / 997.0 * pitch_s
    hp = hb + phase
    shop = zb < floor_h
    if shop:
        wx = _periodic_s(hp, fi, pitch_s * _F(2), _F(0.8), _F(0))
        wz = _band_s(zb, fi, _F(0.4), _F(0.85) * floor_h)
    else:
        wx = _periodic_s(hp, fi, pitch_s, ww, _F(0))
        wz = _periodic_s(zb, fi, floor_h, wh, _F(0.3) * floor_h)
    win = _F(wx * wz) if has_win else _F(0)
    # window sills (light stone) with the shadow band they cast just below
    sill, under, slab = _F(0), _F(0), _F(0)
    if has_win:
        sill_z = _F(0.3) * floor_h
        if not shop:
            sill = wx * _periodic_s(zb, fi, floor_h, _F(0.07) / floor_h, sill_z - _F(0.07))
            under = wx * _periodic_s(zb, fi, floor_h, _F(0.12) / floor_h, sill_z - _F(0.19))
        slab = _periodic_s(zb, fi, floor_h, _F(0.18) / floor_h, _F(0))
    wall = wall * (_F(1) + _F(0.7) * sill - _F(0.4) * under)
    wall = wall * (_F(1) + _F(0.25) * slab)
    col, row = np.floor(hp / pitch_s), np.floor(zb / floor_h)
    cell = _hash_s(col, row, s_cell)
    # mullions: each window is two panes with a light frame between them
    if not shop:
        mull = _periodic_s(hp + _F(0.5) * pitch_s * (_F(1) - ww), fi, pitch_s, _F(0.06) / pitch_s,
                           _F(0.5) * pitch_s * ww - _F(0.03))
        win = win * (_F(1) - _F(0.8) * mull)
    # curtains / blinds drawn to a random height in each window
    blind_h = _hash_s(col, row, s_blind)
    zin = np.mod(zb - _F(0.3) * floor_h, floor_h) / max(wh * floor_h, _F(1e-3))
    blind = _F(0.25) + _F(0.35) * cell if zin > _F(1) - blind_h else _F(0.02) + _F(0.06) * cell
    # shop signs: a band above the shopfront with a high-contrast lettering pattern
    sign_band = _band_s(zb, fi, floor_h - _F(0.15) - _F(0.7), floor_h - _F(0.15)) * _F(has_win)
    letters = _hash_s(np.floor(hb / _F(0.45)), np.floor(zb / _F(0.35)), s_letters) > _F(0.45)
    letter_fade = min(max(_F(0.45) / max(fi, _F(1e-6)) - _F(1), _F(0)), _F(1))
    sign_val = 0.5 + (letters - 0.5) * letter_fade
    sign = (seed // 7) % _FACADE_SIGNS.shape[0]
    rank = _hash_s(col, row, s_lit) if has_win else _F(2)  # a blank wall is never lit
    lit_rank[i] = rank
    lit = lit_fraction > 0 and rank < lit_fraction
    for ch in range(3):
        a = base[k, ch] * wall
        a = a * (_F(1) - win) + (blind * _BLIND_TINT[ch]) * win
        albedo[i, ch] = a * (_F(1) - sign_band) + (_FACADE_SIGNS[sign, ch] * sign_val) * sign_band
        window_emission[i, ch] = _WARM[ch] * (_F(0.5) + cell) * win
        emission[i, ch] = _WARM[ch] * (_F(0.5) + cell) * (win * _F(lit))
    glass[i] = win * (_F(1) - sign_band)


@njit(cache=True, error_model="numpy")
def _materials_kernel(surface, points, fp, boxes, kind, base, facade, box_seed, streets, cross, n_cross, wseed,
                      wet_scale, lit_fraction, pos, facade_tex, albedo, emission, glass, road, kind_out, lit_rank,
                      window_emission):
    """Materials of every pixel (see :func:`materials`); textures of float32 points and footprints, the
    walls' fBm precomputed (``facade_tex``, column ``pos[i]`` for pixel ``i``)."""
    for i in range(surface.shape[0]):
        s = surface[i]
        for ch in range(3):
            albedo[i, ch], emission[i, ch], window_emission[i, ch] = 0.0, 0.0, 0.0
        glass[i], road[i], kind_out[i], lit_rank[i] = 0.0, False, -1, 2.0
        if s == 0:
            road[i] = _ground_pixel(np.float32(points[i, 0]), np.float32(points[i, 1]), np.float32(fp[i]), streets,
                                    cross, n_cross, wseed, wet_scale, albedo, i)
            continue
        if s < 0:
            continue
        k, face = (s - 1) // 3, (s - 1) % 3
        kd = kind[k]
        kind_out[i] = kd
        for ch in range(3):
            albedo[i, ch] = base[k, ch]
        if kd == BUILDING and face < 2:
            hb = np.float32(points[i, 1]) if face == 0 else np.float32(points[i, 0])  # horizontal on the wall
            _facade_pixel(hb, np.float32(points[i, 2]), np.float32(fp[i]), k, base, facade, box_seed, wseed,
                          lit_fraction, facade_tex, pos[i], albedo, emission, glass, lit_rank, window_emission, i)
        elif kd == BUILDING:  # roof
            for ch in range(3):
                albedo[i, ch] = 0.18
        elif kd == CAR:
            # paint, glass band, dark wheels/bumpers
            zc = np.float32(points[i, 2])
            win_band = zc > 0.62 * boxes[k, 5] and face < 2
            low = zc < np.float32(0.45)
            length_axis = 0 if boxes[k, 3] - boxes[k, 0] > boxes[k, 4] - boxes[k, 1] else 1
            rel = (points[i, length_axis] - boxes[k, length_axis]) / (boxes[k, length_axis + 3] - boxes[k, length_axis])
            wheel = low and ((rel > 0.12 and rel < 0.3) or (rel > 0.7 and rel < 0.88))
            shade = np.float32(0.03 if win_band else (0.02 if wheel else (0.5 if low else 1.0)))
            for ch in range(3):
                albedo[i, ch] = shade if (win_band or wheel) else base[k, ch] * shade
            glass[i] = np.float32(win_band)
        # lamp heads and poles: their base colour (lamp heads glow by the caller's lighting)


@njit(cache=True, error_model="numpy")
def _view_kernel(rays, depth, normals, focal, dist, unit, cos_inc, fp):
    for i in range(rays.shape[0]):
        ray_len = np.sqrt(rays[i, 0] * rays[i, 0] + rays[i, 1] * rays[i, 1] + rays[i, 2] * rays[i, 2])
        dist[i] = depth[i] * ray_len if np.isfinite(depth[i]) else np.inf
        c = np.float32(0)
        for a in range(3):
            unit[i, a] = np.float32(rays[i, a] / ray_len)
            c += unit[i, a] * normals[i, a]
        cos_inc[i] = abs(c)
        # pixel footprint on the surface (m): range / focal, stretched by the incidence angle
        fp[i] = dist[i] / focal / max(cos_inc[i], np.float32(0.12)) if np.isfinite(dist[i]) else 1e3


def view_geometry(hits: SurfaceHits, lighting):
    """``(dist (n,) m, unit ray directions (n, 3) float32, |cos incidence| (n,) float32, footprint (n,) m)``."""
    n = hits.surface.shape[0]
    dist, unit, cos_inc, fp = np.empty(n), np.empty((n, 3), np.float32), np.empty(n, np.float32), np.empty(n)
    _view_kernel(np.ascontiguousarray(hits.rays, dtype=np.float64), np.ascontiguousarray(hits.depth, dtype=np.float64),
                 np.ascontiguousarray(hits.normals, dtype=np.float32), np.float32(1.0) / lighting.pixel_angle,
                 dist, unit, cos_inc, fp)
    return dist, unit, cos_inc, fp


@dataclass
class Materials:
    """Per pixel ``(n, ...)``: albedo, emission, glass fraction, road flag, box kind (-1: none), and
    the pixel indices of the ground (``ground``) and of the boxes (``boxes``). ``lit_rank`` ``(n,)``
    float32 (a window pixel is lit when its rank is below the lit-window fraction; 2 off windows) and
    ``window_emission`` ``(n, 3)`` (its emission when lit) let :func:`materials_under` re-light dry
    (``wet == 0``) materials for another condition."""

    albedo: np.ndarray
    emission: np.ndarray
    glass: np.ndarray
    road: np.ndarray
    kind: np.ndarray
    ground: np.ndarray
    boxes: np.ndarray
    lit_rank: np.ndarray | None = None
    window_emission: np.ndarray | None = None
    wet: float = 0.0  # the wetness the albedo was made for


def _wet_scale(wet: float) -> np.float32:
    """Ground albedo factor of wetness ``wet`` (0 dry .. 1 soaked): water darkens porous surfaces
    (it fills the pores: less diffuse scattering)."""
    return np.float32(1.0 - 0.45 * wet) if wet > 0 else np.float32(1.0)


@njit(cache=True, error_model="numpy")
def _wall_points_kernel(surface, points, fp, kind, pos, coords):
    """The building walls' points in pixel order, as the material kernel reads them (float32): the
    horizontal coordinate along the wall, height and footprint (``coords[0:3]``); ``pos[i]`` is pixel
    ``i``'s column (-1: not a wall). Returns their count."""
    m = 0
    for i in range(surface.shape[0]):
        s = surface[i]
        pos[i] = -1
        if s > 0:
            k, face = (s - 1) // 3, (s - 1) % 3
            if kind[k] == BUILDING and face < 2:
                coords[0, m] = np.float32(points[i, 1]) if face == 0 else np.float32(points[i, 0])
                coords[1, m], coords[2, m] = np.float32(points[i, 2]), np.float32(fp[i])
                pos[i] = m
                m += 1
    return m


def _facade_textures(h, z, f, wseed: int) -> np.ndarray:
    """``(2, n)`` float32 fBm of the wall points (horizontal ``h``, height ``z``): plaster noise and
    stains stretched along the wall."""
    return np.stack([fbm(h, z, f, wseed + 23, 1.5, 3), fbm(h * np.float32(0.3), z, f, wseed + 29, 6.0, 2)])


def materials(world: World, hits: SurfaceHits, lighting, fp) -> Materials:
    """Materials of a traced frame under ``lighting`` (its wetness and lit-window fraction only),
    with pixel footprints ``fp`` (n,) m from :func:`view_geometry`."""
    n = hits.surface.shape[0]
    st = np.ascontiguousarray(world.streets, dtype=np.float64).reshape(-1, 4)
    cross = [_crossings_of(world, s) for s in range(st.shape[0])]
    n_cross = np.array([len(c) for c in cross], dtype=np.int64)
    cr = np.zeros((st.shape[0], max(1, int(n_cross.max(initial=0)))))
    for s, c in enumerate(cross):
        cr[s, : len(c)] = c
    wet_scale = _wet_scale(lighting.wet)
    k = max(len(world.boxes), 1)  # an empty world still gives the kernel typed (1, .) tables
    pad = lambda a, shape, dtype: np.ascontiguousarray(a, dtype=dtype) if len(a) else np.zeros(shape, dtype)  # noqa: E731
    surface = np.ascontiguousarray(hits.surface, dtype=np.int32)
    points, fp = np.ascontiguousarray(hits.points, dtype=np.float64), np.ascontiguousarray(fp, dtype=np.float64)
    box_kind = pad(world.kind, (k,), np.int64)
    # the walls' fBm textures first, each over all the wall points at once (that loop vectorises)
    pos, coords = np.empty(n, np.int64), np.empty((3, n), np.float32)
    n_facade = _wall_points_kernel(surface, points, fp, box_kind, pos, coords)
    facade_tex = _facade_textures(*coords[:, :n_facade], int(world.seed))
    albedo, emission = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32)
    glass, road, kind = np.empty(n, np.float32), np.empty(n, bool), np.empty(n, np.int64)
    lit_rank, window_emission = np.empty(n, np.float32), np.empty((n, 3), np.float32)
    _materials_kernel(surface, points, fp, pad(world.boxes, (k, 6), np.float64), box_kind,
                      pad(world.albedo, (k, 3), np.float32), pad(world.facade, (k, 4), np.float32),
                      pad(world.box_seed, (k,), np.int64), st, cr, n_cross, int(world.seed), wet_scale,
                      np.float32(lighting.window_lit_fraction), pos, facade_tex, albedo, emission, glass,
                      road, kind, lit_rank, window_emission)
    return Materials(albedo, emission, glass, road, kind, np.flatnonzero(hits.surface == 0),
                     np.flatnonzero(hits.surface > 0), lit_rank, window_emission, float(lighting.wet))


def materials_under(mat: Materials, lighting) -> Materials:
    """Dry materials ``mat`` (made by :func:`materials` with ``wet == 0``, any lit-window fraction)
    under ``lighting``'s wetness and lit-window fraction: equal to :func:`materials` of the same frame
    under ``lighting`` (wet ground is the dry albedo times one float32 factor, the kernel's last
    operation; a window's emission is on or off), so a route traced once can be shaded under every
    condition."""
    if mat.lit_rank is None or mat.window_emission is None or mat.wet != 0:
        raise ValueError("materials_under: expected dry Materials made by materials() (wet == 0, with lit_rank "
                         f"and window_emission); got wet={mat.wet}")
    albedo = mat.albedo.copy()
    if mat.ground.size and lighting.wet > 0:
        albedo[mat.ground] *= _wet_scale(lighting.wet)
    emission = np.zeros_like(mat.window_emission)
    if lighting.window_lit_fraction > 0:
        on = mat.lit_rank < np.float32(lighting.window_lit_fraction)
        emission[on] = mat.window_emission[on]
    return dataclasses.replace(mat, albedo=albedo, emission=emission)
