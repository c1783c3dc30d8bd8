"""TUM / KITTI / EuRoC files: round trips with evo's file_interface and errors naming file and line."""

from __future__ import annotations

import numpy as np
import pytest

from vobench.errors import FileFormatError
from vobench.formats import (
    atomic_write_text,
    read_euroc,
    read_kitti,
    read_trajectory,
    read_tum,
    write_kitti,
    write_trajectory,
    write_tum,
)
from vobench.trajectory import Trajectory

fi = pytest.importorskip("evo.tools.file_interface")
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402


@pytest.fixture
def traj(trajgen):
    return trajgen.random_walk(40, seed=8)


def test_tum_ours_write_evo_read(tmp_path, traj):
    path = write_tum(tmp_path / "t.txt", traj)
    theirs = fi.read_tum_trajectory_file(str(path))
    np.testing.assert_array_equal(theirs.timestamps, traj.timestamps)
    np.testing.assert_allclose(np.array(theirs.poses_se3), traj.poses, atol=1e-14)
    np.testing.assert_allclose(read_tum(path).poses, traj.poses, atol=1e-14)


def test_tum_evo_write_ours_read(tmp_path, traj):
    path = tmp_path / "e.txt"
    fi.write_tum_trajectory_file(str(path), PoseTrajectory3D(poses_se3=list(np.array(traj.poses)),
                                                             timestamps=np.array(traj.timestamps)))
    ours = read_tum(path)
    theirs = fi.read_tum_trajectory_file(str(path))
    np.testing.assert_array_equal(ours.timestamps, theirs.timestamps)
    np.testing.assert_allclose(ours.poses, np.array(theirs.poses_se3), atol=1e-15)


def test_tum_quaternion_order_is_xyzw(tmp_path):
    # 90 deg about z: (x, y, z, w) = (0, 0, sin 45, cos 45)
    s = float(np.sqrt(0.5))
    atomic_write_text(tmp_path / "q.txt", f"0.5 1 2 3 0 0 {s!r} {s!r}\n")
    traj = read_tum(tmp_path / "q.txt")
    np.testing.assert_allclose(traj.rotations[0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(traj.positions[0], [1, 2, 3])
    assert traj.timestamps[0] == 0.5


def test_tum_comments_bom_and_unnormalised_quaternions_as_evo(tmp_path):
    text = "# timestamp tx ty tz qx qy qz qw\n1.0 0 0 0 0 0 0 2\n2.5 1 0 0 0.1 0.2 0.3 0.9\n"
    path = tmp_path / "bom.txt"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    ours = read_tum(path)
    theirs = fi.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(ours.poses, np.array(theirs.poses_se3), atol=1e-15)


def test_kitti_round_trips(tmp_path, traj):
    path = write_kitti(tmp_path / "k.txt", traj)
    theirs = fi.read_kitti_poses_file(str(path))
    np.testing.assert_array_equal(np.array(theirs.poses_se3), traj.poses)  # %.18e is exact
    path2 = tmp_path / "k2.txt"
    fi.write_kitti_poses_file(str(path2), theirs)
    assert path2.read_text() == path.read_text()  # byte-identical to evo's writer
    ours = read_kitti(path2)
    assert ours.timestamps is None
    np.testing.assert_array_equal(ours.poses, traj.poses)


def test_real_kitti_file_equals_evo(shared_data):
    f = shared_data / "kitti" / "poses" / "03.txt"
    if not f.is_file():
        pytest.skip("KITTI 03 poses not in the shared data")
    np.testing.assert_array_equal(read_kitti(f).poses, np.array(fi.read_kitti_poses_file(str(f)).poses_se3))


def test_euroc_matches_evo(tmp_path):
    rows = ["#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z"]
    rng = np.random.default_rng(1)
    for k in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        rows.append(",".join([str(1403636579758555392 + k * 5000000)] + [repr(float(x)) for x in rng.normal(size=3)]
                             + [repr(float(x)) for x in q] + ["0.1", "0.2", "0.3"]))
    path = tmp_path / "data.csv"
    path.write_text("\n".join(rows) + "\n")
    ours = read_euroc(path)
    theirs = fi.read_euroc_csv_trajectory(str(path))
    np.testing.assert_array_equal(ours.timestamps, theirs.timestamps)
    np.testing.assert_allclose(ours.poses, np.array(theirs.poses_se3), atol=1e-15)
    assert read_trajectory(path, "euroc").timestamps[0] == pytest.approx(1403636579.758555392)


def _write(tmp_path, text, name="bad.txt"):
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD = "1.0 0 0 0 0 0 0 1\n"


@pytest.mark.parametrize("text,line,match", [
    (GOOD + "2.0 1 0 0 0 0 1\n", 2, "expected exactly 8 single-space-separated fields"),
    (GOOD + "2.0  1 0 0 0 0 0 1\n", 2, "exactly one space"),
    (GOOD + "2.0 1 0 0 0 0 0 1 \n", 2, "trailing"),
    ("1.0\t0 0 0 0 0 0 1\n", 1, "no tabs"),
    (GOOD + "# comment\n3.0 1 0 0 0 0 0 one\n", 3, "field 8 is not a number"),
    (GOOD + "2.0 nan 0 0 0 0 0 1\n", 2, "non-finite"),
    (GOOD + "2.0 1 0 0 0 0 0 0\n", 2, "zero quaternion"),
    ("# c\n2.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n", 3, "unsorted timestamps at lines 2 and 3"),
    (GOOD + GOOD, 2, "duplicate timestamps at lines 1 and 2"),
])
def test_tum_errors_name_file_and_line(tmp_path, text, line, match):
    path = _write(tmp_path, text)
    with pytest.raises(FileFormatError, match=match) as info:
        read_tum(path)
    assert info.value.line == line
    assert str(info.value).startswith(f"{path}:{line}: ")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("text,line,match", [
    ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", 2, "exactly 12"),
    ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1.5 0\n", 2, "non-orthonormal rotation"),
    ("1 0 0 0 0 1 0 0 0 0 1 inf\n", 1, "non-finite"),
])
def test_kitti_errors_name_file_and_line(tmp_path, text, line, match):
    with pytest.raises(FileFormatError, match=match) as info:
        read_kitti(_write(tmp_path, text))
    assert info.value.line == line


def test_euroc_and_generic_errors(tmp_path):
    with pytest.raises(FileFormatError, match="at least 8") as info:
        read_euroc(_write(tmp_path, "#h\n1000,0,0,0,1,0,0,0\n2000,1,0,0,1,0\n", "e.csv"))
    assert info.value.line == 3
    with pytest.raises(FileFormatError, match="file not found"):
        read_tum(tmp_path / "missing.txt")
    with pytest.raises(FileFormatError, match="no poses"):
        read_tum(_write(tmp_path, "# only a header\n"))
    with pytest.raises(FileFormatError, match="unknown trajectory format"):
        read_trajectory(tmp_path / "x.txt", "bag")
    with pytest.raises(Exception, match="need timestamps"):
        write_trajectory(tmp_path / "x.txt", Trajectory(np.tile(np.eye(4), (2, 1, 1))), "tum")


def test_fast_and_line_by_line_parsing_agree_exactly(tmp_path, traj):
    """A plain file takes the fromstring path, the same file with a comment the line-by-line path:
    identical arrays, for evo's %.18e and for short hand-written numbers."""
    from vobench.formats import _parse_fast

    plain = write_tum(tmp_path / "plain.tum", traj).read_text()
    rows = "0 1 2 3 0 0 0 1\n0.5 -1.25e-3 +2.5 .5 0.1 0.2 0.3 0.9\n1e1 5. 7 -0 0 0 1 1"
    for i, text in enumerate((plain, rows)):
        fast, slow = tmp_path / f"fast{i}.tum", tmp_path / f"slow{i}.tum"
        fast.write_text(text)
        slow.write_text("# header\n" + text)
        assert _parse_fast(fast.read_bytes(), 8) is not None
        assert _parse_fast(slow.read_bytes(), 8) is None
        a, b = read_tum(fast), read_tum(slow)
        np.testing.assert_array_equal(a.poses, b.poses)
        np.testing.assert_array_equal(a.timestamps, b.timestamps)


@pytest.mark.parametrize("text", [GOOD + "2.0  1 0 0 0 0 0 1\n", GOOD + "2.0 1 0 0 0 0 0 1 \n", " " + GOOD,
                                  GOOD + "\n" + GOOD, "1.0\t0 0 0 0 0 0 1\n", GOOD + "2.0 1 0 0 0 0 1\n",
                                  GOOD + "2.0 1 0 0 0 0 0 1 5\n", GOOD + "2.0 nan 0 0 0 0 0 1\n",
                                  "1.0 0 0 0 0 0 0 1\r\n", "\ufeff" + GOOD, "1.0 0 0 0 0 0 0 1e\n",
                                  "1.0 0 0 0 0 0 0 0x1\n", "1.0 0 0 0 0 0 1-2 1\n", "",
                                  "1.0 0 0 0 0 0 1.2.3 1\n", "1.0 0 0 0 0 0 0 +\n",
                                  # 6 + 8 spaces: the total count of fields is right, each line's is not
                                  "1.0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1 1\n", GOOD + "\n"])
def test_fast_parse_declines_every_malformed_file(text):
    """The fromstring path answers None (the line-by-line path then names the line) on any file
    that the strict rule refuses or whose line numbers it would shift."""
    from vobench.formats import _parse_fast

    assert _parse_fast(text.encode("utf-8"), 8) is None


def test_fast_parse_is_bit_identical_on_many_number_spellings(tmp_path):
    """The fromstring path and the line-by-line path (forced by a comment line) read the same bits
    for 2000 random rows written as %.18e, repr, %.6g, %.3f and with signs and exponents."""
    from vobench.formats import _parse_fast

    rng = np.random.default_rng(3)
    values = rng.standard_normal((2000, 12)) * 10.0 ** rng.integers(-8, 9, (2000, 12))
    spellings = ["%.18e", "%r", "%.6g", "%.3f", "%+.9E"]
    text = "".join(" ".join(spellings[(r + c) % 5] % v for c, v in enumerate(row)) + "\n"
                   for r, row in enumerate(values.tolist()))
    fast = _parse_fast(text.encode(), 12)
    assert fast is not None and fast.shape == (2000, 12)
    (tmp_path / "slow.txt").write_text("# comment\n" + text)
    (tmp_path / "fast.txt").write_text(text)
    from vobench.formats import _read_table

    slow, numbers, _ = _read_table(tmp_path / "slow.txt", " ", 12, True, "x")
    assert list(numbers)[:2] == [2, 3]
    assert fast.tobytes() == slow.tobytes()
    assert _read_table(tmp_path / "fast.txt", " ", 12, True, "x")[0].tobytes() == slow.tobytes()


@pytest.mark.parametrize("bad, line, what", [("1.0 0 0 0 0 0 1.2.3 1", 3, "field 7 is not a number"),
                                             ("1.0 0 0 0 0 0 1", 3, "got 7"),
                                             ("1.0 0 0 0 0 0 0 1 1", 3, "got 9")])
def test_malformed_line_after_fast_attempt_is_named(tmp_path, bad, line, what):
    """A file the fast path declines still gets the line-by-line error naming the bad line."""
    text = "0.0 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n" + bad + "\n2.0 0 0 0 0 0 0 1\n"
    path = tmp_path / "bad.tum"
    path.write_text(text)
    with pytest.raises(FileFormatError, match=f":{line}: .*{what}"):
        read_tum(path)


def test_eval_path_imports_neither_pandas_nor_scipy_spatial(tmp_path, traj):
    """`vobench eval` on TUM files (RPE, translation part) imports no pandas / scipy.spatial:
    those imports cost as long as scoring 100k poses (benchmarks/evaluator.py); nor numpy.ma
    (np.median's) or logging (its modules log nothing), 12 + 5 ms of its start."""
    import subprocess
    import sys

    ref, est = write_tum(tmp_path / "ref.tum", traj), write_tum(tmp_path / "est.tum", traj)
    code = ("import sys; from vobench.cli import main; rc = main(['eval', sys.argv[1], sys.argv[2], '--json']); "
            "bad = [m for m in ('pandas', 'scipy.spatial', 'torch', 'numpy.ma', 'logging') if m in sys.modules]; "
            "print('IMPORTED', bad); sys.exit(rc or bool(bad))")
    out = subprocess.run([sys.executable, "-c", code, str(ref), str(est)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "IMPORTED []" in out.stdout


def test_quaternion_poses_pass_the_rotation_test_the_reader_skips(tmp_path):
    """read_tum / read_euroc do not re-test the rotations they build from normalised quaternions:
    for extreme but accepted quaternions (tiny, huge, unnormalised, near-axis) the full constructor
    check passes on the same poses, so skipping it changes nothing."""
    from vobench import geometry

    rng = np.random.default_rng(5)
    q = rng.standard_normal((500, 4)) * 10.0 ** rng.integers(-11, 12, (500, 1))
    q[:5] = [[1e-12, 0, 0, 0], [0, 0, 0, 1e12], [1e-300, 0, 0, 1e-11], [3, 4, 0, 0], [1, 1e-12, 0, 1e-12]]
    data = np.column_stack([np.arange(500) * 0.1, rng.standard_normal((500, 3)), q])
    path = tmp_path / "q.tum"
    path.write_text("".join(" ".join(repr(float(v)) for v in row) + "\n" for row in data))
    traj = read_tum(path)
    assert geometry.is_so3(traj.rotations).all()
    checked = Trajectory(traj.poses, traj.timestamps)
    np.testing.assert_array_equal(checked.poses, traj.poses)
    assert not traj.poses.flags.writeable and not traj.timestamps.flags.writeable


@pytest.mark.parametrize("bad, what", [("1.00000000000000000x0e+00", "not a number"),
                                       ("1.000000000000000000e+00 ", "exactly one space"),
                                       ("nan", "non-finite")])
def test_malformed_token_in_an_evo_written_file_is_named(tmp_path, traj, bad, what):
    """A %.18e file (the vectorised reader's layout) with one bad token on line 3: the error names
    the file and that line, as for any other file."""
    lines = write_tum(tmp_path / "ok.tum", traj).read_text().splitlines()
    fields = lines[2].split(" ")
    fields[5] = bad
    lines[2] = " ".join(fields)
    path = tmp_path / "bad.tum"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match=what) as info:
        read_tum(path)
    assert info.value.line == 3 and str(info.value).startswith(f"{path}:3: ")


def test_deferred_quaternions_read_the_same_trajectory(tmp_path, traj, monkeypatch):
    """read_tum(defer_rotations=True) of an evo-written (%.18e) file holds the same stamps,
    positions, rotations and poses, bit for bit, and converts the quaternion text only when the
    rotations are first used; a file of another layout is read the same either way."""
    from vobench import formats

    path = write_tum(tmp_path / "e18.tum", traj)
    eager = read_tum(path)
    converted = []
    real = formats.parse_e18_tokens
    monkeypatch.setattr(formats, "parse_e18_tokens", lambda *a, **k: converted.append(a[1].shape) or real(*a, **k))
    lazy = read_tum(path, defer_rotations=True)
    assert converted == [(len(traj), 4)]  # stamps and positions only
    for name in ("timestamps", "positions"):
        assert getattr(lazy, name).tobytes() == getattr(eager, name).tobytes()
    assert lazy.rotations.tobytes() == eager.rotations.tobytes() and converted[1:] == [(len(traj), 4)]
    assert lazy.poses.tobytes() == eager.poses.tobytes() and len(converted) == 2
    short = tmp_path / "short.tum"
    short.write_text("".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in np.column_stack(
        [traj.timestamps, traj.positions, np.tile([0.1, 0.2, 0.3, 0.9], (len(traj), 1))])))
    assert read_tum(short, defer_rotations=True).poses.tobytes() == read_tum(short).poses.tobytes()


#: quaternion components at the edges of the reader's checks (|q| <= 1e12, norm >= 1e-12) as %.18e
#: tokens: tiny ones (a quaternion of four of them may be refused as zero, or may not: 1e-12 itself is
#: written 9.99...e-13) and large ones; the zero-led ones are a layout numpy never writes but the
#: reader accepts
_TINY_TOKENS = [f"{v:.18e}" for v in (0.0, -0.0, 1e-13, -3e-13, 5e-14, 1e-300, 1e-12, np.nextafter(1e-12, 0),
                                      -7e-13)] + [
    "9.999999999999999999e-13", "0.000000000000000001e+00", "0.000000000000000000e+05", "0.500000000000000000e-11"]
_LARGE_TOKENS = [f"{v:.18e}" for v in (9.99e11, 1e12, np.nextafter(1e12, 2e12), -1e13, 3e-12, 0.5, -1.0)] + [
    "1.000000000000000001e+12", "0.900000000000000000e+13"]


def test_deferred_quaternions_are_checked_exactly_as_converted_ones(tmp_path):
    """Where the deferred reader checks the quaternion text without converting all of it (only
    the tokens whose written exponent or leading zero could fail a check), it refuses every file
    the full conversion refuses, naming the same line and value, and reads every other file the
    same: 400 small %.18e files of tiny, large and ordinary quaternion components (and an
    out-of-range position on some, which must be reported first when its line or field comes first)."""
    rng = np.random.default_rng(11)
    seen = []
    for k in range(400):
        rows = []
        for i in range(4):
            kind = rng.random()
            q = (rng.choice(_TINY_TOKENS, 4) if kind < 0.35 else rng.choice(_TINY_TOKENS + _LARGE_TOKENS, 4)
                 if kind < 0.6 else [f"{v:.18e}" for v in rng.standard_normal(4)])
            position = [f"{v:.18e}" for v in rng.standard_normal(3)]
            if rng.random() < 0.1:
                position[rng.integers(3)] = f"{2e12:.18e}"
            rows.append(" ".join([f"{0.1 * i:.18e}", *position, *q]))
        path = tmp_path / f"q{k}.tum"
        path.write_text("\n".join(rows) + "\n")
        outcomes = []
        for defer in (False, True):
            try:
                t = read_tum(path, defer_rotations=defer)
                outcomes.append(("read", t.poses.tobytes(), t.timestamps.tobytes()))
            except FileFormatError as exc:
                outcomes.append(("refused", str(exc)))
        assert outcomes[0] == outcomes[1], (path.read_text(), outcomes)
        message = outcomes[0][1] if outcomes[0][0] == "refused" else ""
        seen.append("zero" if "zero quaternion" in message else "quaternion range" if "in field 5" in message
                    or "in field 6" in message or "in field 7" in message or "in field 8" in message
                    else "position range" if "out of range" in message else "read")
    counts = {kind: seen.count(kind) for kind in ("read", "zero", "quaternion range", "position range")}
    assert min(counts.values()) >= 20, counts  # every outcome well represented
