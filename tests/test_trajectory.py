"""vobench.trajectory: validation, association and Umeyama alignment against evo."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vobench.errors import AlignmentError, AssociationError, TrajectoryError
from vobench.trajectory import ASSOCIATION_TOLERANCE_S, Trajectory, align, associate, associate_indices, umeyama

sync = pytest.importorskip("evo.core.sync")
from evo.core import geometry as evo_geometry  # noqa: E402
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402


def to_evo(traj):
    return PoseTrajectory3D(poses_se3=list(np.array(traj.poses)), timestamps=np.array(traj.timestamps))


# ---------------------------------------------------------------------- validation
def _poses(n=5):
    p = np.tile(np.eye(4), (n, 1, 1))
    p[:, 0, 3] = np.arange(n)
    return p


@pytest.mark.parametrize("mutate,match", [
    (lambda p, t: p.__setitem__((2, 1, 3), np.inf), "non-finite"),
    (lambda p, t: p.__setitem__((3, 0, 0), 1.01), "pose 3 has a non-orthonormal rotation"),
    (lambda p, t: p.__setitem__((1, 3, 0), 0.5), "last row"),
    (lambda p, t: t.__setitem__(3, 1.0), "unsorted timestamps at indices 2 and 3"),
    (lambda p, t: t.__setitem__(2, t[1]), "duplicate timestamps at indices 1 and 2"),
    (lambda p, t: t.__setitem__(0, np.nan), "non-finite timestamp at index 0"),
])
def test_trajectory_rejects_bad_input(mutate, match):
    p, t = _poses(), np.arange(5.0) + 10
    mutate(p, t)
    with pytest.raises(TrajectoryError, match=match):
        Trajectory(p, t)


def test_trajectory_is_immutable_and_copies():
    p = _poses()
    traj = Trajectory(p, np.arange(5.0))
    p[0, 0, 3] = 99.0
    assert traj.poses[0, 0, 3] == 0.0
    with pytest.raises(ValueError):
        traj.poses[0, 0, 3] = 1.0
    assert traj.subset([1, 3]).timestamps.tolist() == [1.0, 3.0]
    assert traj.path_length() == pytest.approx(4.0)
    np.testing.assert_allclose(traj.distances(), np.arange(5.0))


def test_from_relative_round_trip(trajgen):
    walk = trajgen.random_walk(50, seed=2)
    again = Trajectory.from_relative(walk.relative_poses(), walk.timestamps, start=walk.poses[0])
    np.testing.assert_allclose(again.poses, walk.poses, atol=1e-9)


# ---------------------------------------------------------------------- association
def _stamps(seed, n, drop, jitter, offset=0.0):
    rng = np.random.default_rng(seed)
    t = 100.0 + 0.05 * np.arange(n)
    keep = np.sort(rng.choice(n, int(n * (1 - drop)), replace=False))
    return np.sort(t[keep] + offset + rng.uniform(-jitter, jitter, keep.size))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("offset", [0.0, 0.3])
def test_associate_matches_evo(seed, offset):
    rng = np.random.default_rng(seed)
    ref_t = _stamps(seed, 200, rng.uniform(0, 0.5), 0.0)
    est_t = _stamps(seed + 100, 200, rng.uniform(0, 0.5), 0.02, offset=-offset)
    ref = Trajectory(np.tile(np.eye(4), (len(ref_t), 1, 1)), ref_t)
    est = Trajectory(np.tile(np.eye(4), (len(est_t), 1, 1)), est_t)
    r_sync, e_sync = sync.associate_trajectories(to_evo(ref), to_evo(est), max_diff=0.01, offset_2=offset)
    # jitter 0.02 s against frames 0.05 s apart: some stamps are ambiguous; evo picks the nearest
    ref_idx, est_idx = associate_indices(ref, est, 0.01, offset, allow_ambiguous=True)
    np.testing.assert_array_equal(ref_t[ref_idx], r_sync.timestamps)
    np.testing.assert_array_equal(est_t[est_idx], e_sync.timestamps)
    ref_m, est_m = associate(ref, est, 0.01, offset, allow_ambiguous=True)
    np.testing.assert_array_equal(est_m.timestamps, e_sync.timestamps)


def test_associate_ties_and_repeated_matches_equal_evo():
    ref_t = np.array([0.0, 0.01, 0.02, 0.03, 0.04])
    est_t = np.array([0.005, 0.015, 0.0151])  # exactly half-way: tie -> earlier stamp
    stamps_short, stamps_long = sync.matching_time_indices(est_t, ref_t, 0.01)
    ref_idx, est_idx = associate_indices(Trajectory(_poses(5), ref_t), Trajectory(_poses(3), est_t), 0.01,
                                         allow_ambiguous=True)
    assert est_idx.tolist() == stamps_short and ref_idx.tolist() == stamps_long


def test_associate_one_pose_matched_twice_as_evo():
    ref = Trajectory(_poses(5), np.array([0.0, 1.0, 2.0, 3.0, 4.0]))
    est = Trajectory(_poses(3), np.array([-0.004, 0.004, 2.5]))
    r_sync, e_sync = sync.associate_trajectories(to_evo(ref), to_evo(est), max_diff=0.01)
    ref_m, est_m = associate(ref, est, allow_ambiguous=True)
    assert ref_m.timestamps.tolist() == r_sync.timestamps.tolist() == [0.0, 0.0]
    np.testing.assert_array_equal(est_m.timestamps, e_sync.timestamps)


def test_associate_errors():
    a = Trajectory(_poses(), np.arange(5.0))
    with pytest.raises(AssociationError, match="no timestamps matched"):
        associate(a, a.replace(timestamps=np.arange(5.0) + 100))
    with pytest.raises(AssociationError, match="needs timestamps"):
        associate(a, a.replace(timestamps=None))


def _sensor_stamps(rate_hz: float, n: int, seed: int, t0: float = 1_532_402_927.647951) -> np.ndarray:
    """Stamps of a real-like sensor: nuScenes-size absolute times (s), period 1/rate with 5 % jitter."""
    rng = np.random.default_rng(seed)
    return t0 + np.cumsum(np.full(n, 1.0 / rate_hz) * (1 + rng.uniform(-0.05, 0.05, n)))


@pytest.mark.parametrize("rate_hz", [10.0, 12.0, 20.0])  # KITTI cameras, nuScenes cameras, a 20 Hz lidar
@pytest.mark.parametrize("est_short", [False, True])
def test_millisecond_rounded_stamps_match_every_frame(rate_hz, est_short):
    """TUM files written with 3 decimals (<= 0.5 ms off) match frame k to frame k, every frame."""
    stamps = _sensor_stamps(rate_hz, 300, seed=int(rate_hz))
    ref = Trajectory(_poses(300), stamps)
    est = Trajectory(_poses(300), np.round(stamps, 3))
    if est_short:
        est = est.subset(np.arange(0, 300, 3))
    ref_idx, est_idx = associate_indices(ref, est)
    expected = np.arange(0, 300, 3) if est_short else np.arange(300)
    np.testing.assert_array_equal(ref_idx, expected)
    np.testing.assert_array_equal(est_idx, np.arange(len(est)))
    # the tolerance is far from both bounds: rounding error below it, half the spacing above it
    assert np.max(np.abs(np.round(stamps, 3) - stamps)) < ASSOCIATION_TOLERANCE_S / 10
    assert ASSOCIATION_TOLERANCE_S < 0.5 * np.min(np.diff(stamps)) / 2


def test_ambiguous_association_refused_with_counts():
    ref = Trajectory(_poses(5), np.array([0.0, 0.015, 0.03, 0.045, 0.06]))  # frames 15 ms apart
    est = Trajectory(_poses(3), np.array([0.007, 0.03, 0.052]))
    with pytest.raises(AssociationError, match=r"ambiguous association within max_diff=0.01 s: 2 of 3 matched "
                                               r"estimate poses lie within it of two reference poses.*0.015 s"):
        associate_indices(ref, est)
    ref_idx, _ = associate_indices(ref, est, allow_ambiguous=True)  # evo's nearest stamp
    assert ref_idx.tolist() == [0, 2, 3]
    assert associate_indices(ref, est, 0.005)[0].tolist() == [2]  # below half the spacing: unique


def test_one_frame_matched_by_two_poses_refused():
    ref = Trajectory(_poses(5), np.array([0.0, 1.0, 2.0, 3.0, 4.0]))
    est = Trajectory(_poses(3), np.array([-0.004, 0.004, 2.5]))
    with pytest.raises(AssociationError, match="1 reference poses are matched by more than one estimate pose"):
        associate(ref, est)


# ---------------------------------------------------------------------- alignment
def test_umeyama_matches_evo():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    y = 2.0 * x @ Rotation.random(random_state=1).as_matrix().T + [1, 2, 3] + 0.01 * rng.normal(size=(50, 3))
    for with_scale in (False, True):
        r, t, c = umeyama(x, y, with_scale)
        r2, t2, c2 = evo_geometry.umeyama_alignment(x.T, y.T, with_scale)
        np.testing.assert_allclose(r, r2, atol=1e-12)
        np.testing.assert_allclose(t, t2, atol=1e-12)
        assert c == pytest.approx(c2, rel=1e-12)


@pytest.mark.parametrize("mode", ["se3", "sim3", "scale", "origin"])
def test_align_matches_evo(trajgen, mode):
    ref = trajgen.random_walk(80, seed=5)
    est = trajgen.perturbed(ref, seed=6, drift=0.01).scale(0.5)
    ours = align(est, ref, mode, n_to_align=-1 if mode == "origin" else 30)
    e = copy.deepcopy(to_evo(est))
    if mode == "origin":
        e.align_origin(to_evo(ref))
    else:
        e.align(to_evo(ref), correct_scale=mode == "sim3", correct_only_scale=mode == "scale", n=30)
    np.testing.assert_allclose(ours.estimate.poses, np.array(e.poses_se3), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(est.poses, trajgen.perturbed(ref, seed=6, drift=0.01).scale(0.5).poses)  # not mutated


def test_align_degenerate_and_too_few():
    line = np.tile(np.eye(4), (10, 1, 1))
    line[:, 0, 3] = np.arange(10)
    traj = Trajectory(line)
    with pytest.raises(AlignmentError, match="degenerate"):
        align(traj, traj, "se3")
    with pytest.raises(AlignmentError, match="at least 3"):
        align(traj.subset([0, 1]), traj.subset([0, 1]), "sim3")
    with pytest.raises(AlignmentError, match="equal pose counts"):
        align(traj, traj.subset([0, 1, 2]), "se3")


@pytest.mark.parametrize("long_idx", [[0, 1, 2, 3], [0, 0, 1, 2, 2, 2, 5], [3, 3], [1], [0, 1, 1, 1, 2, 4, 4, 7, 7]])
def test_reused_pose_count_equals_the_unique_count(long_idx):
    """The ambiguity check counts poses matched more than once from runs of the sorted indices;
    the message's count equals np.unique's (what it replaced)."""
    from vobench.errors import AmbiguousAssociationError
    from vobench.trajectory import _refuse_ambiguous

    long_idx = np.array(long_idx, dtype=np.int64)
    _, counts = np.unique(long_idx, return_counts=True)
    expected = int(np.count_nonzero(counts > 1))
    stamps = np.arange(10) * 0.1
    if expected == 0:
        _refuse_ambiguous(np.zeros(len(long_idx), bool), long_idx, stamps, stamps, 0.01, ("estimate", "reference"))
        return
    with pytest.raises(AmbiguousAssociationError, match=f", {expected} reference poses are matched by more than one"):
        _refuse_ambiguous(np.zeros(len(long_idx), bool), long_idx, stamps, stamps, 0.01, ("estimate", "reference"))


def test_take_of_every_pose_is_the_trajectory_itself_and_other_takes_copy():
    """Association keeping every pose in order hands the (immutable) trajectory on without a copy;
    any other selection gives the selected poses."""
    from vobench.trajectory import _take

    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 0, 3] = np.arange(5.0)
    traj = Trajectory(poses, np.arange(5) * 0.1)
    assert _take(traj, np.arange(5)) is traj
    sub = _take(traj, np.array([0, 1, 1, 3, 4]))
    assert sub is not traj and len(sub) == 5
    np.testing.assert_array_equal(sub.timestamps, traj.timestamps[[0, 1, 1, 3, 4]])
    np.testing.assert_array_equal(sub.positions[:, 0], [0, 1, 1, 3, 4])
    assert len(_take(traj, np.array([0, 2, 4]))) == 3


# ---------------------------------------------------------------------- deferred rotations
def _counting(values, calls: list):
    def build():
        calls.append(1)
        return np.array(values)
    return build


def test_deferred_trajectory_holds_the_eager_arrays(trajgen):
    """A trajectory whose rotations are built on first use (the readers', the alignment's) holds
    the eager one's arrays exactly: positions at once, rotations and poses on demand and once,
    read-only; its length is known without them; it pickles, copies and subsets as the eager one."""
    import pickle

    ref = trajgen.random_walk(50, seed=3)
    calls = []
    lazy = Trajectory._deferred(np.array(ref.positions), ref.timestamps, rotations=_counting(ref.rotations, calls),
                                name="lazy", check_stamps=True)
    assert len(lazy) == 50 and "poses" not in vars(lazy)
    np.testing.assert_array_equal(lazy.positions, ref.positions)
    assert not calls  # the positions alone build nothing
    np.testing.assert_array_equal(lazy.rotations, ref.rotations)
    np.testing.assert_array_equal(lazy.poses, ref.poses)
    _ = lazy.rotations, lazy.poses  # a second use builds nothing
    assert calls == [1]
    for arr in (lazy.positions, lazy.rotations, lazy.poses, lazy.timestamps):
        assert not arr.flags.writeable
    np.testing.assert_array_equal(lazy.positions, lazy.poses[:, :3, 3])
    for back in (pickle.loads(pickle.dumps(lazy)), copy.deepcopy(lazy)):
        np.testing.assert_array_equal(back.poses, ref.poses)
        np.testing.assert_array_equal(back.timestamps, ref.timestamps)
        assert back.name == "lazy"
    with pytest.raises(AttributeError, match="no attribute 'pose'"):
        _ = lazy.pose
    with pytest.raises(TrajectoryError, match="duplicate timestamps at indices 1 and 2"):
        Trajectory._deferred(np.zeros((3, 3)), [0.0, 1.0, 1.0], rotations=lambda: np.tile(np.eye(3), (3, 1, 1)),
                             check_stamps=True)


def test_subset_of_a_deferred_trajectory_stays_deferred_and_equals_the_eager_subset(trajgen):
    from vobench.trajectory import _take

    ref = trajgen.random_walk(30, seed=4)
    calls = []
    lazy = Trajectory._deferred(np.array(ref.positions), ref.timestamps, rotations=_counting(ref.rotations, calls))
    idx = np.array([0, 2, 2, 5, 29])
    sub, eager = _take(lazy, idx), _take(ref, idx)
    assert _take(lazy, np.arange(30)) is lazy
    np.testing.assert_array_equal(sub.positions, eager.positions)
    np.testing.assert_array_equal(sub.timestamps, eager.timestamps)
    assert not calls and "poses" not in vars(sub)
    np.testing.assert_array_equal(sub.poses, eager.poses)


@pytest.mark.parametrize("mode, rows", [("se3", None), ("sim3", None), ("sim3", 7)])
def test_aligned_positions_are_evos_4x4_products_and_the_poses_agree(trajgen, monkeypatch, mode, rows):
    """align() computes the aligned positions from the positions alone (c R p + t, BLAS products
    of up to _SIMILARITY_ROWS rows; 7 here makes many): evo's scaled poses left-multiplied by
    [R | t] give the same positions (to the last bit with OpenBLAS; within an ulp or two with a
    BLAS that orders the sum differently); the poses, built on demand by those 4x4 products, hold
    the same rotations and exactly the positions. The estimate's rotations are never built for
    the positions."""
    from vobench import geometry, trajectory

    if rows is not None:
        monkeypatch.setattr(trajectory, "_SIMILARITY_ROWS", rows)
    ref = trajgen.random_walk(300, seed=1)
    est = trajgen.perturbed(ref, seed=2, drift=0.01).scale(0.7)
    calls = []
    lazy_est = Trajectory._deferred(np.array(est.positions), est.timestamps, rotations=_counting(est.rotations, calls))
    aligned = align(lazy_est, ref, mode)
    positions = aligned.estimate.positions
    assert not calls
    poses = np.array(est.poses)
    poses[:, :3, 3] *= aligned.scale
    want = np.matmul(geometry.make_poses(aligned.rotation, aligned.translation), poses)
    scale = np.abs(want[:, :3, 3]).max()
    np.testing.assert_allclose(positions, want[:, :3, 3], rtol=0, atol=4 * np.finfo(float).eps * scale)
    np.testing.assert_array_equal(aligned.estimate.poses[:, :3, :3], want[:, :3, :3])
    np.testing.assert_array_equal(aligned.estimate.poses[:, :3, 3], positions)
    np.testing.assert_array_equal(aligned.estimate.poses[:, 3], want[:, 3])
    assert calls == [1]
