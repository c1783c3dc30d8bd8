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

Pairs come from the estimate (evo's default) or the reference, with ``delta`` in a unit:

* ``frames``: consecutive ``(0, d), (d, 2d), ...``; all pairs ``(i, i + d)``.
* ``meters``: consecutive: walk the path accumulating step lengths, select a pose when the sum
  reaches ``delta`` and restart the sum at 0 (overshoot discarded); all pairs: for each ``i`` the
  ``j > i`` whose path distance from ``i`` is closest to ``delta``, kept if within ``rel_tol * delta``.
* ``degrees`` / ``radians``: consecutive as ``meters`` with the rotation angles between successive
  poses; all pairs: every ``j > i`` whose direct angle to ``i`` is within ``delta +- rel_tol * delta``.
* ``seconds`` (vobench's addition, needs timestamps; ``tol = rel_tol * delta``): for a start
  ``i`` the partner is ``j(i)`` = the first index ``j > i`` with ``t_j >= t_i + delta - tol``; the
  pair ``(i, j(i))`` is kept only if ``t_j - t_i <= delta + tol`` (so a pair never straddles a gap
  in the stamps). All pairs: ``(i, j(i))`` for every ``i``. Consecutive: the chain
  ``0, j(0), j(j(0)), ...``; a link that fails the tolerance is skipped but the chain continues
  from its end.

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
from enum import Enum

import numpy as np
from scipy.spatial.transform import Rotation

from vobench import geometry
from vobench.errors import AssociationError, GeometryError, MetricError
from vobench.trajectory import (ALIGN_MODES, ASSOCIATION_TOLERANCE_S, Trajectory, _take, align as align_trajectory,
                                associate_indices, sim3_matrix)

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
]

METRICS = ("rpe", "ape", "kitti")
STATISTICS = ("rmse", "mean", "median", "std", "min", "max", "sse")
#: Sub-sequence lengths (m) of the KITTI odometry benchmark.
KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)

_EPS = np.finfo(np.float64).eps


def _parse_member(cls, value, aliases: dict, what: str):
    """``cls`` member from a member, its value, an alias, or an evo enum member of the same name."""
    if isinstance(value, cls):
        return value
    name = getattr(value, "name", value)  # also accepts evo's own enum members
    try:
        return cls(aliases.get(name, name))
    except ValueError:
        raise MetricError(f"unknown {what} {value!r}; expected one of {', '.join(m.value for m in cls)}") from None


class PoseRelation(str, Enum):
    """How a pose error becomes a number; member names are evo's CLI names (``-r``)."""

    trans_part = "trans_part"
    rot_part = "rot_part"
    full = "full"
    angle_deg = "angle_deg"
    angle_rad = "angle_rad"
    point_distance = "point_distance"
    point_distance_error_ratio = "point_distance_error_ratio"

    @classmethod
    def parse(cls, value) -> "PoseRelation":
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


class DeltaUnit(str, Enum):
    """Unit of the RPE ``delta`` (evo's ``-u f|m|d|r``, plus vobench's ``seconds``)."""

    frames = "frames"
    meters = "meters"
    degrees = "degrees"
    radians = "radians"
    seconds = "seconds"

    @classmethod
    def parse(cls, value) -> "DeltaUnit":
        return _parse_member(cls, value, {"f": "frames", "m": "meters", "d": "degrees", "r": "radians",
                                          "s": "seconds"}, "delta unit")


@dataclass(frozen=True)
class AlignmentInfo:
    """The similarity applied to the estimate: ``p' = scale * rotation @ p + translation``."""

    mode: str
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,) m
    scale: float
    n_aligned: int  # poses used for the fit (all matched poses unless n_to_align was given)

    @property
    def sim3(self) -> np.ndarray:
        """``[[scale R, t], [0, 1]]`` (4, 4), evo's ``alignment_transformation_sim3``."""
        return sim3_matrix(self.rotation, self.translation, self.scale)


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
        alignment: the applied alignment (``None`` for ``align="none"``).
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
    alignment: AlignmentInfo | None = None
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
        out["n_values" if self.metric == "ape" else "n_segments" if self.metric == "kitti" else "n_pairs"] = self.n_pairs
        out["n_matched"] = int(self.n_matched)
        if self.alignment is not None:
            out["align"] = self.alignment.mode
            if self.alignment.mode in ("sim3", "scale"):
                out["scale"] = float(self.alignment.scale)
        out.update({k: (v.value if isinstance(v, Enum) else v) for k, v in self.settings.items()})
        return out


# ---------------------------------------------------------------------- statistics
def statistics(errors) -> dict:
    """evo's ``PE.get_all_statistics`` of a non-empty error array ``(K,)``."""
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 1 or e.size == 0:
        raise MetricError(f"statistics need a non-empty 1-D error array, got shape {e.shape}")
    sq = np.power(e, 2)
    return {
        "rmse": math.sqrt(np.mean(sq)),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "sse": float(np.sum(sq)),
    }


# ---------------------------------------------------------------------- small exact kernels
def _norms(v) -> np.ndarray:
    """Euclidean norms over the last axis, bit-identical to evo's per-vector ``np.linalg.norm``.

    ``np.linalg.norm(v)`` of one vector is ``sqrt(v.dot(v))``; a batched matmul uses the same dot
    kernel (``norm(..., axis=-1)`` sums differently and can differ in the last bit, which can flip
    a pair at an accumulate-and-compare threshold).
    """
    v = np.asarray(v, dtype=np.float64)
    return np.sqrt(np.matmul(v[..., None, :], v[..., :, None])[..., 0, 0])


def _angles(rotations) -> np.ndarray:
    """Rotation angles (rad) as evo's ``so3_log_angle``: ``|Rotation.from_matrix(R).as_rotvec()|``."""
    rotations = np.asarray(rotations, dtype=np.float64)
    if rotations.shape[0] == 0:
        return np.zeros(0)
    ok = geometry.is_so3(rotations)
    if not ok.all():
        bad = int(np.flatnonzero(~ok)[0])
        raise GeometryError(f"rotation error {bad} is not a valid SO(3) matrix (numerically broken input)")
    return _norms(Rotation.from_matrix(rotations).as_rotvec())


def _step_angles(poses) -> np.ndarray:
    """Angles (rad) of ``R_(k-1)^T R_k``, k = 1..N-1 (evo's per-step ``so3_log_angle(relative_so3)``)."""
    r = poses[:, :3, :3]
    return _angles(np.matmul(np.swapaxes(r[:-1], 1, 2), r[1:]))


def _accumulate_and_reset(steps, delta: float) -> np.ndarray:
    """Pose ids selected by evo's consecutive path/angle filter, exactly (same float sums).

    evo walks ``k = 1..N-1`` with ``acc += steps[k-1]`` and selects ``k`` (resetting ``acc = 0``)
    when ``acc >= delta``. The next id after a start ``a`` is guessed for every ``a`` at once from
    the global cumulative sum; where the guess is closer to the threshold than that sum's rounding
    error bound, the exact sequential sum from ``a`` (``np.cumsum``, sequential like evo's loop) is
    recomputed. The Python loop runs once per *selected* id only.
    """
    steps = np.asarray(steps, dtype=np.float64)
    n = steps.shape[0] + 1
    if n < 2:
        return np.zeros(1, dtype=np.int64)
    dist = np.concatenate([[0.0], np.cumsum(steps)])  # dist[k] ~ sum of steps[0:k]
    start = np.arange(n)
    guess = np.maximum(np.searchsorted(dist, dist + delta, side="left"), start + 1)
    g = np.minimum(guess, n - 1)
    # |dist[b] - dist[a] - exact_sum(a..b)| <= ~(2b + (b - a)) * eps/2 * dist[b]: use a safe bound.
    bound = (3.0 * g + 16.0) * _EPS * (dist[g] + abs(delta)) + 4 * _EPS * abs(delta)
    at_g = dist[g] - dist
    before_g = dist[np.maximum(g - 1, 0)] - dist
    sure = (guess <= n - 1) & (at_g - delta > bound) & ((g - 1 == start) | (delta - before_g > bound))
    sure_end = (guess > n - 1) & (delta - (dist[-1] - dist) > bound)
    guess_l, sure_l, end_l = guess.tolist(), sure.tolist(), sure_end.tolist()
    ids = [0]
    a = 0
    while a < n - 1:
        if sure_l[a]:
            a = guess_l[a]
        elif end_l[a]:
            break
        else:
            hi = min(n - 1, guess_l[a] + 8)
            acc = np.cumsum(steps[a:hi])
            hit = np.flatnonzero(acc >= delta)
            if hit.size == 0 and hi < n - 1:
                acc = np.cumsum(steps[a:])
                hit = np.flatnonzero(acc >= delta)
            if hit.size == 0:
                break
            a = a + int(hit[0]) + 1
        ids.append(a)
    return np.asarray(ids, dtype=np.int64)


def _first_true(pred, lo, hi) -> np.ndarray:
    """Vectorised binary search: for each element the first ``j`` in ``[lo, hi)`` where the
    monotone predicate ``pred(idx_mask, j)`` holds (``hi`` if none)."""
    lo = lo.copy()
    hi = hi.copy()
    while True:
        active = np.flatnonzero(lo < hi)
        if active.size == 0:
            return lo
        mid = (lo[active] + hi[active]) // 2
        ok = pred(active, mid)
        hi[active] = np.where(ok, mid, hi[active])
        lo[active] = np.where(ok, lo[active], mid + 1)


def _path_all_pairs(positions, delta: float, tol: float) -> np.ndarray:
    """evo's ``filter_pairs_by_path(all_pairs=True)``: for each i, ``argmin_j>i |(D_j - D_i) - delta|``
    (first index on ties), kept if ``<= tol``; found by binary search on the monotone difference."""
    d = np.concatenate([[0.0], np.cumsum(_norms(positions[:-1] - positions[1:]))])
    n = d.shape[0]
    i = np.arange(n - 1)
    lo, hi = i + 1, np.full(n - 1, n)

    def off(rows, j):
        return (d[j] - d[i[rows]]) - delta

    # p: first j with (D_j - D_i) - delta >= 0
    p = _first_true(lambda rows, j: off(rows, j) >= 0.0, lo, hi)
    has_pos = p < n
    has_neg = p - 1 >= i + 1
    neg_val = np.where(has_neg, (d[np.maximum(p - 1, 0)] - d[i]) - delta, -np.inf)
    # first index of the run of equal values ending at p - 1 (argmin returns the first minimum)
    q = _first_true(lambda rows, j: off(rows, j) >= neg_val[rows], lo, hi)
    pos_val = np.where(has_pos, (d[np.minimum(p, n - 1)] - d[i]) - delta, np.inf)
    use_neg = has_neg & (np.abs(neg_val) <= np.abs(pos_val))
    j = np.where(use_neg, q, p)
    err = np.where(use_neg, np.abs(neg_val), np.abs(pos_val))
    keep = err <= tol
    return np.column_stack([i[keep], j[keep]]).astype(np.int64)


def _angle_all_pairs(poses, delta_rad: float, tol_rad: float, chunk: int = 2_000_000) -> np.ndarray:
    """evo's ``filter_pairs_by_angle(all_pairs=True)``: every ``j > i`` with the direct angle of
    ``R_i^T R_j`` (scipy quaternion product, as evo) within ``[delta - tol, delta + tol]``.
    O(N^2) like evo, done in vectorised blocks of about ``chunk`` pairs."""
    n = poses.shape[0]
    rot = Rotation.from_matrix(poses[:, :3, :3])
    lower, upper = delta_rad - tol_rad, delta_rad + tol_rad
    out = []
    i0 = 0
    while i0 < n - 1:
        # rows i0..i1-1 hold sum (n - 1 - i) pairs
        i1 = i0 + 1
        count = n - 1 - i0
        while i1 < n - 1 and count + (n - 1 - i1) <= chunk:
            count += n - 1 - i1
            i1 += 1
        rows = np.arange(i0, i1)
        lengths = n - 1 - rows
        ii = np.repeat(rows, lengths)
        starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
        jj = ii + 1 + (np.arange(ii.size) - starts)
        ang = np.linalg.norm((rot[ii].inv() * rot[jj]).as_rotvec(), axis=1)
        sel = (lower <= ang) & (ang <= upper)
        out.append(np.column_stack([ii[sel], jj[sel]]))
        i0 = i1
    if not out:
        return np.zeros((0, 2), dtype=np.int64)
    return np.concatenate(out).astype(np.int64)


def _seconds_pairs(stamps, delta: float, tol: float, all_pairs: bool) -> np.ndarray:
    n = stamps.shape[0]
    i = np.arange(n)
    j = np.maximum(np.searchsorted(stamps, stamps + (delta - tol), side="left"), i + 1)
    valid = j < n
    within = np.zeros(n, dtype=bool)
    within[valid] = stamps[j[valid]] - stamps[valid] <= delta + tol
    if all_pairs:
        keep = valid & within
        return np.column_stack([i[keep], j[keep]]).astype(np.int64)
    nxt, ok = j.tolist(), within.tolist()
    pairs = []
    a = 0
    while a < n - 1 and nxt[a] < n:
        if ok[a]:
            pairs.append((a, nxt[a]))
        a = nxt[a]
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


# ---------------------------------------------------------------------- pair selection
def pair_indices(traj: Trajectory, delta: float = 1, unit="frames", all_pairs: bool = False,
                 rel_tol: float = 0.1) -> np.ndarray:
    """Index pairs ``(K, 2)`` ``(i, j)``, ``i < j``, of ``traj`` separated by ``delta`` in ``unit``.

    Reproduces evo's ``metrics.id_pairs_from_delta`` (same pairs, same order) for frames, meters,
    degrees and radians; ``seconds`` is described in the module docstring. ``rel_tol`` (evo's
    ``-t``) gives the tolerance ``rel_tol * delta`` of the meters/degrees/radians all-pairs modes
    and of the seconds mode.

    Raises:
        MetricError: invalid ``delta``/``unit``, seconds without timestamps, or no pair found.
    """
    unit = DeltaUnit.parse(unit)
    try:
        delta = float(delta)
    except (TypeError, ValueError):
        raise MetricError(f"delta must be a number, got {delta!r}") from None
    if not np.isfinite(delta) or delta < 0:
        raise MetricError(f"delta must be a finite number >= 0, got {delta}")
    if not np.isfinite(rel_tol) or rel_tol < 0:
        raise MetricError(f"relative delta tolerance must be >= 0, got {rel_tol}")
    poses = traj.poses
    n = poses.shape[0]
    if unit is DeltaUnit.frames:
        if not delta.is_integer() or delta < 1:
            raise MetricError(f"delta must be an integer >= 1 for unit frames, got {delta:g}")
        d = int(delta)
        if all_pairs:
            i = np.arange(max(n - d, 0))
            pairs = np.column_stack([i, i + d])
        else:
            ids = np.arange(0, n, d)
            pairs = np.column_stack([ids[:-1], ids[1:]])
    elif n < 2:
        pairs = np.zeros((0, 2), dtype=np.int64)
    elif unit is DeltaUnit.meters:
        if all_pairs:
            pairs = _path_all_pairs(traj.positions, delta, delta * rel_tol)
        else:
            # evo: float(np.linalg.norm(p_k - p_(k-1))) per step
            ids = _accumulate_and_reset(_norms(poses[1:, :3, 3] - poses[:-1, :3, 3]), delta)
            pairs = np.column_stack([ids[:-1], ids[1:]])
    elif unit in (DeltaUnit.degrees, DeltaUnit.radians):
        degrees = unit is DeltaUnit.degrees
        bound = 180.0 if degrees else np.pi
        if delta > bound:
            raise MetricError(f"delta angle must be within [0, {bound:g}] {unit.value}, got {delta:g}")
        delta_rad = float(np.deg2rad(delta)) if degrees else delta
        tol = delta * rel_tol
        tol_rad = float(np.deg2rad(tol)) if degrees else tol
        if all_pairs:
            pairs = _angle_all_pairs(poses, delta_rad, tol_rad)
        else:
            ids = _accumulate_and_reset(_step_angles(poses), delta_rad)
            pairs = np.column_stack([ids[:-1], ids[1:]])
    else:  # seconds
        if traj.timestamps is None:
            raise MetricError("delta unit 'seconds' needs timestamps (e.g. a TUM or EuRoC file)")
        if delta <= 0:
            raise MetricError(f"delta must be > 0 for unit seconds, got {delta:g}")
        pairs = _seconds_pairs(traj.timestamps, delta, delta * rel_tol, all_pairs)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if pairs.shape[0] == 0:
        raise MetricError(
            f"delta = {delta:g} ({unit.value}) produced an empty pair list among {n} poses - "
            f"try a smaller delta or a larger tolerance"
        )
    return pairs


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
        raise MetricError(f"trajectories must have the same number of poses (reference {len(ref)}, estimate {len(est)})")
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
        rq_i, rq_j, rp_i = _take_rows(ref.rotations, i), _take_rows(ref.rotations, j), _take_rows(est.rotations, i)
        q_i, q_j, p_i, p_j = _take_rows(q, i), _take_rows(q, j), _take_rows(p, i), _take_rows(p, j)

        def mtv(r, v):  # R^T v, batched
            return np.matmul(np.swapaxes(r, 1, 2), v[..., None])[..., 0]

        c = mtv(rp_i, p_j - p_i) - mtv(rq_i, q_j - q_i)
        return _norms(mtv(rq_j, np.matmul(rq_i, c[..., None])[..., 0])), pairs
    q_rel = geometry.relative_poses(ref.poses, i, j)
    p_rel = geometry.relative_poses(est.poses, i, j)
    e = geometry.compose(geometry.inverse(q_rel), p_rel)
    return _relation_errors(e, relation), pairs


def _take_rows(arr, idx):
    """``arr[idx]``, as a strided view (no copy) when ``idx`` is an arithmetic progression (frames mode)."""
    if idx.size > 1:
        step = int(idx[1] - idx[0])
        if step > 0 and int(idx[-1]) == int(idx[0]) + step * (idx.size - 1) and np.all(np.diff(idx) == step):
            return arr[int(idx[0]):int(idx[-1]) + 1:step]
    return arr[idx]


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
    info = None
    if align != "none":
        n_fit = len(est_m) if (n_to_align is None or n_to_align < 0 or align == "origin") else int(n_to_align)
        info = AlignmentInfo(align, aligned.rotation, aligned.translation, float(aligned.scale), n_fit)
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
