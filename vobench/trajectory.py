"""The one trajectory type of vobench, timestamp association and Umeyama alignment.

A :class:`Trajectory` holds ``N`` poses ``T_world_body`` (shape ``(N, 4, 4)``, float64, the
pose of the body frame in the world frame: ``p_world = T @ p_body``) and optionally ``N``
timestamps in seconds (float64, strictly increasing). ``body`` is whatever the producer says
(``frame`` attribute): the vehicle (nuScenes ego) frame for nuScenes sequences, camera 0 for
KITTI. Every method, dataset reader and metric uses this type.

The association and alignment functions reproduce evo 1.38.1 (``core/sync.py``,
``core/geometry.py``) exactly, vectorised; they never mutate their inputs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vobench import geometry
from vobench.errors import AlignmentError, AmbiguousAssociationError, AssociationError, TrajectoryError

__all__ = [
    "Trajectory",
    "associate",
    "associate_indices",
    "ASSOCIATION_TOLERANCE_S",
    "MIN_COVERAGE",
    "umeyama",
    "Alignment",
    "align",
    "sim3_matrix",
    "ALIGN_MODES",
]

ALIGN_MODES = ("none", "se3", "sim3", "scale", "origin")


def _checked_stamps(timestamps, n: int, name: str) -> np.ndarray:
    """Read-only float64 copy of ``timestamps`` ``(n,)`` s; TrajectoryError unless finite and strictly increasing."""
    stamps = np.array(timestamps, dtype=np.float64).reshape(-1)
    if stamps.shape[0] != n:
        raise TrajectoryError(f"trajectory {name!r}: {stamps.shape[0]} timestamps for {n} poses")
    if not np.all(np.isfinite(stamps)):
        raise TrajectoryError(f"trajectory {name!r}: non-finite timestamp at index "
                              f"{int(np.flatnonzero(~np.isfinite(stamps))[0])}")
    steps = np.diff(stamps)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0])
        kind = "duplicate" if steps[k] == 0 else "unsorted"
        raise TrajectoryError(
            f"trajectory {name!r}: {kind} timestamps at indices {k} and {k + 1} "
            f"({float(stamps[k])!r} s, {float(stamps[k + 1])!r} s); timestamps must be strictly increasing"
        )
    stamps.flags.writeable = False
    return stamps


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Poses ``T_world_body`` ``(N, 4, 4)`` and optional timestamps ``(N,)`` in seconds.

    Construction validates: float64 ``(N, 4, 4)`` poses with finite values, orthonormal rotations
    (``geometry.is_so3``), last row ``[0, 0, 0, 1]``; timestamps finite and strictly increasing.

    The file readers and :func:`align` build trajectories whose positions are known at once and whose
    rotations (and so ``poses``) are computed on first use (:meth:`_deferred`): a metric of the
    positions only (APE of the translation part, after no, an SE(3) or a Sim(3) alignment) then
    never builds a rotation matrix. Such a trajectory is equal, array for array, to the one built
    eagerly.
    """

    poses: np.ndarray
    timestamps: np.ndarray | None = None
    frame: str = "world<-body"
    name: str = field(default="", compare=False)

    def __post_init__(self):
        try:
            poses = geometry.as_poses(self.poses, "trajectory poses")
        except Exception as exc:  # re-raise as a trajectory problem
            raise TrajectoryError(str(exc)) from None
        if poses.shape[0] > 0:
            ok = geometry.is_so3(poses[:, :3, :3])
            if not ok.all():
                bad = int(np.flatnonzero(~ok)[0])
                raise TrajectoryError(f"trajectory {self.name!r}: pose {bad} has a non-orthonormal rotation")
        poses = poses.copy()
        poses.flags.writeable = False
        object.__setattr__(self, "poses", poses)
        if self.timestamps is not None:
            object.__setattr__(self, "timestamps", _checked_stamps(self.timestamps, poses.shape[0], self.name))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def _unchecked(cls, poses, timestamps=None, frame: str = "world<-body", name: str = "") -> Trajectory:
        """Wrap arrays derived from already validated trajectories without re-validating them.

        For vobench internals only (association, alignment): timestamps need only be
        non-decreasing there, because evo's association may match one pose twice.
        """
        obj = object.__new__(cls)
        poses = np.array(poses, dtype=np.float64)
        poses.flags.writeable = False
        object.__setattr__(obj, "poses", poses)
        if timestamps is not None:
            timestamps = np.array(timestamps, dtype=np.float64)
            timestamps.flags.writeable = False
        object.__setattr__(obj, "timestamps", timestamps)
        object.__setattr__(obj, "frame", frame)
        object.__setattr__(obj, "name", name)
        return obj

    @classmethod
    def _deferred(cls, positions, timestamps=None, *, rotations=None, poses=None, frame: str = "world<-body",
                  name: str = "", check_stamps: bool = False) -> Trajectory:
        """A trajectory of known positions whose rotations and poses are computed on first use.

        For vobench internals that already know the result is valid (no re-validation): the file
        readers (rotations from normalised quaternions: orthonormal to rounding, finite) and
        :func:`align`. Exactly one of the zero-argument callables is given: ``rotations`` returns
        ``(N, 3, 3)`` (``poses`` is then ``make_poses(rotations, positions)``), or ``poses`` returns
        ``(N, 4, 4)`` whose translation column equals ``positions`` (``rotations`` is then its 3x3
        block). Either is called at most once. ``check_stamps``: validate the timestamps as the
        constructor does (a file's); otherwise they are only non-decreasing (an association's).

        Args:
            positions: ``(N, 3)`` float64 positions (m), taken over (made read-only, not copied).
            timestamps: ``(N,)`` seconds or None.
        """
        if (rotations is None) == (poses is None):
            raise TypeError("_deferred takes exactly one of rotations= and poses=")
        obj = object.__new__(cls)
        positions = np.asarray(positions, dtype=np.float64)
        positions.flags.writeable = False
        n = positions.shape[0]
        if timestamps is not None:
            if check_stamps:
                timestamps = _checked_stamps(timestamps, n, name)
            else:
                timestamps = np.array(timestamps, dtype=np.float64)
                timestamps.flags.writeable = False
        # no "poses" entry in the instance: __getattr__ builds it on first access
        for key, value in (("timestamps", timestamps), ("frame", frame), ("name", name), ("_positions", positions),
                           ("_rotations", None), ("_rotations_fn", rotations), ("_poses_fn", poses)):
            object.__setattr__(obj, key, value)
        return obj

    def __getattr__(self, name: str):
        # Reached only for an attribute the instance does not hold: the poses of a deferred
        # trajectory (see _deferred), built here once. self.__dict__, not attribute access, so that
        # a half-built instance (unpickling) cannot recurse.
        state = self.__dict__
        if name == "poses" and "_positions" in state:
            if state["_poses_fn"] is not None:
                poses = np.asarray(state["_poses_fn"](), dtype=np.float64)
            else:
                poses = geometry.make_poses(self.rotations, state["_positions"])
            poses.flags.writeable = False
            object.__setattr__(self, "poses", poses)
            # drop what the builders hold (file text, inputs); the poses now answer for the rotations
            object.__setattr__(self, "_poses_fn", None)
            object.__setattr__(self, "_rotations", None)
            return poses
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __getstate__(self):
        # pickled (runner workers) and copied as its poses: a deferred one's builders may be closures
        return {"poses": self.poses, "timestamps": self.timestamps, "frame": self.frame, "name": self.name}

    @classmethod
    def from_translation_quat_wxyz(cls, translations, quats_wxyz, timestamps=None, **kw) -> Trajectory:
        """Build from positions ``(N, 3)`` (m) and quaternions ``(N, 4)`` in **w,x,y,z** order."""
        return cls(geometry.poses_from_translation_quat_wxyz(translations, quats_wxyz), timestamps, **kw)

    @classmethod
    def from_relative(cls, relative, timestamps=None, start=None, **kw) -> Trajectory:
        """Chain ``K`` relative motions ``T_(k-1)<-k`` into ``K + 1`` poses starting at ``start``."""
        return cls(geometry.chain_relative_poses(relative, start), timestamps, **kw)

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        state = self.__dict__  # a deferred trajectory's length without building its poses
        return int((state["poses"] if "poses" in state else state["_positions"]).shape[0])

    @property
    def has_timestamps(self) -> bool:
        return self.timestamps is not None

    @property
    def positions(self) -> np.ndarray:
        """Positions ``(N, 3)`` of the body origin in the world frame (m), read-only."""
        positions = self.__dict__.get("_positions")
        return self.poses[:, :3, 3] if positions is None else positions

    @property
    def rotations(self) -> np.ndarray:
        """Rotation matrices ``(N, 3, 3)`` world <- body, read-only."""
        state = self.__dict__
        if state.get("_rotations") is not None:
            return state["_rotations"]
        if state.get("_rotations_fn") is None:
            return self.poses[:, :3, :3]
        rotations = np.asarray(state["_rotations_fn"](), dtype=np.float64)
        rotations.flags.writeable = False
        object.__setattr__(self, "_rotations", rotations)
        object.__setattr__(self, "_rotations_fn", None)
        return rotations

    @property
    def quat_wxyz(self) -> np.ndarray:
        """Orientations ``(N, 4)`` as unit quaternions in **w,x,y,z** order (w >= 0)."""
        return geometry.matrix_to_quat_wxyz(self.rotations)

    def step_lengths(self) -> np.ndarray:
        """Distances ``(N-1,)`` between consecutive positions (m)."""
        return np.linalg.norm(np.diff(self.positions, axis=0), axis=1)

    def path_length(self) -> float:
        """Total path length (m)."""
        return float(self.step_lengths().sum())

    def distances(self) -> np.ndarray:
        """Cumulative path length ``(N,)`` from the first pose (m), starting at 0."""
        return np.concatenate([[0.0], np.cumsum(self.step_lengths())])

    def relative_poses(self) -> np.ndarray:
        """Consecutive motions ``inv(T_(k-1)) T_k``, shape ``(N-1, 4, 4)``, in the body frame of k-1."""
        return geometry.consecutive_relative_poses(self.poses)

    # ------------------------------------------------------------------ derived trajectories
    def replace(self, poses=None, timestamps=..., **kw) -> Trajectory:
        """A copy with some fields replaced (``timestamps=None`` drops them)."""
        return Trajectory(
            self.poses if poses is None else poses,
            self.timestamps if timestamps is ... else timestamps,
            kw.get("frame", self.frame),
            kw.get("name", self.name),
        )

    def subset(self, indices) -> Trajectory:
        """The poses (and timestamps) at ``indices`` (an integer array or boolean mask)."""
        idx = np.asarray(indices)
        return self.replace(self.poses[idx], None if self.timestamps is None else self.timestamps[idx])

    def transform(self, t, right: bool = False) -> Trajectory:
        """``t @ T_k`` for every pose (``right=True``: ``T_k @ t``, e.g. change of body frame)."""
        t = np.asarray(t, dtype=np.float64)
        return self.replace(geometry.compose(self.poses, t) if right else geometry.compose(t, self.poses))

    def scale(self, s: float) -> Trajectory:
        """Multiply every position by ``s`` (orientations unchanged)."""
        poses = np.array(self.poses)
        poses[:, :3, 3] *= s
        return self.replace(poses)

    def __repr__(self) -> str:
        span = ""
        if self.timestamps is not None and len(self):
            span = f", t=[{self.timestamps[0]:.3f}, {self.timestamps[-1]:.3f}] s"
        return f"Trajectory({self.name!r}, {len(self)} poses{span}, frame={self.frame!r})"


# ---------------------------------------------------------------------- association
#: The one timestamp tolerance (s) for associating an estimate with its ground truth, used by
#: ``vobench eval`` (its ``--t-max-diff`` default), ``vobench run`` and any scoring of outside
#: estimates. Why 10 ms: it is evo's default (``--t_max_diff``), so ``vobench eval`` equals
#: ``evo_rpe`` out of the box; it is 20x the worst error of millisecond-rounded stamps (TUM files
#: written with 3 decimals: <= 0.5 ms), so such files match every frame; and it is below half the
#: frame spacing of every stream the benchmark reads (nuScenes cameras 12 Hz: 83 ms, KITTI 10 Hz:
#: 100 ms, a 20 Hz lidar: 50 ms -> half is 25 ms), so a stamp can never be within it of two
#: frames there. Streams whose frames are closer than 2 x tolerance are refused as ambiguous
#: (:func:`associate_indices`), never silently matched to the nearer frame.
ASSOCIATION_TOLERANCE_S = 0.01

#: A scored estimate must match at least this fraction of its ground-truth poses; below it the
#: score would describe a subset: ``vobench run`` / ``vobench score`` mark the sequence ``failed``
#: and ``vobench eval`` refuses it unless ``--min-coverage`` is lowered. Why one half: a monocular
#: VO legitimately has no pose before it initialises or while it re-initialises (ORB covers 60 % of
#: its frames on its worst committed sequence), while a wrong clock or rounding matches a few
#: percent to a third of the frames (the issue-20 case: 8 of 29).
MIN_COVERAGE = 0.5


def associate_indices(ref: Trajectory, est: Trajectory, max_diff: float = ASSOCIATION_TOLERANCE_S,
                      offset: float = 0.0, *, allow_ambiguous: bool = False):
    """Indices of the poses :func:`associate` keeps: ``(ref_idx (M,), est_idx (M,))``, int64.

    ``ref_idx[m]`` and ``est_idx[m]`` are matched (``est_t + offset ~ ref_t`` within ``max_diff`` s),
    in the order of the driving (shorter) trajectory; see :func:`associate`.

    Unless ``allow_ambiguous`` (evo's behaviour), an ambiguous association is refused: a stamp of
    the driving trajectory with two stamps of the other within ``max_diff``, or a pose of the
    longer trajectory matched more than once (two estimate poses on one frame).

    Raises:
        AssociationError: a trajectory has no timestamps, is empty, nothing matches, or the
            association is ambiguous (with the counts and the smallest frame spacing).
    """
    if ref.timestamps is None or est.timestamps is None:
        raise AssociationError("association by time needs timestamps on both trajectories")
    if not np.isfinite(max_diff) or max_diff < 0:
        raise AssociationError(f"max_diff must be a finite number >= 0, got {max_diff}")
    if not np.isfinite(offset):
        raise AssociationError(f"time offset must be finite, got {offset}")
    est_is_short = len(est) <= len(ref)
    # evo adds the (sign-adjusted) offset to the longer trajectory's stamps: a + (-b) == a - b.
    if est_is_short:
        short, long = est.timestamps, ref.timestamps - offset
    else:
        short, long = ref.timestamps, est.timestamps + offset
    if len(short) == 0 or len(long) == 0:
        raise AssociationError("cannot associate an empty trajectory")
    keep = (short >= long[0] - max_diff) & (short <= long[-1] + max_diff)
    idx = np.clip(np.searchsorted(long, short, side="right"), 0, len(long) - 1)
    ub = long[idx] - short
    lb = np.where(idx > 0, short - long[np.maximum(idx - 1, 0)], np.inf)
    take_upper = (ub <= max_diff) & (ub < lb)
    take_lower = ~take_upper & (lb <= max_diff) & (lb <= ub)
    matched = keep & (take_upper | take_lower)
    long_idx = np.where(take_upper, idx, idx - 1)[matched].astype(np.int64)
    short_idx = np.flatnonzero(matched).astype(np.int64)
    if short_idx.size == 0:
        raise AssociationError(
            f"no timestamps matched within max_diff={max_diff} s (offset {offset} s): "
            f"reference spans [{ref.timestamps[0]:.6f}, {ref.timestamps[-1]:.6f}] s, estimate spans "
            f"[{est.timestamps[0]:.6f}, {est.timestamps[-1]:.6f}] s"
        )
    if not allow_ambiguous:
        _refuse_ambiguous(matched & (ub <= max_diff) & (lb <= max_diff), long_idx, short, long, max_diff,
                          ("estimate", "reference") if est_is_short else ("reference", "estimate"))
    if est_is_short:
        return long_idx, short_idx
    return short_idx, long_idx


def _refuse_ambiguous(two_candidates, long_idx, short, long, max_diff: float, names) -> None:
    """Raise AmbiguousAssociationError when a matched stamp had two candidates or a pose was matched twice."""
    n_two = int(np.count_nonzero(two_candidates))
    # long_idx is non-decreasing (sorted stamps, nearest neighbours): a pose matched more than once
    # is a run of equal values; count the runs (np.unique would sort again)
    repeat = np.diff(long_idx) == 0
    n_reused = int(np.count_nonzero(repeat[1:] & ~repeat[:-1]) + (repeat[0] if repeat.size else 0))
    if n_two == 0 and n_reused == 0:
        return
    short_name, long_name = names
    spacing = min((float(np.min(np.diff(t))) for t in (short, long) if len(t) > 1), default=float("nan"))
    raise AmbiguousAssociationError(
        f"ambiguous association within max_diff={max_diff:g} s: {n_two} of {len(long_idx)} matched "
        f"{short_name} poses lie within it of two {long_name} poses, {n_reused} {long_name} poses are matched "
        f"by more than one {short_name} pose; the smallest frame spacing is {spacing:.6g} s, so frames closer "
        f"than 2 x max_diff cannot be told apart: use a max_diff below half the frame spacing "
        f"(vobench eval: --t-max-diff; --allow-ambiguous takes evo's nearest-stamp choice)"
    )


def associate(ref: Trajectory, est: Trajectory, max_diff: float = ASSOCIATION_TOLERANCE_S, offset: float = 0.0,
              *, allow_ambiguous: bool = False):
    """Match poses by nearest timestamp, exactly as evo's ``sync.associate_trajectories`` (nearest_time).

    The trajectory with fewer poses drives (the estimate when counts are equal). For each of its
    stamps ``s`` the nearest stamp of the other one is searched in ``est + offset`` time (i.e.
    ``est_t + offset ~ ref_t``); a match needs ``|diff| <= max_diff``; on a tie the earlier stamp
    wins; a pose of the longer trajectory may be matched more than once; unmatched poses are dropped.
    Those ties and repeats are refused as ambiguous unless ``allow_ambiguous`` (see
    :func:`associate_indices`; ``max_diff`` defaults to :data:`ASSOCIATION_TOLERANCE_S`).

    Returns:
        ``(ref_matched, est_matched)``: new trajectories of equal length. Their timestamps are the
        original ones (evo adds ``offset`` to the estimate's stamps only inside the search), so
        they are non-decreasing (a pose matched twice repeats its stamp, as in evo).
        :func:`associate_indices` gives the kept indices.

    Raises:
        AssociationError: a trajectory has no timestamps, nothing matches, or it is ambiguous.
    """
    ref_idx, est_idx = associate_indices(ref, est, max_diff, offset, allow_ambiguous=allow_ambiguous)
    return _take(ref, ref_idx), _take(est, est_idx)


def _take(traj: Trajectory, idx) -> Trajectory:
    """Poses at ``idx`` (sorted, possibly repeated) of a validated trajectory, not re-validated."""
    idx = np.asarray(idx)
    if idx.size == len(traj) and (idx.size == 0 or (idx[0] == 0 and idx[-1] == idx.size - 1
                                                     and np.all(np.diff(idx) == 1))):
        return traj  # every pose in order (equal stamps, the common case): no copy of the poses
    stamps = None if traj.timestamps is None else traj.timestamps[idx]
    if "poses" not in traj.__dict__:  # deferred and not built yet: the subset stays deferred
        return Trajectory._deferred(traj.positions[idx], stamps, rotations=lambda: traj.rotations[idx],
                                    frame=traj.frame, name=traj.name)
    return Trajectory._unchecked(traj.poses[idx], stamps, traj.frame, traj.name)


# ---------------------------------------------------------------------- alignment
def umeyama(source, target, with_scale: bool):
    """Least-squares similarity ``target ~ c R source + t`` (Umeyama 1991), as evo computes it.

    Args:
        source: ``(n, 3)`` points (the estimate's positions).
        target: ``(n, 3)`` points (the reference's positions).
        with_scale: estimate ``c`` (Sim(3)); otherwise ``c = 1`` (SE(3)).

    Returns:
        ``(R (3, 3), t (3,), c)``.

    Raises:
        AlignmentError: shapes differ, fewer than 2 points (3 for a scale), or a degenerate
        (collinear/coincident) configuration.
    """
    x = np.asarray(source, dtype=np.float64)
    y = np.asarray(target, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise AlignmentError(f"umeyama: source {x.shape} and target {y.shape} must both be (n, 3)")
    n = x.shape[0]
    # Two points always give a rank-1 covariance, which evo rejects as degenerate for SE(3) too.
    need = 3
    if n < need:
        raise AlignmentError(f"{'Sim(3)' if with_scale else 'SE(3)'} alignment needs at least {need} poses, got {n}")
    # (3, n) contiguous copies (positions are strided views into the poses; evo also works on
    # (3, n)): the means are then fast row sums, the sums below single einsum passes (evo sums n
    # outer products in a Python loop). einsum, not BLAS: OpenBLAS threads a long dot product,
    # and waking its threads cost more CPU than the sum (10k poses: 5 ms against 0.01 ms)
    xt, yt = np.ascontiguousarray(x.T), np.ascontiguousarray(y.T)
    mu_x, mu_y = xt.mean(axis=1), yt.mean(axis=1)
    dx, dy = xt - mu_x[:, None], yt - mu_y[:, None]
    sigma_x = float(np.einsum("ij,ij->", dx, dx)) / n
    cov = np.einsum("in,jn->ij", dy, dx) / n
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < 2:
        raise AlignmentError("degenerate point configuration for alignment (all positions coincide or are collinear)")
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s[2, 2] = -1.0
    r = u @ s @ vt
    c = float(np.trace(np.diag(d) @ s) / sigma_x) if with_scale else 1.0
    t = mu_y - c * (r @ mu_x)
    return r, t, c


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`align`: the aligned estimate and the applied similarity
    ``p' = scale * rotation @ p + translation`` (also what
    :attr:`vobench.evaluate.EvaluationResult.alignment` holds)."""

    estimate: Trajectory
    mode: str
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,) m
    scale: float
    n_aligned: int = 0  # poses the fit used (all matched poses unless n_to_align was given; 0 for "none")

    @property
    def sim3(self) -> np.ndarray:
        """``[[c R, t], [0, 1]]`` (4, 4), evo's ``alignment_transformation_sim3``."""
        return sim3_matrix(self.rotation, self.translation, self.scale)


def sim3_matrix(rotation, translation, scale: float) -> np.ndarray:
    """The similarity ``p' = scale * rotation @ p + translation`` as ``[[c R, t], [0, 1]]`` (4, 4)."""
    out = np.eye(4)
    out[:3, :3] = scale * np.asarray(rotation, dtype=np.float64)
    out[:3, 3] = translation
    return out


#: rows per BLAS product in _similarity_positions: small enough that OpenBLAS keeps the product on
#: one thread (waking its pool costs more CPU than the product itself)
_SIMILARITY_ROWS = 16_384


def _similarity_positions(positions: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                          scale: float) -> np.ndarray:
    """``scale * rotation @ p + translation`` for positions ``(N, 3)`` (m): ``(N, 3)`` float64."""
    out = np.empty((len(positions), 3))
    scaled = np.empty((min(len(positions), _SIMILARITY_ROWS), 3))  # one work buffer, reused
    for lo in range(0, len(positions), _SIMILARITY_ROWS):
        hi = min(lo + _SIMILARITY_ROWS, len(positions))
        block = np.multiply(positions[lo:hi], scale, out=scaled[:hi - lo])
        np.matmul(block, rotation.T, out=out[lo:hi])
    out += translation
    return out


def align(est: Trajectory, ref: Trajectory, mode: str = "sim3", n_to_align: int = -1) -> Alignment:
    """Align ``est`` to ``ref`` (same length, already associated) as evo's ``-a``/``-as``/``-s``/``--align_origin``.

    Modes: ``none``; ``se3`` (``-a``); ``sim3`` (``-as``); ``scale`` (``-s``: positions times the
    Sim(3) scale only); ``origin`` (``--align_origin``: ``T = Q_0 inv(P_0)`` applied on the left).
    Only the first ``n_to_align`` poses are fitted (all when -1); the result applies to all poses.
    Scale touches positions only: ``p' = c R p + t``, ``R_k' = R R_k``.
    """
    if mode not in ALIGN_MODES:
        raise AlignmentError(f"unknown alignment {mode!r}; expected one of {', '.join(ALIGN_MODES)}")
    if len(est) != len(ref):
        raise AlignmentError(f"alignment needs equal pose counts (estimate {len(est)}, reference {len(ref)})")
    if mode == "none":
        return Alignment(est, mode, np.eye(3), np.zeros(3), 1.0)
    if len(est) == 0:
        raise AlignmentError("cannot align an empty trajectory")
    if mode == "origin":
        t = geometry.compose(ref.poses[0], geometry.inverse(est.poses[0]))
        return Alignment(est.transform(t), mode, t[:3, :3].copy(), t[:3, 3].copy(), 1.0, len(est))
    n = len(est) if n_to_align is None or n_to_align < 0 else int(n_to_align)
    if n > len(est):
        raise AlignmentError(f"n_to_align={n} exceeds the {len(est)} associated poses")
    r, t, c = umeyama(est.positions[:n], ref.positions[:n], with_scale=mode in ("sim3", "scale"))
    if mode == "scale":
        return Alignment(est.scale(c), mode, np.eye(3), np.zeros(3), c, n)
    # evo: scale the translations by c, then left-multiply by the SE(3) [R | t]. The positions of
    # that product, c R p_k + t, are computed at once from the positions alone (an APE of the
    # translation part needs nothing else): as (n, 3) x (3, 3) BLAS products plus t, the same
    # multiply-adds as the last column of the 4x4 products (bit-identical with OpenBLAS; a BLAS that
    # orders them differently moves the last bit). The rotations R R_k come with the poses, built
    # only when asked for, by evo's 4x4 products (bit-identical to evo's), their translation column
    # then set to those positions so that the two always agree.
    positions = _similarity_positions(est.positions, r, t, c)

    def aligned_poses():
        poses = np.array(est.poses)
        poses[:, :3, 3] *= c
        poses = np.matmul(geometry.make_poses(r, t), poses)
        poses[:, :3, 3] = positions
        return poses

    # R @ R_k is a rotation up to rounding: no re-validation (1M poses: ~0.3 s saved).
    aligned = Trajectory._deferred(positions, est.timestamps, poses=aligned_poses, frame=est.frame, name=est.name)
    return Alignment(aligned, mode, r, t, c, n)
