"""Light transport of a traced frame (:func:`radiance`): sun and sky with shadows, street lamps,
headlights, emission, glass and wet-road reflections, the sky itself and fog. The materials it
lights come from :mod:`vobench.synth.shading`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vobench.synth.raycast import SurfaceHits
from vobench.synth.shading import Materials, materials, sample_shadow_map, view_geometry
from vobench.synth.textures import fbm
from vobench.synth.world import LAMP_HEAD, World

__all__ = ["SurfaceShading", "radiance", "low_beam_intensity"]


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


@dataclass(frozen=True, eq=False)
class SurfaceShading:
    """What every pixel of a traced frame looks like before any light falls on it, shared by the
    renders of one route under every condition: the view geometry (``dist``, ``unit``,
    ``cos_inc``, ``fp``: :func:`~vobench.synth.shading.view_geometry`) and the dry
    :class:`~vobench.synth.shading.Materials` (lit windows for the route's ``lit_fraction``)."""

    dist: np.ndarray
    unit: np.ndarray
    cos_inc: np.ndarray
    fp: np.ndarray
    mat: Materials

    @classmethod
    def of(cls, world: World, hits: SurfaceHits, pixel_angle: float, lit_fraction: float) -> SurfaceShading:
        probe = _Probe(pixel_angle=pixel_angle, wet=0.0, window_lit_fraction=lit_fraction)
        dist, unit, cos_inc, fp = view_geometry(hits, probe)
        return cls(dist, unit, cos_inc, fp, materials(world, hits, probe, fp))


@dataclass(frozen=True)
class _Probe:
    """The three lighting fields the materials read (they do not depend on the light itself)."""

    pixel_angle: float
    wet: float
    window_lit_fraction: float


#: Wet porous surfaces (asphalt, paving) lose ~45 % of their diffuse albedo: water fills the pores.
_WET_DARKENING = 0.45


def radiance(world: World, hits: SurfaceHits, lighting, ego_pose=None, smap=None, reflection=None,
             shading: SurfaceShading | None = None) -> np.ndarray:
    """Linear scene radiance ``(H, W, 3)`` float32 of a traced frame under ``lighting``.

    The steps, in order (each a function below): view geometry and pixel footprints, materials,
    sun + sky irradiance, street lamps, headlights, reflected light plus emission (lit windows,
    other cars' head and tail lamps) and glowing lamp heads, glass and wet-ground reflections,
    sky pixels, fog.

    Args:
        world: the scene (at this frame's time: traffic boxes included).
        hits: :func:`trace` output.
        lighting: a :class:`vobench.synth.conditions.Lighting`.
        ego_pose: ``(4, 4)`` world <- ego at this frame (headlights are mounted on the ego).
        smap: :func:`shadow_map` for ``lighting.sun_dir`` (None: no sun shadows).
        reflection: optional ``(H, W, 3)`` radiance seen in the mirror direction (wet road).
        shading: the frame's :class:`SurfaceShading` when it was computed already (it is the
            same under every condition); None computes it.
    """
    h, w = hits.shape
    n = h * w
    surf = hits.surface
    if shading is None:
        shading = SurfaceShading.of(world, hits, lighting.pixel_angle, lighting.window_lit_fraction)
    dist, unit, cos_inc, fp, mat = shading.dist, shading.unit, shading.cos_inc, shading.fp, shading.mat
    albedo = mat.albedo
    if lighting.wet > 0 and mat.ground.size:
        albedo = albedo.copy()
        albedo[mat.ground] *= np.float32(1.0 - _WET_DARKENING * lighting.wet)
    irr = _sun_sky_irradiance(hits, lighting, smap, mat.ground)
    solid_idx = np.flatnonzero(surf >= 0)
    lamps_on = lighting.lamp_intensity > 0 and len(world.lamps)
    headlights_on = lighting.headlights and ego_pose is not None
    if lamps_on or headlights_on:
        pts = _SolidPoints.of(hits, solid_idx)
    if lamps_on:
        irr[solid_idx] += _lamp_irradiance(world, hits, lighting, pts)
    if headlights_on:
        irr[solid_idx] += _headlight_irradiance(hits, lighting, ego_pose, pts)
    out = albedo * irr + mat.emission * np.float32(lighting.emission_scale)
    if lighting.car_lights and world.velocity is not None:
        _car_lamps(out, world, hits, lighting, fp)
    if lighting.lamp_intensity > 0:
        _glowing_lamp_heads(out, mat.kind, hits.normals, lighting)
    # specular reflection: glass always (sky mirror), wet ground in rain (Fresnel, Schlick)
    cos_v = np.clip(cos_inc, 0, 1)
    fresnel = (0.02 + 0.98 * (1 - cos_v) ** 5).astype(np.float32)
    if mat.boxes.size:
        _glass_reflection(out, mat, unit, hits.normals, fresnel, lighting)
    if lighting.wet > 0 and mat.ground.size:
        _wet_ground_reflection(out, world, hits, lighting, mat, unit, fp, fresnel, reflection, n)
    s = np.flatnonzero(surf < 0)
    if s.size:
        out[s] = _sky(lighting, unit[s])
    if np.isfinite(lighting.fog_distance):
        out = _aerial_perspective(out, dist, surf, lighting)
    return out.reshape(h, w, 3)


def _band(x, width, lo: float, hi: float) -> np.ndarray:
    """Box-filtered coverage (float32) of ``[lo, hi]`` by pixels of footprint ``width`` centred at ``x``."""
    w = np.maximum(np.asarray(width, dtype=np.float32), np.float32(1e-6))
    return (np.clip(np.minimum(x + w / 2, hi) - np.maximum(x - w / 2, lo), 0.0, None) / w).astype(np.float32)


def _car_lamps(out, world: World, hits: SurfaceHits, lighting, fp) -> None:
    """Head lamps (front face) and tail lamps (rear face) of the moving cars, in place: two lamps
    0.08-0.38 m in from each side, 0.55-0.75 m high in front (warm white, :attr:`car_lamp`) and
    0.05-0.35 m in, 0.75-0.95 m high at the rear (red, :attr:`tail_lamp`), box-filtered over each
    pixel's footprint so a distant lamp covers a fraction of its pixel."""
    code = hits.surface - 1
    k = np.where(code >= 0, code // 3, 0)
    face = code % 3
    moving = np.zeros(len(world.boxes), bool)
    moving[: len(world.velocity)] = np.any(world.velocity != 0.0, axis=1)
    sel = np.flatnonzero((code >= 0) & (face < 2) & moving[k])
    if sel.size == 0:
        return
    kb, fb = k[sel], face[sel]
    vel = world.velocity[kb]
    axis = np.argmax(np.abs(vel), axis=1)
    sel_face = fb == axis  # the pixel is on the front or rear face
    sel, kb, fb, vel, axis = sel[sel_face], kb[sel_face], fb[sel_face], vel[sel_face], axis[sel_face]
    if sel.size == 0:
        return
    nrm = hits.normals[sel]
    front = np.take_along_axis(nrm, axis[:, None], 1)[:, 0] * np.take_along_axis(vel, axis[:, None], 1)[:, 0] > 0
    box = world.boxes[kb]
    p = hits.points[sel]
    across_axis = 1 - axis  # the face's horizontal coordinate
    x = np.take_along_axis(p, across_axis[:, None], 1)[:, 0]
    lo = np.take_along_axis(box, across_axis[:, None], 1)[:, 0]
    hi = np.take_along_axis(box, (across_axis + 3)[:, None], 1)[:, 0]
    edge = np.minimum(x - lo, hi - x).astype(np.float32)  # distance in from the nearer side (m)
    z = p[:, 2].astype(np.float32)
    f = fp[sel].astype(np.float32)
    head = _band(edge, f, 0.08, 0.38) * _band(z, f, 0.55, 0.75)
    tail = _band(edge, f, 0.05, 0.35) * _band(z, f, 0.75, 0.95)
    white, red = np.array([1.0, 0.95, 0.85], np.float32), np.array([1.0, 0.04, 0.02], np.float32)
    lamp = np.where(front[:, None], (np.float32(lighting.car_lamp) * head)[:, None] * white,
                    (np.float32(lighting.tail_lamp) * tail)[:, None] * red)
    out[sel] += lamp.astype(np.float32)


def _sun_sky_irradiance(hits: SurfaceHits, lighting, smap, g) -> np.ndarray:
    """``(n, 3)`` float32 irradiance from the sun (shadowed on the ground by ``smap``) and the sky dome."""
    n = hits.surface.shape[0]
    nrm = hits.normals
    irr = np.zeros((n, 3), np.float32)
    if lighting.sun > 0:
        ndl = np.clip(nrm @ lighting.sun_dir.astype(np.float32), 0, None)
        if smap is not None and g.size:
            ndl[g] *= sample_shadow_map(smap, hits.points[g, :2])
        irr += (lighting.sun * ndl)[:, None] * lighting.sun_colour[None]
    sky_w = (0.55 + 0.45 * nrm[:, 2]).astype(np.float32)
    irr += lighting.sky * sky_w[:, None] * lighting.sky_colour[None]
    return irr


@dataclass
class _SolidPoints:
    """The solid pixels' points relative to the camera centre and their normals, as float32
    components (light transport needs ~1e-4 relative precision only)."""

    px: np.ndarray
    py: np.ndarray
    pz: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    nz: np.ndarray

    @classmethod
    def of(cls, hits: SurfaceHits, solid_idx) -> _SolidPoints:
        rel = (hits.points[solid_idx] - hits.centre).astype(np.float32)
        nrm_s = hits.normals[solid_idx]
        return cls(rel[:, 0], rel[:, 1], rel[:, 2], nrm_s[:, 0], nrm_s[:, 1], nrm_s[:, 2])


_LAMP_FLAT_COS_INV = 1.0 / np.cos(np.radians(75.0))


def _lamp_irradiance(world: World, hits: SurfaceHits, lighting, pts: _SolidPoints) -> np.ndarray:
    """``(n_solid, 3)`` irradiance of the street lamps: point lights of a full cut-off luminaire's
    wide distribution (the peak intensity from the nadir out to ~75 deg, where road luminaires put
    their batwing maximum, falling to zero at the horizontal: no light above it), inverse square."""
    px, py, pz, nx, ny, nz = pts.px, pts.py, pts.pz, pts.nx, pts.ny, pts.nz
    e = np.zeros(px.shape[0], np.float32)
    # lamps farther than ~45 m add < 1 % of a near lamp's light: use the 10 nearest
    near = np.argsort(np.linalg.norm(world.lamps[:, :2] - hits.centre[:2], axis=1), kind="stable")[:10]
    for lp in (world.lamps[near] - hits.centre).astype(np.float32):
        dx, dy, dz = lp[0] - px, lp[1] - py, lp[2] - pz
        r2 = np.maximum(dx * dx + dy * dy + dz * dz, np.float32(0.25))
        inv_r = 1.0 / np.sqrt(r2)
        cos_n = np.maximum((dx * nx + dy * ny + dz * nz) * inv_r, 0)
        lobe = np.minimum(np.maximum(dz * inv_r, 0) * np.float32(_LAMP_FLAT_COS_INV), 1)  # min(1, cos / cos 75deg)
        e += lobe * cos_n * inv_r * inv_r
    return (np.float32(lighting.lamp_intensity) * e)[:, None] * lighting.lamp_colour[None]


#: Low-beam photometry (ECE R112): the cut-off 0.57 deg below the horizontal, sharp over ~0.2 deg (<= 625 cd at HV);
#: the beam's peak ~1.5 deg down, falling to ~5 % of it in the near field; full width +-10 deg,
#: fading over another ~12 deg to each side.
_CUTOFF_DEG, _CUTOFF_SOFT_DEG = 0.57, 0.1
_PEAK_DOWN_DEG, _PEAK_SPREAD_DEG, _NEAR_FLOOR = 1.5, 3.5, 0.05
_HALF_WIDTH_DEG, _SIDE_FADE_DEG = 10.0, 12.0


def low_beam_intensity(down_deg, side_deg, peak: float, glare: float):
    """Intensity of one low-beam lamp (same units as ``peak``) toward directions ``down_deg``
    below the lamp's horizontal and ``side_deg`` to its side (arrays, degrees)."""
    down = np.asarray(down_deg, dtype=np.float32)
    side = np.abs(np.asarray(side_deg, dtype=np.float32))
    below = peak * (_NEAR_FLOOR + (1 - _NEAR_FLOOR) * np.exp(-(((down - _PEAK_DOWN_DEG) / _PEAK_SPREAD_DEG) ** 2)))
    width = np.where(side <= _HALF_WIDTH_DEG, 1.0, np.exp(-(((side - _HALF_WIDTH_DEG) / _SIDE_FADE_DEG) ** 2)))
    cut = 0.5 + 0.5 * np.tanh((down - _CUTOFF_DEG) / (2 * _CUTOFF_SOFT_DEG))  # a logistic step
    return ((glare + (below - glare) * cut) * width).astype(np.float32)


def _headlight_irradiance(hits: SurfaceHits, lighting, ego_pose, pts: _SolidPoints) -> np.ndarray:
    """``(n_solid, 3)`` irradiance of the ego's two low beams (:func:`low_beam_intensity`),
    mounted 0.7 m high, 3.7 m ahead of the rear axle, 0.75 m either side."""
    px, py, pz, nx, ny, nz = pts.px, pts.py, pts.pz, pts.nx, pts.ny, pts.nz
    T = np.asarray(ego_pose)
    r = T[:3, :3].astype(np.float32)
    e = np.zeros(px.shape[0], np.float32)
    for side in (-0.75, 0.75):
        src = (T[:3, :3] @ np.array([3.7, side, 0.7]) + T[:3, 3] - hits.centre).astype(np.float32)
        dx, dy, dz = px - src[0], py - src[1], pz - src[2]
        r2 = np.maximum(dx * dx + dy * dy + dz * dz, np.float32(0.25))
        inv_r = 1.0 / np.sqrt(r2)
        # the direction in the ego frame: forward x, left y, up z
        fx = (dx * r[0, 0] + dy * r[1, 0] + dz * r[2, 0]) * inv_r
        fy = (dx * r[0, 1] + dy * r[1, 1] + dz * r[2, 1]) * inv_r
        fz = (dx * r[0, 2] + dy * r[1, 2] + dz * r[2, 2]) * inv_r
        down = np.degrees(np.arctan2(-fz, np.hypot(fx, fy)))
        aside = np.degrees(np.arctan2(fy, fx))
        intensity = low_beam_intensity(down, aside, lighting.headlight_peak, lighting.headlight_glare) * (fx > 0)
        cos_n = np.maximum(-(dx * nx + dy * ny + dz * nz) * inv_r, 0)
        e += intensity * cos_n * inv_r * inv_r
    return e[:, None] * np.array([1.0, 0.97, 0.9], np.float32)


def _glowing_lamp_heads(out, kind, nrm, lighting) -> None:
    """Lamp heads glow downwards (in place on ``out``)."""
    lamp_pix = kind == LAMP_HEAD
    out[lamp_pix & (nrm[:, 2] < -0.5)] = lighting.lamp_colour * lighting.lamp_glow
    out[lamp_pix & (nrm[:, 2] >= -0.5)] *= 0.5


def _glass_reflection(out, mat: Materials, unit, nrm, fresnel, lighting) -> None:
    """Glass mirrors the sky gradient (clouds and sun are not worth their cost here); in place."""
    b, glass = mat.boxes, mat.glass
    up = np.clip(unit[b, 2] - 2 * np.sum(unit[b] * nrm[b], axis=1) * nrm[b, 2], 0, 1)[:, None] ** 0.5
    sky_refl = lighting.sky_horizon[None] * (1 - up) + lighting.sky_zenith[None] * up
    out[b] += (glass[b] * np.maximum(fresnel[b], 0.06))[:, None] * sky_refl * 0.5


def _wet_ground_reflection(out, world: World, hits: SurfaceHits, lighting, mat: Materials, unit, fp, fresnel,
                           reflection, n: int) -> None:
    """Wet ground in rain: the mirrored scene (or sky) weighted by Fresnel and puddles, and each
    near lamp's glossy highlight (Blinn-Phong lobe); in place."""
    g = mat.ground
    gm = mat.road[g] | True
    if reflection is not None:
        refl = reflection.reshape(n, 3)[g]
    else:
        mirror = unit[g] * np.array([1, 1, -1], np.float32)
        refl = _sky(lighting, mirror)
    puddle = fbm(hits.points[g, 0], hits.points[g, 1], fp[g], world.seed + 43, 4.0, 2)
    wetness = lighting.wet * np.clip(0.35 + 1.6 * (puddle - 0.45), 0.25, 1.0)
    out[g] += ((fresnel[g] * wetness * gm)[:, None] * refl).astype(np.float32)
    if lighting.lamp_intensity > 0 and len(world.lamps):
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


def _aerial_perspective(out, dist, surf, lighting) -> np.ndarray:
    """Fog extinction and in-scatter over the pixels' ranges (the sky keeps a floor of transmittance)."""
    trans = np.exp(-np.where(np.isfinite(dist), dist, 1e5) / lighting.fog_distance).astype(np.float32)
    sky_part = surf < 0
    trans[sky_part] = np.maximum(trans[sky_part], lighting.sky_fog_floor)
    return out * trans[:, None] + lighting.fog_colour[None] * (1 - trans)[:, None]
