"""Daylight, rain and night as physics: illumination, atmosphere, weather on the lens, and the
camera itself (auto-exposure, motion blur over the exposure, photon and read noise, gain,
full-well clipping, ADC quantisation and the camera ISP's denoising, tone curve and JPEG).

Nothing here targets a method: every effect is a property of the light, the weather or the
sensor, and applies to every camera alike. Cameras differ only by what they physically see
(the back camera has no headlights in front of it; a droplet sits on one lens and not another).

Radiance units as in :mod:`vobench.synth.render` (white Lambertian under the daylight sun ~1).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vobench.data.base import CONDITIONS  # the one definition; re-exported here
from vobench.errors import ConfigError

__all__ = [
    "CONDITIONS",
    "Lighting",
    "SensorModel",
    "LensWeather",
    "sample_lighting",
    "lens_weather",
    "auto_exposure",
    "motion_blur",
    "rain_streaks",
    "apply_lens_weather",
    "expose",
]


@dataclass(frozen=True)
class Lighting:
    """Illumination and atmosphere of one scene (all radiances linear, float32 3-vectors)."""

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
    fog_distance: float  # m (extinction length)
    fog_colour: np.ndarray
    sky_fog_floor: float
    wet: float  # 0 dry .. 1 soaked
    lamp_intensity: float  # street lamp intensity (0 = off)
    lamp_colour: np.ndarray
    lamp_glow: float  # radiance of a lamp's lens
    headlights: bool
    headlight_intensity: float
    window_lit_fraction: float
    emission_scale: float
    rain_drops: int  # falling drops in the ~8 m in front of each camera
    veiling_glare: float  # fraction of light scattered into a wide halo by the optics (+ droplets)
    pixel_angle: float = 1.0 / 300.0  # rad per pixel, set per camera for texture filtering


def _v(*x) -> np.ndarray:
    return np.array(x, dtype=np.float32)


def sample_lighting(condition: str, rng: np.random.Generator) -> Lighting:
    """Random lighting of a scene of ``condition`` (``day``, ``rain`` or ``night``).

    Daylight: sun 12..55 deg high (so it is in view of some cameras sometimes), clear to
    partly cloudy sky, visibility ~1 km. Rain: overcast (sun 15 % through cloud), wet road,
    visibility 90..180 m, drops falling in front of the lenses. Night: urban sky glow only (~1e-3 of
    daylight), sodium/LED street lamps, lit windows, headlights; dry.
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
        return Lighting(**common, sun=1.0, sun_colour=_v(1.0, 0.96, 0.9), sky=0.32, sky_colour=_v(0.75, 0.85, 1.0),
                        sky_zenith=_v(0.18, 0.3, 0.6), sky_horizon=_v(0.62, 0.7, 0.8), cloud_cover=cover,
                        cloud_colour=_v(0.85, 0.86, 0.88), fog_distance=float(rng.uniform(700.0, 1500.0)),
                        fog_colour=_v(0.6, 0.67, 0.76), sky_fog_floor=0.0, wet=0.0, lamp_intensity=0.0,
                        lamp_glow=0.0, headlights=False, headlight_intensity=0.0, window_lit_fraction=0.0,
                        emission_scale=0.0, rain_drops=0, veiling_glare=0.01)
    if condition == "rain":
        dim = float(rng.uniform(0.25, 0.45))  # overcast is a few times darker than sun
        return Lighting(**common, sun=0.12 * dim, sun_colour=_v(0.9, 0.9, 0.92), sky=0.55 * dim,
                        sky_colour=_v(0.85, 0.88, 0.92), sky_zenith=_v(0.42, 0.44, 0.47) * dim * 1.6,
                        sky_horizon=_v(0.55, 0.57, 0.6) * dim * 1.6, cloud_cover=0.9,
                        cloud_colour=_v(0.35, 0.36, 0.38) * dim * 1.6, fog_distance=float(rng.uniform(90.0, 180.0)),
                        fog_colour=_v(0.5, 0.52, 0.55) * dim * 1.6, sky_fog_floor=0.0, wet=float(rng.uniform(0.7, 1.0)),
                        lamp_intensity=0.0, lamp_glow=0.0, headlights=False, headlight_intensity=0.0,
                        window_lit_fraction=0.0, emission_scale=0.0, rain_drops=int(rng.integers(150, 400)),
                        veiling_glare=0.04)
    # urban night: sky glow of the city's own light (~1e-3 of daylight), lamps, lit windows
    return Lighting(**common, sun=0.0, sun_colour=_v(0, 0, 0), sky=0.0009, sky_colour=_v(0.6, 0.55, 0.5),
                    sky_zenith=_v(0.00015, 0.00015, 0.0002), sky_horizon=_v(0.0012, 0.0009, 0.0006), cloud_cover=0.0,
                    cloud_colour=_v(0, 0, 0), fog_distance=float(rng.uniform(300.0, 600.0)),
                    fog_colour=_v(0.00045, 0.00038, 0.0003), sky_fog_floor=0.0, wet=0.0,
                    lamp_intensity=float(rng.uniform(0.035, 0.08)), lamp_glow=float(rng.uniform(0.3, 0.6)),
                    headlights=True, headlight_intensity=float(rng.uniform(1.0, 1.8)),
                    window_lit_fraction=float(rng.uniform(0.1, 0.3)), emission_scale=float(rng.uniform(0.002, 0.005)),
                    rain_drops=0, veiling_glare=0.02)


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
    if lighting.rain_drops == 0:
        return LensWeather(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    n = int(rng.poisson(1.0 + 5.0 * exposed))
    big = rng.random() < 0.35 * (0.5 + exposed)
    radii = h * rng.uniform(0.03, 0.09, n)
    if big:
        radii = np.append(radii, h * rng.uniform(0.15, 0.3))
        n += 1
    centres = np.column_stack([rng.uniform(0, w, n), rng.uniform(0, h, n)])
    drift = rng.uniform(0.0, 0.6, n) * h / 10.0
    return LensWeather(centres, radii, drift)


def apply_lens_weather(img: np.ndarray, weather: LensWeather, t: float) -> np.ndarray:
    """Drops act as tiny wide-angle lenses out of focus: inside each disc the scene appears
    inverted, minified and blurred (radiance ``(H, W, 3)`` in, same out)."""
    if len(weather.radii) == 0:
        return img
    h, w = img.shape[:2]
    blurred = cv2.GaussianBlur(img, (0, 0), max(1.0, h / 60))
    out = img.copy()
    for (cx, cy), r, dr in zip(weather.centres, weather.radii, weather.drift):
        cy_t = (cy + dr * t) % (h + 2 * r) - r
        # only the drop's neighbourhood changes (alpha is 0 outside the disc, the rim < 1e-8 past 1.2 r)
        rb = 1.2 * r
        x0, x1 = max(int(np.floor(cx - rb)), 0), min(int(np.ceil(cx + rb)) + 1, w)
        y0, y1 = max(int(np.floor(cy_t - rb)), 0), min(int(np.ceil(cy_t + rb)) + 1, h)
        if x0 >= x1 or y0 >= y1:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
        d2 = ((xx - cx) ** 2 + (yy - cy_t) ** 2) / (r * r)
        if not (d2 < 1.0).any():
            continue
        # refraction: a ball-lens view of a ~3x larger, inverted neighbourhood
        mx = (cx - 2.5 * (xx - cx)).astype(np.float32)
        my = (cy_t - 2.5 * (yy - cy_t) - 0.5 * r).astype(np.float32)
        seen = cv2.remap(blurred, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        alpha = np.clip((1.0 - d2) * 4.0, 0, 1)[..., None].astype(np.float32)
        rim = np.exp(-((np.sqrt(d2) - 0.92) ** 2) / 0.004)[..., None].astype(np.float32)
        box = out[y0:y1, x0:x1]
        out[y0:y1, x0:x1] = (box * (1 - alpha) + (seen * 0.9) * alpha) * (1 - 0.35 * rim)
    return out


def rain_streaks(img: np.ndarray, rng: np.random.Generator, K: np.ndarray, n_drops: int, exposure: float,
                 velocity_cam: np.ndarray, brightness: float) -> np.ndarray:
    """Falling drops close to the camera, smeared over the exposure into streaks.

    Drops are sampled in the camera frustum at 0.5..8 m, falling at ~7 m/s (world down is
    camera +y for these nearly level cameras) plus the relative motion of the camera
    (``velocity_cam``, m/s in camera axes); each drop's start and end points are projected and
    drawn as an anti-aliased line whose opacity falls with the streak length (the drop's light
    is spread over it) and rises with proximity (bigger image). ``brightness``: radiance of a
    drop (it refracts the bright sky).
    """
    if n_drops == 0:
        return img
    h, w = img.shape[:2]
    z = rng.uniform(0.5, 8.0, n_drops)
    u = rng.uniform(-0.1 * w, 1.1 * w, n_drops)
    v = rng.uniform(-0.1 * h, 1.1 * h, n_drops)
    p0 = np.column_stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
    fall = np.array([0.8, 7.0, 0.0]) * rng.uniform(0.8, 1.2, (n_drops, 1))
    p1 = p0 + (fall - velocity_cam[None]) * max(exposure, 0.004)
    p1[:, 2] = np.maximum(p1[:, 2], 0.2)
    proj = lambda p: np.column_stack([K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]])
    a, b = proj(p0), proj(p1)
    length = np.linalg.norm(b - a, axis=1) + 1.0
    width_px = 0.003 * K[0, 0] / z  # a ~3 mm drop
    alpha = np.clip(width_px / length * 4.0, 0.02, 0.6)
    layer = np.zeros((h, w), np.float32)
    for lvl in np.unique(np.round(alpha * 10) / 10):
        sel = np.round(alpha * 10) / 10 == lvl
        lines = [np.round(np.stack([a[i], b[i]]) * 16).astype(np.int32) for i in np.flatnonzero(sel)]
        strength = np.zeros((h, w), np.float32)
        cv2.polylines(strength, lines, False, 1.0, 1, cv2.LINE_AA, shift=4)
        layer = np.maximum(layer, strength * float(lvl))
    layer = layer[..., None]
    return img * (1 - layer) + brightness * layer


# ----------------------------------------------------------------------------- the camera
@dataclass(frozen=True)
class SensorModel:
    """A rolling-automotive-like CMOS camera (values per pixel of the *output* image).

    ``electrons_per_unit_ms``: photo-electrons per ms of exposure for radiance 1 (a white
    surface in sun); ``full_well`` in e-; ``read_noise`` e- rms; ``max_exposure`` s (a 12 Hz
    camera cannot integrate much longer than ~1/25 s); ``max_gain`` analog gain (16x: automotive
    sensors reach 16-30x at night, at the cost of amplified noise);
    ``target`` mean linear level the auto-exposure aims for (fraction of full scale).
    """

    electrons_per_unit_ms: float = 6000.0
    full_well: float = 9000.0
    read_noise: float = 4.0
    max_exposure: float = 0.040
    min_exposure: float = 0.0002
    max_gain: float = 16.0
    adc_bits: int = 10
    target: float = 0.20
    jpeg_quality: int = 90


def auto_exposure(radiance: np.ndarray, sensor: SensorModel) -> tuple:
    """Exposure time (s) and analog gain that bring the scene's mean level to ``target``.

    Metering uses the median-weighted mean of a downsampled luminance (bright lamps do not
    dominate). Exposure is used up first (to ``max_exposure``), then gain (to ``max_gain``);
    past both the image stays dark, as a real camera at night does.
    """
    lum = radiance @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    small = cv2.resize(lum, (16, 8), interpolation=cv2.INTER_AREA)
    meter = float(0.5 * np.mean(np.minimum(small, 4 * np.median(small) + 1e-6)) + 0.5 * np.median(small))
    meter = max(meter, 1e-7)
    needed = sensor.target * sensor.full_well / (sensor.electrons_per_unit_ms * 1000.0 * meter)  # s at gain 1
    exposure = float(np.clip(needed, sensor.min_exposure, sensor.max_exposure))
    gain = float(np.clip(needed / exposure, 1.0, sensor.max_gain))
    return exposure, gain


def motion_blur(img: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Average of the image sampled along each pixel's image motion during the exposure.

    ``flow`` ``(H, W, 2)``: displacement (px) of every pixel's scene point from the start to
    the end of the exposure (from depth and the camera's motion, exact for a static scene).
    """
    mag = float(np.percentile(np.linalg.norm(flow, axis=2), 99))
    steps = int(np.clip(np.ceil(mag * 1.5), 1, 12))
    if steps <= 1:
        return img
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    acc = np.zeros_like(img)
    for f in np.linspace(-0.5, 0.5, steps, dtype=np.float32):
        acc += cv2.remap(img, xx + f * flow[..., 0], yy + f * flow[..., 1], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    return acc / steps


def _srgb(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055)


def expose(radiance: np.ndarray, exposure: float, gain: float, sensor: SensorModel, rng: np.random.Generator,
           veiling_glare: float) -> np.ndarray:
    """Radiance ``(H, W, 3)`` -> 8-bit RGB image ``(H, W, 3)`` uint8, as the camera records it.

    Optics: a small fraction ``veiling_glare`` of the light is scattered into a wide halo
    (contrast loss, blooming round lamps). Sensor: Poisson photon noise on the expected
    electrons, Gaussian read noise, full-well clipping, analog ``gain``, ``adc_bits`` ADC.
    ISP: black level, denoising whose strength follows the noise level the ISP knows from
    its gain (bilateral-like edge-preserving filter + chroma smoothing), white balance-free
    sRGB tone curve, 8-bit output (JPEG is applied by the writer).
    """
    h, w = radiance.shape[:2]
    if veiling_glare > 0:
        # the halo is smooth: compute it at 1/8 resolution
        small = cv2.resize(radiance, (max(w // 8, 4), max(h // 8, 4)), interpolation=cv2.INTER_AREA)
        halo = cv2.resize(cv2.GaussianBlur(small, (0, 0), max(h, w) / 96), (w, h), interpolation=cv2.INTER_LINEAR)
        radiance = radiance * (1 - veiling_glare) + halo * veiling_glare
    electrons = radiance * (sensor.electrons_per_unit_ms * 1000.0 * exposure)
    electrons = np.minimum(electrons, 4 * sensor.full_well)
    electrons = electrons.astype(np.float32)
    # photon noise: exact Poisson where counts are low, its Gaussian limit elsewhere (same law
    # to < 1 % above ~50 e-, and an order of magnitude faster)
    noisy = electrons + np.sqrt(electrons) * rng.standard_normal(electrons.shape, dtype=np.float32)
    low = electrons < 50.0
    if low.any():
        noisy[low] = rng.poisson(electrons[low].astype(np.float64)).astype(np.float32)
    noisy += sensor.read_noise * rng.standard_normal(noisy.shape, dtype=np.float32)
    noisy = np.clip(noisy, 0, sensor.full_well)
    levels = 2**sensor.adc_bits - 1
    dn = np.round(np.clip(noisy * gain / sensor.full_well, 0, 1) * levels) / levels  # linear, 0..1
    # ---- ISP: denoise in proportion to the expected noise (photon + read) at this gain
    sigma_lin = gain * np.sqrt(sensor.target * sensor.full_well * 0.25 + sensor.read_noise**2) / sensor.full_well
    img = dn.astype(np.float32)
    if gain > 1.5:
        # luma/chroma split: chroma noise is smoothed hard, luma edge-preserving
        ycc = cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb)
        y = ycc[..., 0]
        strength = float(np.clip(sigma_lin * 4.0, 0.01, 0.5))
        y = cv2.bilateralFilter(y, 5, strength, 2.0)
        if gain > 4:
            y = cv2.bilateralFilter(y, 5, strength, 2.0)
        ycc[..., 0] = y
        ycc[..., 1] = cv2.GaussianBlur(ycc[..., 1], (0, 0), 1.5)
        ycc[..., 2] = cv2.GaussianBlur(ycc[..., 2], (0, 0), 1.5)
        img = cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB)
    # black level with a little crush (sensor offset calibration), then the tone curve
    black = 0.004 * min(gain, 4.0)
    img = np.clip((img - black) / (1 - black), 0, 1)
    out = _srgb(img)
    return np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)
