"""The vectorised %.18e reader: bit-identical to Python's float() on every token, refuses every
other layout, and its power-of-five table checked against exact rational arithmetic."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from vobench import exactfloat
from vobench.exactfloat import check_e18_tokens, eisel_lemire, parse_e18_tokens, pow5_128


def _parse(tokens: list[str]):
    raw = ("\n".join(tokens) + "\n").encode()
    return parse_e18_tokens(raw, np.flatnonzero(np.frombuffer(raw, dtype=np.uint8) <= 32))


def _assert_bits_equal_float(tokens: list[str]) -> None:
    got = _parse(tokens)
    assert got is not None
    want = np.array([float(t) for t in tokens])
    bad = np.flatnonzero(got.view(np.uint64) != want.view(np.uint64))
    assert bad.size == 0, [(tokens[k], got[k], want[k]) for k in bad[:5]]


def _e18(digits: str, exponent: int, negative: bool = False) -> str:
    return f"{'-' if negative else ''}{digits[0]}.{digits[1:]}e{exponent:+03d}"


def test_table_is_5_to_the_q_to_128_bits():
    """Each entry is 5**q scaled into [2**127, 2**128), within one unit of the last place (the
    published first entries are matched exactly), for every q of the table."""
    hi, lo = pow5_128()
    assert hi.size == lo.size == 651
    known = {-342: (0xEEF453D6923BD65A, 0x113FAA2906A13B3F), -28: (0xFD87B5F28300CA0D, 0x8BCA9D6E188853FC),
             -27: (0x9E74D1B791E07E48, 0x775EA264CF55347E), -1: (0xCCCCCCCCCCCCCCCC, 0xCCCCCCCCCCCCCCCD),
             0: (0x8000000000000000, 0), 1: (0xA000000000000000, 0)}
    for q, (h, l) in known.items():
        assert (int(hi[q + 342]), int(lo[q + 342])) == (h, l), q
    for q in range(-342, 309):
        c = (int(hi[q + 342]) << 64) | int(lo[q + 342])
        assert 1 << 127 <= c < 1 << 128
        floor_log2 = (5**q).bit_length() - 1 if q >= 0 else -(5**-q).bit_length()  # 5**-q is no power of 2
        scaled = Fraction(5) ** q * Fraction(2) ** (127 - floor_log2)  # exactly, in [2**127, 2**128)
        assert 1 << 127 <= scaled < 1 << 128 and abs(c - scaled) <= 1, q


def test_awkward_tokens_are_bit_identical_to_float():
    tokens = [
        _e18("0" * 19, 0), _e18("0" * 19, 0, negative=True),  # +0.0 and -0.0
        _e18("1" + "0" * 18, 0), _e18("3" + "0" * 18, 0, True), _e18("1" + "0" * 18, 15),  # integers
        _e18("9" * 19, 99), _e18("9" * 19, -99), _e18("1" + "0" * 18, -99), _e18("1" + "0" * 18, 99, True),
        _e18("2225073858507201400", -99),  # small exponent, many digits
        _e18("0" + "5" * 18, 0), _e18("0" + "0" * 17 + "1", -5),  # a leading 0 (hand-written, not numpy's)
        f"{0.1:.18e}", f"{1 / 3:.18e}", f"{-np.pi:.18e}", f"{1e-17:.18e}", f"{2.0 ** -300:.18e}",
        f"{np.nextafter(1.0, 2.0):.18e}", f"{np.nextafter(1.0, 0.0):.18e}", f"{1.7976931348623157e99:.18e}",
    ]
    # exact halfway points between neighbouring doubles (ties go to the even one) and their neighbours
    for k in range(1, 400):
        for m in (2**53 + 2 * k + 1, 2**54 + 4 * k + 2, 2**60 + 2**8 * (2 * k + 1)):
            for d in (m - 1, m, m + 1):
                s = str(d)
                if len(s) <= 19:
                    tokens.append(_e18(s.ljust(19, "0"), len(s) - 1, negative=k % 2 == 0))
    _assert_bits_equal_float(tokens)
    assert np.signbit(_parse([_e18("0" * 19, 0, True)])[0])


def test_random_doubles_and_random_digit_strings_are_bit_identical_to_float():
    rng = np.random.default_rng(7)
    x = rng.standard_normal(20_000) * 10.0 ** rng.integers(-99, 99, 20_000)
    x = x[(np.abs(x) >= 1e-99) & (np.abs(x) < 1e99)]
    tokens = [f"{v:.18e}" for v in x]
    digits = rng.integers(0, 10, size=(20_000, 19))
    for row, e, neg in zip(digits, rng.integers(-99, 100, 20_000), rng.random(20_000) < 0.5):
        tokens.append(_e18("".join(map(str, row)), int(e), bool(neg)))  # not the spelling of any double
    _assert_bits_equal_float(tokens)


def test_undecided_values_are_converted_by_float(monkeypatch):
    """The algorithm's "cannot decide" answers (forced here, with garbage bits) go to float()."""
    real = exactfloat.eisel_lemire

    def undecided_every_third(w, q):
        bits, _ = real(w, q)
        bits[::3] = 0x7FF8DEADBEEF0000  # a NaN: must not survive
        return bits, np.arange(0, len(w), 3)

    monkeypatch.setattr(exactfloat, "eisel_lemire", undecided_every_third)
    tokens = [f"{v:.18e}" for v in np.random.default_rng(1).standard_normal(100)] + [_e18("0" * 19, 0, True)]
    _assert_bits_equal_float(tokens)


def test_subnormal_and_overflowing_results_are_left_undecided():
    bits, undecided = eisel_lemire(np.array([1, 9_999_999_999_999_999_999, 5], dtype=np.uint64),
                                   np.array([-320, 300, 0]))
    assert list(undecided) == [0, 1] and bits[2] == np.array(5.0).view(np.uint64)


@pytest.mark.parametrize("token", [
    "1.00000000000000000:e+00", "1.000000000000000000e+0:", "1.000000000000000000e*00", "1.000000000000000000e 00",
    "1.000000000000000000E+00", "+1.000000000000000000e+00", "1,000000000000000000e+00", "1.000000000000000000e+100",
    "1.0e+00", "--1.00000000000000000e+00", "1.0000000000000000000e+00", "a.000000000000000000e+00",
    "1.0000000000000000\u00e9e+00",  # a 2-byte UTF-8 letter where two digits should be: right byte length
])
def test_any_other_layout_is_refused(token):
    raw = ("1.000000000000000000e+00 " + token + "\n").encode()
    assert parse_e18_tokens(raw, np.flatnonzero(np.frombuffer(raw, dtype=np.uint8) <= 32)) is None


def test_reader_uses_it_for_numpy_layout_and_fromstring_otherwise(tmp_path, monkeypatch):
    from vobench import formats

    rows = np.random.default_rng(2).standard_normal((50, 8))
    rows[:, 0] = np.arange(50) * 0.1
    e18 = "".join(" ".join(f"{v:.18e}" for v in row) + "\n" for row in rows).encode()
    short = "".join(" ".join(f"{v:.6g}" for v in row) + "\n" for row in rows).encode()
    want_short = np.array([float(t) for t in short.split()]).reshape(50, 8)
    calls = []
    real = np.fromstring
    monkeypatch.setattr(np, "fromstring", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert formats._parse_fast(e18, 8).tobytes() == rows.tobytes() and not calls
    assert formats._parse_fast(short, 8).tobytes() == want_short.tobytes() and calls


@pytest.mark.parametrize("token", [
    "1.00000000000000000:e+00", "1.000000000000000000e*00", "+1.000000000000000000e+00", "1.0e+00",
    "--1.00000000000000000e+00", "1.0000000000000000\u00e9e+00",
])
def test_check_refuses_what_parse_refuses(token):
    raw = ("1.000000000000000000e+00 " + token + "\n").encode()
    ends = np.flatnonzero(np.frombuffer(raw, dtype=np.uint8) <= 32)
    assert check_e18_tokens(raw, ends) is None and parse_e18_tokens(raw, ends) is None


def test_columns_checked_now_and_converted_later_equal_the_whole_conversion():
    """A table's columns, as 2-D (row, column) token ends and lengths: the layout check's leading
    digits and exponents are the tokens' own, and converting the checked columns later (or some
    tokens of them) gives the whole conversion's bits."""
    rng = np.random.default_rng(4)
    values = rng.standard_normal((3000, 8)) * 10.0 ** rng.integers(-30, 30, (3000, 8))
    values[::7, 5] = 0.0
    text = "".join(" ".join(f"{v:.18e}" for v in row) + "\n" for row in values)
    raw = np.frombuffer(text.encode(), dtype=np.uint8)  # the reader's array form of the text
    ends = np.flatnonzero(raw <= 32)
    lengths = np.diff(ends, prepend=-1) - 1
    whole = parse_e18_tokens(raw, ends).reshape(3000, 8)
    assert whole.tobytes() == values.tobytes()
    e2, l2 = ends.reshape(3000, 8), lengths.reshape(3000, 8)
    lead, exponent = check_e18_tokens(raw, e2[:, 4:], l2[:, 4:])
    tokens = np.array(text.split()).reshape(3000, 8)[:, 4:]
    assert (lead == np.vectorize(lambda t: int(t.lstrip("-")[0]))(tokens)).all()
    assert (exponent == np.vectorize(lambda t: int(t.split("e")[1]))(tokens)).all()
    assert parse_e18_tokens(raw, e2[:, :4], l2[:, :4]).tobytes() == whole[:, :4].tobytes()
    assert parse_e18_tokens(raw, e2[:, 4:], l2[:, 4:], checked=True).tobytes() == whole[:, 4:].copy().tobytes()
    some = rng.random((3000, 4)) < 0.01
    later = parse_e18_tokens(raw, e2[:, 4:][some], l2[:, 4:][some], checked=True)
    assert later.tobytes() == whole[:, 4:][some].tobytes()
