"""Which pose pairs an RPE compares: evo 1.38.1's ``core/filters.py``, exactly and vectorised.

:func:`pair_indices` selects index pairs ``(i, j)`` on one trajectory, with ``delta`` in a unit:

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

The float kernels (:func:`_norms`, :func:`_angles`) reproduce evo's per-vector arithmetic bit for
bit, since an accumulate-and-compare threshold can flip on the last bit; :mod:`vobench.evaluate`
uses the same kernels for the errors.
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np

from vobench import geometry
from vobench.errors import GeometryError, MetricError
from vobench.trajectory import Trajectory

__all__ = ["DeltaUnit", "pair_indices"]


def _parse_member(cls, value, aliases: dict, what: str):
    """``cls`` member from a member, its value, an alias, or an evo enum member of the same name."""
    if isinstance(value, cls):
        return value
    name = getattr(value, "name", value)  # also accepts evo's own enum members
    try:
        return cls(aliases.get(name, name))
    except ValueError:
        raise MetricError(f"unknown {what} {value!r}; expected one of {', '.join(m.value for m in cls)}") from None


class DeltaUnit(StrEnum):
    """Unit of the RPE ``delta`` (evo's ``-u f|m|d|r``, plus vobench's ``seconds``)."""

    frames = "frames"
    meters = "meters"
    degrees = "degrees"
    radians = "radians"
    seconds = "seconds"

    @classmethod
    def parse(cls, value) -> DeltaUnit:
        return _parse_member(cls, value, {"f": "frames", "m": "meters", "d": "degrees", "r": "radians",
                                          "s": "seconds"}, "delta unit")


_EPS = np.finfo(np.float64).eps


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
    from scipy.spatial.transform import Rotation  # lazily: see vobench.geometry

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
    from scipy.spatial.transform import Rotation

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
    n = len(traj)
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
            positions = traj.positions
            ids = _accumulate_and_reset(_norms(positions[1:] - positions[:-1]), delta)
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
            pairs = _angle_all_pairs(traj.poses, delta_rad, tol_rad)
        else:
            ids = _accumulate_and_reset(_step_angles(traj.poses), delta_rad)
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
