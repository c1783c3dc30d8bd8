"""Run a method over every sequence of a split and store what it produced, resumably.

Results layout (one folder per method and sequence; every file written atomically)::

    OUT/<method>/run.json                     run record: config, seed, checkpoint hash, versions, git
    OUT/<method>/<sequence>/estimate.tum      the method's estimate, world <- vehicle (TUM, x,y,z,w),
                                              at the frames it tracked, with the sequence's timestamps
    OUT/<method>/<sequence>/groundtruth.tum   the ground truth it is scored against (same frames)
    OUT/<method>/<sequence>/estimate_<CAM>.tum  per-camera estimates on that camera's own frame times
                                                (multi-camera methods only)
    OUT/<method>/<sequence>/groundtruth_<CAM>.tum  that camera's own ground truth (its ego poses at its timestamps)
    OUT/<method>/<sequence>/metrics.json      the score record (:mod:`vobench.records`): matched / expected
                                              frames, RPE / APE / KITTI statistics and per-pair errors
    OUT/<method>/<sequence>/status.json       complete | NR | failed, reason, runtime, frames tracked / matched
                                              (written last: its presence marks the sequence finished)

    OUT/<method>/.lock                        held (flock, owner's pid) while a run writes the folder
    OUT/<method>/.staging/<sequence>/         an attempt being written (swapped in when finished)
    OUT/<method>/.superseded/<sequence>/      results of an older vobench moved out of the way

The method is any :class:`vobench.method_api.Method` (a registered name, ``package.module:Class`` or
an instance); the runner calls ``method.run(sequence, config, context)`` and knows nothing else
about it. Artifacts it needs (checkpoint, tuned config) are found under ``runs/`` when not given
(:func:`resolve_artifacts`, recorded in ``run.json``). An estimate matching fewer than
:data:`vobench.records.MIN_COVERAGE` of its ground-truth frames (within
:data:`vobench.records.ASSOCIATION_TOLERANCE_S`) makes the sequence ``failed``, never complete.

Each sequence runs in its own worker process (a fresh interpreter that gets its job on stdin and
dies with its parent), so a crash (even a segfault) of one sequence is recorded as ``failed`` and
cannot kill the run. Before the method sees a sequence, its records and frames get the checks of
``vobench data check``: corrupt input makes it ``failed`` with the file named.

Results are keyed (:data:`KEY_FIELDS`: data identity, method, camera, config and checkpoint
hashes, in every ``status.json`` and ``run.json``). A ``complete`` / ``NR`` result of this run's
key is skipped unless ``rerun=True``; ``failed`` ones are redone; a finished result of another key
makes the run refuse before any worker starts (ConfigError naming the difference) unless
``rerun=True``. One run writes a folder at a time (:class:`OutputLock`). An attempt is written
under ``.staging/`` and swapped in only when finished; a failed attempt never replaces a finished
result (it is kept and listed in ``run.json``'s ``kept``). ``run.json`` lists the sequences the
folder must hold (``sequences``, with their ``conditions``): the tables refuse a folder where one is
missing, unfinished or of another key (:func:`vobench.tables.load_results`).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vobench import formats
from vobench.configs import config_to_dict
from vobench.errors import AmbiguousAssociationError, AssociationError, ConfigError, DataError, VobenchError
from vobench.method_api import FINISHED, Alignment, ArtifactKind, Method, MethodResult, RunContext, Status
from vobench.methods import get_method
from vobench.provenance import file_sha256, run_record
from vobench.records import (
    ASSOCIATION_TOLERANCE_S,
    MIN_COVERAGE,
    CameraMetrics,
    ErrorStats,
    FrameMatch,
    KittiScores,
    SequenceMetrics,
    read_metrics,
    read_run_file,
    read_status_file,
    write_metrics,
)
from vobench.trajectory import Trajectory, align, associate

__all__ = [
    "FINISHED",
    "CoverageError",
    "RunSummary",
    "resolve_config",
    "resolve_artifacts",
    "score_estimate",
    "process_sequence",
    "run_method",
    "check_fault_name",
    "read_status",
    "write_json",
]


class CoverageError(VobenchError):
    """An estimate that matches too few ground-truth frames to be scored as the sequence's result."""


@dataclass
class RunSummary:
    """Counts of one :func:`run_method` call."""

    method: str
    out_dir: Path
    sequences: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    skipped: int = 0
    seconds: float = 0.0
    #: (sequence, reason) of every failed attempt
    failures: list = field(default_factory=list)
    #: (sequence, reason) of failed attempts whose earlier finished result was kept
    kept: list = field(default_factory=list)
    #: folders where results outside this run, of an older vobench or another key, were moved
    superseded: list = field(default_factory=list)
    #: sequence -> where its earlier finished result of another key went when this attempt failed
    moved_aside: dict = field(default_factory=dict)
    #: the artifact files the run used: kind -> {"path", "found": True when found under runs/}
    artifacts: dict = field(default_factory=dict)

    def line(self) -> str:
        parts = ", ".join(f"{v} {k}" for k, v in sorted(self.counts.items()))
        kept = f"; {len(self.kept)} failed rerun(s), earlier result kept" if self.kept else ""
        if self.superseded:
            kept += (f"; {len(self.superseded)} result(s) of an older run outside this one moved to "
                     f"{Path(self.superseded[0]).parent}")
        return (f"{self.method}: {len(self.sequences)} sequences ({parts or 'none run'}; {self.skipped} already "
                f"finished, skipped{kept}) in {self.seconds:.1f} s -> {self.out_dir}")

    def artifact_lines(self) -> list:
        """One line per artifact file the run used, saying whether it was found under runs/."""
        return [f"{kind}: {a['path']}" + (" (found under the runs folder)" if a.get("found") else "")
                for kind, a in self.artifacts.items()]

    def failure_lines(self) -> list:
        """One line per failed sequence: its reason, and whether an earlier result was kept."""
        kept = {n for n, _ in self.kept}
        def note(name):
            if name in kept:
                return "; the earlier finished result was kept"
            if name in self.moved_aside:
                return f"; the earlier result (of another key) was moved to {self.moved_aside[name]}"
            return ""

        return [f"{name}: failed: {reason}{note(name)}" for name, reason in self.failures]


def resolve_config(method: Method | str, config=None):
    """``method``'s config (:meth:`vobench.method_api.Method.resolve_config`)."""
    method = get_method(method) if isinstance(method, str) else method
    return method.resolve_config(config)


def score_estimate(estimate: Trajectory, groundtruth: Trajectory, alignment: str,
                   min_coverage: float | None = MIN_COVERAGE) -> tuple[SequenceMetrics, Trajectory, Trajectory]:
    """Score an estimate against ground truth the way the tables report it.

    The estimate is associated with the ground truth by timestamp (same frames, within
    :data:`vobench.records.ASSOCIATION_TOLERANCE_S`), aligned with ``alignment`` (``sim3`` for
    monocular methods, ``se3``, else ``none``), then scored with translation RPE (delta 1 frame,
    evo's default), rotation RPE, translation APE and, when the path is long enough, the KITTI
    segment metric.

    Args:
        min_coverage: fewest matched frames, as a fraction of the ground truth's, to score at all
            (None: no minimum; per-camera estimates are scored with None).

    Returns:
        ``(metrics, groundtruth_matched, estimate_aligned)``.

    Raises:
        CoverageError: fewer than ``min_coverage`` of the ground-truth frames matched (the
            message gives the counts and the tolerance).
    """
    from vobench import evaluate

    alignment = Alignment(alignment)
    try:
        gt, est = associate(groundtruth, estimate, max_diff=ASSOCIATION_TOLERANCE_S)
        match = FrameMatch(len(est), len(groundtruth), ASSOCIATION_TOLERANCE_S)
    except AmbiguousAssociationError:
        raise  # the estimate's stamps cannot be told apart: stated as they are, never as "0 matched"
    except AssociationError:
        if min_coverage is None or len(estimate) == 0 or len(groundtruth) == 0:
            raise
        match = FrameMatch(0, len(groundtruth), ASSOCIATION_TOLERANCE_S)  # no stamp within the tolerance
    if min_coverage is not None and (match.coverage or 0.0) < min_coverage:
        raise CoverageError(f"the estimate matches {match.matched} of {match.expected} ground-truth frames "
                            f"({100 * (match.coverage or 0.0):.0f} %) within {ASSOCIATION_TOLERANCE_S:g} s; at least "
                            f"{100 * min_coverage:.0f} % are needed to score it (are its timestamps the "
                            "sequence's, at full precision?)")
    # A method without alignment starts at its own origin (identity): APE compares it after
    # evo's --align_origin (first poses coincide); monocular methods keep their Sim(3).
    ape_alignment = "origin" if alignment == Alignment.NONE else str(alignment)
    aligned_ape = align(est, gt, mode=ape_alignment)
    rpe_est = est if alignment == Alignment.NONE else aligned_ape.estimate  # RPE of "none" is unaligned
    rpe = evaluate.rpe(gt, rpe_est, relation="trans_part", delta=1, unit="frames")
    rpe_rot = evaluate.rpe(gt, rpe_est, relation="angle_deg", delta=1, unit="frames")
    ape = evaluate.ape(gt, aligned_ape.estimate, relation="trans_part")
    try:
        k = evaluate.kitti_odometry(gt, aligned_ape.estimate)
        kitti = KittiScores(t_rel=float(k.stats["t_rel"]), r_rel=float(k.stats["r_rel"]),
                            segment_errors={s: float(v) for s, v in k.stats.items() if s not in ("t_rel", "r_rel")})
    except VobenchError as exc:  # path shorter than the shortest KITTI segment
        kitti = KittiScores(unavailable=str(exc))
    metrics = SequenceMetrics(
        alignment=alignment, match=match,
        rpe=ErrorStats.from_result(rpe, "m",
                                   "RPE translation part, delta 1 frame, pairs from the estimate (evo default)"),
        rpe_rot=ErrorStats.from_result(rpe_rot, "deg", "RPE rotation angle, delta 1 frame"),
        ape=ErrorStats.from_result(ape, "m", f"APE translation part after {ape_alignment} alignment", ape_alignment),
        kitti=kitti,
        # the stored aligned estimate (for plots) is the APE one: Sim(3), or the first pose
        scale=float(aligned_ape.scale), sim3=np.asarray(aligned_ape.sim3, dtype=np.float64))
    return metrics, gt, aligned_ape.estimate


def read_status(seq_dir) -> dict | None:
    """The ``status.json`` of a sequence folder, or None when absent, unreadable or not a status
    record (:func:`vobench.records.read_status_file`): such a sequence is redone, never skipped."""
    try:
        return read_status_file(Path(seq_dir) / "status.json")
    except (FileNotFoundError, DataError):
        return None


def write_json(path, obj) -> None:
    """Write ``obj`` as indented JSON atomically (numpy values and paths converted)."""
    formats.atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


_write_json = write_json


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def sequence_record(method: Method, sequence, camera, provenance: dict | None = None) -> dict:
    """The descriptive part of a sequence's ``status.json`` (before its status is known)."""
    return {
        "method": method.name, "sequence": sequence.name, "dataset": sequence.dataset,
        "condition": sequence.condition, "description": sequence.description,
        "flags": dict(sequence.flags), "camera": camera or sequence.default_camera,
        "alignment": str(method.alignment), **(provenance or {}),
    }


def write_scored(seq_dir, sequence, result: MethodResult, alignment, status: dict, default_camera: str) -> None:
    """Write a complete result's files into ``seq_dir`` and its status fields into ``status``:
    the estimate(s), the matched ground truth, the aligned estimate and the metrics record.

    Shared by the runner and ``vobench score``. Raises CoverageError (the sequence is then
    ``failed``) when the estimate matches too few ground-truth frames.
    """
    seq_dir = Path(seq_dir)
    if result.estimate is None:
        raise VobenchError("method reported complete but returned no estimate")
    formats.write_tum(seq_dir / "estimate.tum", result.estimate)
    for channel, traj in (result.camera_estimates or {}).items():
        formats.write_tum(seq_dir / f"estimate_{channel}.tum", traj)
    status["reference_camera"] = result.reference_camera or default_camera
    groundtruth = sequence.camera(status["reference_camera"]).ego_poses
    if groundtruth is None or len(groundtruth) == 0:
        status["metrics"] = "no ground truth"
        return
    metrics, gt_matched, aligned = score_estimate(result.estimate, groundtruth, alignment)
    cams = {}
    for channel, traj in (result.camera_estimates or {}).items():
        # each camera on its own frames against its own ground truth (its ego poses at its own
        # timestamps), never resampled onto the reference camera's clock
        cam_truth = sequence.camera(channel).ego_poses
        if cam_truth is None or len(cam_truth) == 0:
            continue
        cam_metrics, cam_gt, _ = score_estimate(traj, cam_truth, alignment, min_coverage=None)
        formats.write_tum(seq_dir / f"groundtruth_{channel}.tum", cam_gt)
        cams[channel] = CameraMetrics(cam_metrics.rpe, cam_metrics.rpe_rot, cam_metrics.ape, cam_metrics.match)
    if cams:
        from dataclasses import replace

        metrics = replace(metrics, cameras=cams)
    formats.write_tum(seq_dir / "groundtruth.tum", gt_matched)
    formats.write_tum(seq_dir / "estimate_aligned.tum", aligned)
    write_metrics(seq_dir / "metrics.json", metrics)
    status.update(frames_matched=metrics.match.matched, frames_expected=metrics.match.expected,
                  association_tolerance_s=ASSOCIATION_TOLERANCE_S)


def process_sequence(method: Method, config, sequence, seq_dir, camera=None, checkpoint=None,
                     provenance: dict | None = None, faults=None) -> dict:
    """Run ``method`` on one sequence and write its folder; returns the status record.

    Exceptions inside the method are caught and recorded as ``failed`` (with the traceback in
    ``error.log``); the status file is written last. ``provenance`` (config and checkpoint
    hashes) is stored in the status so a rerun can tell whether the result is still current.

    ``faults`` (a :class:`vobench.faults.FaultSet`): the method runs on the faulted view of the
    sequence (:func:`vobench.faults.apply_faults`, the one place faults enter) and its estimate is
    scored against the clean sequence's ground truth, at the true frame times; a camera the
    method needs that a fault removed makes the sequence ``NR`` (the reason names the fault).
    """
    seq_dir = Path(seq_dir)
    seq_dir.mkdir(parents=True, exist_ok=True)
    # the status goes first (the folder is unfinished from here on), then every earlier output
    (seq_dir / "status.json").unlink(missing_ok=True)
    for stale in [*seq_dir.glob("*.tum"), *seq_dir.glob("*.npz"), seq_dir / "metrics.json", seq_dir / "error.log"]:
        stale.unlink(missing_ok=True)
    stream_name = camera or sequence.default_camera
    status = sequence_record(method, sequence, camera, provenance)
    start = time.perf_counter()
    try:
        # the checks of `vobench data check` on this sequence's frames, before any number is computed
        from vobench.data.check import validate_sequence

        problems = validate_sequence(sequence)
        if problems:
            raise DataError(problems[0] + (f" (and {len(problems) - 1} more problem(s) in this sequence's frames)"
                                           if len(problems) > 1 else ""))
        context = RunContext(camera=camera, checkpoint=None if checkpoint is None else Path(checkpoint),
                             output_dir=seq_dir, fault=None if faults is None else faults.key)
        view = sequence
        if faults is not None:
            from vobench.faults import CameraMissingError, apply_faults

            view = apply_faults(sequence, faults)
            status["fault_effects"] = view.effects()
            try:
                result = method.run(view, config, context)
            except CameraMissingError as exc:  # the method's camera is gone: no result by its own rule
                result = MethodResult(None, Status.NR, str(exc), 0, 0)
        else:
            result = method.run(sequence, config, context)
        if not isinstance(result, MethodResult):
            raise VobenchError(f"method {method.name}: run() returned {type(result).__name__}, expected a MethodResult")
        if faults is not None and result.estimate is not None:
            # back to the true frame times (jitter corrupts the method's clock, not the frames')
            ref = result.reference_camera or stream_name
            result.estimate = view.restamp(result.estimate, ref)
            result.camera_estimates = {c: view.restamp(t, c) for c, t in (result.camera_estimates or {}).items()}
        status.update(status=str(result.status), reason=result.reason, frames_total=result.frames_total,
                      frames_tracked=result.frames_tracked,
                      fraction_tracked=(result.frames_tracked / result.frames_total) if result.frames_total else 0.0,
                      info=result.info)
        if result.status == Status.COMPLETE:
            write_scored(seq_dir, sequence, result, method.alignment, status, stream_name)
    except Exception as exc:  # noqa: BLE001 - isolate any failure of one sequence
        status.update(status=str(Status.FAILED), reason=f"{type(exc).__name__}: {exc}")
        formats.atomic_write_text(seq_dir / "error.log", traceback.format_exc())
    status["runtime_s"] = time.perf_counter() - start
    write_json(seq_dir / "status.json", status)
    return status


def _write_failed(seq_dir, record: dict, reason: str, log: str | None = None) -> dict:
    seq_dir = Path(seq_dir)
    seq_dir.mkdir(parents=True, exist_ok=True)
    if log:
        formats.atomic_write_text(seq_dir / "error.log", log)
    status = {**record, "status": str(Status.FAILED), "reason": reason, "runtime_s": None}
    _write_json(seq_dir / "status.json", status)
    return status


# ---------------------------------------------------------------------------------- keys
#: the fields of a result's key, as named in messages
KEY_FIELDS = {
    "method": "method",
    "data": "data folder",
    "data_sha256": "data content (table/manifest hashes)",
    "camera": "camera",
    "config_sha256": "config",
    "checkpoint_sha256": "checkpoint",
    "fault": "fault spec",
}


def data_identity(dataset, data) -> dict:
    """The data part of a result's key: the resolved folder and one SHA-256 over the dataset's
    tables / manifests (:meth:`vobench.data.base.Dataset.identity_files`)."""
    root = Path(data).resolve()
    h = hashlib.sha256()
    for f in dataset.identity_files():
        f = Path(f)
        try:
            rel = f.resolve().relative_to(root).as_posix()
        except ValueError:
            rel = f.name
        h.update(f"{rel}\0{file_sha256(f)}\n".encode())
    return {"path": str(root), "kind": dataset.kind, "version": getattr(dataset, "version", ""),
            "files": len(dataset.identity_files()), "sha256": h.hexdigest()}


def _scores_readable(seq_dir: Path, status: dict) -> bool:
    """Whether a finished result's scores can be read: a complete result whose metrics.json is
    missing or corrupt (a file damaged after the run) is redone instead of skipped."""
    if status.get("status") != Status.COMPLETE or not (seq_dir / "groundtruth.tum").is_file():
        return True  # NR, or a sequence without ground truth: nothing was scored
    try:
        read_metrics(seq_dir / "metrics.json")
    except DataError:
        return False
    return True


def key_difference(old: dict | None, new: dict) -> str | None:
    """None when ``old`` (a stored result's key) equals ``new``; else what differs, in words."""
    if not old:
        return "no key recorded (made by an older vobench)"
    diffs = []
    for k, label in KEY_FIELDS.items():
        a, b = old.get(k), new.get(k)
        if a != b:
            if k.endswith("sha256"):
                short = lambda v: "none" if v is None else str(v)[:12]  # noqa: E731
                diffs.append(f"{label} {short(a)} (this run: {short(b)})")
            else:
                none = "none (clean input)" if k == "fault" else "default"
                diffs.append(f"{label} {a if a is not None else none} (this run: {b if b is not None else none})")
    return "; ".join(diffs) or None


# ---------------------------------------------------------------------------------- folder lock
LOCK_NAME = ".lock"
STAGING = ".staging"


class OutputLock:
    """One writer per results folder: ``flock`` on ``<folder>/.lock``, which holds the owner's pid.

    The kernel drops the lock when its owner dies, so a lock file left by a dead (even SIGKILLed)
    process is stale and is taken over; a live owner makes :meth:`acquire` raise ConfigError.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.fd = None

    def acquire(self) -> OutputLock:
        import fcntl

        self.folder.mkdir(parents=True, exist_ok=True)
        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                try:
                    owner = json.loads(os.read(fd, 4096) or b"{}").get("pid", "?")
                except (ValueError, AttributeError):
                    owner = "?"
                os.close(fd)
                raise ConfigError(f"{self.folder}: another vobench run (pid {owner}) is writing these results "
                                  f"(lock {self.path}); wait for it to finish or use another --out") from None
            try:
                current = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                current = False
            if not current:  # the previous owner removed it between our open and our lock: retry
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps({"pid": os.getpid(), "started": time.time()}).encode())
            self.fd = fd
            return self
        raise ConfigError(f"{self.path}: could not take the results folder's lock")

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        os.close(self.fd)
        self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def _rmtree(path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)


def recover_folder(method_dir) -> None:
    """Finish or undo what a killed run left in ``method_dir`` (call with its lock held).

    A swap interrupted between its two renames left the earlier result as
    ``.staging/<sequence>.old`` and nothing at ``<sequence>``: it is put back. Every other staging
    entry (an unfinished attempt) and any ``.job.pkl`` of older versions is removed.
    """
    method_dir = Path(method_dir)
    staging = method_dir / STAGING
    if staging.is_dir():
        for entry in sorted(staging.iterdir()):
            if entry.name.endswith(".old") and not (method_dir / entry.name[:-4]).exists():
                os.rename(entry, method_dir / entry.name[:-4])
            else:
                _rmtree(entry) if entry.is_dir() else entry.unlink(missing_ok=True)
        try:
            staging.rmdir()
        except OSError:
            pass
    for stale in method_dir.glob("*/.job.pkl"):
        stale.unlink(missing_ok=True)


def _swap_in(new_dir: Path, final: Path) -> None:
    """Replace ``final`` by the finished ``new_dir`` (two renames; :func:`recover_folder` completes
    or undoes a swap cut between them)."""
    old = final.parent / STAGING / f"{final.name}.old"
    if old.exists():
        _rmtree(old)
    if final.exists():
        os.rename(final, old)
    os.rename(new_dir, final)
    _rmtree(old)


# ---------------------------------------------------------------------------------- workers
def _die_with_parent(parent_pid: int) -> None:
    """Make this worker die with the runner that started it: the kernel's parent-death signal
    (Linux prctl PR_SET_PDEATHSIG) and, everywhere, a thread that watches the parent's pid."""
    import signal
    import threading

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(3)

    def watch():
        while True:
            time.sleep(0.25)
            if os.getppid() != parent_pid:
                os._exit(3)

    threading.Thread(target=watch, daemon=True, name="vobench-parent-watch").start()


def _worker_main(argv) -> int:
    """Entry point of one sequence's worker process: ``python -m vobench.runner --worker PARENT_PID``.

    The job comes on stdin (no job file on disk): the parent's ``sys.path`` (so plug-in methods
    import), then the pickled ``(method, config, sequence, seq_dir, camera, checkpoint, provenance, faults)``.
    """
    if len(argv) != 2 or argv[0] != "--worker":
        print("usage: python -m vobench.runner --worker PARENT_PID (started by vobench run)", file=sys.stderr)
        return 2
    _die_with_parent(int(argv[1]))
    stdin = sys.stdin.buffer
    sys.path[:0] = [p for p in pickle.load(stdin) if p not in sys.path]
    method, config, sequence, seq_dir, camera, checkpoint, provenance, faults = pickle.load(stdin)
    process_sequence(method, config, sequence, seq_dir, camera=camera, checkpoint=checkpoint, provenance=provenance,
                     faults=faults)
    return 0


def _launch(job: tuple, threads: int) -> subprocess.Popen:
    # A fresh interpreter per sequence (not fork: a parent that already ran torch, e.g. the
    # benchmark after training, would hand a forked child an OpenMP pool that deadlocks; not
    # multiprocessing's spawn: it re-runs the caller's __main__ script in every child).
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    proc = subprocess.Popen([sys.executable, "-m", "vobench.runner", "--worker", str(os.getpid())],
                            env=env, stdin=subprocess.PIPE)
    try:
        pickle.dump(list(sys.path), proc.stdin)
        pickle.dump(job, proc.stdin)
        proc.stdin.close()
    except (BrokenPipeError, OSError):  # the worker died at once: reported as a died worker
        pass
    return proc


# ---------------------------------------------------------------------------------- run
def _check_up_front(method: Method, dataset, camera, checkpoint, workers, faults=None) -> None:
    """Problems that would fail every sequence: one error before any worker starts."""
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ConfigError(f"--workers must be a whole number >= 1, got {workers!r}")
    cams = tuple(dataset.camera_names())
    if camera is not None and cams and camera not in cams:
        raise ConfigError(f"camera {camera!r} is not a camera of {dataset.root} (cameras: {', '.join(cams)})")
    unknown = sorted(faults.camera_names() - set(cams)) if faults is not None and cams else []
    if unknown:
        raise ConfigError(f"fault spec {faults.spec!r}: {', '.join(unknown)} is not a camera of {dataset.root} "
                          f"(cameras: {', '.join(cams)})")
    too_many = [f for f in (faults.faults if faults is not None and cams else ()) if f.cameras[0] == "random"
                and f.cameras[1] > len(cams)]
    if too_many:
        raise ConfigError(f"fault spec {too_many[0].canonical!r}: draws {too_many[0].cameras[1]} cameras, "
                          f"{dataset.root} has {len(cams)}")
    if checkpoint is not None:
        if not Path(checkpoint).is_file():
            raise ConfigError(f"{checkpoint}: checkpoint file not found")
        method.check_checkpoint(checkpoint)


def resolve_artifacts(method: Method, checkpoint=None, config=None, runs_dir=None) -> tuple:
    """Fill the checkpoint / config ``method`` needs from ``runs_dir`` when the caller gave none.

    Each of ``method.artifacts`` not given is looked up at ``runs_dir / artifact.path`` (where
    ``vobench benchmark`` and the train command write it; ``runs_dir`` None: ``$VOBENCH_RUNS`` or
    ``runs``).

    Returns:
        ``(checkpoint, config, used)``; ``used``: kind -> ``{"path", "found"}`` for every artifact
        file the run uses (``found``: taken from ``runs_dir``), for ``run.json`` and the message.

    Raises:
        ConfigError: a needed artifact is missing; the message names the file and the command
            that makes it.
    """
    from vobench.paths import default_runs_dir

    runs = Path(runs_dir) if runs_dir is not None else default_runs_dir()
    given = {ArtifactKind.CHECKPOINT: checkpoint, ArtifactKind.CONFIG: config}
    used = {}
    for artifact in method.artifacts:
        value = given[artifact.kind]
        if value is not None:
            if artifact.kind == ArtifactKind.CHECKPOINT or (isinstance(value, (str, Path)) and Path(value).is_file()):
                used[str(artifact.kind)] = {"path": str(value), "found": False}
            continue
        if artifact.kind == ArtifactKind.CONFIG and method.config_in_checkpoint:
            continue  # the checkpoint's config
        path = runs / artifact.path
        if not path.is_file():
            producer = get_method(artifact.producer)
            option = f"--{artifact.kind}"
            also = " (or pass --config default to run untuned)" if artifact.kind == ArtifactKind.CONFIG else ""
            raise ConfigError(f"method {method.name} needs {artifact.description or artifact.kind} {path} (not found): "
                              f"make it with `{producer.fit_command(runs)}` or `vobench benchmark`, or pass "
                              f"{option} FILE{also}")
        given[artifact.kind] = path
        used[str(artifact.kind)] = {"path": str(path), "found": True}
    return given[ArtifactKind.CHECKPOINT], given[ArtifactKind.CONFIG], used


def run_method(method: str | Method, data, out_dir, split: str | None = "test", config=None, checkpoint=None,
               camera: str | None = None, workers: int = 1, rerun: bool = False, only=None,
               progress: bool = True, replace_other_keys: bool = False, drop_static: bool = True,
               min_path_length: float | None = None, runs_dir=None, faults=None, fault_seed: int = 0,
               fault_name: str | None = None) -> RunSummary:
    """Run ``method`` on every sequence of ``split`` of the dataset at ``data``.

    Args:
        method: a registered name, ``package.module:Class``, or a :class:`Method` instance.
        data: dataset folder (nuScenes layout or KITTI).
        out_dir: results root; this method's results go to ``out_dir/<method>/``.
        split: split name (``None``: every sequence).
        config: None (default config; for methods with a fitted config, the one under
            ``runs_dir``), a preset name, a JSON path, a dict or a config instance.
        checkpoint: checkpoint file; None: the one under ``runs_dir`` for methods that need one.
        camera: camera to use (single-camera methods); default the sequence's default camera.
        workers: sequences processed concurrently (each in its own process).
        rerun: also redo sequences that already finished, and replace results of another key.
        only: restrict to these sequence names.
        replace_other_keys: redo (instead of refusing) results of this run's sequences that were
            made with another key, still skipping the current ones (for a pipeline that owns its
            results folder, e.g. the benchmark after retraining).
        drop_static: apply the paper's static-scene rule (default): sequences whose ground-truth
            path is shorter than ``min_path_length`` m (None: 10 m) are not run and are listed in
            ``run.json`` (``static_dropped``); see :func:`vobench.data.splits.drop_static`.
        runs_dir: where fitted artifacts are looked up (:func:`resolve_artifacts`).
        faults: camera faults injected into every sequence's input (:mod:`vobench.faults`): a
            :class:`~vobench.faults.FaultSet` or spec strings (with ``fault_seed`` and
            ``fault_name``); results go to ``out_dir/faults/<name>/<method>/`` and the fault set
            is part of their key (in ``run.json`` and every ``status.json``). A fault name whose folder
            holds another method's results of another fault set is refused
            (:func:`check_fault_name`), ``rerun`` or not (``replace_other_keys``, a pipeline redoing
            every method of the name, is let through; a folder left mixed is refused by the tables).

    Guarantees (see the module docstring): a finished result is skipped only when its key (data
    identity, method, camera, config, checkpoint) is this run's; a result of another key makes
    the run refuse (ConfigError naming the difference) unless ``rerun``; one run per folder at a
    time (:class:`OutputLock`); a new result replaces the old one only once it is finished, and a
    failed attempt never replaces a finished result (it is kept, and listed in ``run.json``'s
    ``kept`` and the summary).

    Raises:
        ConfigError / DataError / CheckpointError: before any worker starts, for problems that
            hold for every sequence (config, missing or wrong-kind artifacts, camera, workers,
            split, key conflicts).
    """
    from tqdm.auto import tqdm

    from vobench.data import open_dataset

    spec = method if isinstance(method, Method) else get_method(method)
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ConfigError(f"--workers must be a whole number >= 1, got {workers!r}")
    from vobench.faults import FaultSet, parse_faults

    faults = faults if isinstance(faults, FaultSet) else parse_faults(faults or None, fault_seed, fault_name)
    checkpoint, config, artifacts = resolve_artifacts(spec, checkpoint, config, runs_dir)
    cfg = spec.resolve_config(config)
    dataset = open_dataset(data)
    _check_up_front(spec, dataset, camera, checkpoint, workers, faults)
    names = list(dataset.sequence_names(split))
    if only:
        unknown = sorted(set(only) - set(dataset.sequence_names(None)))
        if unknown:
            raise DataError(f"{data}: no sequence named {', '.join(unknown)}")
        outside = sorted(set(only) - set(names))
        if outside and split is not None:
            raise DataError(f"{data}: {', '.join(outside)} not in split {split!r} (use --split all)")
        names = [n for n in names if n in set(only)]
    from vobench.data.splits import DEFAULT_MIN_PATH_LENGTH

    min_path_length = DEFAULT_MIN_PATH_LENGTH if min_path_length is None else float(min_path_length)
    names, static = _drop_static(dataset, names, min_path_length) if drop_static else (names, [])
    if not names:
        raise DataError(f"{data}: no sequences in split {split!r}"
                        + (f" ({len(static)} static, path < {min_path_length:g} m, dropped)" if static else ""))
    if faults is not None and not replace_other_keys:
        check_fault_name(out_dir, spec.name, faults)
    method_dir = results_folder(out_dir, spec.name, faults)
    lock = OutputLock(method_dir).acquire()
    try:
        return _run_locked(spec, cfg, dataset, data, method_dir, names, split, checkpoint, camera, workers,
                           rerun, progress, tqdm, replace_other_keys,
                           static_dropped=(static, min_path_length if drop_static else None), artifacts=artifacts,
                           faults=faults)
    finally:
        lock.release()


#: the sub-folder of a results root that holds faulted runs: ``OUT/faults/<fault name>/<method>/``
FAULTS_DIR = "faults"


def results_folder(out_dir, method: str, faults=None) -> Path:
    """Where ``method``'s results go: ``out_dir/<method>`` (clean input) or
    ``out_dir/faults/<fault name>/<method>`` (a fault set: each fault folder is itself a
    results root the tables read like ``out_dir``)."""
    return Path(out_dir) / method if faults is None else Path(out_dir) / FAULTS_DIR / faults.name / method


def check_fault_name(out_dir, method: str, faults) -> None:
    """Refuse to store ``faults`` under a name whose folder already holds another method's results
    of another fault set (spec or seed): one ``--fault-name``, one fault set, so the robustness
    table never reads two specs as one. ``method``'s own folder is left to the key check (another
    fault set there is refused unless ``--rerun``, which redoes it). Unreadable run records are
    left to the tables, which name them.

    Raises:
        ConfigError: naming the fault name, the fault set already there (method: spec, seed) and
            this run's.
    """
    folder = Path(out_dir) / FAULTS_DIR / faults.name
    others = []
    for run_path in sorted(folder.glob("*/run.json")):
        if run_path.parent.name == method:
            continue
        try:
            fault = read_run_file(run_path).get("fault") or {}
        except DataError:
            continue
        if fault.get("key") != faults.key:
            spec = fault.get("spec", "no fault recorded")
            others.append(f"{run_path.parent.name}: {spec} (seed {fault.get('seed')})")
    if others:
        raise ConfigError(f"{folder}: fault name {faults.name!r} already holds the results of another fault set "
                          f"({'; '.join(others[:3])}{'; ...' if len(others) > 3 else ''}), this run's is {faults.spec} "
                          f"(seed {faults.seed}); one name holds one fault set: use another --fault-name (or the same "
                          "--fault and --fault-seed)")


def _run_locked(spec, cfg, dataset, data, method_dir, names, split, checkpoint, camera, workers, rerun,
                progress, tqdm, replace_other_keys=False, static_dropped=((), None), artifacts=None,
                faults=None) -> RunSummary:
    method = spec.name
    recover_folder(method_dir)
    seed = getattr(cfg, "seed", None)
    config_dict = None if cfg is None else config_to_dict(cfg, default=_json_default)
    identity = data_identity(dataset, data)
    cams = tuple(dataset.camera_names())
    # the default camera named explicitly is the default: the same results, the same key
    key_camera = None if camera is None or (cams and camera == cams[0]) else camera
    key = {"method": method, "data": identity["path"], "data_sha256": identity["sha256"], "camera": key_camera,
           "config_sha256": hashlib.sha256(json.dumps(config_dict, sort_keys=True).encode()).hexdigest(),
           "checkpoint_sha256": file_sha256(checkpoint)}
    if faults is not None:  # clean results keep the key they always had (no "fault" entry)
        key["fault"] = faults.key
    provenance = {"config_sha256": key["config_sha256"], "checkpoint_sha256": key["checkpoint_sha256"], "key": key}
    if faults is not None:
        provenance["fault"] = faults.record()

    # what the folder holds: results of this key are current; others are refused or redone
    todo, skipped, in_run = [], [], set(names)
    conflicts, outside = [], []
    existing = sorted(p.parent.name for p in method_dir.glob("*/status.json"))
    statuses = {n: read_status(method_dir / n) for n in existing}
    for name in existing:
        st = statuses[name]
        diff = key_difference((st or {}).get("key"), key) if st is not None else "unreadable status.json"
        if diff is None:
            continue
        if name not in in_run:
            outside.append((name, diff))
        elif st is not None and "key" in st and st.get("status") in FINISHED and not (rerun or replace_other_keys):
            conflicts.append((name, diff))
    if conflicts:
        name, diff = conflicts[0]
        raise ConfigError(f"{method_dir}: {len(conflicts)} finished result(s) of another key ({name}: {diff}); "
                          f"use --rerun to redo them, or another --out")
    # outside this run: results of an older vobench (no key: nothing can tell whether they are
    # current) and, under --rerun, results of another key are moved aside to .superseded/ (kept,
    # never read by the tables); other results of another key make the run refuse
    refuse = [(n, d) for n, d in outside if (statuses.get(n) or {}).get("key") and not (rerun or replace_other_keys)]
    if refuse:
        name, diff = refuse[0]
        raise ConfigError(f"{method_dir}: {len(refuse)} result(s) of another key outside this run "
                          f"({', '.join(n for n, _ in refuse[:5])}{', ...' if len(refuse) > 5 else ''}; {name}: "
                          f"{diff}); include them (--split/--only) to redo them, --rerun to move them aside, or "
                          f"use another --out")
    superseded = []
    for name, _ in outside:
        superseded.append(_set_aside(method_dir, name))
    existing = [n for n in existing if n not in {n for n, _ in outside}]
    for name in names:
        st = statuses.get(name)
        if (st and st.get("status") in FINISHED and key_difference(st.get("key"), key) is None and not rerun
                and _scores_readable(method_dir / name, st)):
            skipped.append((name, st["status"]))
        else:
            todo.append(name)
    # run.json: this key, and every sequence of this key the folder is expected to hold
    previous = _read_run_json(method_dir)
    expected = list(names)
    if previous is not None and key_difference(previous.get("key"), key) is None:
        expected = [n for n in previous.get("sequences", []) if n not in in_run] + expected
    expected += [n for n in existing if n not in expected]  # results of this key outside this run
    kept: dict = {}
    if previous is not None and key_difference(previous.get("key"), key) is None:
        kept = {n: v for n, v in (previous.get("kept") or {}).items() if n not in set(todo)}

    conditions = {}
    for name in expected:
        try:
            conditions[name] = dataset.condition_of(name)
        except Exception:  # noqa: BLE001 - a sequence outside this dataset: its status tells
            conditions[name] = statuses.get(name, {}).get("condition", "unknown") if statuses.get(name) else "unknown"

    def write_run_json():
        _write_json(method_dir / "run.json", run_record(
            method=method, method_class=f"{type(spec).__module__}:{type(spec).__qualname__}",
            config=config_dict, seed=seed, data=identity["path"],
            dataset_kind=dataset.kind, split=split, camera=camera, alignment=str(spec.alignment),
            checkpoint=None if checkpoint is None else str(checkpoint), checkpoint_sha256=key["checkpoint_sha256"],
            sequences=expected, conditions=conditions, key=key, data_identity=identity, kept=kept,
            static_dropped=list(static_dropped[0]), min_path_length=static_dropped[1],
            artifacts=artifacts or {}, association_tolerance_s=ASSOCIATION_TOLERANCE_S, min_coverage=MIN_COVERAGE,
            fault=None if faults is None else faults.record(),
        ))

    write_run_json()
    summary = RunSummary(method, method_dir, names, superseded=superseded, artifacts=dict(artifacts or {}))
    for name, status in skipped:
        summary.skipped += 1
        summary.counts[status] = summary.counts.get(status, 0) + 1
    start = time.perf_counter()
    running: dict = {}
    threads = max(1, (os.cpu_count() or 1) // workers)
    bar = tqdm(total=len(todo), desc=f"vobench run {method}", unit="seq", disable=not progress)
    pending = list(todo)
    staging = method_dir / STAGING

    def finished(name, st):
        """Swap the attempt in (or keep the earlier finished result when the attempt failed)."""
        attempt, final = staging / name, method_dir / name
        earlier = read_status(final)
        earlier_finished = earlier is not None and earlier.get("status") in FINISHED
        if st["status"] == Status.FAILED and earlier_finished and key_difference(earlier.get("key"), key) is None:
            # a finished result of this very key stays: the folder still holds what run.json says
            _rmtree(attempt)
            kept[name] = {"reason": st.get("reason"), "kept_status": earlier.get("status")}
            summary.kept.append((name, st.get("reason")))
            write_run_json()
        elif st["status"] == Status.FAILED and earlier_finished:
            # a finished result of another key (or of an older vobench) is not this run's: it is
            # moved aside, never deleted, and the failure takes its place
            summary.moved_aside[name] = _set_aside(method_dir, name)
            _swap_in(attempt, final)
        else:
            _swap_in(attempt, final)
            if kept.pop(name, None) is not None:
                write_run_json()
        if st["status"] == Status.FAILED:
            summary.failures.append((name, st.get("reason")))
        summary.counts[st["status"]] = summary.counts.get(st["status"], 0) + 1
        bar.update(1)
        bar.set_postfix_str(f"{name}: {st['status']}")

    try:
        while pending or running:
            while pending and len(running) < workers:
                name = pending.pop(0)
                attempt = staging / name
                _rmtree(attempt)
                attempt.mkdir(parents=True)
                try:
                    condition = dataset.condition_of(name)
                except Exception:  # noqa: BLE001 - the load below reports what is wrong
                    condition = "unknown"
                record = {"method": method, "sequence": name, "condition": condition, "camera": camera,
                          "alignment": str(spec.alignment), **provenance}
                try:
                    sequence = dataset.sequence(name)
                except Exception as exc:  # noqa: BLE001 - one unreadable sequence must not stop the run
                    finished(name, _write_failed(attempt, record, f"{type(exc).__name__}: {exc}",
                                                 traceback.format_exc()))
                    continue
                job = (spec, cfg, sequence, str(attempt), camera, checkpoint, provenance, faults)
                running[name] = (_launch(job, threads), {**record, "condition": sequence.condition})
            time.sleep(0.02)
            for name, (proc, record) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[name]
                st = read_status(staging / name)
                if st is None:  # the worker died without writing its status (crash, OOM kill)
                    # what it left half-written (a writer's temp file, a partial output) is no result
                    _rmtree(staging / name)
                    st = _write_failed(staging / name, record, f"worker process died (exit code {proc.returncode})")
                finished(name, st)
    finally:
        for proc, _ in running.values():
            proc.kill()
            proc.wait()
        bar.close()
        recover_folder(method_dir)
    summary.seconds = time.perf_counter() - start
    return summary


def _drop_static(dataset, names, min_path_length) -> tuple:
    """:func:`vobench.data.splits.drop_static`, except that a sequence that cannot be read is kept:
    the run then records it as ``failed`` with the reason instead of stopping before any worker."""
    from vobench.data.splits import is_static

    kept, dropped = [], []
    for name in names:
        try:
            static = is_static(dataset.sequence(name), min_path_length)
        except VobenchError:
            static = False
        (dropped if static else kept).append(name)
    return kept, dropped


SUPERSEDED = ".superseded"


def _set_aside(method_dir: Path, name: str) -> Path:
    """Move result ``name`` to ``.superseded/<name>[.k]`` (kept for the user, never read by tables)."""
    target = method_dir / SUPERSEDED / name
    k = 1
    while target.exists():
        target = method_dir / SUPERSEDED / f"{name}.{k}"
        k += 1
    target.parent.mkdir(parents=True, exist_ok=True)
    os.rename(method_dir / name, target)
    return target


def _read_run_json(method_dir) -> dict | None:
    """The folder's ``run.json``, or None when absent, unreadable or not a run record
    (:func:`vobench.records.read_run_file`): the run then writes a new one."""
    try:
        return read_run_file(Path(method_dir) / "run.json")
    except (FileNotFoundError, DataError):
        return None


if __name__ == "__main__":  # pragma: no cover - the worker entry point, exercised by every run
    sys.exit(_worker_main(sys.argv[1:]))
