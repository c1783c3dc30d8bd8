"""Materials of a traced frame: ground and facade albedo, emission and glass (procedural textures of
the exact world points, band-limited by the pixel footprint), the view geometry of every pixel and
the sun's ground shadow raster. Nothing here depends on the light: a route's materials are the same
under every condition. Light transport is :mod:`vobench.synth.lighting`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vobench.synth.raycast import SurfaceHits
from vobench.synth.textures import _band, _hash, _periodic, box_pulse, fbm
from vobench.synth.world import BUILDING, CAR, PARKING_EDGE, PAVEMENT_EDGE, World

__all__ = ["shadow_map", "sample_shadow_map", "Materials", "materials", "view_geometry"]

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


def view_geometry(hits: SurfaceHits, lighting):
    """``(dist (n,) m, unit ray directions (n, 3) float32, |cos incidence| (n,), footprint (n,) m)``."""
    ray_len = np.linalg.norm(hits.rays, axis=1)
    dist = np.where(np.isfinite(hits.depth), hits.depth * ray_len, np.inf)
    unit = (hits.rays / ray_len[:, None]).astype(np.float32)
    # pixel footprint on the surface (m): range / focal, stretched by the incidence angle
    focal = np.float32(1.0) / lighting.pixel_angle
    cos_inc = np.abs(np.sum(unit * hits.normals, axis=1))
    fp = np.where(np.isfinite(dist), dist / focal / np.maximum(cos_inc, 0.12), 1e3)
    return dist, unit, cos_inc, fp


@dataclass
class Materials:
    """Per pixel ``(n, ...)``: albedo, emission, glass fraction, road flag, box kind (-1: none), and
    the pixel indices of the ground (``ground``) and of the boxes (``boxes``)."""

    albedo: np.ndarray
    emission: np.ndarray
    glass: np.ndarray
    road: np.ndarray
    kind: np.ndarray
    ground: np.ndarray
    boxes: np.ndarray


def materials(world: World, hits: SurfaceHits, lighting, fp) -> Materials:
    n = hits.surface.shape[0]
    surf = hits.surface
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
    return Materials(albedo, emission, glass, road, kind, g, b)
