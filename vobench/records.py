"""The per-sequence score record (``OUT/<method>/<sequence>/metrics.json``): one dataclass, one
writer (:func:`write_metrics`), one reader (:func:`read_metrics`), used by the runner, ``vobench
score``, the tables, the plots and the notebooks.

File layout (schema :data:`SCHEMA_VERSION`; JSON object)::

    schema_version           2
    alignment                sim3 | se3 | none (the evaluator's, before scoring)
    n_matched, n_groundtruth estimate poses matched to ground-truth frames / ground-truth frames
    association_tolerance_s  the timestamp tolerance of that matching (s)
    rpe, rpe_rot, ape        statistics (rmse, mean, median, std, min, max, sse, n), per-pair
                             ``errors``, ``unit``, ``definition`` (APE also its ``alignment``)
    kitti                    {"t_rel": %, "r_rel": deg/100 m, "segment_errors": {statistics}}
                             or {"unavailable": why}
    scale, sim3              the APE alignment's scale and (4, 4) Sim(3) matrix
    cameras                  multi-camera methods: channel -> {rpe, rpe_rot, ape, n_matched, n_groundtruth}

Files without ``schema_version`` (schema 1, as committed under ``results/``) are read: their KITTI
block holds the segment statistics and t_rel / r_rel side by side, and they record no tolerance.
A file of a newer schema is refused with a message naming it, and so is one without its ``rpe``
block (every scored sequence has one: such a file is partial, and its sequence is redone by the
runner and refused by the tables, never counted as a finished result).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vobench.errors import DataError
from vobench.method_api import Alignment

# the one association tolerance and coverage rule, re-exported: every record states the ones it was scored with
from vobench.trajectory import ASSOCIATION_TOLERANCE_S, MIN_COVERAGE

__all__ = ["SCHEMA_VERSION", "ASSOCIATION_TOLERANCE_S", "MIN_COVERAGE", "STAT_KEYS", "ErrorStats", "KittiScores",
           "FrameMatch", "CameraMetrics", "SequenceMetrics", "write_metrics", "read_metrics", "metrics_from_json",
           "read_json_file", "read_status_file", "read_run_file"]

SCHEMA_VERSION = 2


#: the statistics of every error block, as evo names them
STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse")


class _Bad(Exception):
    """A malformed field (turned into DataError naming the file by :func:`read_metrics`)."""


def _number(value, where: str, optional: bool = True):
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Bad(f"{where} is not a number")
    return float(value)


def _obj(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise _Bad(f"{where} is not an object")
    return value


@dataclass(frozen=True)
class ErrorStats:
    """One metric on one sequence: evo's statistics of ``errors`` and the errors themselves.

    Attributes:
        errors: ``(n,)`` per-pair (RPE) or per-pose (APE) errors in ``unit``.
        rmse, mean, median, std, min, max, sse: statistics of ``errors`` (None: not stored).
        unit: ``m`` or ``deg``.
        definition: what was computed, in words.
        alignment: the alignment used (APE only; else None).
    """

    errors: np.ndarray
    rmse: float | None = None
    mean: float | None = None
    median: float | None = None
    std: float | None = None
    min: float | None = None
    max: float | None = None
    sse: float | None = None
    unit: str = ""
    definition: str = ""
    alignment: str | None = None

    @classmethod
    def from_result(cls, result, unit: str, definition: str, alignment: str | None = None) -> ErrorStats:
        """From a :class:`vobench.evaluate.EvaluationResult` (its ``stats`` and ``errors``)."""
        stats = {k: float(result.stats[k]) for k in STAT_KEYS if k in result.stats}
        return cls(errors=np.asarray(result.errors, dtype=np.float64), unit=unit, definition=definition,
                   alignment=alignment, **stats)

    @property
    def n(self) -> int:
        return int(len(self.errors))

    def to_json(self) -> dict:
        out = {k: getattr(self, k) for k in STAT_KEYS if getattr(self, k) is not None}
        out.update(n=self.n, errors=self.errors.tolist(), unit=self.unit)
        if self.alignment is not None:
            out["alignment"] = self.alignment
        out["definition"] = self.definition
        return out

    @classmethod
    def from_json(cls, block, where: str) -> ErrorStats:
        block = _obj(block, where)
        errors = block.get("errors", [])
        if not isinstance(errors, list):
            raise _Bad(f"{where}.errors is not a list of numbers")
        try:
            arr = np.asarray(errors, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise _Bad(f"{where}.errors is not a list of numbers") from None
        stats = {k: _number(block.get(k), f"{where}.{k}") for k in STAT_KEYS}
        return cls(errors=arr, unit=str(block.get("unit", "")), definition=str(block.get("definition", "")),
                   alignment=block.get("alignment"), **stats)


@dataclass(frozen=True)
class KittiScores:
    """The KITTI odometry metric on one sequence.

    Attributes:
        t_rel: mean translational error over 100-800 m segments (%), None when unavailable.
        r_rel: mean rotational error (deg per 100 m), None when unavailable.
        segment_errors: statistics of the per-segment translational errors (%), as evo names them.
        unavailable: why there is no value (path shorter than the shortest segment); '' otherwise.
    """

    t_rel: float | None = None
    r_rel: float | None = None
    segment_errors: dict = field(default_factory=dict)
    unavailable: str = ""

    def to_json(self) -> dict:
        if self.t_rel is None:
            return {"unavailable": self.unavailable}
        return {"t_rel": self.t_rel, "r_rel": self.r_rel, "segment_errors": dict(self.segment_errors)}

    @classmethod
    def from_json(cls, block, where: str = "kitti") -> KittiScores:
        block = _obj(block or {}, where)
        if "t_rel" not in block:
            return cls(unavailable=str(block.get("unavailable", "not stored")))
        # schema 1 kept the segment statistics beside t_rel / r_rel; schema 2 nests them
        segments = block.get("segment_errors", {k: block[k] for k in STAT_KEYS if k in block})
        return cls(t_rel=_number(block["t_rel"], f"{where}.t_rel", optional=False),
                   r_rel=_number(block.get("r_rel"), f"{where}.r_rel"),
                   segment_errors={k: _number(v, f"{where}.segment_errors.{k}")
                                   for k, v in _obj(segments, where).items()})


@dataclass(frozen=True)
class FrameMatch:
    """How many estimate poses were matched to ground-truth frames by timestamp.

    Attributes:
        matched: matched pairs (0 <= matched <= expected).
        expected: ground-truth frames of the sequence (the camera scored).
        tolerance_s: the timestamp tolerance used (s); None for files that did not record it.
    """

    matched: int | None = None
    expected: int | None = None
    tolerance_s: float | None = None

    def __post_init__(self):
        if self.matched is not None and self.expected is not None and not 0 <= self.matched <= self.expected:
            raise ValueError(f"matched frames ({self.matched}) must be between 0 and the expected "
                             f"{self.expected}")

    @property
    def coverage(self) -> float | None:
        """``matched / expected`` (None when not recorded)."""
        if self.matched is None or not self.expected:
            return None
        return self.matched / self.expected


@dataclass(frozen=True)
class CameraMetrics:
    """One camera's own estimate of a multi-camera method, scored on its own frames."""

    rpe: ErrorStats | None
    rpe_rot: ErrorStats | None
    ape: ErrorStats | None
    match: FrameMatch = FrameMatch()

    def to_json(self) -> dict:
        out = {k: getattr(self, k).to_json() for k in ("rpe", "rpe_rot", "ape") if getattr(self, k) is not None}
        out.update(n_matched=self.match.matched, n_groundtruth=self.match.expected)
        return out

    @classmethod
    def from_json(cls, block, where: str) -> CameraMetrics:
        block = _obj(block, where)
        blocks = {k: ErrorStats.from_json(block[k], f"{where}.{k}") if block.get(k) else None
                  for k in ("rpe", "rpe_rot", "ape")}
        return cls(**blocks, match=_match(block, None, where))


def _match(block: dict, tolerance, where: str) -> FrameMatch:
    counts = []
    for k in ("n_matched", "n_groundtruth"):
        v = block.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise _Bad(f"{where}.{k} is not a count")
        counts.append(v)
    try:
        return FrameMatch(*counts, tolerance_s=_number(tolerance, f"{where}.association_tolerance_s"))
    except ValueError as exc:
        raise _Bad(str(exc)) from None


@dataclass(frozen=True)
class SequenceMetrics:
    """Every score of one sequence (see the module docstring for the file).

    Attributes:
        alignment: what the evaluator did before scoring.
        match: matched / expected frames and the tolerance.
        rpe: translation RPE (m per frame, delta 1 frame); rpe_rot: rotation RPE (deg per frame);
            ape: translation APE (m). ``rpe_rot`` / ``ape`` are None where a (hand-written or
            schema-1) file lacks one; a file without ``rpe`` is refused (:func:`metrics_from_json`).
        kitti: the KITTI segment metric.
        scale: the APE alignment's scale (1 without Sim(3)).
        sim3: ``(4, 4)`` the APE alignment (None when not stored).
        cameras: channel -> :class:`CameraMetrics` (multi-camera methods only).
        schema_version: the file's schema (1: written before the schema was recorded).
    """

    alignment: Alignment = Alignment.NONE
    match: FrameMatch = FrameMatch()
    rpe: ErrorStats | None = None
    rpe_rot: ErrorStats | None = None
    ape: ErrorStats | None = None
    kitti: KittiScores = KittiScores(unavailable="not stored")
    scale: float = 1.0
    sim3: np.ndarray | None = None
    cameras: dict = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION

    def to_json(self) -> dict:
        out = {"schema_version": SCHEMA_VERSION, "alignment": str(self.alignment),
               "n_matched": self.match.matched, "n_groundtruth": self.match.expected,
               "association_tolerance_s": self.match.tolerance_s}
        for k in ("rpe", "rpe_rot", "ape"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k).to_json()
        out["kitti"] = self.kitti.to_json()
        out["scale"] = float(self.scale)
        if self.sim3 is not None:
            out["sim3"] = np.asarray(self.sim3, dtype=np.float64).tolist()
        if self.cameras:
            out["cameras"] = {ch: cam.to_json() for ch, cam in self.cameras.items()}
        return out


def metrics_from_json(data, source: str = "metrics") -> SequenceMetrics:
    """The record of a parsed ``metrics.json`` (schema 1 or 2); raises DataError naming ``source``."""
    try:
        data = _obj(data, "the file")
        version = data.get("schema_version", 1)
        if isinstance(version, bool) or not isinstance(version, int) or version < 1:
            raise _Bad(f"schema_version {version!r} is not a positive whole number")
        if version > SCHEMA_VERSION:
            raise DataError(f"{source}: metrics schema {version}, written by a newer vobench (this one reads "
                            f"schemas 1 to {SCHEMA_VERSION}); upgrade vobench to read it")
        try:
            alignment = Alignment(data.get("alignment", "none"))
        except ValueError:
            raise _Bad(f"alignment {data.get('alignment')!r} is not one of "
                       f"{', '.join(a.value for a in Alignment)}") from None
        blocks = {k: ErrorStats.from_json(data[k], k) if data.get(k) else None for k in ("rpe", "rpe_rot", "ape")}
        cameras = _obj(data.get("cameras", {}), "'cameras'")
        sim3 = data.get("sim3")
        if sim3 is not None:
            try:
                sim3 = np.asarray(sim3, dtype=np.float64).reshape(4, 4)
            except (TypeError, ValueError):
                raise _Bad("sim3 is not a 4x4 matrix") from None
        scale = _number(data.get("scale", 1.0), "scale")
        camera_blocks = {str(ch): CameraMetrics.from_json(block, f"cameras.{ch}") for ch, block in cameras.items()}
        match = _match(data, data.get("association_tolerance_s"), "the file")
        if blocks["rpe"] is None:  # every scored sequence has it: a file without it is partial, not a result
            raise _Bad("no 'rpe' entry, the translation RPE every scored sequence has")
        return SequenceMetrics(
            alignment=alignment, match=match, **blocks,
            kitti=KittiScores.from_json(data.get("kitti")), scale=1.0 if scale is None else scale, sim3=sim3,
            cameras=camera_blocks, schema_version=version)
    except _Bad as exc:
        raise DataError(f"{source}: corrupt metrics file ({exc}); rerun that sequence") from None


def read_metrics(path) -> SequenceMetrics:
    """Read a ``metrics.json`` (schema 1 or 2).

    Raises:
        DataError: unreadable, not JSON, wrongly shaped, or of a newer schema (naming the file).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"{path}: metrics file not found") from None
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: corrupt metrics file ({exc.msg} at line {exc.lineno}); rerun that sequence") from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: corrupt metrics file (not UTF-8 text); rerun that sequence") from None
    return metrics_from_json(data, str(path))


def write_metrics(path, metrics: SequenceMetrics) -> Path:
    """Write the record atomically (a reader never sees half a file); returns the path."""
    from vobench import formats

    return formats.atomic_write_text(path, json.dumps(metrics.to_json(), indent=2) + "\n")



def read_json_file(path, what: str, advice: str = "rerun that sequence"):
    """The parsed JSON of ``path`` (a ``status.json`` / ``run.json``), whatever its shape.

    Raises:
        DataError: not JSON or not UTF-8 text: ``<path>: corrupt <what> (why); <advice>``.
        FileNotFoundError: no such file.
    """
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: corrupt {what} ({exc.msg}, line {exc.lineno} column {exc.colno}); {advice}") from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: corrupt {what} (not UTF-8 text); {advice}") from None


#: fields of a ``status.json`` / ``run.json`` that, when present (and not null), must be a string / an object / a list
_STRING_FIELDS = ("method", "sequence", "condition", "camera", "alignment", "reason")
_OBJECT_FIELDS = ("key", "flags", "info", "fault", "conditions", "kept")


def _record_problem(record, required: dict, lists: dict) -> str | None:
    """What makes ``record`` (parsed JSON) no record of its kind, in words; None when it is one."""
    if not isinstance(record, dict):
        return "expected a JSON object"
    for name, check in required.items():
        if name not in record:
            return f"no {name!r} field"
        problem = check(record[name])
        if problem:
            return problem
    for name in _STRING_FIELDS:
        if record.get(name) is not None and not isinstance(record[name], str):
            return f"{name!r} is not a string"
    for name in _OBJECT_FIELDS:
        if record.get(name) is not None and not isinstance(record[name], dict):
            return f"{name!r} is not an object"
    for name, what in lists.items():
        value = record.get(name)
        if value is not None and not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            return f"{name!r} is not a list of {what}"
    return None


def _status_value(value) -> str | None:
    from vobench.method_api import STATUSES

    if isinstance(value, str) and value in STATUSES:
        return None
    return f"unknown status {value!r} (expected {', '.join(STATUSES)})"


def read_status_file(path) -> dict:
    """A sequence's ``status.json`` (the runner's record of it; see :mod:`vobench.runner`): a JSON
    object with a ``status`` of :data:`vobench.method_api.STATUSES`; ``key``, ``flags``, ``info``,
    ``fault`` objects and ``method``, ``sequence``, ``condition``, ``camera``, ``alignment``,
    ``reason`` strings where present.

    Raises:
        DataError: unreadable, or JSON that is not such a record (naming the file and what is
            wrong); FileNotFoundError: no such file.
    """
    record = read_json_file(path, "status file")
    problem = _record_problem(record, {"status": _status_value}, {})
    if problem:
        raise DataError(f"{path}: corrupt status file ({problem}); rerun that sequence")
    return record


def read_run_file(path) -> dict:
    """A method folder's ``run.json`` (see :mod:`vobench.runner`): a JSON object whose fields, where
    present, have their types: ``sequences`` and ``static_dropped`` lists of names, ``key``,
    ``conditions``, ``kept``, ``fault`` objects, ``alignment``, ``method``, ``camera`` strings.
    Every field may be absent (hand-written records, results of an older vobench).

    Raises:
        DataError: unreadable, or JSON that is not such a record (naming the file and what is
            wrong); FileNotFoundError: no such file.
    """
    record = read_json_file(path, "run record", "rerun that method")
    problem = _record_problem(record, {}, {"sequences": "sequence names", "static_dropped": "sequence names"})
    if problem:
        raise DataError(f"{path}: corrupt run record ({problem}); rerun that method")
    return record
