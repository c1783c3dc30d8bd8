"""Run a method over every sequence of a split and store what it produced, resumably.

Results layout (one folder per method and sequence; every file written atomically)::

    OUT/<method>/run.json                     run record: config, seed, checkpoint hash, versions, git
    OUT/<method>/<sequence>/estimate.tum      the method's estimate, world <- vehicle (TUM, x,y,z,w),
                                              at the frames it tracked, with the sequence's timestamps
    OUT/<method>/<sequence>/groundtruth.tum   the ground truth it is scored against (same frames)
    OUT/<method>/<sequence>/estimate_<CAM>.tum  per-camera estimates on that camera's own frame times (multi-camera methods only)
    OUT/<method>/<sequence>/groundtruth_<CAM>.tum  that camera's own ground truth (its ego poses at its timestamps)
    OUT/<method>/<sequence>/metrics.json      RPE / APE / KITTI statistics and per-pair errors
    OUT/<method>/<sequence>/status.json       complete | NR | failed, reason, runtime, frames tracked
                                              (written last: its presence marks the sequence finished)

Each sequence runs in its own worker process (a fresh interpreter), so a crash (even a segfault) of one sequence
is recorded as ``failed`` and cannot kill the run. Sequences whose ``status.json`` says
``complete`` or ``NR`` *and* records the same config and checkpoint hashes are skipped on a rerun
unless ``rerun=True``; ``failed`` ones, and results of another config or checkpoint, are redone.
"""

from __future__ import annotations

import hashlib
import inspect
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
from vobench.errors import ConfigError, DataError, VobenchError
from vobench.configs import config_from_dict, config_to_dict, load_config
from vobench.methods import MethodResult, MethodSpec, get_method
from vobench.provenance import file_sha256, run_record
from vobench.trajectory import Trajectory, align, associate

__all__ = [
    "FINISHED",
    "RunSummary",
    "resolve_config",
    "score_estimate",
    "process_sequence",
    "run_method",
    "read_status",
]

#: statuses that count as finished (skipped on a rerun)
FINISHED = ("complete", "NR")

#: association tolerance between an estimate's stamps and the ground truth's (they are the same frames)
_STAMP_TOLERANCE = 1e-4


@dataclass
class RunSummary:
    """Counts of one :func:`run_method` call."""

    method: str
    out_dir: Path
    sequences: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    skipped: int = 0
    seconds: float = 0.0

    def line(self) -> str:
        parts = ", ".join(f"{v} {k}" for k, v in sorted(self.counts.items()))
        return (f"{self.method}: {len(self.sequences)} sequences ({parts or 'none run'}; {self.skipped} already "
                f"finished, skipped) in {self.seconds:.1f} s -> {self.out_dir}")


def resolve_config(spec: MethodSpec, config=None):
    """A method's config from ``None`` (its default), a preset name, a JSON file path (optional
    ``"base"`` preset), a dict of fields or an instance (see :func:`vobench.configs.load_config`).

    For methods whose checkpoint stores their config, ``None`` stays None: they run with the
    checkpoint's config (a default config could contradict a checkpoint trained with another preset).
    """
    config_class, _ = spec.load()
    if config is None and spec.config_in_checkpoint:
        return None
    if isinstance(config, dict):
        return config_from_dict(config_class, config, f"{spec.name} config")
    presets = config_class.presets() if callable(getattr(config_class, "presets", None)) else {}
    return load_config(config_class, {"default": config_class(), **presets}, config)


def _stats(result) -> dict:
    out = {k: float(v) for k, v in result.stats.items()}
    out["n"] = int(len(result.errors))
    return out


def score_estimate(estimate: Trajectory, groundtruth: Trajectory, alignment: str) -> tuple[dict, Trajectory, Trajectory]:
    """Score an estimate against ground truth the way the tables report it.

    The estimate is associated with the ground truth by timestamp (same frames), aligned with
    ``alignment`` (``sim3`` for monocular methods, else ``none``), then scored with translation
    RPE (delta 1 frame, evo's default), translation APE and, when the path is long enough, the
    KITTI segment metric.

    Returns:
        ``(metrics, groundtruth_matched, estimate_matched)``; ``metrics`` holds the statistics and
        per-pair error arrays (JSON-ready).
    """
    from vobench import evaluate

    gt, est = associate(groundtruth, estimate, max_diff=_STAMP_TOLERANCE)
    metrics: dict = {"alignment": alignment, "n_matched": len(est), "n_groundtruth": len(groundtruth)}
    # A method without alignment starts at its own origin (identity): APE compares it after
    # evo's --align_origin (first poses coincide); monocular methods keep their Sim(3).
    ape_alignment = "origin" if alignment == "none" else alignment
    aligned_ape = align(est, gt, mode=ape_alignment)
    rpe_est = est if alignment == "none" else aligned_ape.estimate  # RPE of "none" is unaligned
    rpe = evaluate.rpe(gt, rpe_est, relation="trans_part", delta=1, unit="frames")
    rpe_rot = evaluate.rpe(gt, rpe_est, relation="angle_deg", delta=1, unit="frames")
    ape = evaluate.ape(gt, aligned_ape.estimate, relation="trans_part")
    metrics["rpe"] = {**_stats(rpe), "errors": rpe.errors.tolist(), "unit": "m",
                      "definition": "RPE translation part, delta 1 frame, pairs from the estimate (evo default)"}
    metrics["rpe_rot"] = {**_stats(rpe_rot), "errors": rpe_rot.errors.tolist(), "unit": "deg",
                          "definition": "RPE rotation angle, delta 1 frame"}
    metrics["ape"] = {**_stats(ape), "errors": ape.errors.tolist(), "unit": "m",
                      "alignment": ape_alignment,
                      "definition": f"APE translation part after {ape_alignment} alignment"}
    try:
        kitti = evaluate.kitti_odometry(gt, aligned_ape.estimate)
        metrics["kitti"] = {k: float(v) for k, v in kitti.stats.items()}
    except VobenchError as exc:  # path shorter than the shortest KITTI segment
        metrics["kitti"] = {"unavailable": str(exc)}
    # the stored aligned estimate (for plots) is the APE one: Sim(3), or the first pose
    metrics["scale"] = float(aligned_ape.scale)
    metrics["sim3"] = aligned_ape.sim3.tolist()
    return metrics, gt, aligned_ape.estimate


def read_status(seq_dir) -> dict | None:
    """The ``status.json`` of a sequence folder, or None when absent or unreadable."""
    path = Path(seq_dir) / "status.json"
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _write_json(path, obj) -> None:
    formats.atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def process_sequence(spec: MethodSpec, config, sequence, seq_dir, camera=None, checkpoint=None,
                     provenance: dict | None = None) -> dict:
    """Run ``spec`` on one sequence and write its folder; returns the status record.

    Exceptions inside the method are caught and recorded as ``failed`` (with the traceback in
    ``error.log``); the status file is written last. ``provenance`` (config and checkpoint
    hashes) is stored in the status so a rerun can tell whether the result is still current.
    """
    seq_dir = Path(seq_dir)
    seq_dir.mkdir(parents=True, exist_ok=True)
    # the status goes first (the folder is unfinished from here on), then every earlier output
    (seq_dir / "status.json").unlink(missing_ok=True)
    for stale in [*seq_dir.glob("*.tum"), *seq_dir.glob("*.npz"), seq_dir / "metrics.json", seq_dir / "error.log"]:
        stale.unlink(missing_ok=True)
    stream_name = camera or sequence.default_camera
    status = {
        "method": spec.name, "sequence": sequence.name, "dataset": sequence.dataset,
        "condition": sequence.condition, "description": sequence.description,
        "flags": dict(sequence.flags), "camera": stream_name, "alignment": spec.alignment,
        **(provenance or {}),
    }
    start = time.perf_counter()
    try:
        _, run_fn = spec.load()
        kwargs = {"camera": camera}
        if spec.needs_checkpoint:
            kwargs["checkpoint"] = checkpoint
        if "output_dir" in inspect.signature(run_fn).parameters:
            kwargs["output_dir"] = seq_dir  # per-frame outputs (e.g. MC-Fusion's mixtures) saved with the run
        result: MethodResult = run_fn(sequence, config, **kwargs)
        status.update(status=result.status, reason=result.reason, frames_total=int(result.frames_total),
                      frames_tracked=int(result.frames_tracked),
                      fraction_tracked=(result.frames_tracked / result.frames_total) if result.frames_total else 0.0,
                      info=result.info)
        if result.status == "complete":
            if result.estimate is None:
                raise VobenchError("method reported complete but returned no estimate")
            formats.write_tum(seq_dir / "estimate.tum", result.estimate)
            for channel, traj in (result.camera_estimates or {}).items():
                formats.write_tum(seq_dir / f"estimate_{channel}.tum", traj)
            status["reference_camera"] = result.reference_camera or stream_name
            gt_stream = sequence.camera(status["reference_camera"])
            groundtruth = gt_stream.ego_poses
            if groundtruth is None or len(groundtruth) == 0:
                status["metrics"] = "no ground truth"
            else:
                metrics, gt_matched, aligned = score_estimate(result.estimate, groundtruth, spec.alignment)
                cams = {}
                for channel, traj in (result.camera_estimates or {}).items():
                    # each camera on its own frames against its own ground truth (its ego poses at
                    # its own timestamps), never resampled onto the reference camera's clock
                    cam_truth = sequence.camera(channel).ego_poses
                    if cam_truth is None or len(cam_truth) == 0:
                        continue
                    cam_metrics, cam_gt, _ = score_estimate(traj, cam_truth, spec.alignment)
                    formats.write_tum(seq_dir / f"groundtruth_{channel}.tum", cam_gt)
                    cams[channel] = {k: cam_metrics[k] for k in ("rpe", "rpe_rot", "ape", "n_matched", "n_groundtruth")}
                if cams:
                    metrics["cameras"] = cams
                formats.write_tum(seq_dir / "groundtruth.tum", gt_matched)
                formats.write_tum(seq_dir / "estimate_aligned.tum", aligned)
                _write_json(seq_dir / "metrics.json", metrics)
    except Exception as exc:  # noqa: BLE001 - isolate any failure of one sequence
        status.update(status="failed", reason=f"{type(exc).__name__}: {exc}")
        formats.atomic_write_text(seq_dir / "error.log", traceback.format_exc())
    status["runtime_s"] = time.perf_counter() - start
    _write_json(seq_dir / "status.json", status)
    return status


def _write_failed(seq_dir, record: dict, reason: str, log: str | None = None) -> dict:
    seq_dir = Path(seq_dir)
    seq_dir.mkdir(parents=True, exist_ok=True)
    if log:
        formats.atomic_write_text(seq_dir / "error.log", log)
    status = {**record, "status": "failed", "reason": reason, "runtime_s": None}
    _write_json(seq_dir / "status.json", status)
    return status


def _worker_main(job_path) -> int:
    """Entry point of one sequence's worker process: ``python -m vobench.runner JOB``.

    The job file holds the parent's ``sys.path`` (so plug-in methods import) and then the pickled
    ``(spec, config, sequence, seq_dir, camera, checkpoint, provenance)``.
    """
    with open(job_path, "rb") as fh:
        sys.path[:0] = [p for p in pickle.load(fh) if p not in sys.path]
        spec, config, sequence, seq_dir, camera, checkpoint, provenance = pickle.load(fh)
    process_sequence(spec, config, sequence, seq_dir, camera=camera, checkpoint=checkpoint, provenance=provenance)
    return 0


def _launch(job: tuple, seq_dir: Path, threads: int) -> subprocess.Popen:
    # A fresh interpreter per sequence (not fork: a parent that already ran torch, e.g. the
    # benchmark after training, would hand a forked child an OpenMP pool that deadlocks; not
    # multiprocessing's spawn: it re-runs the caller's __main__ script in every child).
    seq_dir.mkdir(parents=True, exist_ok=True)
    job_path = seq_dir / ".job.pkl"
    with open(job_path, "wb") as fh:
        pickle.dump(list(sys.path), fh)
        pickle.dump(job, fh)
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    return subprocess.Popen([sys.executable, "-m", "vobench.runner", str(job_path)], env=env)


def run_method(method: str, data, out_dir, split: str | None = "test", config=None, checkpoint=None,
               camera: str | None = None, workers: int = 1, rerun: bool = False, only=None,
               progress: bool = True) -> RunSummary:
    """Run ``method`` on every sequence of ``split`` of the dataset at ``data``.

    Args:
        method: a name in :data:`vobench.methods.REGISTRY`.
        data: dataset folder (nuScenes layout or KITTI).
        out_dir: results root; this method's results go to ``out_dir/<method>/``.
        split: split name (``None``: every sequence).
        config: None (default config), a preset name, a JSON path, a dict or a config instance.
        checkpoint: checkpoint file, required by learned methods.
        camera: camera to use (single-camera methods); default the sequence's default camera.
        workers: sequences processed concurrently (each in its own process).
        rerun: also redo sequences that already finished.
        only: restrict to these sequence names.
    """
    from tqdm.auto import tqdm

    from vobench.data import open_dataset

    spec = get_method(method)
    cfg = resolve_config(spec, config)
    if spec.needs_checkpoint:
        if checkpoint is None:
            raise ConfigError(f"method {method} needs --checkpoint (train one with `vobench train --method {method}`)")
        if not Path(checkpoint).is_file():
            raise ConfigError(f"{checkpoint}: checkpoint file not found")
    dataset = open_dataset(data)
    names = list(dataset.sequence_names(split))
    if only:
        unknown = sorted(set(only) - set(dataset.sequence_names(None)))
        if unknown:
            raise DataError(f"{data}: no sequence named {', '.join(unknown)}")
        outside = sorted(set(only) - set(names))
        if outside and split is not None:
            raise DataError(f"{data}: {', '.join(outside)} not in split {split!r} (use --split all)")
        names = [n for n in names if n in set(only)]
    if not names:
        raise DataError(f"{data}: no sequences in split {split!r}")
    method_dir = Path(out_dir) / method
    method_dir.mkdir(parents=True, exist_ok=True)
    seed = getattr(cfg, "seed", None)
    config_dict = None if cfg is None else config_to_dict(cfg, default=_json_default)
    provenance = {"config_sha256": hashlib.sha256(json.dumps(config_dict, sort_keys=True).encode()).hexdigest(),
                  "checkpoint_sha256": file_sha256(checkpoint)}
    _write_json(method_dir / "run.json", run_record(
        method=method, config=config_dict, seed=seed, data=str(Path(data).resolve()),
        dataset_kind=dataset.kind, split=split, camera=camera, alignment=spec.alignment,
        checkpoint=None if checkpoint is None else str(checkpoint), checkpoint_sha256=file_sha256(checkpoint),
        sequences=names,
    ))
    summary = RunSummary(method, method_dir, names)
    todo = []
    for name in names:
        st = read_status(method_dir / name)
        current = st is not None and all(st.get(k) == v for k, v in provenance.items())
        if st and st.get("status") in FINISHED and current and not rerun:
            summary.skipped += 1
            summary.counts[st["status"]] = summary.counts.get(st["status"], 0) + 1
        else:
            todo.append(name)
    start = time.perf_counter()
    running: dict = {}
    threads = max(1, (os.cpu_count() or 1) // max(1, int(workers)))
    bar = tqdm(total=len(todo), desc=f"vobench run {method}", unit="seq", disable=not progress)
    pending = list(todo)

    def finished(name, st):
        summary.counts[st["status"]] = summary.counts.get(st["status"], 0) + 1
        bar.update(1)
        bar.set_postfix_str(f"{name}: {st['status']}")

    try:
        while pending or running:
            while pending and len(running) < max(1, int(workers)):
                name = pending.pop(0)
                seq_dir = method_dir / name
                record = {"method": method, "sequence": name, "condition": "unknown", **provenance}
                try:
                    sequence = dataset.sequence(name)
                except Exception as exc:  # noqa: BLE001 - one unreadable sequence must not stop the run
                    finished(name, _write_failed(seq_dir, record, f"{type(exc).__name__}: {exc}", traceback.format_exc()))
                    continue
                job = (spec, cfg, sequence, str(seq_dir), camera, checkpoint, provenance)
                running[name] = (_launch(job, seq_dir, threads), {**record, "condition": sequence.condition})
            time.sleep(0.02)
            for name, (proc, record) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[name]
                (method_dir / name / ".job.pkl").unlink(missing_ok=True)
                st = read_status(method_dir / name)
                if st is None:  # the worker died without writing its status (crash, OOM kill)
                    st = _write_failed(method_dir / name, record, f"worker process died (exit code {proc.returncode})")
                finished(name, st)
    finally:
        for proc, _ in running.values():
            proc.kill()
            proc.wait()
        bar.close()
    summary.seconds = time.perf_counter() - start
    return summary


if __name__ == "__main__":  # pragma: no cover - the worker entry point, exercised by every run
    sys.exit(_worker_main(sys.argv[1]))
