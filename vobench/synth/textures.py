"""Procedural textures of world coordinates, band-limited by the pixel footprint (stable from frame
to frame, which a feature tracker needs): hashed value noise, fBm, box pulses and bands.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fbm", "box_pulse"]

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
