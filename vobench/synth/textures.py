"""Procedural textures of world coordinates, band-limited by the pixel footprint (stable from frame
to frame, which a feature tracker needs): hashed value noise, fBm, box pulses and bands.

Each texture is a scalar function compiled by numba (``*_s``: one sample, called from the per-pixel
material kernels of :mod:`vobench.synth.shading`) with an array wrapper of the same name without
the suffix. The scalar kernels keep numpy's dtype rules: float32 inputs give float32 arithmetic,
float64 inputs float64, and every literal is a float32 (so it adapts to the other operand, as a
Python float does in numpy), which keeps them equal to the whole-array numpy formulas they replaced.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["fbm", "box_pulse"]

_F = np.float32
_HASH_X, _HASH_Y = np.uint64(0x8DA6B343), np.uint64(0xD8163841)
_M32 = np.uint64(0xFFFFFFFF)
_C1, _C2 = np.uint64(0x7FEB352D), np.uint64(0x846CA68B)
_S8, _S15, _S16 = np.uint64(8), np.uint64(15), np.uint64(16)
_ONE = np.uint64(1)
_INV24 = _F(1.0 / (1 << 24))
_EPS = _F(1e-6)


@njit(cache=True, error_model="numpy", inline="always")
def _u32(v):
    """Integer-valued float -> its lattice index's low 32 bits (two's-complement wrap), as uint64."""
    return np.uint64(np.int64(v) & 0xFFFFFFFF)


@njit(cache=True, error_model="numpy", inline="always")
def _seed_s(seed):
    """A texture seed (any int) as the hash takes it: its low 32 bits, as uint64."""
    return np.uint64(seed & 0xFFFFFFFF)


@njit(cache=True, error_model="numpy", inline="always")
def _finalise_s(h):
    """Murmur-style finaliser of a 32-bit value (held in a uint64) -> float32 in [0, 1)."""
    h ^= h >> _S16
    h = (h * _C1) & _M32
    h ^= h >> _S15
    h = (h * _C2) & _M32
    h ^= h >> _S16
    return _F(h >> _S8) * _INV24


@njit(cache=True, error_model="numpy", inline="always")
def _hash_s(ix, iy, seed):
    """Integer lattice hash of integer-valued floats ``ix, iy`` -> float32 in [0, 1); ``seed`` uint64 < 2**32."""
    return _finalise_s((((_u32(ix) * _HASH_X) & _M32) ^ ((_u32(iy) * _HASH_Y) & _M32)) ^ seed)


@njit(cache=True, error_model="numpy", inline="always")
def _value_noise_s(x, y, seed):
    """Smooth value noise in [0, 1) on the unit lattice (bilinear with smoothstep weights)."""
    fx, fy = np.floor(x), np.floor(y)
    tx, ty = _F(x - fx), _F(y - fy)
    tx = tx * tx * (_F(3) - _F(2) * tx)
    ty = ty * ty * (_F(3) - _F(2) * ty)
    ux, uy = _u32(fx), _u32(fy)
    hx0, hx1 = (ux * _HASH_X) & _M32, (((ux + _ONE) & _M32) * _HASH_X) & _M32
    hy0, hy1 = ((uy * _HASH_Y) & _M32) ^ seed, ((((uy + _ONE) & _M32) * _HASH_Y) & _M32) ^ seed
    a, b = _finalise_s(hx0 ^ hy0), _finalise_s(hx1 ^ hy0)
    c, d = _finalise_s(hx0 ^ hy1), _finalise_s(hx1 ^ hy1)
    return a + (b - a) * tx + (c - a) * ty + (a - b - c + d) * tx * ty


@njit(cache=True, error_model="numpy", inline="always")
def _fbm_s(x, y, fp, seed, base, octaves):
    """One fBm sample of float32 ``x, y, fp`` (see :func:`fbm`); ``seed`` a Python-range int, ``base`` float."""
    out = _F(0)
    total = 0.0
    wl, amp = base, 1.0  # base / 2**k and 0.5**k (halving is exact)
    fp_min = max(fp, _EPS)
    for k in range(octaves):
        wl32 = _F(wl)
        fade = min(max((wl32 / fp_min - _F(2)) * _F(0.5), _F(0)), _F(1))
        if fade > 0:
            n = _value_noise_s(x / wl32, y / wl32, _seed_s(seed + 7919 * k))
            out += _F(amp) * (_F(0.5) + fade * (n - _F(0.5)))
        else:  # octave below the pixel footprint: its mean (the noise is not evaluated)
            out += _F(amp * 0.5)
        total += amp
        wl, amp = wl * 0.5, amp * 0.5
    return out / _F(total)


@njit(cache=True, error_model="numpy")
def _fbm_kernel(x, y, fp, seeds, wl_x, wl_y, wl_f, amps, eps, total, out):
    """``out[i]`` = fBm of ``x[i], y[i], fp[i]`` (1-D); the per-octave constants come in the dtypes of
    the arrays they meet (wavelength per axis and per footprint, float32 amplitudes). Octave by
    octave over all the samples, each sample's octaves added in order: the sample loop vectorises
    (the noise is evaluated everywhere and kept where the octave is not faded out)."""
    for i in range(x.shape[0]):
        out[i] = _F(0)
    for k in range(seeds.shape[0]):
        wx, wy, wf, amp, seed = wl_x[k], wl_y[k], wl_f[k], amps[k], seeds[k]
        for i in range(x.shape[0]):
            fade = _F(min(max((wf / max(fp[i], eps[0]) - _F(2)) * _F(0.5), _F(0)), _F(1)))
            n = _value_noise_s(x[i] / wx, y[i] / wy, seed)
            out[i] += amp * (_F(0.5) + fade * (n - _F(0.5))) if fade > 0 else amp * _F(0.5)
    for i in range(x.shape[0]):
        out[i] = out[i] / total


def fbm(x, y, footprint, seed: int, base: float, octaves: int) -> np.ndarray:
    """Fractal value noise (mean ~0.5, in [0, 1]) of world coordinates, band-limited.

    Octave ``k`` has wavelength ``base / 2**k`` (m) and amplitude ``0.5**k``. An octave whose
    wavelength is below ~2 pixel footprints is faded to its mean, so distant texture averages
    out instead of aliasing (what mip-mapping does for image textures). ``x, y, footprint``
    broadcast together (m, float32 or float64: the arithmetic follows their dtypes); float32 out.
    """
    x, y, fp = (np.asarray(a) for a in (x, y, footprint))
    x, y, fp = (a if a.dtype.kind == "f" else a.astype(np.float64) for a in (x, y, fp))
    shape = np.broadcast_shapes(x.shape, y.shape, fp.shape)
    flat = [np.ascontiguousarray(np.broadcast_to(a, shape)).ravel() for a in (x, y, fp)]
    wl = [base / 2**k for k in range(octaves)]
    amps = [0.5**k for k in range(octaves)]
    seeds = np.array([(seed + 7919 * k) & 0xFFFFFFFF for k in range(octaves)], dtype=np.uint64)
    out = np.empty(flat[0].shape[0], np.float32)
    _fbm_kernel(flat[0], flat[1], flat[2], seeds, np.array(wl, x.dtype), np.array(wl, y.dtype),
                np.array(wl, fp.dtype), np.array(amps, np.float32), np.array([1e-6], fp.dtype),
                np.float32(sum(amps)), out)
    return out.reshape(shape)


@njit(cache=True, error_model="numpy")
def _hash_kernel(ix, iy, seed, out):
    for i in range(ix.shape[0]):
        out[i] = _hash_s(ix[i], iy[i], seed)


def _hash(ix, iy, seed) -> np.ndarray:
    """Integer lattice hash of integer-valued arrays -> float32 in [0, 1) (a murmur-style finaliser on uint32)."""
    ix, iy = np.broadcast_arrays(np.asarray(ix, dtype=np.float64), np.asarray(iy, dtype=np.float64))
    out = np.empty(ix.size, np.float32)
    _hash_kernel(ix.ravel(), iy.ravel(), np.uint64(seed & 0xFFFFFFFF), out)
    return out.reshape(ix.shape)


@njit(cache=True, error_model="numpy")
def _value_noise_kernel(x, y, seed, out):
    for i in range(x.shape[0]):
        out[i] = _value_noise_s(x[i], y[i], seed)


def _value_noise(x, y, seed) -> np.ndarray:
    """Smooth value noise in [0, 1) on the unit lattice of arrays ``x, y`` (float32 out)."""
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    out = np.empty(x.size, np.float32)
    _value_noise_kernel(x.ravel(), y.ravel(), np.uint64(seed & 0xFFFFFFFF), out)
    return out.reshape(x.shape)


@njit(cache=True, error_model="numpy", inline="always")
def _pulse_integral(u, period, start, length):
    """Integral from ``start`` of the periodic indicator of ``[start, start + length)`` (continuous in ``u``)."""
    q = np.floor((u - start) / period)
    return q * length + min(max(u - start - q * period, _F(0)), length)


@njit(cache=True, error_model="numpy", inline="always")
def _periodic_s(x, fp, period, duty, start):
    """Box-filtered (width ``fp``) coverage of a pulse of ``duty`` (fraction of ``period``) starting at
    ``start`` in every period, at ``x`` (see :func:`box_pulse`); float32 out."""
    w = max(fp, _EPS)
    period, start = _F(period), _F(start)
    length = _F(duty) * period
    hi = _pulse_integral(x + w / _F(2), period, start, length)
    lo = _pulse_integral(x - w / _F(2), period, start, length)
    return _F((hi - lo) / w)


@njit(cache=True, error_model="numpy", inline="always")
def _box_pulse_s(x, fp, period, start, length):
    """:func:`box_pulse` of one sample."""
    w = max(fp, _EPS)
    return _F((_pulse_integral(x + w / _F(2), period, start, length)
               - _pulse_integral(x - w / _F(2), period, start, length)) / w)


@njit(cache=True, error_model="numpy", inline="always")
def _band_s(x, fp, lo, hi):
    """Box-filtered (width ``fp``) coverage of the interval ``[lo, hi]`` (non-periodic); float32 out."""
    w = max(fp, _EPS)
    return _F(max(min(x + w / _F(2), hi) - max(x - w / _F(2), lo), _F(0)) / w)


@njit(cache=True, error_model="numpy")
def _box_pulse_kernel(x, fp, period, start, length, out):
    for i in range(x.shape[0]):
        out[i] = _box_pulse_s(x[i], fp[i], period, start, length)


def box_pulse(x, width, period: float, start: float, length: float) -> np.ndarray:
    """Coverage in [0, 1] of a periodic pulse (``[start, start + length)`` in every ``period``)
    over a box filter of ``width`` centred at ``x``: exact anti-aliasing of stripes, dashes,
    windows and tiles (it tends to the duty cycle when the filter spans many periods). float32 out."""
    x = np.asarray(x)
    x = x if x.dtype.kind == "f" else x.astype(np.float64)
    w = np.asarray(width, dtype=np.float32)
    shape = np.broadcast_shapes(x.shape, w.shape)
    xf = np.ascontiguousarray(np.broadcast_to(x, shape)).ravel()
    out = np.empty(xf.shape[0], np.float32)
    t = x.dtype.type
    _box_pulse_kernel(xf, np.ascontiguousarray(np.broadcast_to(w, shape)).ravel(), t(period), t(start), t(length), out)
    return out.reshape(shape)
