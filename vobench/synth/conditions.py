"""Daylight, rain and night as physics: illumination, atmosphere, weather on the lens, and the
camera itself (auto-exposure within nuScenes' 20 ms cap, motion blur over the exposure, the
lens's glare, photon and read noise, gain, full-well clipping, ADC quantisation, the ISP's
noise reduction at sensor scale, tone curve; JPEG is the writer's).

Nothing here targets a method: every effect is a property of the light, the weather or the
sensor, and applies to every camera alike. Cameras differ only by what they physically see
(the back camera has no headlights in front of it; a droplet sits on one lens and not another).

Units. Radiance as in :mod:`vobench.synth.render`: a white Lambertian surface under irradiance 1
has radiance 1; irradiance 1 is :data:`LUX_PER_UNIT` lux (bright sun), so radiance 1 is
:data:`CD_M2_PER_UNIT` cd/m2 and a point source of intensity ``I`` cd has intensity
``I / LUX_PER_UNIT`` in radiance units times m2. Every constant below cites its physical value
in those units' source quantity (lux, cd/m2, cd, seconds, electrons).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from vobench.data.base import CONDITIONS  # the one definition; re-exported here
from vobench.errors import ConfigError
from vobench.synth.randn import standard_normal_f32

__all__ = [
    "CONDITIONS",
    "LUX_PER_UNIT",
    "CD_M2_PER_UNIT",
    "Lighting",
    "SensorModel",
    "LensWeather",
    "sample_lighting",
    "lens_weather",
    "auto_exposure",
    "motion_blur",
    "rain_streaks",
    "apply_lens_weather",
    "glare",
    "expose",
]

#: Irradiance unit: 1.0 = 100,000 lux (direct sun on a surface facing it, clear sky).
LUX_PER_UNIT = 100_000.0
#: Radiance unit in cd/m2: a white Lambertian under 1 unit, L = E / pi.
CD_M2_PER_UNIT = LUX_PER_UNIT / np.pi


def lux(e: float) -> float:
    """Illuminance ``e`` (lux) in irradiance units."""
    return e / LUX_PER_UNIT


def cd_m2(lum: float) -> float:
    """Luminance ``lum`` (cd/m2) in radiance units."""
    return lum / CD_M2_PER_UNIT


def candela(i: float) -> float:
    """Luminous intensity ``i`` (cd) in radiance units x m2 (E = I cos / r^2)."""
    return i / LUX_PER_UNIT


@dataclass(frozen=True)
class Lighting:
    """Illumination, atmosphere and weather of one scene (radiances linear, float32 3-vectors).

    Point-source intensities (``lamp_intensity``, ``headlight_peak``, ``headlight_glare``) are in
    radiance units x m2 (:func:`candela`); luminances (``lamp_glow``, ``car_lamp``, ``tail_lamp``,
    ``sky_*``) in radiance units (:func:`cd_m2`); irradiances (``sun``, ``sky``) in units of
    :data:`LUX_PER_UNIT` lux.
    """

    name: str
    seed: int
    sun_dir: np.ndarray  # unit vector toward the sun
    sun: float  # direct irradiance on a surface facing the sun
    sun_colour: np.ndarray
    sky: float  # diffuse sky irradiance on an upward surface
    sky_colour: np.ndarray
    sky_zenith: np.ndarray
    sky_horizon: np.ndarray
    cloud_cover: float
    cloud_colour: np.ndarray
    fog_distance: float  # m (extinction length = meteorological visibility / 3.912)
    fog_colour: np.ndarray
    sky_fog_floor: float
    wet: float  # 0 dry .. 1 soaked
    lamp_intensity: float  # street lamp peak intensity (0 = off)
    lamp_colour: np.ndarray
    lamp_glow: float  # luminance of a lamp's lens
    headlights: bool  # the ego's low beams
    headlight_peak: float  # low-beam peak intensity (just below the cut-off)
    headlight_glare: float  # low-beam intensity above the cut-off
    car_lights: bool  # other cars' head and tail lamps
    car_lamp: float  # luminance of an oncoming car's head lamp, seen from above its cut-off
    tail_lamp: float  # luminance of a tail lamp
    window_lit_fraction: float
    emission_scale: float  # luminance of a lit window's interior (x its 0.5..1.5 variation)
    rain_rate: float  # mm/h of falling rain (0: none)
    glare_fraction: float  # share of the light the optics scatter into the PSF's heavy tail
    pixel_angle: float = 1.0 / 300.0  # rad per pixel, set per camera for texture filtering

    @property
    def raining(self) -> bool:
        return self.rain_rate > 0


def _v(*x) -> np.ndarray:
    return np.array(x, dtype=np.float32)


_OFF = dict(lamp_intensity=0.0, lamp_glow=0.0, headlights=False, headlight_peak=0.0, headlight_glare=0.0,
            car_lights=False, car_lamp=0.0, tail_lamp=0.0, window_lit_fraction=0.0, emission_scale=0.0)


def _lights_on(rng: np.random.Generator, lit_fraction: float, street_lamps: bool) -> dict:
    """The artificial lights of a dark or rainy scene."""
    return dict(
        # Street lighting: a 7.3 m luminaire of ~1.5-3 kcd peak gives 10-40 lux below it and
        # ~2-10 lux between lamps 24-36 m apart, the 7.5-20 lux average of EN 13201 / ANSI RP-8
        # urban classes; its lens (seen from below) is ~2e4-1e5 cd/m2.
        lamp_intensity=candela(float(rng.uniform(1500.0, 3000.0))) if street_lamps else 0.0,
        lamp_glow=cd_m2(float(rng.uniform(2e4, 1e5))) if street_lamps else 0.0,
        # Low beam (ECE R112 / R48): ~15-25 kcd just below the cut-off, ~13 kcd 3.7 deg down
        # (the road 10 m ahead: ~15-20 lux from the pair), <= 350-625 cd above the cut-off (B50L).
        headlights=True, headlight_peak=candela(float(rng.uniform(15000.0, 25000.0))),
        headlight_glare=candela(float(rng.uniform(250.0, 600.0))),
        # An oncoming head lamp seen from above its cut-off: ~350-600 cd over ~0.012 m2 of lens,
        # i.e. ~3e4-5e4 cd/m2; a tail lamp (ECE R7 position lamp, 4-17 cd over ~0.02 m2) ~2e2-8e2.
        car_lights=True, car_lamp=cd_m2(float(rng.uniform(3e4, 5e4))),
        tail_lamp=cd_m2(float(rng.uniform(200.0, 800.0))),
        # A lit room seen from the street through glass, blinds or curtains: ~8-40 cd/m2, i.e.
        # 10-50x the ~0.5-2 cd/m2 of a lit road (EN 13201 ME classes).
        window_lit_fraction=lit_fraction, emission_scale=cd_m2(float(rng.uniform(8.0, 40.0))),
    )


def _marshall_palmer_density(rain_rate: float) -> float:
    """Drops of diameter > 1 mm per m3 at ``rain_rate`` mm/h (Marshall-Palmer:
    N(D) = 8000 exp(-4.1 R^-0.21 D) m^-3 mm^-1)."""
    lam = 4.1 * rain_rate ** -0.21
    return 8000.0 / lam * np.exp(-lam)


def sample_lighting(condition: str, rng: np.random.Generator, night_rain: bool = False,
                    lit_fraction: float = 0.2) -> Lighting:
    """Random lighting of a scene of ``condition`` (``day``, ``rain`` or ``night``).

    Daylight: sun 12..55 deg high (so it is in view of some cameras sometimes), 100 klx direct and
    ~32 klx of sky, clear to partly cloudy, visibility ~3-6 km. Rain: overcast daylight of
    3-15 klx (CIE overcast sky: zenith 9/7 and horizon 3/7 of E/pi), 2-15 mm/h of rain, wet road,
    visibility 0.8-3 km, car lights on. Night: urban sky glow of 0.02-0.15 lux (zenith
    0.003-0.02 cd/m2, the horizon ~4x brighter), street lamps, lit windows (``lit_fraction``,
    a property of the route's city), the ego's low beams and the other cars' lamps; dry, or with
    ``night_rain`` raining on a wet road under clouds that reflect the city's light back down
    (~3x the sky glow; Kyba et al. 2011 measured up to 10x in cities).
    """
    if condition not in CONDITIONS:
        raise ConfigError(f"unknown condition {condition!r}; expected one of {', '.join(CONDITIONS)}")
    seed = int(rng.integers(1, 2**31 - 1))
    az = float(rng.uniform(0, 2 * np.pi))
    el = float(np.radians(rng.uniform(12.0, 55.0)))
    sun_dir = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    common = dict(name=condition, seed=seed, sun_dir=sun_dir, lamp_colour=_v(1.0, 0.78, 0.5))
    if condition == "day":
        cover = float(rng.uniform(0.0, 0.5))
        return Lighting(**common, **_OFF, sun=1.0, sun_colour=_v(1.0, 0.96, 0.9), sky=0.32,
                        sky_colour=_v(0.75, 0.85, 1.0), sky_zenith=_v(0.18, 0.3, 0.6), sky_horizon=_v(0.62, 0.7, 0.8),
                        cloud_cover=cover, cloud_colour=_v(0.85, 0.86, 0.88),
                        fog_distance=float(rng.uniform(3000.0, 6000.0)) / 3.912, fog_colour=_v(0.6, 0.67, 0.76),
                        sky_fog_floor=0.0, wet=0.0, rain_rate=0.0, glare_fraction=0.03)
    if condition == "rain":
        e_sky = lux(float(rng.uniform(3000.0, 15000.0)))
        grey = _v(0.92, 0.95, 1.0)
        return Lighting(**common, **_lights_on(rng, 0.0, street_lamps=False), sun=0.0, sun_colour=_v(0, 0, 0),
                        sky=e_sky, sky_colour=grey, sky_zenith=grey * np.float32(9 / 7 * e_sky),
                        sky_horizon=grey * np.float32(3 / 7 * e_sky), cloud_cover=0.0, cloud_colour=grey,
                        fog_distance=float(rng.uniform(800.0, 3000.0)) / 3.912,
                        fog_colour=grey * np.float32(0.8 * e_sky), sky_fog_floor=0.0,
                        wet=float(rng.uniform(0.7, 1.0)), rain_rate=float(rng.uniform(2.0, 15.0)), glare_fraction=0.05)
    glow = float(rng.uniform(0.02, 0.15)) * (3.0 if night_rain else 1.0)  # lux on the ground from the sky
    zenith = float(rng.uniform(0.003, 0.02)) * (3.0 if night_rain else 1.0)  # cd/m2
    orange = _v(1.0, 0.8, 0.6)  # sodium/LED city light scattered back by the air and clouds
    return Lighting(**common, **_lights_on(rng, lit_fraction, street_lamps=True), sun=0.0, sun_colour=_v(0, 0, 0),
                    sky=lux(glow), sky_colour=orange, sky_zenith=orange * np.float32(cd_m2(zenith)),
                    sky_horizon=orange * np.float32(cd_m2(4.0 * zenith)), cloud_cover=0.0, cloud_colour=_v(0, 0, 0),
                    fog_distance=float(rng.uniform(800.0, 3000.0) if night_rain
                                       else rng.uniform(3000.0, 6000.0)) / 3.912,
                    fog_colour=orange * np.float32(cd_m2(2.0 * zenith)), sky_fog_floor=0.0,
                    wet=float(rng.uniform(0.7, 1.0)) if night_rain else 0.0,
                    rain_rate=float(rng.uniform(2.0, 15.0)) if night_rain else 0.0,
                    glare_fraction=0.05 if night_rain else 0.03)


# ----------------------------------------------------------------------------- lens weather
@dataclass(frozen=True, eq=False)
class LensWeather:
    """Water drops sitting on one camera's lens for a scene: centres ``(D, 2)`` px (at t = 0),
    radii ``(D,)`` px, downward drift ``(D,)`` px/s."""

    centres: np.ndarray
    radii: np.ndarray
    drift: np.ndarray


def lens_weather(rng: np.random.Generator, size, lighting: Lighting, exposed: float) -> LensWeather:
    """Drops on a lens in rain: their number grows with ``exposed`` (0..1, how much this
    camera faces the oncoming rain), so each camera gets its own; none without rain."""
    h, w = size
    if not lighting.raining:
        return LensWeather(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    n = int(rng.poisson(0.5 + 3.0 * exposed))
    radii = h * rng.uniform(0.03, 0.09, n)
    centres = np.column_stack([rng.uniform(0, w, n), rng.uniform(0, h, n)])
    drift = rng.uniform(0.0, 0.6, n) * h / 10.0
    return LensWeather(centres, radii, drift)


def apply_lens_weather(img: np.ndarray, weather: LensWeather, t: float) -> np.ndarray:
    """Drops on the lens window, far inside the focus distance: each is a soft, strongly
    defocused blob through which the scene appears inverted, minified and blurred (a ball lens
    seen out of focus: no sharp rim). Radiance ``(H, W, 3)`` in, same out."""
    if len(weather.radii) == 0:
        return img
    h, w = img.shape[:2]
    blurred = cv2.GaussianBlur(img, (0, 0), max(1.0, h / 30))
    out = img.copy()
    for (cx, cy), r, dr in zip(weather.centres, weather.radii, weather.drift):
        cy_t = (cy + dr * t) % (h + 2 * r) - r
        rb = 1.6 * r  # the defocused edge reaches ~1.5 r
        x0, x1 = max(int(np.floor(cx - rb)), 0), min(int(np.ceil(cx + rb)) + 1, w)
        y0, y1 = max(int(np.floor(cy_t - rb)), 0), min(int(np.ceil(cy_t + rb)) + 1, h)
        if x0 >= x1 or y0 >= y1:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
        d = np.sqrt(((xx - cx) ** 2 + (yy - cy_t) ** 2) / (r * r))
        if not (d < 1.5).any():
            continue
        mx = (cx - 2.5 * (xx - cx)).astype(np.float32)
        my = (cy_t - 2.5 * (yy - cy_t) - 0.5 * r).astype(np.float32)
        seen = cv2.remap(blurred, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        # smoothstep from 1 (inside 0.5 r) to 0 (1.5 r): the drop's edge blurred by the defocus
        u = np.clip((1.5 - d), 0, 1)
        alpha = (u * u * (3 - 2 * u))[..., None].astype(np.float32)
        box = out[y0:y1, x0:x1]
        out[y0:y1, x0:x1] = box * (1 - alpha) + (seen * 0.92) * alpha
    return out


#: Camera aperture diameter (m): ~7.4 mm focal length (1266 px x 5.86 um) at ~f/1.8.
_APERTURE_M = 0.004


def rain_streaks(img: np.ndarray, rng: np.random.Generator, K: np.ndarray, rain_rate: float, exposure: float,
                 velocity_cam: np.ndarray, drop_radiance: float) -> np.ndarray:
    """Falling drops 0.3..4 m in front of the camera, imaged as Garg and Nayar (2004) model them.

    Drops of diameter > 1 mm are drawn at the Marshall-Palmer density for ``rain_rate`` (mm/h;
    smaller ones are sub-pixel here and part of the extinction), falling at their terminal
    speed (~4-8 m/s) plus the camera's own motion (``velocity_cam``, m/s in camera axes). A drop
    refracts a wide view of its surroundings, so its radiance is ``drop_radiance`` (the scene's
    mean); it covers a pixel for only the time its image takes to cross it, so along its streak
    it changes a pixel by ``d^2 / (width * length)`` of the difference (``d`` its image diameter,
    ``width`` that blurred by the defocus of a lens focused at infinity, ``length`` the streak).
    Most drops are therefore invisible, as in real frames; near ones in a short daylight exposure
    are faint dots.
    """
    if rain_rate <= 0:
        return img
    h, w = img.shape[:2]
    z_near, z_far = 0.3, 4.0
    hx, hy = 0.6 * w / K[0, 0], 0.6 * h / K[1, 1]  # half extents (per m of depth) of the widened frustum
    volume = 4.0 * hx * hy * (z_far**3 - z_near**3) / 3.0
    n = int(rng.poisson(_marshall_palmer_density(rain_rate) * volume))
    if n == 0:
        return img
    lam = 4.1 * rain_rate ** -0.21  # 1/mm
    diam = (1.0 + rng.exponential(1.0 / lam, n)) * 1e-3  # m
    z = np.cbrt(rng.uniform(z_near**3, z_far**3, n))  # uniform in volume
    u = rng.uniform(-0.1 * w, 1.1 * w, n)
    v = rng.uniform(-0.1 * h, 1.1 * h, n)
    v_term = 9.65 - 10.3 * np.exp(-0.6 * diam * 1e3)  # Atlas et al. (1973), m/s
    d_px = diam * K[0, 0] / z
    blur_px = _APERTURE_M * K[0, 0] / z
    width = np.maximum(np.hypot(d_px, blur_px), 1.0)
    # each drop's image from its start to its end of the exposure (a, b), falling along camera +y
    # (world down, level cameras) at its terminal speed plus the camera's motion; visible drops only
    a, b = np.empty((n, 2)), np.empty((n, 2))
    deposit, steps, cls = np.empty(n), np.empty(n, np.int64), np.empty(n, np.int64)
    m = _drop_streaks(u, v, z, v_term, d_px, width, np.ascontiguousarray(K, dtype=np.float64),
                      np.asarray(velocity_cam, dtype=np.float64), float(exposure), a, b, deposit, steps, cls)
    if m == 0:
        return img
    # splat each streak as samples one pixel apart, then spread them over the streak's width
    a, b, steps, deposit, cls = a[:m], b[:m], steps[:m], deposit[:m], cls[:m]
    acc = np.zeros((3, h + 2, w + 2), np.float64)
    present = _splat_streaks(np.ascontiguousarray(a), np.ascontiguousarray(b), steps, deposit, cls, acc)
    layer = np.zeros((h, w), np.float32)
    for c, sigma in enumerate((0.6, 1.2, 2.4)):
        if present[c]:
            # a blurred line of `deposit` per unit length peaks at deposit / (sigma sqrt(2 pi)) ~ alpha
            layer += cv2.GaussianBlur(acc[c, 1:-1, 1:-1].astype(np.float32), (0, 0), sigma)
    out = np.empty(img.shape, np.float32)
    _blend_drops(np.ascontiguousarray(img, dtype=np.float32).reshape(-1, img.shape[-1]), layer.reshape(-1),
                 np.float32(drop_radiance), out.reshape(-1, img.shape[-1]))
    return out


@njit(cache=True, error_model="numpy")
def _drop_streaks(u, v, z, v_term, d_px, width, K, vel, exposure, a, b, deposit, steps, cls):
    """The streak of each drop at pixel ``(u, v)``, depth ``z`` (m): image points at the start and
    end of the exposure (``a``, ``b``), length (at least ``width``) and per-pixel opacity ``alpha =
    d_px^2 / (width * length)`` clipped to [0, 1]. The visible ones (``alpha > 1/512``, a tenth of
    an 8-bit level) are written compacted: ``a``, ``b``, their sample count ``steps`` (``ceil(length)``,
    at most 512), ``deposit = alpha * width * length / steps`` and width class ``cls`` (1-2, 2-4, 4-8 px).
    float64 in numpy's operation order; returns the number visible."""
    m = 0
    for j in range(u.shape[0]):
        x0 = (u[j] - K[0, 2]) / K[0, 0] * z[j]
        y0 = (v[j] - K[1, 2]) / K[1, 1] * z[j]
        x1 = x0 + (0.1 * v_term[j] - vel[0]) * exposure
        y1 = y0 + (v_term[j] - vel[1]) * exposure
        z1 = z[j] + (0.0 - vel[2]) * exposure
        z1 = z1 if (z1 >= 0.2 or z1 != z1) else 0.2
        ax, ay = K[0, 0] * x0 / z[j] + K[0, 2], K[1, 1] * y0 / z[j] + K[1, 2]
        bx, by = K[0, 0] * x1 / z1 + K[0, 2], K[1, 1] * y1 / z1 + K[1, 2]
        dx, dy = bx - ax, by - ay
        ln = np.sqrt(dx * dx + dy * dy)
        ln = ln if (ln >= width[j] or ln != ln) else width[j]
        al = _clip(d_px[j] * d_px[j] / (width[j] * ln), 0.0, 1.0)
        if not al > 1.0 / 512:
            continue
        a[m, 0], a[m, 1], b[m, 0], b[m, 1] = ax, ay, bx, by
        st = min(np.int64(np.ceil(ln)), 512)
        steps[m] = st
        deposit[m] = al * width[j] * ln / st
        cls[m] = 0 if width[j] < 2.0 else (1 if width[j] < 4.0 else 2)
        m += 1
    return m


@njit(cache=True, error_model="numpy")
def _splat_streaks(a, b, steps, deposit, cls, acc):
    """Splat streaks from ``a`` to ``b`` (px) as ``steps`` samples each (at ``(k + 0.5) / steps``
    of the way), ``deposit`` each, bilinearly into ``acc[cls]`` (offset by one pixel of border),
    corner by corner and sample by sample (float64: the order of numpy's ``add.at`` per corner);
    returns which width classes have samples."""
    total = 0
    for j in range(steps.shape[0]):
        total += steps[j]
    x0 = np.empty(total, np.int64)
    y0 = np.empty(total, np.int64)
    fx = np.empty(total)
    fy = np.empty(total)
    dep = np.empty(total)
    cl = np.empty(total, np.int64)
    present = np.zeros(3, np.bool_)
    s = 0
    for j in range(steps.shape[0]):
        dx, dy = b[j, 0] - a[j, 0], b[j, 1] - a[j, 1]
        present[cls[j]] = True
        for k in range(steps[j]):
            frac = (k + 0.5) / steps[j]
            x, y = a[j, 0] + dx * frac, a[j, 1] + dy * frac
            x0[s], y0[s] = np.int64(np.floor(x)), np.int64(np.floor(y))
            fx[s], fy[s] = x - x0[s], y - y0[s]
            dep[s], cl[s] = deposit[j], cls[j]
            s += 1
    h2, w2 = acc.shape[1], acc.shape[2]
    for corner in range(4):
        ox, oy = corner % 2, corner // 2
        for s in range(total):
            xi, yi = x0[s] + ox + 1, y0[s] + oy + 1
            if xi < 0 or xi >= w2 or yi < 0 or yi >= h2:
                continue
            wx = fx[s] if ox else 1 - fx[s]
            wy = fy[s] if oy else 1 - fy[s]
            acc[cl[s], yi, xi] += dep[s] * (wx * wy)
    return present


@njit(cache=True, error_model="numpy")
def _blend_drops(img, layer, drop, out):
    """``img * (1 - clip(layer, 0, 1)) + drop * clip(layer, 0, 1)`` per pixel (float32)."""
    for i in range(img.shape[0]):
        t = _clip(layer[i], np.float32(0.0), np.float32(1.0))
        for c in range(img.shape[1]):
            out[i, c] = img[i, c] * (np.float32(1.0) - t) + drop * t


# ----------------------------------------------------------------------------- the camera
@dataclass(frozen=True)
class SensorModel:
    """The nuScenes camera (Basler acA1600-60gc: Sony IMX174, 5.86 um pixels, 12-bit) binned to the
    output size: an output pixel sums ``binning`` sensor pixels (1600x900 / H x W), so its signal,
    full well and read-noise variance are ``binning`` times a sensor pixel's. The ISP's noise
    reduction works at sensor scale; what remains of it at output scale is this averaging, and a
    chroma smoothing of ~1 output pixel (demosaicing and chroma NR over a few sensor pixels).

    Per sensor pixel: ``electrons_per_unit_ms`` photo-electrons per ms at radiance 1 (a white
    surface in sun imaged at ~f/1.8: ~6 klx on the sensor, ~4e15 e-/s/m2/lux per colour channel
    at QE ~0.5, 34 um2 per pixel), ``full_well`` e- (IMX174: ~32 ke-), ``read_noise`` e- rms
    (~7 e-); ``max_exposure`` s (nuScenes: exposure capped at 20 ms), ``min_exposure`` s,
    ``max_gain`` analog gain (IMX174: 24 dB ~ 16x); ``target`` the mean linear level
    auto-exposure aims for (18 % grey).
    """

    electrons_per_unit_ms: float = 3.0e5
    full_well: float = 32000.0
    read_noise: float = 7.0
    max_exposure: float = 0.020
    min_exposure: float = 0.00002
    max_gain: float = 16.0
    adc_bits: int = 12
    target: float = 0.18
    jpeg_quality: int = 90
    binning: float = 25.0

    @classmethod
    def for_size(cls, size) -> SensorModel:
        """The sensor binned to output size ``(H, W)`` (from nuScenes' native 900 x 1600)."""
        h, w = int(size[0]), int(size[1])
        return cls(binning=(900.0 / h) * (1600.0 / w))


def auto_exposure(radiance: np.ndarray, sensor: SensorModel) -> tuple:
    """Exposure time (s) and analog gain that bring the scene's mean level to ``target``.

    Metering uses the median-weighted mean of a downsampled luminance (bright lamps do not
    dominate). Exposure is used up first (to ``max_exposure``), then gain (to ``max_gain``);
    past both the image stays dark, as a real camera at night does. Highlight protection: the
    brightest :data:`HIGHLIGHT_QUANTILE` (0.5 %) of the pixels may clip, no more (lamps and head lamps,
    a fraction of a percent of a night frame, saturate; a lit shopfront filling the view does not).
    """
    lum = radiance @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    small = cv2.resize(lum, (16, 8), interpolation=cv2.INTER_AREA)
    meter = float(0.5 * np.mean(np.minimum(small, 4 * np.median(small) + 1e-9)) + 0.5 * np.median(small))
    meter = max(meter, 1e-12)
    rate = sensor.electrons_per_unit_ms * 1000.0  # e- per s at radiance 1, per sensor pixel
    needed = sensor.target * sensor.full_well / (rate * meter)  # s at gain 1
    bright = float(np.quantile(lum, 1.0 - HIGHLIGHT_QUANTILE))
    if bright > 0:
        needed = min(needed, sensor.full_well / (rate * bright))
    exposure = float(np.clip(needed, sensor.min_exposure, sensor.max_exposure))
    gain = float(np.clip(needed / exposure, 1.0, sensor.max_gain))
    return exposure, gain


#: Share of a frame's pixels auto-exposure lets clip (see :func:`auto_exposure`).
HIGHLIGHT_QUANTILE = 0.005


def motion_blur(img: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Average of the image sampled along each pixel's image motion during the exposure.

    ``flow`` ``(H, W, 2)`` float32: displacement (px) of every pixel's scene point from the start to
    the end of the exposure (from depth and the camera's motion, exact for a static scene). The
    number of samples follows the 99th percentile of the displacement's length.
    """
    flow = np.ascontiguousarray(flow, dtype=np.float32)
    h, w = img.shape[:2]
    length = np.empty((h, w), np.float32)  # = np.linalg.norm(flow, axis=2)
    peak = float(_flow_length_kernel(flow, length))
    if peak * 1.5 <= 1.0:
        # the percentile below lies between two of the lengths, so it is at most the largest one
        # and gives one sample: skip it (this is most frames)
        return img
    mag = float(np.percentile(length, 99))
    steps = int(np.clip(np.ceil(mag * 1.5), 1, 12))
    if steps <= 1:
        return img
    acc = np.zeros_like(img)
    mx, my = np.empty((h, w), np.float32), np.empty((h, w), np.float32)
    for f in np.linspace(-0.5, 0.5, steps, dtype=np.float32):
        _blur_maps_kernel(flow, f, mx, my)
        acc += cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return acc / steps


@njit(cache=True, error_model="numpy")
def _flow_length_kernel(flow, length):
    """``length = sqrt(fx * fx + fy * fy)`` per pixel of ``flow`` ``(H, W, 2)`` (float32, as
    ``np.linalg.norm(flow, axis=2)``); returns the largest (NaN if any is NaN)."""
    peak = np.float32(-np.inf)
    for r in range(flow.shape[0]):
        for c in range(flow.shape[1]):
            fx, fy = flow[r, c, 0], flow[r, c, 1]
            v = np.sqrt(fx * fx + fy * fy)
            length[r, c] = v
            if peak == peak and not v <= peak:  # a longer one, or the first NaN (which then stays)
                peak = v
    return peak


@njit(cache=True, error_model="numpy")
def _blur_maps_kernel(flow, f, mx, my):
    """The sampling maps of one motion-blur sample at fraction ``f`` (float32) of the displacement:
    ``mx = x + f * flow_x``, ``my = y + f * flow_y`` at pixel ``(x, y)`` (float32)."""
    for r in range(flow.shape[0]):
        for c in range(flow.shape[1]):
            mx[r, c] = np.float32(c) + f * flow[r, c, 0]
            my[r, c] = np.float32(r) + f * flow[r, c, 1]


def _srgb(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055)


#: Core radius (px at 320 px width) and exponent of the lens's point-spread tail, a Moffat
#: profile (1 + (r / r0)^2)^-1.5 whose energy falls off as 1 / r like measured veiling glare.
_GLARE_R0 = 1.2
_GLARE_SIGMAS = (1.0, 3.0, 9.0, 27.0, 81.0)  # in units of r0


def _glare_weights() -> np.ndarray:
    """Weights of the Gaussians (:data:`_GLARE_SIGMAS`) that sum to the Moffat tail: each takes
    the Moffat's energy between geometric midpoints of consecutive sigmas (the last, the rest)."""
    s = np.asarray(_GLARE_SIGMAS)
    edges = np.concatenate([[0.0], np.sqrt(s[:-1] * s[1:]) * 1.18, [np.inf]])
    cdf = 1.0 - 1.0 / np.sqrt(1.0 + edges**2)
    return np.diff(cdf)


def glare(radiance: np.ndarray, fraction: float) -> np.ndarray:
    """The optics' point-spread function applied to radiance ``(H, W, 3)``: ``1 - fraction`` of
    the light where it belongs, ``fraction`` (ISO 9358 veiling glare indices of clean lenses:
    1-5 %; more through a wet window) in a heavy-tailed halo, so a street lamp or head lamp
    blooms into the dark around it and a bright sky lifts nearby shadows. Wide Gaussians are
    computed on a reduced image (they are smooth). float32 in and out."""
    if fraction <= 0:
        return radiance
    radiance = np.ascontiguousarray(radiance, dtype=np.float32)
    h, w = radiance.shape[:2]
    r0 = _GLARE_R0 * w / 320.0
    blurred = np.empty((len(_GLARE_SIGMAS),) + radiance.shape, np.float32)
    for j, sigma in enumerate(_GLARE_SIGMAS):
        sig = sigma * r0
        scale = int(max(1, min(sig // 2, min(h, w) // 8)))
        if scale > 1:
            small = cv2.resize(radiance, (max(w // scale, 2), max(h // scale, 2)), interpolation=cv2.INTER_AREA)
            small = cv2.GaussianBlur(small, (0, 0), sig / scale, borderType=cv2.BORDER_REFLECT)
            cv2.resize(small, (w, h), dst=blurred[j], interpolation=cv2.INTER_LINEAR)
        else:
            cv2.GaussianBlur(radiance, (0, 0), sig, dst=blurred[j], borderType=cv2.BORDER_REFLECT)
    out = np.empty_like(radiance)
    _glare_mix_kernel(radiance.reshape(-1), blurred.reshape(len(_GLARE_SIGMAS), -1), _GLARE_WEIGHTS_F32,
                      np.float32(1 - fraction), np.float32(fraction), out.reshape(-1))
    return out


_GLARE_WEIGHTS_F32 = _glare_weights().astype(np.float32)
assert len(_GLARE_SIGMAS) == 5, "_glare_mix_kernel adds five layers"


@njit(cache=True, error_model="numpy")
def _glare_mix_kernel(rad, blurred, weights, keep, fraction, out):
    """``out = rad * keep + halo * fraction``, ``halo`` the weighted sum of the five ``blurred``
    layers accumulated from zero in their order (float32, as numpy's ``halo += w * blurred``),
    written out term by term so that the pixel loop vectorises."""
    w0, w1, w2, w3, w4 = weights[0], weights[1], weights[2], weights[3], weights[4]
    for i in range(rad.shape[0]):
        halo = np.float32(0.0) + w0 * blurred[0, i]
        halo = (((halo + w1 * blurred[1, i]) + w2 * blurred[2, i]) + w3 * blurred[3, i]) + w4 * blurred[4, i]
        out[i] = rad[i] * keep + halo * fraction


def expose(radiance: np.ndarray, exposure: float, gain: float, sensor: SensorModel, rng: np.random.Generator,
           glare_fraction: float) -> np.ndarray:
    """Radiance ``(H, W, 3)`` float32 -> 8-bit RGB image ``(H, W, 3)`` uint8, as the camera records it.

    Optics: :func:`glare`. Sensor (per output pixel, ``binning`` sensor pixels): Poisson photon
    noise on the expected electrons, Gaussian read noise, full-well clipping, analog ``gain``,
    ``adc_bits`` ADC. ISP: black level, chroma smoothing of ~1 px at high gain (the luma noise
    reduction of the ISP works at sensor scale, where the binning to output size has already
    averaged it), sRGB tone curve, 8-bit output (JPEG is applied by the writer).
    """
    radiance = np.ascontiguousarray(glare(radiance, glare_fraction), dtype=np.float32)
    b = sensor.binning
    full_well = sensor.full_well * b
    # photon noise: exact Poisson where counts are low (< 50 e-), its Gaussian limit elsewhere
    # (same law to < 1 % above ~50 e-, and an order of magnitude faster). The draws, in order:
    # one standard normal per value, Poisson counts of the low values, read noise per value.
    flat = radiance.reshape(-1)
    electrons = np.empty_like(flat)
    noisy = np.empty_like(flat)
    shot = standard_normal_f32(rng, flat.shape[0])  # = rng.standard_normal(radiance.shape, dtype=np.float32)
    n_low = _photon_kernel(flat, np.float32(sensor.electrons_per_unit_ms * b * 1000.0 * exposure),
                           np.float32(4 * full_well), shot, electrons, noisy)
    if n_low:
        low = np.flatnonzero(electrons < 50.0)
        noisy[low] = rng.poisson(electrons[low].astype(np.float64)).astype(np.float32)
    read = standard_normal_f32(rng, flat.shape[0])
    levels = 2**sensor.adc_bits - 1
    black = 0.002 * min(gain, 4.0)
    code = np.empty_like(flat)  # ADC output in levels (integers as float32)
    # without chroma smoothing an output value depends on its ADC code alone: tone-map the codes once
    lut = None if gain > 4 else _tone_curve(np.arange(levels + 1, dtype=np.float32) / np.float32(levels), black)
    out = np.empty(flat.shape, np.uint8)
    _adc_kernel(noisy, read, np.float32(sensor.read_noise * np.sqrt(b)), np.float32(full_well), np.float32(gain),
                np.float32(levels), code, lut, out)
    if lut is not None:
        return out.reshape(radiance.shape)
    img = (code / np.float32(levels)).reshape(radiance.shape)  # linear
    ycc = cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb)
    ycc[..., 1] = cv2.GaussianBlur(ycc[..., 1], (0, 0), 1.0)
    ycc[..., 2] = cv2.GaussianBlur(ycc[..., 2], (0, 0), 1.0)
    return _tone_curve(cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB), black)


def _tone_curve(img: np.ndarray, black: float) -> np.ndarray:
    """Linear float32 values -> 8-bit: black level with a little crush (sensor offset calibration),
    then the sRGB tone curve. Equal to ``np.clip(np.round(_srgb(np.clip((img - black) / (1 - black),
    0, 1)) * 255.0), 0, 255).astype(np.uint8)``: the arithmetic around the power in two compiled
    passes, the power itself numpy's."""
    img = np.ascontiguousarray(img, dtype=np.float32)
    x, low = np.empty(img.shape, np.float32), np.empty(img.shape, np.float32)
    _tone_curve_pre_kernel(img.reshape(-1), np.float32(black), np.float32(1 - black), x.reshape(-1), low.reshape(-1))
    power = np.power(low, 1 / 2.4)
    out = np.empty(img.shape, np.uint8)
    _tone_curve_post_kernel(x.reshape(-1), power.reshape(-1), out.reshape(-1))
    return out


_SRGB_KNEE = np.float32(0.0031308)  # where sRGB's linear segment meets its power law


@njit(cache=True, error_model="numpy")
def _tone_curve_pre_kernel(img, black, scale, x, low):
    """``x = clip((img - black) / scale, 0, 1)`` and ``low = maximum(x, knee)`` (float32)."""
    for i in range(img.shape[0]):
        v = _clip((img[i] - black) / scale, np.float32(0.0), np.float32(1.0))
        x[i] = v
        low[i] = v if (v >= _SRGB_KNEE or v != v) else _SRGB_KNEE


@njit(cache=True, error_model="numpy")
def _tone_curve_post_kernel(x, power, out):
    """``out = uint8(clip(rint(srgb * 255), 0, 255))``, ``srgb = 12.92 x`` up to the knee and
    ``1.055 power - 0.055`` above it (float32)."""
    for i in range(x.shape[0]):
        v = np.float32(12.92) * x[i] if x[i] <= _SRGB_KNEE else np.float32(1.055) * power[i] - np.float32(0.055)
        out[i] = np.uint8(_clip(np.rint(v * np.float32(255.0)), np.float32(0.0), np.float32(255.0)))


@njit(cache=True, error_model="numpy")
def _photon_kernel(rad, scale, cap, shot, electrons, noisy):
    """Expected electrons ``min(rad * scale, cap)`` and their Gaussian photon noise
    ``e + sqrt(e) * shot`` (float32, numpy's order); returns how many are below 50 e-."""
    n_low = 0
    for i in range(rad.shape[0]):
        e = rad[i] * scale
        e = e if (e <= cap or e != e) else cap
        electrons[i] = e
        noisy[i] = e + np.sqrt(e) * shot[i]
        if e < np.float32(50.0):
            n_low += 1
    return n_low


@njit(cache=True, error_model="numpy")
def _adc_kernel(noisy, read, read_sigma, full_well, gain, levels, code, lut, out):
    """Read noise, full-well clipping and the ADC: ``code = rint(clip(clip(noisy + read_sigma * read,
    0, full_well) * gain / full_well, 0, 1) * levels)`` (float32, numpy's order); with a tone
    curve ``lut`` (None: none) also ``out = lut[code]``."""
    for i in range(noisy.shape[0]):
        v = noisy[i] + read_sigma * read[i]
        v = _clip(v, np.float32(0.0), full_well)
        v = _clip(v * gain / full_well, np.float32(0.0), np.float32(1.0))
        code[i] = np.rint(v * levels)
        if lut is not None:
            out[i] = lut[np.int64(code[i])]


@njit(cache=True, error_model="numpy", inline="always")
def _clip(x, lo, hi):
    """``np.clip`` of a scalar (NaN stays NaN)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x
