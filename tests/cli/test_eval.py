"""``vobench eval``: JSON and table output, evo parity through files, one-line errors with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from vobench import evaluate as ev
from vobench.cli import main
from vobench.formats import read_tum, write_kitti, write_tum


@pytest.fixture
def files(trajgen, tmp_path):
    ref = trajgen.random_walk(120, seed=4, turn=0.1)
    est = trajgen.perturbed(ref, seed=5, drift=0.003).scale(0.8)
    est = est.replace(timestamps=est.timestamps + 0.003)  # within the default t_max_diff
    return write_tum(tmp_path / "ref.txt", ref), write_tum(tmp_path / "est.txt", est)


def _json(capsys, argv):
    assert main(["eval", *argv, "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    return json.loads(out[0])


@pytest.mark.parametrize("argv,kw", [
    ([], {}),
    (["--relation", "angle_deg", "--delta", "5", "--unit", "meters", "--all-pairs"],
     dict(relation="angle_deg", delta=5.0, unit="meters", all_pairs=True)),
    (["--delta", "0.5", "--unit", "seconds", "--pairs-from-reference", "--align", "sim3"],
     dict(delta=0.5, unit="seconds", pairs_from_reference=True, align="sim3")),
    (["--metric", "ape", "--relation", "full", "--align", "se3", "--n-to-align", "40"],
     dict(metric="ape", relation="full", align="se3", n_to_align=40)),
    (["--metric", "ape", "--align", "scale"], dict(metric="ape", align="scale")),
    (["--metric", "ape", "--align", "origin", "--relation", "rot_part"],
     dict(metric="ape", align="origin", relation="rot_part")),
])
def test_json_equals_library(capsys, files, argv, kw):
    ref_path, est_path = files
    out = _json(capsys, [str(ref_path), str(est_path), *argv])
    res = ev.evaluate(read_tum(ref_path), read_tum(est_path), **kw)
    for name in ev.STATISTICS:
        assert out[name] == res.stats[name]
    assert out["n_matched"] == res.n_matched == 120
    assert out["n_values" if kw.get("metric") == "ape" else "n_pairs"] == res.n_pairs
    assert ("scale" in out) == (kw.get("align") in ("sim3", "scale"))


def test_defaults_equal_evo_rpe(capsys, files):
    """CLI defaults reproduce `evo_rpe tum REF EST` (trans_part, delta 1 frame, no alignment)."""
    metrics = pytest.importorskip("evo.core.metrics")
    from evo.core import sync
    from evo.tools import file_interface

    ref_path, est_path = files
    out = _json(capsys, [str(ref_path), str(est_path)])
    r, e = sync.associate_trajectories(file_interface.read_tum_trajectory_file(str(ref_path)),
                                       file_interface.read_tum_trajectory_file(str(est_path)), max_diff=0.01)
    m = metrics.RPE()
    m.process_data((r, e))
    for name, value in m.get_all_statistics().items():
        assert out[name] == pytest.approx(value, rel=1e-9, abs=1e-12)
    assert out["relation"] == "trans_part" and out["delta_unit"] == "frames" and out["delta"] == 1.0


def test_kitti_formats_and_metric(trajgen, capsys, tmp_path):
    ref = trajgen.random_walk(400, seed=1, step=1.5, turn=0.02)
    est = trajgen.perturbed(ref, seed=2, sigma_t=0.02, sigma_r=0.001)
    r, e = write_kitti(tmp_path / "gt.txt", ref), write_kitti(tmp_path / "est.txt", est)
    out = _json(capsys, [str(r), str(e), "--ref-format", "kitti", "--est-format", "kitti", "--metric", "kitti"])
    res = ev.kitti_odometry(ref.replace(timestamps=None), est.replace(timestamps=None))
    assert out["t_rel"] == pytest.approx(res.stats["t_rel"], rel=1e-12)
    assert out["r_rel"] == pytest.approx(res.stats["r_rel"], rel=1e-12)
    assert out["n_segments"] == res.n_pairs > 0


def test_human_table(capsys, files):
    ref_path, est_path = files
    assert main(["eval", str(ref_path), str(est_path), "--align", "sim3"]) == 0
    text = capsys.readouterr().out
    for word in ("RPE w.r.t. trans_part (m)", "120 matched poses", "scale", *ev.STATISTICS):
        assert word in text


def test_help_documents_every_option(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    text = capsys.readouterr().out
    for opt in ("--ref-format", "--est-format", "--metric", "--relation", "--delta", "--unit", "--all-pairs",
                "--pairs-from-reference", "--align", "--n-to-align", "--t-max-diff", "--t-offset", "--json"):
        assert opt in text


def _bad(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


GOOD3 = "1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n3.0 2 1 0 0 0 0 1\n"


@pytest.mark.parametrize("make,extra,match", [
    (lambda d: (_bad(d, "r.txt", GOOD3), _bad(d, "e.txt", "1.0 0 0 0 0 0 1\n")), [], r"e.txt:1: expected exactly 8"),
    (lambda d: (_bad(d, "r.txt", GOOD3), _bad(d, "e.txt", "1.0 0 0 inf 0 0 0 1\n")), [], "non-finite"),
    (lambda d: (_bad(d, "r.txt", "1 0 0 0 0 1 0 0 0 0 2 0\n"), _bad(d, "e.txt", GOOD3)), ["--ref-format", "kitti"],
     "r.txt:1: pose 0 has a non-orthonormal rotation"),
    (lambda d: (_bad(d, "r.txt", GOOD3), _bad(d, "e.txt", "2.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n")), [],
     "e.txt:2: unsorted timestamps"),
    (lambda d: (_bad(d, "r.txt", GOOD3), _bad(d, "e.txt", "1.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n")), [],
     "duplicate timestamps"),
    (lambda d: (_bad(d, "r.txt", GOOD3), _bad(d, "e.txt", GOOD3)), ["--metric", "ape", "--align", "sim3",
                                                                   "--n-to-align", "2"], "at least 3 poses"),
    (lambda d: (_bad(d, "r.txt", GOOD3), _bad(d, "e.txt", GOOD3.replace("1.0 ", "101.0 ").replace("2.0 ", "102.0 ")
                                                              .replace("3.0 ", "103.0 "))),
     [], "no timestamps matched"),
    (lambda d: (_bad(d, "r.txt", GOOD3), _bad(d, "e.txt", GOOD3)), ["--delta", "50", "--unit", "meters"],
     "empty pair list"),
    (lambda d: (_bad(d, "r.txt", GOOD3), _bad(d, "e.txt", GOOD3)), ["--delta", "1.5"], "integer"),
])
def test_bad_input_one_line_exit_2(capsys, tmp_path, make, extra, match):
    ref, est = make(tmp_path)
    assert main(["eval", ref, est, *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vobench eval: error: ")
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err
    import re

    assert re.search(match, err), err


def test_subprocess_error_exit_code(tmp_path):
    ref = _bad(tmp_path, "r.txt", GOOD3)
    est = _bad(tmp_path, "e.txt", "1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 x\n")
    proc = subprocess.run([sys.executable, "-m", "vobench", "eval", ref, est], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"vobench eval: error: {est}:2: field 8 is not a number ('x'); "
                                                "expected timestamp tx ty tz qx qy qz qw"]
    assert proc.stdout == ""


def _write_tum_decimals(path, traj, decimals: int):
    q = traj.quat_wxyz
    np.savetxt(path, np.column_stack([np.round(traj.timestamps, decimals), traj.positions, q[:, 1:], q[:, :1]]),
               fmt=[f"%.{decimals}f"] + ["%.9f"] * 7)
    return path


@pytest.mark.parametrize("metric", ["rpe", "ape"])
def test_millisecond_timestamps_score_as_full_precision(trajgen, capsys, tmp_path, metric):
    """An estimate written with 3-decimal stamps at nuScenes times (12 Hz, ~1.5e9 s) scores exactly
    as the full-precision one, on every frame (the issue: 8 of 29 frames matched, RPE 0.130 vs 0.077)."""
    ref = trajgen.random_walk(29, seed=3, dt=1 / 12, t0=1_532_402_927.647951)
    est = trajgen.perturbed(ref, seed=6, drift=0.002)
    ref_path = write_tum(tmp_path / "ref.txt", ref)
    full = _json(capsys, [str(ref_path), str(write_tum(tmp_path / "full.txt", est)), "--metric", metric])
    ms = _json(capsys, [str(ref_path), str(_write_tum_decimals(tmp_path / "ms.txt", est, 3)), "--metric", metric])
    assert full["n_matched"] == ms["n_matched"] == 29 and ms["coverage"] == 1.0
    for name in ev.STATISTICS:
        assert ms[name] == pytest.approx(full[name], rel=1e-6, abs=1e-9)


def test_low_coverage_refused_with_counts(trajgen, capsys, tmp_path):
    ref = trajgen.random_walk(30, seed=3)
    est = trajgen.perturbed(ref, seed=6)
    third = est.replace(timestamps=est.timestamps + np.where(np.arange(30) % 3, 0.03, 0.0))  # 2 of 3 poses off
    ref_path, est_path = write_tum(tmp_path / "ref.txt", ref), write_tum(tmp_path / "est.txt", third)
    assert main(["eval", str(ref_path), str(est_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "matched 10 of 30 reference poses (33.3%" in err and "--min-coverage" in err and len(err.splitlines()) == 1
    out = _json(capsys, [str(ref_path), str(est_path), "--min-coverage", "0"])
    assert out["n_matched"] == 10 and abs(out["coverage"] - 1 / 3) < 1e-12


def test_table_states_matched_counts(capsys, files):
    ref_path, est_path = files
    assert main(["eval", str(ref_path), str(est_path)]) == 0
    assert ("120 matched poses of 120 reference / 120 estimate poses (100.0% of the reference)"
            in capsys.readouterr().out)


@pytest.mark.parametrize("preset", [None, "2"])
def test_eval_runs_openblas_single_threaded_unless_the_user_chose(files, preset):
    """`vobench eval` starts numpy with one OpenBLAS thread (its products are per pose; the thread
    pool only costs CPU) unless OPENBLAS_NUM_THREADS is already set; the scores do not change."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    ref, est = files
    code = ("import os, sys; from vobench.cli import main; rc = main(['eval', sys.argv[1], sys.argv[2], '--json']); "
            "print('THREADS', os.environ.get('OPENBLAS_NUM_THREADS')); sys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", code, str(ref), str(est)], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    assert f"THREADS {preset or '1'}" in out.stdout
    res = json.loads(out.stdout.splitlines()[0])
    assert res["rmse"] == ev.evaluate(read_tum(ref), read_tum(est)).stats["rmse"]
