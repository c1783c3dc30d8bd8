"""Exact, vectorised text -> float64 conversion of numbers in numpy's ``%.18e`` layout.

``np.savetxt``'s default format, the one evo's and vobench's TUM / KITTI writers use, writes every
number as ``[-]D.DDDDDDDDDDDDDDDDDDe[+-]XX``: 19 significant digits, a two-digit exponent. This
module converts a whole file of such tokens with numpy integer arithmetic instead of one C
``strtod`` call per token, which is what bounds ``np.fromstring`` (~0.2 s per 100k-pose TUM file).

Exactness: the 19 digits are read as an integer ``w < 10**19`` and the exponent as ``q``, and
``w * 10**q`` is rounded to the nearest float64 (ties to even) by the Eisel-Lemire algorithm
(D. Lemire, "Number parsing at a gigabyte per second", Software: Practice and Experience 51(8),
2021; the algorithm of Rust's ``core::num::dec2flt`` and of the fast_float library): a 64 x 128-bit
product with a truncated power of five, which either yields the correctly rounded result or
reports that it cannot decide. Python's ``float()`` is correctly rounded too, so every value is
bit-identical to ``float(token)``; the undecided tokens (rare: none in a typical file) are
converted by ``float()`` itself. Tokens of any other layout are not handled here (the caller
falls back to ``np.fromstring``).

The layout check and the conversion can also run apart (:func:`check_e18_tokens`, then
``parse_e18_tokens(..., checked=True)``), on any subset of a text's tokens (a table's columns as
2-D arrays of token ends): a reader can verify every byte of a column at once and convert it only
if it is needed.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["parse_e18_tokens", "check_e18_tokens", "pow5_128"]

_U = np.uint64
_M32 = _U(0xFFFFFFFF)
#: the decimal exponents the 128-bit table covers (every finite float64 and more)
_Q_MIN, _Q_MAX = -342, 308


@functools.cache
def pow5_128() -> tuple[np.ndarray, np.ndarray]:
    """``(hi, lo)`` uint64 ``(651,)``: 5**q for q in [-342, 308] as a 128-bit significand with its
    top bit set, truncated (negative q: 2**b // 5**-q + 1, as the algorithm's proof assumes)."""
    his, los = [], []
    for q in range(_Q_MIN, _Q_MAX + 1):
        if q < 0:
            p5 = 5 ** -q
            z = p5.bit_length()  # smallest z with 2**z >= 5**-q (never a power of two)
            c = (1 << (z + 127)) // p5 + 1 if q >= -27 else (1 << (2 * z + 128)) // p5 + 1
            c >>= max(0, c.bit_length() - 128)
        else:
            c = 5 ** q
            c = c << (128 - c.bit_length()) if c.bit_length() <= 128 else c >> (c.bit_length() - 128)
        his.append(c >> 64)
        los.append(c & ((1 << 64) - 1))
    return np.array(his, dtype=_U), np.array(los, dtype=_U)


def _mul128(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` 64-bit halves of the exact 128-bit products ``a * b`` (uint64 arrays)."""
    a0, a1, b0, b1 = a & _M32, a >> _U(32), b & _M32, b >> _U(32)
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> _U(32)) + (p01 & _M32) + (p10 & _M32)  # < 3 * 2**32: no overflow
    hi = p11 + (p01 >> _U(32)) + (p10 >> _U(32)) + (mid >> _U(32))
    return a * b, hi  # the low half is the product modulo 2**64: numpy's uint64 multiply wraps


def _bit_length(w: np.ndarray) -> np.ndarray:
    """Bit length of each nonzero uint64 (frexp of its float64, corrected where rounding went up)."""
    bl = np.frexp(w.astype(np.float64))[1].astype(np.int64)
    bl -= (w >> (bl - 1).astype(_U)) == 0  # w rounded up to 2**bl: one bit fewer
    return bl


def eisel_lemire(w: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The float64 bit patterns of ``w * 10**q``, correctly rounded (ties to even), and the
    indices where the algorithm cannot decide.

    Args:
        w: ``(n,)`` uint64 significands, nonzero. q: ``(n,)`` int64 decimal exponents in [-342, 308].

    Returns:
        ``(bits (n,) uint64, undecided (m,) int64 indices)``; ``bits`` is meaningless at
        ``undecided`` (the algorithm's "cannot decide" cases, subnormal and overflowing results).
    """
    hi5, lo5 = pow5_128()
    lz = 64 - _bit_length(w)
    w = w << lz.astype(_U)
    idx = q - _Q_MIN
    lo, hi = _mul128(w, hi5[idx])
    # the top 55 bits are not yet certain when the bits below them are all ones: add the second word
    close = np.flatnonzero((hi & _U(0x1FF)) == _U(0x1FF))
    if close.size:
        _, second = _mul128(w[close], lo5[idx[close]])
        new_lo = lo[close] + second  # wraps modulo 2**64
        hi[close] += (second > new_lo).astype(_U)
        lo[close] = new_lo
    undecided = np.flatnonzero(lo == _U(0xFFFFFFFFFFFFFFFF))
    undecided = undecided[(q[undecided] < -27) | (q[undecided] > 55)]
    upper = hi >> _U(63)
    shift = upper + _U(9)  # 64 - 52 mantissa bits - 3
    mantissa = hi >> shift
    # exactly halfway between two floats (possible only where 5**q is exact in 64 bits): round to even
    cand = np.flatnonzero(lo <= _U(1))
    if cand.size:
        m, qc = mantissa[cand], q[cand]
        tie = (qc >= -4) & (qc <= 23) & ((m & _U(3)) == _U(1)) & ((m << shift[cand]) == hi[cand])
        mantissa[cand[tie]] &= ~_U(1)
    mantissa += mantissa & _U(1)
    mantissa >>= _U(1)  # 53 bits with the hidden one, or 2**53 when rounding carried
    power2 = ((q * (152_170 + 65_536)) >> 16) + (63 + 1023) + upper.astype(np.int64) - lz
    # (power2 - 1) * 2**52 + mantissa: the hidden bit adds the 1 back, a carry (2**53) adds 2 and
    # leaves a zero fraction -- the IEEE bit pattern either way, without a branch
    bits = ((power2 - 1) << 52) + mantissa.view(np.int64)
    # subnormal or infinite (also by the rounding carry): left to float()
    bad = np.flatnonzero((power2 <= 0) | (power2 >= 0x7FF) | (bits >= 0x7FF << 52))
    if bad.size:
        undecided = np.union1d(undecided, bad)
    return bits.view(_U), undecided


def _eight_digits(word: np.ndarray) -> np.ndarray:
    """The number written by 8 ASCII digits packed in a little-endian uint64 (first digit lowest)."""
    v = ((word & _U(0x0F0F0F0F0F0F0F0F)) * _U(2561)) >> _U(8)
    v = ((v & _U(0x00FF00FF00FF00FF)) * _U(6553601)) >> _U(16)
    return ((v & _U(0x0000FFFF0000FFFF)) * _U(42949672960001)) >> _U(32)


#: tokens converted per block: numpy's temporaries then stay in the CPU cache (3x faster than whole arrays)
_BLOCK = 16_384


def _token_tails(raw) -> np.ndarray:
    """The 24 bytes from any offset of ``raw`` as one item (a stride-1 ``V24`` view, no copy): one
    gather of these per token brings its three 8-byte words at once, several times faster than
    three gathers of a stride-1 uint64 view (unaligned items, copied one by one)."""
    return np.ndarray(shape=(len(raw) - 23,), dtype="V24", buffer=raw, strides=(1,))


def _words(tails: np.ndarray, ends: np.ndarray):
    """``(a, b, c)``: the little-endian words of the last 24 bytes before each of ``ends``, each
    contiguous (the ~40 operations on them run faster than on the gather's strided columns)."""
    a, b, c = tails[ends - 24].view("<u8").reshape(-1, 3).T.copy()
    return a, b, c


def _prepared(raw, ends: np.ndarray, lengths):
    """``(ends, lengths)`` as 2-D int64 ``(n, k)`` views (a 1-D input is ``(n, 1)``), or None when
    no token can have the layout (nothing given, a token running past either end of ``raw``)."""
    ends = np.asarray(ends)
    if lengths is None:
        if ends.ndim != 1:
            raise ValueError("lengths are needed for a 2-D array of token ends")
        lengths = np.diff(ends, prepend=-1) - 1
    lengths = np.asarray(lengths)
    if ends.size == 0 or lengths.shape != ends.shape or ends.ndim > 2:
        return None
    ends, lengths = ends.reshape(ends.shape[0], -1), lengths.reshape(ends.shape[0], -1)
    if ends[0, 0] < max(24, lengths[0, 0]) or ends[-1, -1] >= len(raw):
        return None
    return ends, lengths


def _blocks(ends: np.ndarray, lengths: np.ndarray):
    """``(row slice, ends (m,), lengths (m,))`` of blocks of about :data:`_BLOCK` tokens: some rows
    of every column, column after column (so the block's tokens lie in one stretch of the text,
    which stays in the CPU cache, and are copied out of a column subset of a table in long runs)."""
    rows = max(1, _BLOCK // ends.shape[1])
    for lo in range(0, ends.shape[0], rows):
        block = slice(lo, lo + rows)
        yield block, ends[block].T.copy().reshape(-1), lengths[block].T.copy().reshape(-1)


def _word_blocks(raw, ends: np.ndarray, lengths: np.ndarray):
    """:func:`_blocks` of ``ends`` / ``lengths`` (as :func:`_prepared` gives them), each with the
    text as bytes and the block's token words (:func:`_words`): ``(rows, e, n, u8, a, b, c)``."""
    tails, u8 = _token_tails(raw), np.frombuffer(raw, dtype=np.uint8)
    for rows, e, n in _blocks(ends, lengths):
        yield (rows, e, n, u8, *_words(tails, e))


def parse_e18_tokens(raw, ends: np.ndarray, lengths: np.ndarray | None = None, *,
                     checked: bool = False) -> np.ndarray | None:
    """float64 values of the tokens of ``raw`` that end (exclusive) at ``ends``, or None unless
    every token has the ``%.18e`` layout.

    Args:
        raw: the text, bytes or a ``(size,)`` uint8 array.
        ends: ``(n,)`` or ``(n, k)`` int64 positions of the separator byte after each token (a 2-D
            array: e.g. some columns of a table), increasing in row-major order.
        lengths: byte length of each token, the shape of ``ends``; for a 1-D ``ends`` by default
            each token runs from just after the previous end (or the start of ``raw``).
        checked: the layout was verified already by :func:`check_e18_tokens` on these tokens (it
            is not checked again; the result is meaningless for tokens that do not have it).

    Returns:
        float64 of the shape of ``ends`` (a 2-D one in column-major order), bit-identical to
        ``float()`` of each token, or None when a token is not exactly ``[-]D.DDDDDDDDDDDDDDDDDDe[+-]XX``
        (every byte is checked; nothing is converted then).
    """
    prepared = _prepared(raw, ends, lengths)
    if prepared is None:
        return None
    k, m = prepared[0].shape[1], prepared[0].shape[0]
    out = np.empty((k, m))  # column after column, as the blocks come
    for rows, e, n, u8, a, b, c in _word_blocks(raw, *prepared):
        if not checked and not _layout_ok(u8, e, n, a, b, c):
            return None
        bits, undecided = _block_bits(a, b, c, n == 25)
        values = bits.view(np.float64)
        for j in undecided:  # the algorithm's rare "cannot decide": Python's own correctly rounded float()
            values[j] = float(bytes(raw[e[j] - n[j]:e[j]]))
        out[:, rows] = values.reshape(k, -1)
    return out.T if np.ndim(ends) == 2 else out[0]


def check_e18_tokens(raw, ends: np.ndarray, lengths: np.ndarray | None = None):
    """Verify, byte for byte, that every token has the ``%.18e`` layout, without converting it.

    For a caller that converts the tokens later (``parse_e18_tokens(..., checked=True)``) and
    needs only bounds of their magnitudes now: a token of leading digit ``D`` and written exponent
    ``X`` lies in ``[D, D + 1) * 10**X`` in absolute value.

    Args:
        raw, ends, lengths: as :func:`parse_e18_tokens`.

    Returns:
        ``(leading digit (int8), written exponent (int16))``, arrays of the shape of ``ends``, or None
        when a token does not have the layout.
    """
    prepared = _prepared(raw, ends, lengths)
    if prepared is None:
        return None
    k, m = prepared[0].shape[1], prepared[0].shape[0]
    lead, exponent = np.empty((k, m), dtype=np.int8), np.empty((k, m), dtype=np.int16)
    for rows, e, n, u8, a, b, c in _word_blocks(raw, *prepared):
        if not _layout_ok(u8, e, n, a, b, c):
            return None
        lead[:, rows] = (a & _U(0x0F)).reshape(k, -1)
        exponent[:, rows] = _exponent(c).reshape(k, -1)
    return (lead.T, exponent.T) if np.ndim(ends) == 2 else (lead[0], exponent[0])


#: (mask, pattern, digit lanes) of the three words of a token: a = "D.dddddd", b = "dddddddd",
#: c = "dddde" + sign + "XX" (lowest byte first). A digit is 0x30-0x39: high nibble 3, and still
#: high nibble 3 after adding 6 (no lane overflows into the next: each is <= 0x3F before).
_A = (_U(0xF0F0F0F0F0F0FFF0), _U(0x3030303030302E30), _U(0x0606060606060006))
_B = (_U(0xF0F0F0F0F0F0F0F0), _U(0x3030303030303030), _U(0x0606060606060606))
_C = (_U(0xF0F000FFF0F0F0F0), _U(0x3030006530303030), _U(0x0606000006060606))


def _word_ok(word: np.ndarray, spec) -> bool:
    mask, pattern, six = spec
    return bool(np.all((word & mask) == pattern) and np.all(((word + six) & mask) == pattern))


def _layout_ok(u8: np.ndarray, ends: np.ndarray, length: np.ndarray, a, b, c) -> bool:
    """Whether every token of a block (its end, byte length and three words) is ``%.18e``."""
    negative = length == 25
    if not (np.all(negative | (length == 24)) and np.all(u8[ends[negative] - 25] == 0x2D)):  # '-'
        return False
    sign = (c >> _U(40)) & _U(0xFF)  # the exponent's
    return (_word_ok(a, _A) and _word_ok(b, _B) and _word_ok(c, _C)
            and bool(np.all((sign == _U(0x2B)) | (sign == _U(0x2D)))))  # '+' or '-'


def _exponent(c: np.ndarray) -> np.ndarray:
    """The written decimal exponent (int64) of tokens whose last word is ``c`` ("dddde" + sign + "XX")."""
    digits = (((c >> _U(48)) & _U(0x0F)) * _U(10) + ((c >> _U(56)) & _U(0x0F))).view(np.int64)
    # the sign byte is '+' (0x2B) or '-' (0x2D): 0x2C minus it is +1 or -1 (no masked assignment)
    return digits * (0x2C - ((c >> _U(40)) & _U(0xFF)).view(np.int64))


def _block_bits(a: np.ndarray, b: np.ndarray, c: np.ndarray, negative: np.ndarray):
    """``(float64 bits, indices left undecided)`` of one block of ``%.18e`` tokens (their three
    words and signs)."""
    w = ((a & _U(0x0F)) * _U(10**18)
         + _eight_digits((a & _U(0xFFFFFFFFFFFF0000)) | _U(0x3030)) * _U(10**12)  # "00dddddd"
         + _eight_digits(b) * _U(10**4)
         + _eight_digits((c << _U(32)) | _U(0x30303030)))  # "0000dddd"
    q = _exponent(c) - 18
    if w.all():  # a reduction, cheaper than listing the nonzero ones
        bits, undecided = eisel_lemire(w, q)
    else:
        nonzero = np.flatnonzero(w)
        bits = np.zeros(len(w), dtype=_U)  # w == 0: +0.0, the sign set below
        bits[nonzero], undecided = eisel_lemire(w[nonzero], q[nonzero])
        undecided = nonzero[undecided]
    bits |= negative.astype(_U) << _U(63)
    return bits, undecided
