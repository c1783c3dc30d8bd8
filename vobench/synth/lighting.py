"""Light transport of a traced frame (:func:`radiance`): sun and sky with shadows, street lamps,
headlights, emission, glass and wet-road reflections, the sky itself and fog. The materials it
lights come from :mod:`vobench.synth.shading`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from vobench.synth.raycast import SurfaceHits
from vobench.synth.shading import Materials, materials, sample_shadow_map, view_geometry
from vobench.synth.textures import fbm
from vobench.synth.world import LAMP_HEAD, World

__all__ = ["SurfaceShading", "radiance", "low_beam_intensity"]


def _sky(lighting, dirs) -> np.ndarray:
    """Sky radiance (n, 3) in unit world directions ``dirs`` (n, 3) float32."""
    sky = np.empty((dirs.shape[0], 3), np.float32)
    _sky_gradient_kernel(np.ascontiguousarray(dirs, dtype=np.float32), lighting.sky_horizon, lighting.sky_zenith,
                         sky, None)
    if lighting.cloud_cover > 0:
        up = np.clip(dirs[:, 2], -1.0, 1.0).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            q = dirs[:, :2] / np.maximum(up[:, None], 0.03) * 1000.0
        cl = fbm(q[:, 0], q[:, 1], np.full(len(q), 20.0), lighting.seed + 41, 900.0, 3)
        cloud = np.clip((cl - (1 - lighting.cloud_cover)) * 3.0, 0, 1) * (up > 0)
        sky = sky * (1 - cloud[:, None]) + lighting.cloud_colour[None] * cloud[:, None]
    if lighting.sun > 0:
        cosang = dirs @ lighting.sun_dir
        halo = np.exp((cosang - 1.0) * 300.0).astype(np.float32) * 3.0 + (cosang > 0.99996) * 400.0
        sky = sky + halo[:, None] * lighting.sun_colour[None] * np.float32(lighting.sun)
    return sky.astype(np.float32, copy=False)


@njit(cache=True, error_model="numpy")
def _sky_gradient_kernel(dirs, horizon, zenith, sky, surface):
    """``sky = horizon * (1 - t) + zenith * t`` with ``t = sqrt(clip(up, 0, 1))``, ``up`` the
    direction's z (float32, numpy's operation order); only where ``surface < 0`` (the sky) unless
    ``surface`` is None."""
    for i in range(dirs.shape[0]):
        if surface is not None and surface[i] >= 0:
            continue
        t = np.sqrt(_clip01(dirs[i, 2]))
        for c in range(3):
            sky[i, c] = horizon[c] * (np.float32(1.0) - t) + zenith[c] * t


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
    _memo: dict = field(default_factory=dict, repr=False)

    @classmethod
    def of(cls, world: World, hits: SurfaceHits, pixel_angle: float, lit_fraction: float) -> SurfaceShading:
        probe = _Probe(pixel_angle=pixel_angle, wet=0.0, window_lit_fraction=lit_fraction)
        dist, unit, cos_inc, fp = view_geometry(hits, probe)
        return cls(dist, unit, cos_inc, fp, materials(world, hits, probe, fp))

    def shared(self, key, make):
        """``make()`` the first time ``key`` is asked for, then the same object: a term of the light
        transport that does not depend on the light (Fresnel factors, the puddles, the headlight
        beams' geometry, the other cars' lamps), computed once for every condition a frame is rendered
        under."""
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]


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
    wet_ground = lighting.wet > 0 and mat.ground.size > 0
    irr = _sun_sky_irradiance(hits, lighting, smap, mat.ground)
    lamps_on = lighting.lamp_intensity > 0 and len(world.lamps)
    headlights_on = lighting.headlights and ego_pose is not None
    if lamps_on or headlights_on:
        solid_idx, pts = shading.shared("solid", lambda: _SolidPoints.of(hits))
        # irr[solid] += lamps, then += headlights (two float32 additions per pixel, in that order)
        e_lamp = _lamp_irradiance(world, hits, lighting, pts) if lamps_on else None
        e_head = None
        if headlights_on:
            pose = np.asarray(ego_pose, dtype=np.float64)
            beams = shading.shared(("beams", pose.tobytes()), lambda: _beam_geometry(hits, pose, pts))
            e_head = _headlight_irradiance(lighting, beams, pts.px.shape[0])
        _add_point_lights(irr, solid_idx, e_lamp, np.float32(lighting.lamp_intensity), lighting.lamp_colour,
                          e_head, _HEADLIGHT_COLOUR)
    out = np.empty_like(irr)
    # wet porous ground is darker: its albedo times one float32 factor, then lit
    _reflect_kernel(mat.albedo, irr, mat.emission, np.float32(lighting.emission_scale), surf, wet_ground,
                    np.float32(1.0 - _WET_DARKENING * lighting.wet), out)
    if lighting.car_lights and world.velocity is not None:
        _car_lamps(out, shading.shared("car_lamps", lambda: _car_lamp_geometry(world, hits, fp)), lighting)
    if lighting.lamp_intensity > 0:
        _glowing_lamp_heads(out, mat.kind, hits.normals, lighting)
    # specular reflection: glass always (sky mirror), wet ground in rain (Fresnel, Schlick)
    fresnel = shading.shared("fresnel", lambda: (0.02 + 0.98 * (1 - np.clip(cos_inc, 0, 1)) ** 5).astype(np.float32))
    if mat.boxes.size:
        _glass_reflection(out, mat, unit, hits.normals, fresnel, lighting)
    if wet_ground:
        # puddles: where the ground holds water (a texture of the ground, the same in every wet condition)
        puddle = shading.shared("puddle", lambda: fbm(hits.points[mat.ground, 0], hits.points[mat.ground, 1],
                                                      fp[mat.ground], world.seed + 43, 4.0, 2))
        _wet_ground_reflection(out, world, hits, lighting, mat, unit, puddle, fresnel, reflection, n)
    if lighting.cloud_cover > 0 or lighting.sun > 0:
        s = np.flatnonzero(surf < 0)
        if s.size:
            out[s] = _sky(lighting, unit[s])
    else:  # the sky is its gradient alone: written in place
        _sky_gradient_kernel(unit, lighting.sky_horizon, lighting.sky_zenith, out, surf)
    if np.isfinite(lighting.fog_distance):
        out = _aerial_perspective(out, dist, surf, lighting)
    return out.reshape(h, w, 3)


@njit(cache=True, error_model="numpy")
def _reflect_kernel(albedo, irr, emission, emission_scale, surface, darken, wet_factor, out):
    """``out = a * irr + emission * emission_scale`` (float32, ``(n, 3)``), ``a`` the albedo, times
    ``wet_factor`` on the ground (``surface == 0``) when ``darken``."""
    for i in range(out.shape[0]):
        wet = darken and surface[i] == 0
        for c in range(3):
            a = albedo[i, c] * wet_factor if wet else albedo[i, c]
            out[i, c] = a * irr[i, c] + emission[i, c] * emission_scale


def _band(x, width, lo: float, hi: float) -> np.ndarray:
    """Box-filtered coverage (float32) of ``[lo, hi]`` by pixels of footprint ``width`` centred at ``x``."""
    w = np.maximum(np.asarray(width, dtype=np.float32), np.float32(1e-6))
    return (np.clip(np.minimum(x + w / 2, hi) - np.maximum(x - w / 2, lo), 0.0, None) / w).astype(np.float32)


def _car_lamps(out, lamps, lighting) -> None:
    """Head lamps (front face, warm white, :attr:`car_lamp`) and tail lamps (rear face, red,
    :attr:`tail_lamp`) of the moving cars, in place, over their :func:`_car_lamp_geometry`."""
    if lamps is None:
        return
    sel, front, head, tail = lamps
    white, red = np.array([1.0, 0.95, 0.85], np.float32), np.array([1.0, 0.04, 0.02], np.float32)
    lamp = np.where(front[:, None], (np.float32(lighting.car_lamp) * head)[:, None] * white,
                    (np.float32(lighting.tail_lamp) * tail)[:, None] * red)
    out[sel] += lamp.astype(np.float32)


def _car_lamp_geometry(world: World, hits: SurfaceHits, fp):
    """Where the moving cars' lamps are in a frame: ``(pixels on a front or rear face (m,), whether it
    is the front (m,), head-lamp and tail-lamp coverage (m,) float32)``, None without such pixels.
    Two lamps a side: 0.08-0.38 m in from each side, 0.55-0.75 m high in front, 0.05-0.35 m in and
    0.75-0.95 m high at the rear, box-filtered over each pixel's footprint so a distant lamp covers a
    fraction of its pixel. The same under every condition (only the lamps' luminance differs)."""
    moving = np.zeros(len(world.boxes), bool)
    moving[: len(world.velocity)] = np.any(world.velocity != 0.0, axis=1)
    box_axis = np.zeros(len(world.boxes), np.int64)
    box_axis[: len(world.velocity)] = np.argmax(np.abs(world.velocity), axis=1)  # the axis it drives along
    sel = np.empty(hits.surface.shape[0], np.int64)
    sel = sel[: _car_face_pixels(hits.surface, moving, box_axis, sel)]  # pixels on front or rear faces
    if sel.size == 0:
        return None
    kb = (hits.surface[sel] - 1) // 3
    vel, axis = world.velocity[kb], box_axis[kb]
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
    return sel, front, head, tail


@njit(cache=True, error_model="numpy")
def _car_face_pixels(surface, moving, box_axis, sel):
    """Pixels (in order) on the front or rear face of a moving box: a side face (0: x, 1: y) normal
    to the axis it drives along. Writes them to ``sel``; returns their count."""
    m = 0
    for i in range(surface.shape[0]):
        code = surface[i] - 1
        if code < 0:
            continue
        k, face = code // 3, code % 3
        if face < 2 and moving[k] and face == box_axis[k]:
            sel[m] = i
            m += 1
    return m


def _sun_sky_irradiance(hits: SurfaceHits, lighting, smap, g) -> np.ndarray:
    """``(n, 3)`` float32 irradiance from the sun (shadowed on the ground by ``smap``) and the sky dome."""
    n = hits.surface.shape[0]
    nrm = hits.normals
    irr = np.empty((n, 3), np.float32)
    ndl = None
    if lighting.sun > 0:
        ndl = np.clip(nrm @ lighting.sun_dir.astype(np.float32), 0, None)
        if smap is not None and g.size:
            ndl[g] *= sample_shadow_map(smap, hits.points[g, :2])
    _sun_sky_kernel(nrm, ndl, np.float32(lighting.sun), lighting.sun_colour, np.float32(lighting.sky),
                    lighting.sky_colour, irr)
    return irr


@njit(cache=True, error_model="numpy")
def _sun_sky_kernel(nrm, ndl, sun, sun_colour, sky, sky_colour, irr):
    """``irr = (sun * ndl) * sun_colour + (sky * (0.55 + 0.45 n_z)) * sky_colour`` (no sun term
    when ``ndl`` is None), added to zero in that order as numpy's ``irr +=`` does (float32)."""
    for i in range(nrm.shape[0]):
        sky_w = sky * (np.float32(0.55) + np.float32(0.45) * nrm[i, 2])
        for c in range(3):
            v = np.float32(0.0)
            if ndl is not None:
                v = v + (sun * ndl[i]) * sun_colour[c]
            irr[i, c] = v + sky_w * sky_colour[c]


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
    def of(cls, hits: SurfaceHits) -> tuple:
        """``(indices of the solid pixels (surface >= 0), their _SolidPoints)``."""
        solid_idx = np.flatnonzero(hits.surface >= 0)
        comp = np.empty((6, solid_idx.shape[0]), np.float32)
        _solid_points_kernel(hits.points, hits.centre, hits.normals, solid_idx, comp)
        return solid_idx, cls(*comp)


@njit(cache=True, error_model="numpy")
def _solid_points_kernel(points, centre, normals, idx, comp):
    """``comp[0:3]``: float32 of ``points[idx] - centre`` (subtracted in float64), ``comp[3:6]`` the normals."""
    for j in range(idx.shape[0]):
        i = idx[j]
        for a in range(3):
            comp[a, j] = np.float32(points[i, a] - centre[a])
            comp[3 + a, j] = normals[i, a]


_LAMP_FLAT_COS_INV = 1.0 / np.cos(np.radians(75.0))
_HEADLIGHT_COLOUR = np.array([1.0, 0.97, 0.9], np.float32)


def _lamp_irradiance(world: World, hits: SurfaceHits, lighting, pts: _SolidPoints) -> np.ndarray:
    """``(n_solid,)`` float32 irradiance of the street lamps per unit of ``lighting.lamp_intensity``
    (the caller scales it and gives it the lamps' colour): point lights of a full cut-off
    luminaire's wide distribution (the peak intensity from the nadir out to ~75 deg, where road
    luminaires put their batwing maximum, falling to zero at the horizontal: no light above it),
    inverse square."""
    e = np.zeros(pts.px.shape[0], np.float32)
    # lamps farther than ~45 m add < 1 % of a near lamp's light: use the 10 nearest
    near = np.argsort(np.linalg.norm(world.lamps[:, :2] - hits.centre[:2], axis=1), kind="stable")[:10]
    _lamp_kernel((world.lamps[near] - hits.centre).astype(np.float32), pts.px, pts.py, pts.pz, pts.nx, pts.ny,
                 pts.nz, e)
    return e


@njit(cache=True, error_model="numpy")
def _lamp_kernel(lamps, px, py, pz, nx, ny, nz, e):
    """``e += lobe * cos_n / r^2`` over ``lamps`` (float32, relative to the camera centre), lamp by
    lamp in numpy's float32 operation order."""
    flat = np.float32(_LAMP_FLAT_COS_INV)
    for m in range(lamps.shape[0]):  # lamp by lamp: the pixel loop vectorises
        lx, ly, lz = lamps[m, 0], lamps[m, 1], lamps[m, 2]
        for j in range(px.shape[0]):
            dx, dy, dz = lx - px[j], ly - py[j], lz - pz[j]
            r2 = max((dx * dx + dy * dy) + dz * dz, np.float32(0.25))
            inv_r = np.float32(1.0) / np.sqrt(r2)
            cos_n = max(((dx * nx[j] + dy * ny[j]) + dz * nz[j]) * inv_r, np.float32(0.0))
            lobe = min(max(dz * inv_r, np.float32(0.0)) * flat, np.float32(1.0))  # min(1, cos / cos 75deg)
            e[j] = e[j] + lobe * cos_n * inv_r * inv_r
    return e


@njit(cache=True, error_model="numpy")
def _add_point_lights(irr, idx, e_lamp, lamp_intensity, lamp_colour, e_head, head_colour):
    """``irr[idx] += (lamp_intensity * e_lamp) * lamp_colour``, then ``irr[idx] += e_head * head_colour``
    (either may be None)."""
    for j in range(idx.shape[0]):
        i = idx[j]
        for c in range(3):
            v = irr[i, c]
            if e_lamp is not None:
                v = v + (lamp_intensity * e_lamp[j]) * lamp_colour[c]
            if e_head is not None:
                v = v + e_head[j] * head_colour[c]
            irr[i, c] = v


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


def _beam_geometry(hits: SurfaceHits, ego_pose, pts: _SolidPoints) -> list:
    """Per low beam of the ego (left, then right: mounted 0.7 m high, 3.7 m ahead of the rear axle,
    0.75 m either side), the solid points it reaches (ahead of the lamp, on a surface facing it;
    elsewhere its term is zero): ``(indices into pts (m,), degrees below the lamp's horizontal,
    degrees to its side, cosine on the surface, 1 / distance (m))``, float32. The same under every
    condition: only the beam's intensity differs (:func:`_headlight_irradiance`)."""
    px, py, pz, nx, ny, nz = pts.px, pts.py, pts.pz, pts.nx, pts.ny, pts.nz
    T = np.asarray(ego_pose)
    r = T[:3, :3].astype(np.float32)
    beams = []
    for side in (-0.75, 0.75):
        geo = np.empty((5, px.shape[0]), np.float32)
        idx = np.empty(px.shape[0], np.int64)
        src = (T[:3, :3] @ np.array([3.7, side, 0.7]) + T[:3, 3] - hits.centre).astype(np.float32)
        m = _beam_geometry_kernel(src, r, px, py, pz, nx, ny, nz, geo, idx)
        fx, fy, fz = geo[0, :m], geo[1, :m], geo[2, :m]
        down = np.degrees(np.arctan2(-fz, np.hypot(fx, fy)))
        aside = np.degrees(np.arctan2(fy, fx))
        beams.append((idx[:m], down, aside, geo[3, :m], geo[4, :m]))
    return beams


def _headlight_irradiance(lighting, beams, n_solid: int) -> np.ndarray:
    """``(n_solid,)`` float32 irradiance of the ego's two low beams (:func:`low_beam_intensity`) of
    ``lighting``'s peak and glare over their :func:`_beam_geometry` (the caller gives it the lamps'
    colour, :data:`_HEADLIGHT_COLOUR`)."""
    e = np.zeros(n_solid, np.float32)
    for idx, down, aside, cos_n, inv_r in beams:
        intensity = low_beam_intensity(down, aside, lighting.headlight_peak, lighting.headlight_glare)
        _beam_add_kernel(e, idx, intensity, cos_n, inv_r)
    return e


@njit(cache=True, error_model="numpy")
def _beam_geometry_kernel(src, r, px, py, pz, nx, ny, nz, geo, idx):
    """Direction from a lamp at ``src`` in the ego frame (forward, left, up: ``geo[0:3]``), the
    cosine on the lit surface (``geo[3]``) and ``1 / r`` (``geo[4]``) of the points a low beam
    reaches (ahead of the lamp, facing it), compacted; their indices in ``idx``; returns their
    count. float32 in numpy's operation order."""
    m = 0
    for j in range(px.shape[0]):
        dx, dy, dz = px[j] - src[0], py[j] - src[1], pz[j] - src[2]
        r2 = max((dx * dx + dy * dy) + dz * dz, np.float32(0.25))
        inv_r = np.float32(1.0) / np.sqrt(r2)
        fx = ((dx * r[0, 0] + dy * r[1, 0]) + dz * r[2, 0]) * inv_r
        cos_n = max(-((dx * nx[j] + dy * ny[j]) + dz * nz[j]) * inv_r, np.float32(0.0))
        if not (fx > 0) or cos_n == 0:
            continue  # no light: the intensity is zero behind the lamp, the cosine on a back face
        geo[0, m] = fx
        geo[1, m] = ((dx * r[0, 1] + dy * r[1, 1]) + dz * r[2, 1]) * inv_r
        geo[2, m] = ((dx * r[0, 2] + dy * r[1, 2]) + dz * r[2, 2]) * inv_r
        geo[3, m] = cos_n
        geo[4, m] = inv_r
        idx[m] = j
        m += 1
    return m


@njit(cache=True, error_model="numpy")
def _beam_add_kernel(e, idx, intensity, cos_n, inv_r):
    """``e[idx] += intensity * cos_n * inv_r * inv_r`` (float32, left to right)."""
    for k in range(idx.shape[0]):
        j = idx[k]
        e[j] = e[j] + intensity[k] * cos_n[k] * inv_r[k] * inv_r[k]


def _glowing_lamp_heads(out, kind, nrm, lighting) -> None:
    """Lamp heads glow downwards (in place on ``out``)."""
    _lamp_heads_kernel(out, kind, nrm, lighting.lamp_colour * lighting.lamp_glow)


@njit(cache=True, error_model="numpy")
def _lamp_heads_kernel(out, kind, nrm, glow):
    """Lamp-head pixels: ``glow`` where they face down (n_z < -0.5), half their light elsewhere."""
    for i in range(out.shape[0]):
        if kind[i] != LAMP_HEAD:
            continue
        if nrm[i, 2] < np.float32(-0.5):
            for c in range(3):
                out[i, c] = glow[c]
        elif nrm[i, 2] >= np.float32(-0.5):
            for c in range(3):
                out[i, c] = out[i, c] * np.float32(0.5)


def _glass_reflection(out, mat: Materials, unit, nrm, fresnel, lighting) -> None:
    """Glass mirrors the sky gradient (clouds and sun are not worth their cost here); in place."""
    _glass_kernel(out, mat.boxes, mat.glass, unit, nrm, fresnel, lighting.sky_horizon, lighting.sky_zenith)


@njit(cache=True, error_model="numpy")
def _glass_kernel(out, b, glass, unit, nrm, fresnel, horizon, zenith):
    """The sky gradient mirrored by the glass of box pixels ``b``, added to ``out`` (float32 in
    numpy's operation order: the mirrored ray's up component, its square root, the gradient,
    ``glass * max(fresnel, 0.06) * sky * 0.5``)."""
    for j in range(b.shape[0]):
        i = b[j]
        dot = (unit[i, 0] * nrm[i, 0] + unit[i, 1] * nrm[i, 1]) + unit[i, 2] * nrm[i, 2]
        up = unit[i, 2] - np.float32(2.0) * dot * nrm[i, 2]
        up = np.sqrt(_clip01(up))
        f = fresnel[i]
        wgt = glass[i] * (f if (f >= np.float32(0.06) or f != f) else np.float32(0.06))
        for c in range(3):
            sky = horizon[c] * (np.float32(1.0) - up) + zenith[c] * up
            out[i, c] = out[i, c] + wgt * sky * np.float32(0.5)


@njit(cache=True, error_model="numpy", inline="always")
def _clip01(x):
    """``np.clip(x, 0, 1)`` of a float32 (NaN stays NaN)."""
    if x < np.float32(0.0):
        return np.float32(0.0)
    if x > np.float32(1.0):
        return np.float32(1.0)
    return x


def _wet_ground_reflection(out, world: World, hits: SurfaceHits, lighting, mat: Materials, unit, puddle, fresnel,
                           reflection, n: int) -> None:
    """Wet ground in rain: the mirrored scene (or sky) weighted by Fresnel and the ``puddle`` texture
    of the ground pixels (fBm in [0, 1]), and each near lamp's glossy highlight (Blinn-Phong lobe);
    in place."""
    g = mat.ground
    if reflection is not None:
        refl, by_pixel = np.ascontiguousarray(reflection, dtype=np.float32).reshape(n, 3), True
    else:
        mirror = unit[g] * np.array([1, 1, -1], np.float32)
        refl, by_pixel = _sky(lighting, mirror), False
    wetness = lighting.wet * np.clip(0.35 + 1.6 * (puddle - 0.45), 0.25, 1.0)
    _wet_mirror_kernel(out, g, fresnel, wetness.astype(np.float32), refl, by_pixel)
    if lighting.lamp_intensity > 0 and len(world.lamps):
        near6 = np.argsort(np.linalg.norm(world.lamps[:, :2] - hits.centre[:2], axis=1), kind="stable")[:6]
        _wet_highlight_kernel(out, g, hits.points, hits.centre, unit,
                              (world.lamps[near6] - hits.centre).astype(np.float32),
                              np.float32(lighting.lamp_intensity) * wetness, lighting.lamp_colour)


@njit(cache=True, error_model="numpy")
def _wet_mirror_kernel(out, g, fresnel, wetness, refl, by_pixel):
    """``out[g] += (fresnel[g] * wetness) * refl`` (float32), ``refl`` indexed by pixel
    (``by_pixel``) or by ground pixel."""
    for k in range(g.shape[0]):
        i = g[k]
        w = fresnel[i] * wetness[k]
        r = i if by_pixel else k
        for c in range(3):
            out[i, c] = out[i, c] + w * refl[r, c]


@njit(cache=True, error_model="numpy")
def _wet_highlight_kernel(out, g, points, centre, unit, lamps, scale, colour):
    """Each lamp's glossy highlight (Blinn-Phong, ``cos_h ** 60``) on the wet ground pixels ``g``:
    ``out[g] += (scale * spec) * colour`` with ``spec = sum cos_h^60 / max(r^2, 1) * 40`` over
    ``lamps`` (float32, relative to the camera centre) in their order; numpy's float32 operation
    order. Lamp by lamp over contiguous pixel arrays, so that the pixel loop vectorises."""
    n = g.shape[0]
    p = np.empty((6, n), np.float32)  # points relative to the centre, then the view vector
    for k in range(n):
        i = g[k]
        for a in range(3):
            p[a, k] = np.float32(points[i, a] - centre[a])
            p[3 + a, k] = -unit[i, a]
    spec = np.zeros(n, np.float32)
    for m in range(lamps.shape[0]):
        lx, ly, lz = lamps[m, 0], lamps[m, 1], lamps[m, 2]
        for k in range(n):
            dx, dy, dz = lx - p[0, k], ly - p[1, k], lz - p[2, k]
            r2 = (dx * dx + dy * dy) + dz * dz
            inv_r = np.float32(1.0) / np.sqrt(r2)
            hx, hy, hz = dx * inv_r + p[3, k], dy * inv_r + p[4, k], dz * inv_r + p[5, k]
            cos_h = _clip01(hz / np.sqrt((hx * hx + hy * hy) + hz * hz))
            c2 = cos_h * cos_h
            c4 = c2 * c2
            c12 = c4 * c4 * c4  # cos_h ** 60 by repeated squaring
            c60 = c12 * c12
            c60 = c60 * c60 * c12
            spec[k] = spec[k] + c60 / max(r2, np.float32(1.0)) * np.float32(40.0)
    for k in range(n):
        i = g[k]
        w = scale[k] * spec[k]
        for c in range(3):
            out[i, c] = out[i, c] + w * colour[c]


def _aerial_perspective(out, dist, surf, lighting) -> np.ndarray:
    """Fog extinction and in-scatter over the pixels' ranges (the sky keeps a floor of
    transmittance); in place on ``out`` (n, 3), which it returns."""
    exponent = np.empty_like(dist)  # = -np.where(np.isfinite(dist), dist, 1e5) / fog_distance
    _fog_exponent_kernel(dist, float(lighting.fog_distance), exponent)
    _fog_kernel(out, np.exp(exponent), surf, np.float32(lighting.sky_fog_floor), lighting.fog_colour)
    return out


@njit(cache=True, error_model="numpy")
def _fog_exponent_kernel(dist, fog_distance, out):
    """``out = -d / fog_distance`` per pixel, ``d`` the range (m; 1e5 where it is not finite), float64."""
    for i in range(dist.shape[0]):
        d = dist[i] if np.isfinite(dist[i]) else 1e5
        out[i] = -d / fog_distance


@njit(cache=True, error_model="numpy")
def _fog_kernel(out, trans, surf, floor, fog):
    """``out * t + fog * (1 - t)`` per pixel, ``t`` the transmittance (float64 ``trans`` rounded to
    float32; at least ``floor`` on the sky)."""
    for i in range(out.shape[0]):
        t = np.float32(trans[i])
        if surf[i] < 0 and not (t >= floor or t != t):
            t = floor
        for c in range(3):
            out[i, c] = out[i, c] * t + fog[c] * (np.float32(1.0) - t)
