"""Trajectory metrics: RPE and APE exactly as evo 1.38.1 computes them, plus the KITTI odometry metric.

Every function is pure (inputs are never mutated) and vectorised over poses and pairs.

Conventions (see ``vobench.trajectory``): poses ``P_k`` (estimate) and ``Q_k`` (reference) are
``T_world_body`` ``(4, 4)`` float64 matrices; positions in metres, angles in radians unless a
name says degrees.

**RPE** (``metrics.RPE``): for each index pair ``(i, j)``
``E_ij = inv(inv(Q_i) Q_j) @ inv(P_i) P_j`` and a *pose relation* turns ``E_ij`` into one number:

=============================  ===========================================  ======
relation                       error                                        unit
=============================  ===========================================  ======
``trans_part``                 ``||t(E)||``                                 m
``rot_part``                   ``||R(E) - I3||_F``                          (none)
``full``                       ``||E - I4||_F``                             (none)
``angle_rad`` / ``angle_deg``  ``|rotvec(R(E))|``                           rad/deg
``point_distance``             ``| ||q_i - q_j|| - ||p_i - p_j|| |``        m
``point_distance_error_ratio`` ``100 * point_distance / ||q_i - q_j||``     %
=============================  ===========================================  ======

Pairs come from the estimate (evo's default) or the reference, with ``delta`` in frames, meters,
degrees, radians or seconds: :mod:`vobench.pairs` (evo's ``core/filters.py``), re-exported here.

**APE** (``metrics.APE``): ``||p_k - q_k||`` for ``trans_part`` / ``point_distance``, otherwise
``E_k = inv(P_k) Q_k`` with the relations above.

**Statistics** (evo's names): ``rmse``, ``mean``, ``median``, ``std`` (population, ddof 0),
``min``, ``max``, ``sse`` (sum of squares).

**KITTI odometry** (the devkit's ``evaluate_odometry.cpp``): every 10th frame starts sub-sequences
of 100, 200, ..., 800 m of *reference* path length; the end is the first frame whose reference
distance exceeds the start's by more than the length; ``E = inv(inv(P_a) P_b) inv(Q_a) Q_b``
(general 4x4 inverses, as the devkit);
translation error ``||t(E)|| / len``, rotation error ``acos(clip((tr R(E) - 1) / 2)) / len``;
``t_rel`` = mean translation error x 100 (%), ``r_rel`` = mean rotation error in deg per 100 m.
The devkit stores distances in float32; vobench uses float64.

:func:`evaluate` runs the whole evo CLI pipeline: association by timestamps (or equal counts when
a trajectory has none), alignment, metric.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, StrEnum

import numpy as np

from vobench import geometry
from vobench.errors import AssociationError, MetricError

# _angles, _norms: the evo-exact float kernels, shared with the pair selection
from vobench.pairs import DeltaUnit, _angles, _norms, _parse_member, pair_indices
from vobench.trajectory import (
    ALIGN_MODES,
    ASSOCIATION_TOLERANCE_S,
    Alignment,
    Trajectory,
    _take,
    associate_indices,
)
from vobench.trajectory import align as align_trajectory

__all__ = [
    "PoseRelation",
    "DeltaUnit",
    "METRICS",
    "STATISTICS",
    "KITTI_LENGTHS",
    "AlignmentInfo",
    "EvaluationResult",
    "statistics",
    "pair_indices",
    "relative_errors",
    "rpe",
    "ape",
    "kitti_odometry",
    "evaluate",
    "uses_rotations",
]

METRICS = ("rpe", "ape", "kitti")
STATISTICS = ("rmse", "mean", "median", "std", "min", "max", "sse")
#: Sub-sequence lengths (m) of the KITTI odometry benchmark.
KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)

class PoseRelation(StrEnum):
    """How a pose error becomes a number; member names are evo's CLI names (``-r``)."""

    trans_part = "trans_part"
    rot_part = "rot_part"
    full = "full"
    angle_deg = "angle_deg"
    angle_rad = "angle_rad"
    point_distance = "point_distance"
    point_distance_error_ratio = "point_distance_error_ratio"

    @classmethod
    def parse(cls, value) -> PoseRelation:
        """Accept a member, its name, or evo's API name (``translation_part``, ``rotation_angle_deg``...)."""
        return _parse_member(cls, value, _EVO_RELATION_NAMES, "pose relation")

    @property
    def evo_name(self) -> str:
        """The matching member name of ``evo.core.metrics.PoseRelation``."""
        return {v: k for k, v in _EVO_RELATION_NAMES.items()}[self.value]

    @property
    def unit(self) -> str:
        """Unit of the errors: ``m``, ``deg``, ``rad``, ``%`` or ``""`` (dimensionless)."""
        return {"trans_part": "m", "point_distance": "m", "angle_deg": "deg", "angle_rad": "rad",
                "point_distance_error_ratio": "%"}.get(self.value, "")


_EVO_RELATION_NAMES = {
    "translation_part": "trans_part",
    "rotation_part": "rot_part",
    "full_transformation": "full",
    "rotation_angle_deg": "angle_deg",
    "rotation_angle_rad": "angle_rad",
    "point_distance": "point_distance",
    "point_distance_error_ratio": "point_distance_error_ratio",
}


#: the alignment an :class:`EvaluationResult` carries is :class:`vobench.trajectory.Alignment`
#: (one type; this name is kept for old imports)
AlignmentInfo = Alignment


@dataclass(frozen=True, eq=False)
class EvaluationResult:
    """One metric evaluation.

    Attributes:
        metric: ``rpe``, ``ape`` or ``kitti``.
        relation: the pose relation (``None`` for ``kitti``).
        unit: unit of ``errors`` (``m``, ``deg``, ``rad``, ``%`` or ``""``).
        errors: ``(K,)`` float64 per-pair (RPE), per-pose (APE) or per-segment (KITTI: translation
            error in %) errors.
        pairs: ``(K, 2)`` int64 indices into the *matched* trajectories: ``(i, j)`` pairs for RPE,
            ``(k, k)`` for APE, ``(first, last)`` frames of each KITTI segment.
        stats: ``rmse, mean, median, std, min, max, sse`` of ``errors`` (KITTI adds ``t_rel`` in
            % and ``r_rel`` in deg/100 m).
        n_matched: number of associated pose pairs the metric ran on.
        ref_indices, est_indices: ``(n_matched,)`` indices of the matched poses in the inputs.
        alignment: the applied alignment, a :class:`vobench.trajectory.Alignment` (its ``estimate``
            is the aligned estimate the metric ran on; ``None`` for ``align="none"``).
        settings: the metric parameters (delta, unit, all_pairs, ...).
        extra: further per-pair arrays (KITTI: ``rotation_errors`` deg/100 m, ``lengths`` m, ``speeds`` m/s).
    """

    metric: str
    relation: PoseRelation | None
    unit: str
    errors: np.ndarray
    pairs: np.ndarray
    stats: dict
    n_matched: int
    ref_indices: np.ndarray | None = None
    est_indices: np.ndarray | None = None
    alignment: Alignment | None = None
    settings: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    @property
    def n_pairs(self) -> int:
        return int(self.errors.shape[0])

    def to_dict(self) -> dict:
        """A JSON-ready summary: evo's statistic names plus counts and the alignment scale."""
        out = {"metric": self.metric, "relation": None if self.relation is None else self.relation.value,
               "unit": self.unit}
        out.update({k: float(v) for k, v in self.stats.items()})
        out[("n_values" if self.metric == "ape"
             else "n_segments" if self.metric == "kitti" else "n_pairs")] = self.n_pairs
        out["n_matched"] = int(self.n_matched)
        if self.alignment is not None:
            out["align"] = self.alignment.mode
            if self.alignment.mode in ("sim3", "scale"):
                out["scale"] = float(self.alignment.scale)
        out.update({k: (v.value if isinstance(v, Enum) else v) for k, v in self.settings.items()})
        return out


# ---------------------------------------------------------------------- statistics
def _median(e: np.ndarray) -> float:
    """``np.median`` of a 1-D float64 array, bit for bit (its own steps: partition, then the mean of
    the middle one or two values), without the ``numpy.ma`` import that ``np.median`` makes (12 ms
    of ``vobench eval``'s start)."""
    n = e.size
    if np.isnan(e).any():
        return float("nan")
    if n % 2:
        return float(np.mean(np.partition(e, n // 2)[n // 2:n // 2 + 1]))
    return float(np.mean(np.partition(e, (n // 2 - 1, n // 2))[n // 2 - 1:n // 2 + 1]))


def statistics(errors) -> dict:
    """evo's ``PE.get_all_statistics`` of a non-empty error array ``(K,)``."""
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 1 or e.size == 0:
        raise MetricError(f"statistics need a non-empty 1-D error array, got shape {e.shape}")
    sq = np.power(e, 2)
    return {
        "rmse": math.sqrt(np.mean(sq)),
        "mean": float(np.mean(e)),
        "median": _median(e),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "sse": float(np.sum(sq)),
    }


# ---------------------------------------------------------------------- relations
def relative_errors(ref: Trajectory, est: Trajectory, pairs, relation="trans_part"):
    """RPE error per pair for matched trajectories of equal length.

    Args:
        ref, est: equal-length trajectories (index ``k`` of one matches ``k`` of the other).
        pairs: ``(K, 2)`` index pairs ``(i, j)``.
        relation: a :class:`PoseRelation` (or its name).

    Returns:
        ``(errors (K',), pairs (K', 2))``; ``K' < K`` only for ``point_distance_error_ratio``,
        which drops pairs whose reference distance is zero (as evo does).
    """
    relation = PoseRelation.parse(relation)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(ref) != len(est):
        raise MetricError("trajectories must have the same number of poses "
                          f"(reference {len(ref)}, estimate {len(est)})")
    i, j = pairs[:, 0], pairs[:, 1]
    if relation in (PoseRelation.point_distance, PoseRelation.point_distance_error_ratio):
        q, p = ref.positions, est.positions
        ref_d = _norms(q[i] - q[j])
        err = np.abs(ref_d - _norms(p[i] - p[j]))
        if relation is PoseRelation.point_distance_error_ratio:
            nonzero = ref_d.nonzero()[0]
            err = np.divide(err[nonzero], ref_d[nonzero]) * 100
            pairs = pairs[nonzero]
        return err, pairs
    if relation is PoseRelation.trans_part:
        # t(E) = R_Qrel^T (t_Prel - t_Qrel) = R_Qj^T R_Qi (R_Pi^T (p_j - p_i) - R_Qi^T (q_j - q_i)):
        # evo's formula regrouped by associativity only (no R^T R = I assumed, which file poses
        # meet to ~1e-6 only), as 3x3 matrix-vector products instead of 4x4 compositions.
        q, p = ref.positions, est.positions
        si, sj = _row_selector(i), _row_selector(j)
        rq_i, rq_j, rp_i = ref.rotations[si], ref.rotations[sj], est.rotations[si]
        q_i, q_j, p_i, p_j = q[si], q[sj], p[si], p[sj]

        # batched R^T v / R v as einsum: ~1.5x faster than stacked 3x3 matmuls on these strided
        # views (100k pairs: 16 ms vs 25 ms); the same products, rounded alike to within an ulp
        c = np.einsum("nji,nj->ni", rp_i, p_j - p_i) - np.einsum("nji,nj->ni", rq_i, q_j - q_i)
        t = np.einsum("nji,nj->ni", rq_j, np.einsum("nij,nj->ni", rq_i, c))
        return np.sqrt(np.einsum("ni,ni->n", t, t)), pairs
    q_rel = geometry.relative_poses(ref.poses, i, j)
    p_rel = geometry.relative_poses(est.poses, i, j)
    e = geometry.compose(geometry.inverse(q_rel), p_rel)
    return _relation_errors(e, relation), pairs


def _row_selector(idx):
    """A slice equal to ``idx`` when it is an arithmetic progression (frames mode: ``arr[sel]`` is then
    a strided view, no copy), else ``idx`` itself."""
    if idx.size > 1:
        step = int(idx[1] - idx[0])
        if step > 0 and int(idx[-1]) == int(idx[0]) + step * (idx.size - 1) and np.all(np.diff(idx) == step):
            return slice(int(idx[0]), int(idx[-1]) + 1, step)
    return idx


def _relation_errors(e, relation: PoseRelation) -> np.ndarray:
    """The relation of error poses ``(K, 4, 4)`` (all relations except the point distances)."""
    k = e.shape[0]
    if relation is PoseRelation.trans_part:
        return _norms(e[:, :3, 3])
    if relation is PoseRelation.rot_part:
        return _norms((e[:, :3, :3] - np.eye(3)).reshape(k, 9))
    if relation is PoseRelation.full:
        return _norms((e - np.eye(4)).reshape(k, 16))
    angles = _angles(e[:, :3, :3])
    if relation is PoseRelation.angle_deg:
        return np.rad2deg(angles)
    if relation is PoseRelation.angle_rad:
        return angles
    raise MetricError(f"pose relation {relation.value!r} is not defined for this metric")


def _check_pair(ref: Trajectory, est: Trajectory):
    if not isinstance(ref, Trajectory) or not isinstance(est, Trajectory):
        raise MetricError("metrics take vobench.trajectory.Trajectory objects")
    if len(ref) != len(est):
        raise MetricError(
            f"trajectories must have the same number of poses (reference {len(ref)}, estimate {len(est)}); "
            "associate them first (vobench.evaluate.evaluate does)"
        )
    if len(ref) == 0:
        raise MetricError("cannot evaluate empty trajectories")


def _result(metric, relation, unit, errors, pairs, n, settings, extra=None, stats_extra=None) -> EvaluationResult:
    if errors.shape[0] == 0:
        raise MetricError(f"{metric}: no error values left to compute statistics on")
    stats = statistics(errors)
    if stats_extra:
        stats.update(stats_extra)
    errors.flags.writeable = False
    pairs.flags.writeable = False
    return EvaluationResult(metric, relation, unit, errors, pairs, stats, n, settings=settings, extra=extra or {})


def rpe(ref: Trajectory, est: Trajectory, relation="trans_part", delta: float = 1, unit="frames",
        all_pairs: bool = False, pairs_from_reference: bool = False, rel_tol: float = 0.1) -> EvaluationResult:
    """Relative pose error of matched, equal-length trajectories (evo's ``metrics.RPE``).

    Pairs are selected on ``est`` (evo's default) or on ``ref`` when ``pairs_from_reference``; see
    :func:`pair_indices` and the module docstring for relations and units.
    """
    _check_pair(ref, est)
    relation = PoseRelation.parse(relation)
    unit = DeltaUnit.parse(unit)
    source = ref if pairs_from_reference else est
    if unit is DeltaUnit.seconds and source.timestamps is None:
        source = ref if ref.timestamps is not None else est
    pairs = pair_indices(source, delta, unit, all_pairs, rel_tol)
    errors, pairs = relative_errors(ref, est, pairs, relation)
    if errors.shape[0] == 0:
        raise MetricError("every pair has a zero reference distance: point_distance_error_ratio is undefined")
    settings = {"delta": delta, "delta_unit": unit.value, "all_pairs": bool(all_pairs),
                "pairs_from_reference": bool(pairs_from_reference), "rel_delta_tol": rel_tol}
    return _result("rpe", relation, relation.unit, errors, pairs, len(ref), settings)


def ape(ref: Trajectory, est: Trajectory, relation="trans_part") -> EvaluationResult:
    """Absolute pose error of matched, equal-length (already aligned) trajectories (evo's ``metrics.APE``)."""
    _check_pair(ref, est)
    relation = PoseRelation.parse(relation)
    if relation is PoseRelation.point_distance_error_ratio:
        raise MetricError("pose relation point_distance_error_ratio is only defined for RPE")
    if relation in (PoseRelation.trans_part, PoseRelation.point_distance):
        errors = _norms(est.positions - ref.positions)
    else:
        errors = _relation_errors(geometry.compose(geometry.inverse(est.poses), ref.poses), relation)
    k = np.arange(len(ref), dtype=np.int64)
    return _result("ape", relation, relation.unit, errors, np.column_stack([k, k]), len(ref), {})


def kitti_odometry(ref: Trajectory, est: Trajectory, lengths=KITTI_LENGTHS, step: int = 10,
                   frame_period: float = 0.1) -> EvaluationResult:
    """KITTI odometry metric (devkit ``evaluate_odometry.cpp``) of matched, equal-length trajectories.

    Args:
        ref, est: ground truth and estimate, index-matched.
        lengths: sub-sequence lengths in metres of reference path.
        step: start a sub-sequence every ``step`` frames (the devkit: 10).
        frame_period: seconds per frame for the devkit's ``speed`` (10 Hz KITTI: 0.1).

    Returns:
        errors = per-segment translation error in %; ``extra`` holds ``rotation_errors``
        (deg/100 m), ``lengths`` (m), ``speeds`` (m/s); ``stats`` adds ``t_rel`` (%, mean
        translation error) and ``r_rel`` (deg/100 m, mean rotation error).

    Raises:
        MetricError: the reference path is shorter than the smallest length (no segment).
    """
    _check_pair(ref, est)
    if int(step) < 1:
        raise MetricError(f"step must be >= 1, got {step}")
    lengths = np.asarray(lengths, dtype=np.float64).reshape(-1)
    q, p = ref.poses, est.poses
    dist = np.concatenate([[0.0], np.cumsum(_norms(q[:-1, :3, 3] - q[1:, :3, 3]))])
    first = np.arange(0, len(ref), int(step))
    # devkit: for a start frame and every length (inner loop), last = first i with dist[i] > dist[first] + len
    f = np.repeat(first, lengths.size)
    seg = np.tile(lengths, first.size)
    last = np.searchsorted(dist, dist[f] + seg, side="right")
    ok = last < len(ref)
    f, last, seg = f[ok], last[ok], seg[ok]
    if f.size == 0:
        raise MetricError(
            f"kitti: reference path is {dist[-1]:.1f} m long, shorter than the shortest segment "
            f"({lengths.min():g} m): no sub-sequence to evaluate"
        )
    # The devkit inverts with a general 4x4 inverse (Matrix::inv), not [R^T, -R^T t]; file poses
    # are orthonormal only to ~1e-7, which shows in the 7th digit, so do the same.
    inv = np.linalg.inv
    gt_delta = np.matmul(inv(q[f]), q[last])
    est_delta = np.matmul(inv(p[f]), p[last])
    e = np.matmul(inv(est_delta), gt_delta)
    cos = np.clip(0.5 * (e[:, 0, 0] + e[:, 1, 1] + e[:, 2, 2] - 1.0), -1.0, 1.0)
    r_err = np.arccos(cos) / seg
    t_err = _norms(e[:, :3, 3]) / seg
    speed = seg / (frame_period * (last - f + 1))
    extra = {"rotation_errors": np.rad2deg(r_err) * 100.0, "lengths": seg, "speeds": speed}
    stats_extra = {"t_rel": float(np.mean(t_err) * 100.0), "r_rel": float(np.rad2deg(np.mean(r_err)) * 100.0)}
    settings = {"step": int(step), "lengths": [float(x) for x in lengths]}
    return _result("kitti", None, "%", t_err * 100.0, np.column_stack([f, last]).astype(np.int64),
                   len(ref), settings, extra, stats_extra)


# ---------------------------------------------------------------------- pipeline
def uses_rotations(metric: str = "rpe", relation="trans_part", align: str = "none") -> bool:
    """Whether :func:`evaluate` may read the trajectories' rotations: False only for an APE of the
    translation part or point distance after no, an SE(3) or a Sim(3) alignment (the errors
    ``||p_k - q_k||`` and the Umeyama fit use the positions alone; ``origin`` uses the first
    orientations, ``scale`` builds the scaled poses). A reader may then defer the rotations
    (:func:`vobench.formats.read_tum`)."""
    return not (metric == "ape" and align in ("none", "se3", "sim3")
                and PoseRelation.parse(relation) in (PoseRelation.trans_part, PoseRelation.point_distance))


def _match(ref: Trajectory, est: Trajectory, t_max_diff: float, t_offset: float, allow_ambiguous: bool = False):
    if ref.has_timestamps and est.has_timestamps:
        return associate_indices(ref, est, t_max_diff, t_offset, allow_ambiguous=allow_ambiguous)
    if len(ref) != len(est):
        missing = " and ".join(n for n, t in (("reference", ref), ("estimate", est)) if not t.has_timestamps)
        raise AssociationError(
            f"the {missing} has no timestamps (e.g. a KITTI file), so poses are matched by index, which "
            f"needs equal counts: reference has {len(ref)} poses, estimate {len(est)}"
        )
    k = np.arange(len(ref), dtype=np.int64)
    return k, k.copy()


def evaluate(ref: Trajectory, est: Trajectory, metric: str = "rpe", relation="trans_part", delta: float = 1,
             unit="frames", all_pairs: bool = False, pairs_from_reference: bool = False, align: str = "none",
             n_to_align: int = -1, t_max_diff: float = ASSOCIATION_TOLERANCE_S, t_offset: float = 0.0,
             rel_delta_tol: float = 0.1, allow_ambiguous: bool = False) -> EvaluationResult:
    """The evo CLI pipeline (``evo_rpe`` / ``evo_ape``, nearest-time association) plus KITTI.

    1. Association: when both trajectories have timestamps, :func:`vobench.trajectory.associate`
       with ``t_max_diff`` (s, default :data:`vobench.trajectory.ASSOCIATION_TOLERANCE_S`) and
       ``t_offset`` (s, ``est_t + offset ~ ref_t``), refusing an ambiguous match unless
       ``allow_ambiguous`` (evo's nearest-stamp choice); otherwise by index, which needs equal counts.
    2. Alignment of the estimate to the reference: ``none``, ``se3`` (evo ``-a``), ``sim3``
       (``-as``), ``scale`` (``-s``), ``origin`` (``--align_origin``), fitted on the first
       ``n_to_align`` matched poses (all when -1).
    3. The metric (``rpe``, ``ape`` or ``kitti``) with its parameters.

    Raises:
        AssociationError: nothing matches, an ambiguous match, or unequal counts without timestamps.
        AlignmentError: too few / degenerate poses for the alignment.
        MetricError: unknown metric/relation/unit, empty pair list.
    """
    if metric not in METRICS:
        raise MetricError(f"unknown metric {metric!r}; expected one of {', '.join(METRICS)}")
    relation = PoseRelation.parse(relation)
    unit = DeltaUnit.parse(unit)
    if align not in ALIGN_MODES:
        raise MetricError(f"unknown alignment {align!r}; expected one of {', '.join(ALIGN_MODES)}")
    ref_idx, est_idx = _match(ref, est, t_max_diff, t_offset, allow_ambiguous)
    ref_m, est_m = _take(ref, ref_idx), _take(est, est_idx)
    aligned = align_trajectory(est_m, ref_m, align, n_to_align)
    info = aligned if align != "none" else None
    if metric == "rpe":
        res = rpe(ref_m, aligned.estimate, relation, delta, unit, all_pairs, pairs_from_reference, rel_delta_tol)
    elif metric == "ape":
        res = ape(ref_m, aligned.estimate, relation)
    else:
        res = kitti_odometry(ref_m, aligned.estimate)
    ref_idx.flags.writeable = False
    est_idx.flags.writeable = False
    return EvaluationResult(res.metric, res.relation, res.unit, res.errors, res.pairs, res.stats, res.n_matched,
                            ref_idx, est_idx, info, res.settings, res.extra)
