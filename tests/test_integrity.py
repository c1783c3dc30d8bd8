"""Issue 14: results you can trust after any mistake.

One validation path (what `data check` finds, `run` refuses to score), results keyed by what made
them, one writer per folder, a failed attempt never destroying a good result, tables refusing
partial input, errors reported once up front, workers dying with their parent.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent / "data"))
from nuscenes_fixture import build_mini_nuscenes  # noqa: E402

from vobench.cli import main  # noqa: E402
from vobench.errors import DataError  # noqa: E402
from vobench.methods import REGISTRY  # noqa: E402
from vobench.runner import LOCK_NAME, STAGING, OutputLock, read_status, run_method  # noqa: E402

MOVING = ["scene-0061", "scene-0103"]  # the fixture's moving scenes (scene-0553 is static)

FLAKY_METHOD = '''
from dataclasses import dataclass
from vobench.methods import MethodResult
from vobench.trajectory import Trajectory
import numpy as np

@dataclass(frozen=True)
class FlakyConfig:
    raise_on: str = ""
    offset: float = 0.0

def run_sequence(sequence, config, camera=None, checkpoint=None):
    if sequence.name == config.raise_on:
        raise RuntimeError("deliberate failure")
    gt = sequence.camera(camera).ego_poses
    poses = gt.poses.copy()
    poses[:, 0, 3] += config.offset * np.arange(len(gt))
    return MethodResult(Trajectory(poses, gt.timestamps), "complete", "", len(gt), len(gt))

from vobench.method_api import Artifact, ArtifactKind, Method

class Flaky(Method):
    name = "flaky"
    config_class = FlakyConfig

    def run(self, sequence, config, context):
        return run_sequence(sequence, config, camera=context.camera)

class FlakyWithCheckpoint(Flaky):
    artifacts = (Artifact(ArtifactKind.CHECKPOINT, "flaky/best.pt", "flaky"),)
'''


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    root = tmp_path_factory.mktemp("mini_ns_pristine")
    build_mini_nuscenes(root)
    return root


@pytest.fixture
def ds(pristine, tmp_path):
    """A private copy of the miniature nuScenes folder the test may break."""
    root = tmp_path / "data"
    shutil.copytree(pristine, root)
    return root


@pytest.fixture
def flaky(tmp_path, monkeypatch):
    (tmp_path / "vobench_test_flaky.py").write_text(FLAKY_METHOD)
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    importlib.invalidate_caches()
    module = importlib.import_module("vobench_test_flaky")
    monkeypatch.setitem(REGISTRY, "flaky", module.Flaky())
    return "flaky"


def table_path(root, name):
    return Path(root) / "v1.0-mini" / f"{name}.json"


def edit(root, name, fn):
    path = table_path(root, name)
    rows = json.loads(path.read_text())
    rows = fn(rows) or rows
    path.write_text(json.dumps(rows))


def cli(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def snapshot(folder) -> dict:
    """path -> sha256 of every file under ``folder``."""
    folder = Path(folder)
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def run_cli(ds, out, *extra):
    return ["run", "--method", "zero-motion", "--data", str(ds), "--split", "all", "--only", *MOVING,
            "--out", str(out), "--no-progress", *extra]


def first_cam_rows(root, scene="scene-0061", channel="CAM_FRONT"):
    from vobench.data import open_dataset

    return open_dataset(root).sequence(scene).camera(channel)


# ------------------------------------------------------------------ 1. one validation path
def test_duplicate_ego_token_with_another_pose_fails_check_and_run(ds, tmp_path, capsys):
    stream = first_cam_rows(ds)
    ego_token = None
    sd = json.loads(table_path(ds, "sample_data").read_text())
    for r in sd:
        if r["filename"].endswith(Path(stream.image_paths[3]).name):
            ego_token = r["ego_pose_token"]

    def add_duplicate(rows):
        rec = next(r for r in rows if r["token"] == ego_token)
        return [{**rec, "translation": [rec["translation"][0] + 30.0, 5.0, 0.0]}, *rows]  # placed first

    edit(ds, "ego_pose", add_duplicate)
    rc, out, _ = cli(["data", "check", str(ds), "--no-progress"], capsys)
    assert rc == 2 and "ego_pose.json" in out and f"duplicate token {ego_token}" in out and "another pose" in out
    out_dir = tmp_path / "r"
    rc, out, err = cli(run_cli(ds, out_dir), capsys)
    assert rc == 1 and "1 complete, 1 failed" in out
    st = read_status(out_dir / "zero-motion" / "scene-0061")
    assert st["status"] == "failed" and "ego_pose.json" in st["reason"] and ego_token in st["reason"]
    assert st["condition"] == "day"  # a sequence that failed to load keeps its condition
    assert "scene-0061: failed" in err and ego_token in err
    assert not (out_dir / "zero-motion" / "scene-0061" / "metrics.json").exists()


def test_nan_ego_pose_and_other_problems_all_listed(ds, capsys):
    def spoil(rows):
        rows[4]["translation"][1] = float("nan")
        rows[9]["rotation"] = [0.0, 0.0, 0.0, 0.0]
        rows[12]["translation"] = [1e200, 0.0, 0.0]
        return rows

    edit(ds, "ego_pose", spoil)
    edit(ds, "calibrated_sensor", lambda rows: [*rows, dict(rows[0])])  # duplicate calibration token
    sd = json.loads(table_path(ds, "sample_data").read_text())
    edit(ds, "sample_data", lambda rows: [*rows, dict(rows[3])])  # duplicate frame record
    edit(ds, "scene", lambda rows: [{**rows[0], "first_sample_token": "0" * 32}, *rows[1:]])  # dangling token
    ego = json.loads(table_path(ds, "ego_pose").read_text())
    rc, out, _ = cli(["data", "check", str(ds), "--json"], capsys)
    assert rc == 2
    problems = json.loads(out)["problems"]
    text = "\n".join(problems)
    for k, what in ((4, "is not finite"), (9, "not a unit quaternion"), (12, "out of range")):
        assert f"ego_pose.json: record {k} (token {ego[k]['token']})" in text and what in text
    assert "calibrated_sensor.json" in text and "duplicate token" in text
    assert f"sample_data.json: record {len(sd)}: duplicate token {sd[3]['token']} (also record 3)" in text
    assert f"first_sample_token {'0' * 32} not found in sample.json" in text
    from vobench.data import open_dataset

    with pytest.raises(DataError, match="first_sample_token"):  # what the check lists, the reader refuses
        open_dataset(ds).sequence(json.loads(table_path(ds, "scene").read_text())[0]["name"])
    # a NaN ego pose is a problem of ego_pose.json, never blamed on calibrated_sensor.json
    assert not any("calibrated_sensor" in p and "finite" in p for p in problems)


def test_truncated_jpeg_and_wrong_size_frame_make_the_sequence_failed(ds, tmp_path, capsys):
    import cv2

    from vobench.data import load_image, open_dataset

    truncated = first_cam_rows(ds).image_paths[5]
    data = truncated.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    resized = first_cam_rows(ds, "scene-0103", "CAM_BACK").image_paths[2]
    cv2.imwrite(str(resized), np.zeros((20, 40, 3), np.uint8))
    rc, out, err = cli(run_cli(ds, tmp_path / "r"), capsys)
    assert rc == 1 and "2 failed" in out
    a = read_status(tmp_path / "r" / "zero-motion" / "scene-0061")
    b = read_status(tmp_path / "r" / "zero-motion" / "scene-0103")
    assert a["status"] == "failed" and str(truncated) in a["reason"] and "truncated JPEG" in a["reason"]
    assert b["status"] == "failed" and str(resized) in b["reason"] and "20x40" in b["reason"]
    # the image loader that methods and training use refuses both too
    with pytest.raises(DataError, match="truncated JPEG"):
        load_image(truncated)
    stream = open_dataset(ds).sequence("scene-0103").camera("CAM_BACK")
    with pytest.raises(DataError, match="20x40, expected 18x32"):
        stream.image(2, size=(8, 16))


# ------------------------------------------------------------------ 2. keyed results, one writer
def test_results_of_another_camera_or_data_are_refused_then_redone(ds, pristine, tmp_path, capsys):
    out = tmp_path / "r"
    assert cli(run_cli(ds, out), capsys)[0] == 0
    before = snapshot(out)
    rc, text, _ = cli(run_cli(ds, out, "--camera", "CAM_FRONT"), capsys)  # the default, named: same key
    assert rc == 0 and "2 already finished, skipped" in text
    before = snapshot(out)
    rc, _, err = cli(run_cli(ds, out, "--camera", "CAM_BACK"), capsys)
    assert rc == 2 and err.count("\n") == 1 and "camera default (this run: CAM_BACK)" in err and "--rerun" in err
    assert snapshot(out) == before
    rc, _, err = cli(run_cli(pristine, out), capsys)  # same content, another folder
    assert rc == 2 and "data folder" in err and str(pristine) in err
    assert snapshot(out) == before
    edit(ds, "scene", lambda rows: [*rows])  # same records, rewritten: the table bytes (hash) change
    rc, _, err = cli(run_cli(ds, out), capsys)
    assert rc == 2 and "data content" in err
    assert snapshot(out) == before
    rc, text, _ = cli(run_cli(ds, out, "--camera", "CAM_BACK", "--rerun"), capsys)
    assert rc == 0 and "2 complete" in text
    run = json.loads((out / "zero-motion" / "run.json").read_text())
    for name in MOVING:
        st = read_status(out / "zero-motion" / name)
        assert st["camera"] == "CAM_BACK" and st["key"] == run["key"]
    assert run["camera"] == "CAM_BACK" and run["sequences"] == MOVING


def test_one_writer_per_folder_and_stale_lock_taken_over(ds, tmp_path, capsys):
    out = tmp_path / "r"
    lock = OutputLock(out / "zero-motion").acquire()
    try:
        rc, _, err = cli(run_cli(ds, out), capsys)
        assert rc == 2 and f"pid {os.getpid()}" in err and "another vobench run" in err
        assert not list((out / "zero-motion").glob("scene-*"))
    finally:
        lock.release()
    # a lock file left by a dead process (no flock held) is stale: taken over, then removed
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / "zero-motion" / LOCK_NAME).write_text(json.dumps({"pid": dead.pid}))
    assert cli(run_cli(ds, out), capsys)[0] == 0
    assert not (out / "zero-motion" / LOCK_NAME).exists()


def test_concurrent_runs_with_different_configs_never_mix(ds, tmp_path, flaky):
    out = tmp_path / "r"
    script = (f"import sys; sys.path.insert(0, {str(tmp_path)!r})\n"
              "from vobench.methods import register_method\n"
              "import vobench_test_flaky\n"
              "register_method(vobench_test_flaky.Flaky)\n"
              "from vobench.cli import main\n"
              f"sys.exit(main(['run', '--method', 'flaky', '--data', {str(ds)!r}, '--split', 'all', '--only', "
              f"'scene-0061', 'scene-0103', '--out', {str(out)!r}, '--no-progress', '--config', sys.argv[1]]))\n")
    configs = []
    for k in range(2):
        path = tmp_path / f"c{k}.json"
        path.write_text(json.dumps({"offset": 0.1 * k}))
        configs.append(path)
    procs = [subprocess.Popen([sys.executable, "-c", script, str(c)], stderr=subprocess.PIPE, text=True)
             for c in configs]
    results = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
    assert sorted(rc for rc, _ in results) in ([0, 2], [0, 0])
    for rc, err in results:
        if rc == 2:  # the loser refused: the folder is another run's, or is being written
            assert "another vobench run" in err or "another key" in err
        assert "Traceback" not in err
    run = json.loads((out / "flaky" / "run.json").read_text())
    for name in MOVING:
        assert read_status(out / "flaky" / name)["key"] == run["key"]


# ------------------------------------------------------------------ 3. failed attempts keep good results
def test_failed_rerun_keeps_the_earlier_result(ds, tmp_path, flaky, capsys):
    out = tmp_path / "r"
    run_method(flaky, ds, out, split=None, only=MOVING, progress=False)
    summary = run_method(flaky, ds, out, split=None, only=MOVING, progress=False, rerun=True)
    assert summary.counts == {"complete": 2} and summary.skipped == 0
    before = snapshot(out / "flaky" / "scene-0061")
    # broken data on --rerun: the attempt fails, the complete result stays, and the run says so
    frame = first_cam_rows(ds).image_paths[4]
    frame.write_bytes(frame.read_bytes()[: frame.stat().st_size // 2])
    rc, text, err = cli(["run", "--method", "flaky", "--data", str(ds), "--split", "all", "--only", *MOVING,
                         "--out", str(out), "--no-progress", "--rerun"], capsys)
    assert rc == 1 and "earlier result kept" in text
    assert "scene-0061: failed" in err and "truncated JPEG" in err and "earlier finished result was kept" in err
    assert snapshot(out / "flaky" / "scene-0061") == before
    run = json.loads((out / "flaky" / "run.json").read_text())
    assert "truncated JPEG" in run["kept"]["scene-0061"]["reason"]
    assert not (out / "flaky" / STAGING).exists()
    assert main(["table", "--results", str(out)]) == 0  # the kept result is of the current key


def test_killed_swap_is_completed_or_undone(ds, tmp_path, flaky):
    from vobench.runner import recover_folder

    out = tmp_path / "r"
    run_method(flaky, ds, out, split=None, only=MOVING, progress=False)
    method_dir = out / "flaky"
    before = snapshot(method_dir / "scene-0061")
    (method_dir / STAGING).mkdir()
    os.rename(method_dir / "scene-0061", method_dir / STAGING / "scene-0061.old")  # cut between the renames
    (method_dir / STAGING / "scene-0103").mkdir()  # an unfinished attempt
    recover_folder(method_dir)
    assert snapshot(method_dir / "scene-0061") == before and not (method_dir / STAGING).exists()


# ------------------------------------------------------------------ 4. tables refuse partial input
def test_table_refuses_missing_and_prints_with_allow_incomplete(ds, tmp_path, capsys):
    out = tmp_path / "r"
    assert cli(run_cli(ds, out), capsys)[0] == 0
    (out / "zero-motion" / "scene-0103" / "status.json").unlink()
    rc, text, err = cli(["table", "--results", str(out)], capsys)
    assert rc == 2 and text == "" and err.count("\n") == 1 and "scene-0103" in err and "--allow-incomplete" in err
    rc, text, err = cli(["table", "--results", str(out), "--allow-incomplete"], capsys)
    assert rc == 0 and "zero-motion/scene-0103" in err
    night = [line for line in text.splitlines() if line.startswith("| zero-motion")][0]
    assert "1 NR" in night  # counted in its cell ("all"), not averaged
    rc, _, err = cli(["table", "--results", str(out), "--split", "night", "--allow-incomplete"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "no night sequences" in err  # the fixture's are day and rain


def test_table_rejects_wrong_shaped_json_in_one_line(ds, tmp_path, capsys):
    out = tmp_path / "r"
    assert cli(run_cli(ds, out), capsys)[0] == 0
    metrics = out / "zero-motion" / "scene-0061" / "metrics.json"
    metrics.write_text(json.dumps({"rpe": {"rmse": "x", "errors": 3}}))
    rc, _, err = cli(["table", "--results", str(out)], capsys)
    assert rc == 2 and err.count("\n") == 1 and str(metrics) in err and "Traceback" not in err
    metrics.write_text("[1, 2]")
    rc, _, err = cli(["table", "--results", str(out)], capsys)
    assert rc == 2 and str(metrics) in err


# ------------------------------------------------------------------ 5. errors once, up front
def test_up_front_errors_start_no_worker(ds, tmp_path, capsys):
    out = tmp_path / "r"
    for extra, message in ((["--camera", "CAM_NOPE"], "CAM_NOPE"), (["--workers", "0"], "--workers")):
        rc, _, err = cli(run_cli(ds, out, *extra), capsys)
        assert rc == 2 and err.count("\n") == 1 and message in err
        assert not out.exists() or not list(out.rglob("status.json"))
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(b"PK\x03\x04" + b"\0" * 40)
    for ckpt in (empty, truncated, tmp_path / "missing.pt"):
        rc, _, err = cli(["run", "--method", "deepvo", "--data", str(ds), "--split", "all", "--out", str(out),
                          "--checkpoint", str(ckpt), "--no-progress"], capsys)
        assert rc == 2 and err.count("\n") == 1 and str(ckpt) in err and "Traceback" not in err
        assert not (out / "deepvo").exists() or not list((out / "deepvo").rglob("status.json"))


def test_empty_checkpoint_is_a_checkpoint_error(tmp_path):
    from vobench.errors import CheckpointError
    from vobench.learning.checkpoint import load_checkpoint

    empty = tmp_path / "e.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match="e.pt: cannot read checkpoint"):
        load_checkpoint(empty)


# ------------------------------------------------------------------ 6. SIGKILL at random points
def _children(pid: int) -> list:
    """Live processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] not in ("Z", "X")  # a zombie is dead (nobody reaped it yet)


def _result_files(method_dir) -> dict:
    """Everything a table or a user reads, minus run times: file -> content."""
    out = {}
    for p in sorted(Path(method_dir).rglob("*")):
        if not p.is_file() or p.name == "run.json":
            continue
        rel = str(p.relative_to(method_dir))
        if p.name == "status.json":
            st = json.loads(p.read_text())
            st.pop("runtime_s", None)
            out[rel] = st
        else:
            out[rel] = p.read_bytes()
    return out


@pytest.mark.slow  # ~35 s on 2 busy cores: 10 killed runs and their resumes, each spawning its workers
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to find the workers")
def test_sigkill_parent_or_worker_at_random_points(pristine, tmp_path):
    import random

    clean = tmp_path / "clean"
    run_method("zero-motion", pristine, clean, split=None, only=MOVING, progress=False, workers=2)
    reference = _result_files(clean / "zero-motion")
    assert set(reference) >= {f"{n}/status.json" for n in MOVING}
    script = ("import sys\nfrom vobench.runner import run_method\n"
              "run_method('zero-motion', sys.argv[1], sys.argv[2], split=None, only=sys.argv[3:], progress=False, "
              "workers=2)\n")
    rng = random.Random(14)
    trials = 10
    for trial in range(trials):
        out = tmp_path / f"t{trial}"
        proc = subprocess.Popen([sys.executable, "-c", script, str(pristine), str(out), *MOVING])
        target_worker = trial % 2 == 1
        delay = rng.uniform(0.3, 1.8)
        deadline = time.time() + delay
        workers_seen = set()
        while time.time() < deadline and proc.poll() is None:
            workers_seen.update(_children(proc.pid))
            time.sleep(0.01)
        workers_seen.update(_children(proc.pid))
        if target_worker and workers_seen:
            victim = sorted(workers_seen)[0]
            try:
                os.kill(victim, 9)
            except ProcessLookupError:
                pass
            proc.wait(timeout=60)  # the parent records the dead worker and finishes
        else:
            proc.kill()
            proc.wait()
        # no orphan: every worker of the killed parent dies with it (within a second)
        limit = time.time() + 3
        while time.time() < limit and any(_alive(p) for p in workers_seen):
            time.sleep(0.02)
        assert not [p for p in workers_seen if _alive(p)], f"trial {trial}: orphan worker(s) left running"
        method_dir = out / "zero-motion"
        # whatever is in place is a finished result (never a half-written folder), and no job file;
        # a writer killed mid-write can leave its temp file only inside the staging area, which the
        # resume below must clear (asserted after it)
        in_place_tmp = [p for p in out.rglob("*.tmp") if STAGING not in p.relative_to(out).parts]
        assert not list(out.rglob("*.job.pkl")) and not in_place_tmp, f"trial {trial}: {in_place_tmp}"
        for seq_dir in method_dir.glob("scene-*") if method_dir.exists() else []:
            assert (seq_dir / "status.json").is_file(), f"trial {trial}: {seq_dir} without status"
        print(f"trial {trial}: worker={target_worker} delay={delay:.2f} workers={len(workers_seen)} "
              f"done={len(list(method_dir.glob('*/status.json')))} staging={(method_dir / STAGING).exists()}")
        finished = [d for d in method_dir.glob("scene-*")] if method_dir.exists() else []
        if (method_dir / "run.json").is_file() and len(finished) < len(MOVING):
            assert main(["table", "--results", str(out)]) == 2  # a partial folder is refused, not averaged
        # the resumed run ends exactly where an uninterrupted one does, leaving nothing behind
        run_method("zero-motion", pristine, out, split=None, only=MOVING, progress=False, workers=2)
        assert _result_files(method_dir) == reference, f"trial {trial}"
        assert not (method_dir / STAGING).exists() and not (method_dir / LOCK_NAME).exists()
        assert not list(out.rglob("*.tmp")), f"trial {trial}: temp files left after the resume"
        assert main(["table", "--results", str(out)]) == 0


# ------------------------------------------------------------------ bounded inputs
def test_eval_rejects_negative_n_to_align_and_overflowing_values(tmp_path, capsys):
    ref = tmp_path / "ref.tum"
    lines = [f"{k * 0.1:.1f} {k * 1.0} 0 0 0 0 0 1" for k in range(10)]
    ref.write_text("\n".join(lines) + "\n")
    rc, _, err = cli(["eval", str(ref), str(ref), "--align", "se3", "--n-to-align", "-3"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "--n-to-align" in err and "-3" in err
    for k, bad in ((4, "0.4 1e200 0 0 0 0 0 1"), (6, "0.6 6 0 0 0 0 1e200 1")):
        est = tmp_path / f"est{k}.tum"
        est.write_text("\n".join(lines[:k] + [bad] + lines[k + 1:]) + "\n")
        rc, out, err = cli(["eval", str(ref), str(est)], capsys)
        assert rc == 2 and out == "" and err.count("\n") == 1 and f"{est}:{k + 1}:" in err and "out of range" in err
    kitti = tmp_path / "poses.txt"
    kitti.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 1e200 0 1 0 0 0 0 1 0\n")
    rc, _, err = cli(["eval", str(kitti), str(kitti), "--ref-format", "kitti", "--est-format", "kitti"], capsys)
    assert rc == 2 and f"{kitti}:2:" in err


def test_table_by_camera_on_single_camera_results(ds, tmp_path, capsys):
    out = tmp_path / "r"
    assert cli(run_cli(ds, out), capsys)[0] == 0
    rc, text, err = cli(["table", "--results", str(out), "--by", "camera"], capsys)
    assert rc == 2 and text == "" and err.count("\n") == 1 and "zero-motion" in err and "per-camera" in err


def test_results_outside_the_run_legacy_moved_aside_other_key_refused(ds, tmp_path, capsys):
    out = tmp_path / "r"
    assert cli(run_cli(ds, out), capsys)[0] == 0
    method_dir = out / "zero-motion"
    # keyed results of another camera outside this run: refused, then moved aside under --rerun
    one = ["run", "--method", "zero-motion", "--data", str(ds), "--split", "all", "--out", str(out), "--no-progress",
           "--only", "scene-0061", "--camera", "CAM_BACK"]
    before = snapshot(out)
    rc, _, err = cli(one, capsys)
    assert rc == 2 and "scene-0061" in err and snapshot(out) == before
    rc, text, _ = cli([*one, "--rerun"], capsys)
    assert rc == 0 and "moved to" in text
    assert (method_dir / ".superseded" / "scene-0103" / "status.json").is_file()
    assert json.loads((method_dir / "run.json").read_text())["sequences"] == ["scene-0061"]
    assert main(["table", "--results", str(out)]) == 0
    # results of an older vobench (no key recorded) are redone inside the run, moved aside outside it
    for st_path in method_dir.glob("*/status.json"):
        st = json.loads(st_path.read_text())
        st.pop("key")
        st_path.write_text(json.dumps(st))
    shutil.copytree(method_dir / ".superseded" / "scene-0103", method_dir / "scene-0103")
    st = json.loads((method_dir / "scene-0103" / "status.json").read_text())
    st.pop("key")
    (method_dir / "scene-0103" / "status.json").write_text(json.dumps(st))
    rc, text, _ = cli(["run", "--method", "zero-motion", "--data", str(ds), "--split", "all", "--out", str(out),
                       "--no-progress", "--only", "scene-0061"], capsys)
    assert rc == 0 and "1 complete; 0 already finished" in text
    assert (method_dir / ".superseded" / "scene-0103.1" / "status.json").is_file()
    assert not (method_dir / "scene-0103").exists()


def test_failed_redo_of_another_keys_result_moves_it_aside(ds, tmp_path, flaky, capsys):
    out = tmp_path / "r"
    run_method(flaky, ds, out, split=None, only=MOVING, progress=False)
    method_dir = out / "flaky"
    before = snapshot(method_dir / "scene-0061")
    config = tmp_path / "c.json"
    config.write_text(json.dumps({"raise_on": "scene-0061"}))
    rc, _, err = cli(["run", "--method", "flaky", "--data", str(ds), "--split", "all", "--only", *MOVING,
                      "--out", str(out), "--no-progress", "--rerun", "--config", str(config)], capsys)
    assert rc == 1 and "deliberate failure" in err and "moved to" in err
    # never deleted: the earlier result of the other config is kept aside, and the folder holds
    # exactly what run.json describes (a failure of this config), so the table counts it as failed
    # (a crash is never an NR)
    assert snapshot(method_dir / ".superseded" / "scene-0061") == before
    assert read_status(method_dir / "scene-0061")["status"] == "failed"
    rc, text, _ = cli(["table", "--results", str(out)], capsys)
    assert rc == 0 and "failed (1)" in text and "NR" not in text.split("\n\n")[0]


def test_training_refuses_corrupt_frames_before_computing(ds, tmp_path, capsys):
    from vobench.data import open_dataset

    frame = first_cam_rows(ds, "scene-0103", "CAM_FRONT_LEFT").image_paths[1]
    frame.write_bytes(frame.read_bytes()[: frame.stat().st_size // 2])
    with pytest.raises(DataError, match="sequence scene-0103: .*truncated JPEG"):
        list(open_dataset(ds).sequences(None, drop_static=False))
    out = tmp_path / "runs"
    rc, _, err = cli(["train", "--method", "deepvo", "--data", str(ds), "--train-split", "mini_train",
                      "--val-split", "mini_val", "--out", str(out)], capsys)
    assert rc == 2 and err.count("\n") == 1 and str(frame) in err
    assert not list(out.rglob("*.pt")) if out.exists() else True


def test_truncated_checkpoint_never_touches_good_results(ds, tmp_path, flaky, monkeypatch, capsys):
    import torch
    import vobench_test_flaky

    from vobench.learning.checkpoint import save_checkpoint

    monkeypatch.setitem(REGISTRY, "flaky", vobench_test_flaky.FlakyWithCheckpoint())
    good = tmp_path / "good.pt"
    save_checkpoint(good, {"method": "flaky", "config_json": "{}", "model": {"w": torch.zeros(2)}})
    out = tmp_path / "r"
    args = ["run", "--method", "flaky", "--data", str(ds), "--split", "all", "--only", *MOVING, "--out", str(out),
            "--no-progress", "--checkpoint"]
    assert cli([*args, str(good)], capsys)[0] == 0
    before = snapshot(out)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    for extra in ([], ["--rerun"]):
        rc, _, err = cli([*args, str(bad), *extra], capsys)
        assert rc == 2 and err.count("\n") == 1 and str(bad) in err and "cannot read checkpoint" in err
        assert snapshot(out) == before  # refused before any worker: the good results are untouched
    other = tmp_path / "other.pt"
    save_checkpoint(other, {"method": "deepvo", "config_json": "{}", "model": {"w": torch.zeros(2)}})
    rc, _, err = cli([*args, str(other)], capsys)
    assert rc == 2 and "checkpoint of method 'deepvo'" in err and snapshot(out) == before
