"""numpy's float32 standard normal draws, compiled: :func:`standard_normal_f32` returns exactly what
``rng.standard_normal(n, dtype=np.float32)`` returns and leaves ``rng`` in exactly the state that
call leaves it in, at about half its cost (the sensor noise of every image draws two of these).

numpy draws each value with the ziggurat of ``random_standard_normal_f`` (numpy/random/src/
distributions/distributions.c): one 32-bit word of the generator per value ~99 % of the time, a
few more for a rejected one. Here the words come from the bit generator in one block
(``random_raw``), the same ziggurat runs over them in numba (same tables, the same float32
operations, the tail's ``log1pf`` and the wedge test's double ``exp`` from the same C library), and
the generator is then set to the state after exactly the words used.
"""

from __future__ import annotations

import math
import sys

import numpy as np
from numba import njit
from numba.np.random._constants import fi_float, ki_float, wi_float, ziggurat_nor_inv_r_f, ziggurat_nor_r_f

__all__ = ["standard_normal_f32"]

# numpy's float32 ziggurat tables and constants (numba carries a copy of numpy's ziggurat_constants.h)
_KI = np.ascontiguousarray(ki_float, dtype=np.uint32)
_WI = np.ascontiguousarray(wi_float, dtype=np.float32)
_FI = np.ascontiguousarray(fi_float, dtype=np.float32)
_R = np.float32(ziggurat_nor_r_f)
_INV_R = np.float32(ziggurat_nor_inv_r_f)
_U24 = np.float32(1.0 / 16777216.0)  # next_float: the top 24 bits of a word times 2**-24


@njit(cache=True, error_model="numpy")
def _next_float(raw, j):
    """numpy's ``next_float`` of word ``j``: a float32 in [0, 1)."""
    return np.float32(raw[j] >> np.uint32(8)) * _U24


@njit(cache=True, error_model="numpy")
def _ziggurat_slow(raw, j, idx, rabs, x):
    """A value whose first word ``raw[j - 1]`` (layer ``idx``, candidate ``x``) fell outside its layer's
    rectangle, from word ``j`` on: the tail beyond r (layer 0: Marsaglia's exponential rejection) or
    the wedge's density test (in double, as numpy's C does). Returns ``(accepted, value, next word)``,
    the next word -1 when ``raw`` ran out."""
    m = raw.shape[0]
    if idx == 0:
        while True:
            if j + 1 >= m:
                return False, x, -1
            xx = -_INV_R * np.log1p(-_next_float(raw, j))
            yy = -np.log1p(-_next_float(raw, j + 1))
            j += 2
            if yy + yy > xx * xx:
                return True, (-(_R + xx) if (rabs >> np.uint32(8)) & np.uint32(1) else _R + xx), j
    if j >= m:
        return False, x, -1
    u = _next_float(raw, j)
    accept = np.float64((_FI[idx - 1] - _FI[idx]) * u + _FI[idx]) < math.exp(-0.5 * np.float64(x) * np.float64(x))
    return accept, x, j + 1


@njit(cache=True, error_model="numpy")
def _ziggurat_kernel(raw, out):
    """``out[i]``: numpy's ``random_standard_normal_f`` over the words ``raw`` (uint32, in the order
    the generator yields them). Returns the number of words used, or -1 when ``raw`` ran out."""
    m, n = raw.shape[0], out.shape[0]
    i, j = 0, 0
    while i < n:
        if j >= m:
            return -1
        r = raw[j]
        j += 1
        idx = np.int64(r & np.uint32(0xFF))
        rabs = (r >> np.uint32(9)) & np.uint32(0x7FFFFF)
        x = np.float32(rabs) * _WI[idx]
        if (r >> np.uint32(8)) & np.uint32(1):
            x = -x
        if rabs < _KI[idx]:  # inside the layer's rectangle: ~99 % of the values
            out[i] = x
            i += 1
            continue
        accept, x, j = _ziggurat_slow(raw, j, idx, rabs, x)
        if j < 0:
            return -1
        if accept:
            out[i] = x
            i += 1
    return j


def standard_normal_f32(rng: np.random.Generator, n: int) -> np.ndarray:
    """``rng.standard_normal(n, dtype=np.float32)``, bit for bit, leaving ``rng`` in the same state.

    Only for a PCG64 generator (``np.random.default_rng``) on a little-endian machine; any other
    generator is passed to numpy itself.
    """
    bg = rng.bit_generator
    n = int(n)
    if n <= 0 or type(bg) is not np.random.PCG64 or sys.byteorder != "little":
        return rng.standard_normal(n, dtype=np.float32)
    state = bg.state
    has = int(state["has_uint32"])  # a 32-bit half of the last 64-bit word, not yet used
    want = n + n // 20 + 64  # words: rejections use ~1 % more, so this suffices but for ~never
    words = bg.random_raw((want - has + 1) // 2).view(np.uint32)  # 64-bit words: low half first, as next_uint32
    raw = np.concatenate([np.array([state["uinteger"]], np.uint32), words]) if has else words
    out = np.empty(n, np.float32)
    used = _ziggurat_kernel(raw, out)
    bg.state = state
    if used < 0 or used >= raw.shape[0]:
        return rng.standard_normal(n, dtype=np.float32)  # ran out of words: numpy draws them itself
    k = used - has  # words used beyond the buffered half
    bg.advance((k + 1) // 2)
    after = bg.state
    # next_uint32 keeps the high half of each 64-bit word for the next call (has_uint32), and
    # leaves the last one it kept in uinteger once used
    if k == 0:
        after["has_uint32"], after["uinteger"] = 0, state["uinteger"]
    else:
        after["has_uint32"], after["uinteger"] = k % 2, int(words[k] if k % 2 else words[k - 1])
    bg.state = after
    return out
