"""Trajectory files: TUM, KITTI and EuRoC, read and written exactly as evo 1.38.1 does.

* **TUM**: ``timestamp tx ty tz qx qy qz qw`` per line, separated by exactly one space (evo
  reads with ``csv.reader(delimiter=' ')``: double spaces, tabs or a trailing space are errors),
  lines starting with ``#`` skipped. Quaternion order in the file is **x,y,z,w**; quaternions
  are normalised when turned into matrices (as evo does).
* **KITTI**: 12 values per line, the row-major 3x4 ``[R | t]`` of ``T_world_body``; no timestamps.
* **EuRoC** ground-truth csv: comma-separated, ``#`` header, >= 8 columns: ``t[ns]``,
  ``p_x p_y p_z``, then the quaternion in **w,x,y,z** order (not TUM's order).

Readers raise :class:`vobench.errors.FileFormatError` naming the file, the line number (1-based)
and what was expected. Writers write atomically (temporary file + rename).
"""

from __future__ import annotations

import os
import re
from enum import StrEnum, unique
from pathlib import Path

import numpy as np

from vobench import geometry
from vobench.errors import FileFormatError, TrajectoryError
from vobench.exactfloat import check_e18_tokens, parse_e18_tokens
from vobench.trajectory import Trajectory

__all__ = [
    "TrajectoryFormat",
    "FORMATS",
    "read_tum",
    "write_tum",
    "read_kitti",
    "write_kitti",
    "read_euroc",
    "read_trajectory",
    "write_trajectory",
    "atomic_write_text",
    "atomic_write_bytes",
]

@unique
class TrajectoryFormat(StrEnum):
    """The trajectory file formats read here."""

    #: ``timestamp tx ty tz qx qy qz qw`` per line (what evo's ``write_tum_trajectory_file`` writes)
    TUM = "tum"
    #: 12 values of a row-major 3x4 ``[R | t]`` per line, no timestamps
    KITTI = "kitti"
    #: EuRoC csv ``t[ns], px, py, pz, qw, qx, qy, qz, ...``
    EUROC = "euroc"


FORMATS = tuple(f.value for f in TrajectoryFormat)


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    import tempfile  # here, not at the top: 3 ms of every `vobench eval` start, which writes nothing

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    """Atomic text write (UTF-8); see :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _read_bytes(path) -> bytes:
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise FileFormatError(path, None, "file not found") from None
    except OSError as exc:
        raise FileFormatError(path, None, f"cannot read file ({exc.strerror})") from None


def _read_array(path) -> np.ndarray:
    """The file's bytes as a ``(size,)`` uint8 array (errors as :func:`_read_bytes`). Read into
    numpy's memory rather than a bytes object: numpy asks for huge pages above 4 MB, so a large
    file costs the kernel a tenth of the page faults (benchmarks/history.md)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            out = np.empty(os.fstat(fh.fileno()).st_size, dtype=np.uint8)
            got = fh.readinto(out)
            rest = fh.read()  # a pipe (size 0) or a file that grew since: what is left, as read_bytes reads it
    except FileNotFoundError:
        raise FileFormatError(path, None, "file not found") from None
    except OSError as exc:
        raise FileFormatError(path, None, f"cannot read file ({exc.strerror})") from None
    out = out[:got]
    return np.concatenate([out, np.frombuffer(rest, dtype=np.uint8)]) if rest else out


def _read_lines(path, raw: bytes | None = None):
    """Data lines as ``(line_number, text)``, skipping ``#`` comments and a UTF-8 BOM (as evo)."""
    path = Path(path)
    raw = _read_bytes(path) if raw is None else raw
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FileFormatError(path, None, f"not UTF-8 text (byte {exc.start})") from None
    lines = text.splitlines()
    numbers = [k + 1 for k, line in enumerate(lines) if line and not line.startswith("#")]
    return [lines[k - 1] for k in numbers], numbers


#: the bytes a file may hold to take the fast path: digits, signs, decimal points, exponent marks,
#: the single-space separator and ``\n`` (no comment, tab, carriage return, letter of nan/inf)
_PLAIN_NUMERIC_BYTES = b"0123456789+-.eE \n"


def _parse_fast(raw: bytes, n_fields: int):
    """A plain file's numbers in bulk, ``(n, n_fields)`` float64; ``None`` (use the line-by-line
    checks) on any doubt.

    Taken only when the file is nothing but lines of ``n_fields`` numbers separated by exactly one
    space, checked in bulk on the separator positions: only :data:`_PLAIN_NUMERIC_BYTES`, exactly
    ``n_fields - 1`` spaces then a newline per line, no empty field (no doubled, leading or trailing
    space, no empty line); ``fromstring`` consumes the whole text (numpy 2.4 raises ValueError on a
    token that is not a number; older versions warn, turned into an error here), yields exactly
    ``n_fields`` values per line (a malformed token such as ``1.2.3`` that ``fromstring`` read as two
    numbers would make the count too large) and every value is finite. ``fromstring`` converts each token with
    ``PyOS_string_to_double``, Python's own ``float()``: the values are bit-identical to the
    line-by-line path's. A file with comments, a BOM, CRLF endings or any error goes the
    line-by-line way, which names the line. No pandas: importing it costs more than the parse.
    A file whose every token has ``np.savetxt``'s ``%.18e`` layout (what evo and vobench write) is
    converted by :func:`vobench.exactfloat.parse_e18_tokens` instead of ``fromstring``: also exact
    (correctly rounded, so bit-identical to ``float()``), ~3x faster.
    """
    table = _fast_table(raw, n_fields)
    return None if table is None else table[0]


def _plain_separators(raw, n_fields: int):
    """``(text, separator positions (n * n_fields,), token byte lengths (n * n_fields,), n)`` of a
    file of ``n`` lines of ``n_fields`` single-space separated fields (see :func:`_parse_fast`), or
    None. ``raw``: bytes or a uint8 array; ``text`` is it as a uint8 array, with a final newline
    added if it had none."""
    u8 = np.frombuffer(raw, dtype=np.uint8)
    if not u8.size:
        return None
    if u8[-1] != 10:
        u8 = np.append(u8, np.uint8(10))  # an unterminated last line (a copy, only then)
    # the separators: space (32) and newline (10); any other byte <= 32 (tab, CR, NUL) fails below
    seps = np.flatnonzero(u8 <= 32)
    if seps.size % n_fields:
        return None
    n = seps.size // n_fields
    # separators in file order, n_fields per line: n_fields - 1 spaces, then the newline
    kinds = u8[seps].reshape(n, n_fields)
    if not (np.all(kinds[:, -1] == 10) and np.all(kinds[:, :-1] == 32)):
        return None
    # every field non-empty: no doubled, leading or trailing space, no empty line (the slow path
    # skips empty lines, which would shift the line numbers). The fields' byte lengths, written in
    # place (np.diff with prepend= copies the whole array first)
    lengths = np.empty_like(seps)
    lengths[0] = seps[0]
    np.subtract(seps[1:], seps[:-1], out=lengths[1:])
    lengths[1:] -= 1
    if np.any(lengths < 1):
        return None
    return u8, seps, lengths, n


def _fast_table(raw, n_fields: int, deferred: int = 0):
    """:func:`_parse_fast`, optionally deferring the conversion of the last ``deferred`` columns.

    Returns:
        None (as :func:`_parse_fast`), or ``(values, late)``: ``values`` ``(n, n_fields)`` and
        ``late`` None; or, when ``deferred`` and the file is ``%.18e`` throughout, ``values`` of the
        first ``n_fields - deferred`` columns and ``late`` a :class:`_DeferredColumns` of the others.
    """
    plain = _plain_separators(raw, n_fields)
    if plain is None:
        return None
    raw, seps, lengths, n = plain
    if deferred:
        split = _deferring_e18(raw, seps.reshape(n, n_fields), lengths.reshape(n, n_fields), n_fields - deferred)
        if split is not None:
            return split
    # np.savetxt's "%.18e" layout (evo's and vobench's writers), every byte of every token checked:
    # converted exactly without one strtod call per token (vobench.exactfloat), ~3x faster
    data = parse_e18_tokens(raw, seps, lengths)
    if data is None:  # any other layout: numpy's fromstring (strtod), on plain numeric bytes only
        text = raw.tobytes()
        if text.translate(None, _PLAIN_NUMERIC_BYTES):  # any byte left after deleting the plain ones
            return None
        import warnings

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # "could not be read to its end": a token is not a number
                data = np.fromstring(text, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    if data.size != n_fields * n or not np.all(np.isfinite(data)):
        return None
    return data.reshape(n, n_fields), None


def _deferring_e18(raw: np.ndarray, ends: np.ndarray, lengths: np.ndarray, k: int):
    """``(first k columns (n, k) float64, _DeferredColumns of the others)`` of a table whose every
    token is ``%.18e`` (``ends``, ``lengths``: ``(n, n_fields)`` separator positions and token
    lengths), or None. The deferred tokens are checked byte for byte now (refusing the file as the
    full conversion would), converted later."""
    late_ends, late_lengths = ends[:, k:], lengths[:, k:]  # views; row-major, still increasing
    bounds = check_e18_tokens(raw, late_ends, late_lengths)
    if bounds is None:
        return None
    early = parse_e18_tokens(raw, ends[:, :k], lengths[:, :k])
    if early is None:
        return None
    # %.18e values are finite (two exponent digits: |v| < 1e100), as the full path's check requires
    return early, _DeferredColumns(raw, late_ends, late_lengths, *bounds)


class _DeferredColumns:
    """Columns of a ``%.18e`` table whose every byte was checked at read time and which are
    converted only when first needed (a TUM file's quaternions, which an APE of the translation
    part never needs: their conversion is about half of reading the file).

    Attributes:
        lead, exponent: ``(n, m)`` leading digit (int8) and written decimal exponent (int16) of each token:
            its absolute value lies in ``[lead, lead + 1) * 10**exponent``.
    """

    def __init__(self, raw: np.ndarray, ends: np.ndarray, lengths: np.ndarray, lead: np.ndarray,
                 exponent: np.ndarray):
        self._raw, self._ends, self._lengths = raw, ends, lengths
        self.lead, self.exponent = lead, exponent

    @property
    def shape(self) -> tuple[int, int]:
        return self.lead.shape

    def values(self) -> np.ndarray:
        """All values ``(n, m)`` float64, exactly as the full conversion gives them."""
        return parse_e18_tokens(self._raw, self._ends, self._lengths, checked=True)

    def values_where(self, rows: np.ndarray, mask: np.ndarray, fill: float) -> np.ndarray:
        """``(len(rows), m)`` float64 of some rows: the exact value where ``mask`` (of that shape)
        is set, ``fill`` elsewhere."""
        out = np.full((len(rows), self.shape[1]), fill)
        if mask.any():
            ends, lengths = self._ends[rows][mask], self._lengths[rows][mask]
            out[mask] = parse_e18_tokens(self._raw, ends, lengths, checked=True)
        return out


def _read_table(path, sep: str, n_fields: int, exact: bool, what: str, deferred: int = 0):
    """``(data, line numbers, late)`` of a trajectory file's data lines: ``data`` ``(n, n_fields)``
    float64 and ``late`` None; or, with ``deferred`` and a ``%.18e`` file, ``data`` of the first
    ``n_fields - deferred`` columns and ``late`` the others (:class:`_DeferredColumns`)."""
    if exact and sep == " ":
        raw = _read_array(path)
        fast = _fast_table(raw, n_fields, deferred)
        if fast is not None:
            return fast[0], range(1, len(fast[0]) + 1), fast[1]
        raw = raw.tobytes()
    else:
        raw = _read_bytes(path)
    lines, numbers = _read_lines(path, raw)
    return _parse_table(path, lines, numbers, sep, n_fields, exact, what), numbers, None


def _parse_table(path, lines, numbers, sep: str, n_fields: int, exact: bool, what: str) -> np.ndarray:
    """Parse ``lines`` into a float64 ``(n, n_fields)`` array; on any problem name the first bad line."""
    if sep == " ":
        counts = [line.count(" ") + 1 for line in lines]
    else:
        counts = [line.count(sep) + 1 for line in lines]
    for line, number, count in zip(lines, numbers, counts):
        if (count != n_fields) if exact else (count < n_fields):
            hint = ""
            if sep == " " and ("\t" in line or "  " in line or line.endswith(" ") or line.startswith(" ")):
                hint = " (fields must be separated by exactly one space: no tabs, no repeated or trailing spaces)"
            raise FileFormatError(
                path, number, f"expected {'exactly' if exact else 'at least'} {n_fields} "
                f"{'single-space' if sep == ' ' else repr(sep)}-separated fields ({what}), "
                f"got {count}{hint}: {line[:80]!r}"
            )
    if not lines:
        raise FileFormatError(path, None, f"no poses in the file; expected lines of {what}")
    try:
        if exact:
            # One split over the whole text is much faster than a per-line float conversion.
            joined = " ".join(lines) if sep == " " else sep.join(lines)
            data = np.array(joined.split(sep), dtype=np.float64).reshape(len(lines), n_fields)
        else:
            data = np.array([line.split(sep)[:n_fields] for line in lines], dtype=np.float64)
    except ValueError:
        for line, number in zip(lines, numbers):
            parts = line.split(sep)[:n_fields]
            for col, part in enumerate(parts):
                try:
                    float(part)
                except ValueError:
                    raise FileFormatError(
                        path, number, f"field {col + 1} is not a number ({part!r}); expected {what}"
                    ) from None
        raise  # pragma: no cover - every ValueError above names its line
    if not np.all(np.isfinite(data)):
        row = int(np.flatnonzero(~np.isfinite(data).all(axis=1))[0])
        raise FileFormatError(path, numbers[row], f"non-finite value (nan or inf); expected finite {what}")
    return data


#: largest magnitude accepted for a position (m), a rotation-matrix entry or a quaternion component:
#: beyond it squares and products overflow or swamp float64 arithmetic (1e200 would give inf RMSE)
MAX_ABS_VALUE = 1e12


def _check_range(path, numbers, data, columns: slice, what: str) -> None:
    """FileFormatError naming the first line whose ``columns`` exceed :data:`MAX_ABS_VALUE`."""
    if not len(data):
        return
    big = np.abs(data[:, columns]) > MAX_ABS_VALUE  # a slice: a view, no copy of the columns
    if big.any():
        row, col = (int(v[0]) for v in np.nonzero(big))
        field = range(data.shape[1])[columns][col]
        raise FileFormatError(path, numbers[row], f"value {data[row, field]:g} in field {field + 1} is out of "
                                                  f"range (|{what}| <= {MAX_ABS_VALUE:g}: larger values overflow "
                                                  f"float64 arithmetic)")


def _trajectory(path, numbers, poses, stamps, name, positions=None, rotations=None) -> Trajectory:
    """The file's trajectory from ``poses``, or (quaternion formats) from ``positions`` ``(N, 3)``
    and ``rotations``, a callable building the ``(N, 3, 3)`` matrices from the file's normalised
    quaternions when first needed (orthonormal to rounding: not re-tested, which would cost more
    than building them); TrajectoryError (the timestamps) as a FileFormatError naming the line."""
    try:
        if rotations is not None:
            return Trajectory._deferred(positions, stamps, rotations=rotations, name=name, check_stamps=True)
        return Trajectory(poses, stamps, name=name)
    except TrajectoryError as exc:
        msg = str(exc)
        msg = msg.split(": ", 1)[-1]
        # Map indices back to lines of the file ("indices k and k+1" -> the line of k+1).
        pair = re.search(r"indices (\d+) and (\d+)", msg)
        if pair:
            a, b = int(pair.group(1)), int(pair.group(2))
            msg = msg.replace(pair.group(0), f"lines {numbers[a]} and {numbers[b]}")
            raise FileFormatError(path, numbers[b], msg) from None
        m = re.search(r"(?:pose|index) (\d+)", msg)
        line = numbers[int(m.group(1))] if m and int(m.group(1)) < len(numbers) else None
        raise FileFormatError(path, line, msg) from None


def _quat_rotations(quats, order: str) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` of a file's quaternions ``(N, 4)`` (``xyzw`` or ``wxyz``)."""
    if not len(quats):
        return np.zeros((0, 3, 3))
    return (geometry.quat_xyzw_to_matrix if order == "xyzw" else geometry.quat_wxyz_to_matrix)(quats)


def read_tum(path, name: str | None = None, *, defer_rotations: bool = False) -> Trajectory:
    """Read a TUM file (``timestamp tx ty tz qx qy qz qw``, quaternion **x,y,z,w**).

    The rotation matrices are built when first used. ``defer_rotations`` (for a caller that
    expects to need the positions only: ``vobench eval`` for an APE of the translation part, see
    :func:`vobench.evaluate.uses_rotations`) also defers the conversion of a ``%.18e`` file's
    quaternion text: every byte of it is checked now, as are the range and zero-quaternion checks,
    so the same files are refused with the same messages, and the rotations, when used after all,
    are the same bits. It makes reading a file whose rotations are never used much cheaper, one
    whose rotations are somewhat dearer (the text is visited twice).
    """
    data, numbers, late = _read_table(path, " ", 8, True, "timestamp tx ty tz qx qy qz qw",
                                      deferred=4 if defer_rotations else 0)
    if late is None:
        checked, lines = data, numbers
        quats = data[:, 4:8]

        def rotations():
            return _quat_rotations(quats, "xyzw")
    else:
        # The quaternions of a %.18e file, converted when the rotations are first needed. The checks
        # below run on the lines where one could fail, in file order, so they stop at the same line
        # as on every line; there they see the quaternions' exact values wherever one could fail:
        # |q| > 1e12 needs a written exponent >= 12 (|q| lies in [D, D+1) * 10**X), a quaternion of
        # norm < 1e-12 has every component below 1e-12, so zero-led or of exponent <= -13. Every
        # other component is 1.0 for them, which fails neither check, as its true value does not (a
        # row holding one has a norm of at least that component's, >= 1e-12).
        extreme = (late.exponent >= 12) | (late.exponent <= -13) | (late.lead == 0)
        rows = np.flatnonzero(extreme.any(axis=1) | (np.abs(data[:, 1:4]) > MAX_ABS_VALUE).any(axis=1))
        checked = np.concatenate([data[rows], late.values_where(rows, extreme[rows], 1.0)], axis=1)
        lines = [numbers[k] for k in rows]

        def rotations():
            return _quat_rotations(late.values(), "xyzw")
    _check_range(path, lines, checked, slice(1, 8), "position or quaternion component")
    zero = np.linalg.norm(checked[:, 4:8], axis=1) < 1e-12
    if np.any(zero):
        raise FileFormatError(path, lines[int(np.flatnonzero(zero)[0])],
                              "zero quaternion; expected a rotation qx qy qz qw")
    return _trajectory(path, numbers, None, data[:, 0], name if name is not None else Path(path).stem,
                       positions=data[:, 1:4].copy(), rotations=rotations)


def read_kitti(path, name: str | None = None) -> Trajectory:
    """Read a KITTI pose file (12 values per line: row-major 3x4 ``[R | t]``); no timestamps."""
    data, numbers, _ = _read_table(path, " ", 12, True, "12 values of a row-major 3x4 pose")
    _check_range(path, numbers, data, slice(0, 12), "pose entry")
    poses = np.zeros((len(data), 4, 4))
    poses[:, :3, :] = data.reshape(-1, 3, 4)
    poses[:, 3, 3] = 1.0
    return _trajectory(path, numbers, poses, None, name if name is not None else Path(path).stem)


def read_euroc(path, name: str | None = None) -> Trajectory:
    """Read a EuRoC ground-truth csv (``t[ns], px, py, pz, qw, qx, qy, qz, ...``)."""
    data, numbers, _ = _read_table(path, ",", 8, False, "t[ns],px,py,pz,qw,qx,qy,qz")
    _check_range(path, numbers, data, slice(1, 8), "position or quaternion component")
    if np.any(np.linalg.norm(data[:, 4:8], axis=1) < 1e-12):
        row = int(np.flatnonzero(np.linalg.norm(data[:, 4:8], axis=1) < 1e-12)[0])
        raise FileFormatError(path, numbers[row], "zero quaternion; expected qw qx qy qz")
    quats = data[:, 4:8]
    return _trajectory(path, numbers, None, data[:, 0] / 1e9, name if name is not None else Path(path).stem,
                       positions=data[:, 1:4].copy(), rotations=lambda: _quat_rotations(quats, "wxyz"))


def _format_rows(data: np.ndarray) -> str:
    """Rows joined by single spaces with ``%.18e`` (np.savetxt's default, what evo writes)."""
    fmt = " ".join(["%.18e"] * data.shape[1])
    return "".join(fmt % tuple(row) + "\n" for row in data)


def write_tum(path, traj: Trajectory) -> Path:
    """Write ``traj`` as TUM (needs timestamps), atomically, with evo's number format."""
    if traj.timestamps is None:
        raise TrajectoryError(f"{path}: TUM files need timestamps; this trajectory has none (write KITTI instead)")
    q = geometry.matrix_to_quat_xyzw(traj.rotations) if len(traj) else np.zeros((0, 4))
    data = np.column_stack([traj.timestamps, traj.positions, q]) if len(traj) else np.zeros((0, 8))
    return atomic_write_text(path, _format_rows(data))


def write_kitti(path, traj: Trajectory) -> Path:
    """Write ``traj`` as a KITTI pose file (row-major 3x4), atomically; timestamps are not stored."""
    return atomic_write_text(path, _format_rows(traj.poses[:, :3, :].reshape(-1, 12)))


def read_trajectory(path, fmt: str, name: str | None = None, *, defer_rotations: bool = False) -> Trajectory:
    """Read ``path`` in format ``fmt`` (``tum``, ``kitti`` or ``euroc``); ``defer_rotations``: see
    :func:`read_tum` (the other formats ignore it)."""
    readers = {"tum": read_tum, "kitti": read_kitti, "euroc": read_euroc}
    if fmt not in readers:
        raise FileFormatError(path, None, f"unknown trajectory format {fmt!r}; expected one of {', '.join(FORMATS)}")
    if fmt == "tum":
        return read_tum(path, name, defer_rotations=defer_rotations)
    return readers[fmt](path, name)


def write_trajectory(path, traj: Trajectory, fmt: str) -> Path:
    """Write ``traj`` to ``path`` as ``tum`` or ``kitti``."""
    writers = {"tum": write_tum, "kitti": write_kitti}
    if fmt not in writers:
        raise FileFormatError(path, None, f"cannot write format {fmt!r}; expected tum or kitti")
    return writers[fmt](path, traj)
