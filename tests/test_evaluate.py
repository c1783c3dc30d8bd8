"""vobench.evaluate against evo 1.38.1 itself, plus independent references for what evo lacks."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vobench import evaluate as ev
from vobench.errors import AlignmentError, AssociationError, MetricError
from vobench.trajectory import Trajectory

metrics = pytest.importorskip("evo.core.metrics")
from evo.core import sync  # noqa: E402
from evo.core.trajectory import PosePath3D, PoseTrajectory3D  # noqa: E402
from evo.core.units import Unit  # noqa: E402

EVO_UNITS = {"frames": Unit.frames, "meters": Unit.meters, "degrees": Unit.degrees, "radians": Unit.radians}
RELATIONS = [r.value for r in ev.PoseRelation]


def to_evo(traj: Trajectory):
    poses = list(np.array(traj.poses))
    if traj.timestamps is None:
        return PosePath3D(poses_se3=poses)
    return PoseTrajectory3D(poses_se3=poses, timestamps=np.array(traj.timestamps))


def assert_close(ours, theirs):
    """1e-9 relative, or absolute where the magnitude is below 1."""
    ours, theirs = np.asarray(ours, dtype=float), np.asarray(theirs, dtype=float)
    assert ours.shape == theirs.shape
    np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-9)


def assert_stats(ours: dict, evo_metric):
    theirs = evo_metric.get_all_statistics()
    assert set(theirs) <= set(ours)
    for k, v in theirs.items():
        assert_close(ours[k], v)


def evo_pipeline(ref, est, metric="rpe", relation="trans_part", delta=1, unit="frames", all_pairs=False,
                 pairs_from_reference=False, align="none", n_to_align=-1, t_max_diff=0.01, t_offset=0.0):
    """What evo_rpe / evo_ape do, through evo's API (inputs deep-copied: evo mutates)."""
    r, e = copy.deepcopy(to_evo(ref)), copy.deepcopy(to_evo(est))
    if ref.timestamps is not None and est.timestamps is not None:
        r, e = sync.associate_trajectories(r, e, max_diff=t_max_diff, offset_2=t_offset)
    if align == "se3":
        e.align(r, correct_scale=False, n=n_to_align)
    elif align == "sim3":
        e.align(r, correct_scale=True, n=n_to_align)
    elif align == "scale":
        e.align(r, correct_only_scale=True, n=n_to_align)
    elif align == "origin":
        e.align_origin(r)
    rel = getattr(metrics.PoseRelation, ev.PoseRelation(relation).evo_name)
    if metric == "rpe":
        m = metrics.RPE(rel, delta, EVO_UNITS[unit], 0.1, all_pairs, pairs_from_reference)
    else:
        m = metrics.APE(rel)
    m.process_data((r, e))
    return m, r, e


@pytest.fixture(scope="module")
def drive(trajgen):
    """Reference with a static stretch and large turns, and a drifting noisy estimate."""
    ref = trajgen.random_walk(160, seed=11, turn=0.2, static=[(40, 60)])
    return ref, trajgen.perturbed(ref, seed=2, sigma_r=0.03, drift=0.004)


# ---------------------------------------------------------------------- RPE
@pytest.mark.parametrize("relation", RELATIONS)
@pytest.mark.parametrize("unit,delta", [("frames", 1), ("frames", 7), ("meters", 0.7), ("meters", 12.0),
                                        ("degrees", 10.0), ("radians", 0.4)])
@pytest.mark.parametrize("all_pairs", [False, True])
def test_rpe_matches_evo(drive, relation, unit, delta, all_pairs):
    ref, est = drive
    ours = ev.rpe(ref, est, relation, delta, unit, all_pairs)
    theirs, _, _ = evo_pipeline(ref, est, "rpe", relation, delta, unit, all_pairs)
    assert ours.pairs[:, 1].tolist() == theirs.delta_ids
    assert_close(ours.errors, theirs.error)
    assert_stats(ours.stats, theirs)
    assert ours.unit == ev.PoseRelation(relation).unit


@pytest.mark.parametrize("unit,delta", [("frames", 3), ("meters", 5.0), ("degrees", 8.0)])
@pytest.mark.parametrize("all_pairs", [False, True])
def test_rpe_pairs_from_reference_matches_evo(drive, unit, delta, all_pairs):
    ref, est = drive
    ours = ev.rpe(ref, est, "angle_deg", delta, unit, all_pairs, pairs_from_reference=True)
    theirs, _, _ = evo_pipeline(ref, est, "rpe", "angle_deg", delta, unit, all_pairs, pairs_from_reference=True)
    assert ours.pairs[:, 1].tolist() == theirs.delta_ids
    assert_close(ours.errors, theirs.error)
    if unit != "frames":  # the two trajectories give different pairs, so the option matters
        other = ev.rpe(ref, est, "angle_deg", delta, unit, all_pairs)
        assert not np.array_equal(other.pairs, ours.pairs)


def test_rpe_pairs_agree_with_evo_filters_on_many_random_walks(trajgen):
    """Pair selection alone (the exact accumulate-and-reset and argmin searches) on varied walks."""
    from evo.core import filters

    for seed in range(8):
        traj = trajgen.random_walk(120, seed=seed, step=[0.1, 1.0][seed % 2], turn=0.1, static=[(10, 30), (70, 75)])
        poses = list(np.array(traj.poses))
        for delta in (0.3, 2.0, 9.99):
            for all_pairs in (False, True):
                theirs = filters.filter_pairs_by_path(poses, delta, 0.1 * delta, all_pairs)
                if not theirs:
                    with pytest.raises(MetricError, match="empty pair list"):
                        ev.pair_indices(traj, delta, "meters", all_pairs)
                    continue
                ours = ev.pair_indices(traj, delta, "meters", all_pairs)
                assert [tuple(p) for p in ours.tolist()] == theirs
        theirs = filters.filter_pairs_by_angle(poses, 15.0, 1.5, degrees=True, all_pairs=False)
        assert [tuple(p) for p in ev.pair_indices(traj, 15.0, "degrees").tolist()] == theirs


def test_rpe_exact_sums_on_constant_steps():
    """Steps of 0.1 m: ten of them sum to 0.9999999999999999 < 1 in sequential float addition;
    evo selects the 11th pose then, and so must we (a cumulative-sum difference would not)."""
    n = 60
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = 0.1 * np.arange(n)
    traj = Trajectory(poses, np.arange(n) * 0.1)
    from evo.core import filters

    theirs = filters.filter_pairs_by_path(list(poses), 1.0, 0.1, False)
    assert [tuple(p) for p in ev.pair_indices(traj, 1.0, "meters").tolist()] == theirs


def test_rpe_rotations_near_pi_and_tiny(drive):
    ref, _ = drive
    rng = np.random.default_rng(5)
    angles = np.concatenate([np.pi - 10.0 ** -rng.uniform(2, 8, 40), 10.0 ** -rng.uniform(4, 10, 40),
                             rng.uniform(0, np.pi, len(ref) - 80)])
    axes = rng.normal(size=(len(ref), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    poses = np.array(ref.poses)
    poses[:, :3, :3] = poses[:, :3, :3] @ Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    est = ref.replace(poses)
    for relation in ("angle_deg", "angle_rad", "rot_part", "full"):
        theirs, _, _ = evo_pipeline(ref, est, "ape", relation)
        assert_close(ev.ape(ref, est, relation).errors, theirs.error)
        theirs, _, _ = evo_pipeline(ref, est, "rpe", relation, 2, "frames")
        assert_close(ev.rpe(ref, est, relation, 2).errors, theirs.error)


# ---------------------------------------------------------------------- APE and alignment
@pytest.mark.parametrize("relation", [r for r in RELATIONS if r != "point_distance_error_ratio"])
@pytest.mark.parametrize("align", ["none", "se3", "sim3", "scale", "origin"])
def test_ape_matches_evo(drive, relation, align):
    ref, est = drive
    est = est.scale(0.7)
    ours = ev.evaluate(ref, est, "ape", relation, align=align)
    theirs, _, _ = evo_pipeline(ref, est, "ape", relation, align=align)
    assert_close(ours.errors, theirs.error)
    assert_stats(ours.stats, theirs)


@pytest.mark.parametrize("align", ["se3", "sim3", "scale"])
def test_alignment_n_to_align_matches_evo(drive, align):
    ref, est = drive
    est = est.scale(1.3)
    ours = ev.evaluate(ref, est, "ape", align=align, n_to_align=25)
    theirs, _, _ = evo_pipeline(ref, est, "ape", align=align, n_to_align=25)
    assert_close(ours.errors, theirs.error)
    assert ours.alignment.n_aligned == 25


@pytest.mark.parametrize("align", ["se3", "sim3", "scale", "origin"])
def test_result_alignment_is_the_trajectory_alignment(drive, align):
    """One alignment type: the result carries vobench.trajectory.Alignment, whose estimate is the
    trajectory the metric ran on (APE recomputed from it by hand) and n_aligned all matched poses."""
    from vobench.trajectory import Alignment

    ref, est = drive
    res = ev.evaluate(ref, est.scale(1.3), "ape", align=align)
    assert isinstance(res.alignment, Alignment) and ev.AlignmentInfo is Alignment
    assert res.alignment.mode == align and res.alignment.n_aligned == res.n_matched == len(ref)
    np.testing.assert_allclose(res.errors, np.linalg.norm(res.alignment.estimate.positions - ref.positions, axis=1),
                               rtol=1e-13)
    assert ev.evaluate(ref, est, "ape").alignment is None


def test_rpe_with_sim3_alignment_matches_evo(drive):
    ref, est = drive
    est = est.scale(2.5)
    ours = ev.evaluate(ref, est, "rpe", "trans_part", 10.0, "meters", align="sim3")
    theirs, _, _ = evo_pipeline(ref, est, "rpe", "trans_part", 10.0, "meters", align="sim3")
    assert ours.pairs[:, 1].tolist() == theirs.delta_ids
    assert_close(ours.errors, theirs.error)
    assert 0.3 < ours.alignment.scale < 0.5


# ---------------------------------------------------------------------- association pipeline
def _jittered(traj: Trajectory, seed: int, drop: float, jitter: float, offset: float = 0.0) -> Trajectory:
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.choice(len(traj), int(len(traj) * (1 - drop)), replace=False))
    stamps = traj.timestamps[keep] + offset + rng.uniform(-jitter, jitter, keep.size)
    return Trajectory(traj.poses[keep], np.sort(stamps))


@pytest.mark.parametrize("case", [
    dict(drop=0.3, jitter=0.004, offset=0.0, t_offset=0.0),   # estimate shorter, missing + jittered stamps
    dict(drop=0.0, jitter=0.012, offset=0.0, t_offset=0.0),   # equal counts, some beyond t_max_diff
    dict(drop=0.2, jitter=0.003, offset=-0.25, t_offset=0.25),  # constant time offset, corrected
])
@pytest.mark.parametrize("est_longer", [False, True])
def test_pipeline_association_matches_evo(drive, case, est_longer):
    ref, est = drive
    est = _jittered(est, 7, case["drop"], case["jitter"], case["offset"])
    if est_longer:  # thin out the reference instead
        ref = _jittered(ref, 8, 0.4, 0.0)
    kw = dict(t_offset=case["t_offset"], align="sim3")
    for metric, extra in (("rpe", dict(delta=3, unit="frames")), ("ape", {})):
        ours = ev.evaluate(ref, est, metric, "trans_part", **extra, **kw)
        theirs, r_sync, e_sync = evo_pipeline(ref, est, metric, "trans_part", **extra, **kw)
        np.testing.assert_array_equal(ref.timestamps[ours.ref_indices], r_sync.timestamps)
        np.testing.assert_array_equal(est.timestamps[ours.est_indices], e_sync.timestamps)
        assert ours.n_matched == r_sync.num_poses
        assert_close(ours.errors, theirs.error)
        assert_stats(ours.stats, theirs)


def test_kitti_real_poses_match_evo(trajgen, shared_data):
    poses_file, times_file = shared_data / "kitti" / "poses" / "07.txt", shared_data / "kitti" / "times" / "07.txt"
    if not poses_file.is_file() or not times_file.is_file():
        pytest.skip("KITTI 07 poses/times not in the shared data")
    from vobench.formats import read_kitti

    ref = read_kitti(poses_file)
    ref = ref.replace(timestamps=np.loadtxt(times_file))
    est = trajgen.perturbed(ref, seed=4, sigma_t=0.02, sigma_r=0.002, drift=1e-4).scale(0.9)
    for metric, relation, extra in (("rpe", "trans_part", dict(delta=50.0, unit="meters")),
                                    ("rpe", "angle_deg", dict(delta=1, unit="frames")),
                                    ("ape", "trans_part", {})):
        ours = ev.evaluate(ref, est, metric, relation, align="sim3", **extra)
        theirs, _, _ = evo_pipeline(ref, est, metric, relation, align="sim3", **extra)
        if metric == "rpe":
            assert ours.pairs[:, 1].tolist() == theirs.delta_ids
        assert_close(ours.errors, theirs.error)


# ---------------------------------------------------------------------- statistics and invariants
def test_statistics_definitions():
    e = np.array([3.0, 1.0, 4.0, 1.5])
    s = ev.statistics(e)
    assert s["median"] == 2.25 and s["min"] == 1.0 and s["max"] == 4.0
    assert s["sse"] == pytest.approx(9 + 1 + 16 + 2.25)
    assert s["rmse"] == pytest.approx(np.sqrt(28.25 / 4))
    assert s["std"] == pytest.approx(np.sqrt(s["rmse"] ** 2 - s["mean"] ** 2))  # population std


def test_rpe_invariant_to_se3_left_transform(drive):
    ref, est = drive
    t = np.eye(4)
    t[:3, :3] = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    t[:3, 3] = [100.0, -50.0, 3.0]
    moved = est.transform(t)
    for relation in RELATIONS:
        a = ev.rpe(ref, est, relation, 4)
        b = ev.rpe(ref, moved, relation, 4)
        np.testing.assert_allclose(b.errors, a.errors, rtol=1e-9, atol=1e-9)


def test_sim3_alignment_recovers_known_similarity(drive):
    ref, _ = drive
    r = Rotation.from_rotvec([0.4, 0.1, -0.7]).as_matrix()
    c, t = 3.7, np.array([10.0, -4.0, 2.0])
    poses = np.array(ref.poses)
    poses[:, :3, :3] = r @ poses[:, :3, :3]
    poses[:, :3, 3] = c * poses[:, :3, 3] @ r.T + t
    est = ref.replace(poses)
    res = ev.evaluate(ref, est, "ape", "full", align="sim3")
    assert res.alignment.scale == pytest.approx(1 / c, rel=1e-12)
    np.testing.assert_allclose(res.alignment.rotation, r.T, atol=1e-12)
    assert res.stats["max"] < 1e-9
    assert res.to_dict()["scale"] == pytest.approx(1 / c, rel=1e-12)


def test_inputs_are_not_mutated(drive):
    ref, est = drive
    before = (np.array(ref.poses), np.array(est.poses), np.array(est.timestamps))
    ev.evaluate(ref, est, "rpe", align="sim3")
    ev.evaluate(ref, est, "ape", "angle_deg", align="se3")
    np.testing.assert_array_equal(ref.poses, before[0])
    np.testing.assert_array_equal(est.poses, before[1])
    np.testing.assert_array_equal(est.timestamps, before[2])


# ---------------------------------------------------------------------- seconds unit (not in evo)
def _seconds_pairs_loop(stamps, delta, tol, all_pairs):
    """Straightforward reading of the documented definition."""
    def partner(i):
        for j in range(i + 1, len(stamps)):
            if stamps[j] >= stamps[i] + (delta - tol):
                return j
        return None

    pairs = []
    if all_pairs:
        for i in range(len(stamps)):
            j = partner(i)
            if j is not None and stamps[j] - stamps[i] <= delta + tol:
                pairs.append((i, j))
        return pairs
    i = 0
    while True:
        j = partner(i)
        if j is None:
            return pairs
        if stamps[j] - stamps[i] <= delta + tol:
            pairs.append((i, j))
        i = j


@pytest.mark.parametrize("all_pairs", [False, True])
@pytest.mark.parametrize("delta", [0.1, 0.5, 1.3])
def test_seconds_unit_against_loop(drive, all_pairs, delta):
    ref, _ = drive
    traj = _jittered(ref, 3, 0.25, 0.01)  # gaps and jitter
    ours = ev.pair_indices(traj, delta, "seconds", all_pairs)
    assert [tuple(p) for p in ours.tolist()] == _seconds_pairs_loop(traj.timestamps, delta, 0.1 * delta, all_pairs)
    dt = np.diff(traj.timestamps[ours], axis=1)
    assert np.all(np.abs(dt - delta) <= 0.1 * delta + 1e-12)


def test_seconds_on_uniform_stamps_equals_frames(drive):
    ref, est = drive  # 10 Hz
    a = ev.rpe(ref, est, "trans_part", 0.5, "seconds")
    b = ev.rpe(ref, est, "trans_part", 5, "frames")
    np.testing.assert_array_equal(a.pairs, b.pairs)


# ---------------------------------------------------------------------- KITTI odometry metric
def _kitti_loop(gt, res, lengths=ev.KITTI_LENGTHS, step=10):
    """Line-by-line transcription of devkit evaluate_odometry.cpp (calcSequenceErrors), float64."""
    dist = [0.0]
    for i in range(1, len(gt)):
        d = gt[i - 1][:3, 3] - gt[i][:3, 3]
        dist.append(dist[i - 1] + np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]))
    errs = []
    for first in range(0, len(gt), step):
        for length in lengths:
            last = -1
            for i in range(first, len(dist)):
                if dist[i] > dist[first] + length:
                    last = i
                    break
            if last == -1:
                continue
            dgt = np.linalg.inv(gt[first]) @ gt[last]
            dres = np.linalg.inv(res[first]) @ res[last]
            e = np.linalg.inv(dres) @ dgt
            r = np.arccos(max(min(0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1.0), 1.0), -1.0))
            t = np.linalg.norm(e[:3, 3])
            speed = length / (0.1 * (last - first + 1))
            errs.append((first, last, r / length, t / length, length, speed))
    return np.array(errs)


def test_kitti_metric_against_devkit_loop(trajgen):
    ref = trajgen.random_walk(700, seed=21, step=1.5, turn=0.03)
    est = trajgen.perturbed(ref, seed=3, sigma_t=0.03, sigma_r=0.002, drift=2e-4)
    res = ev.kitti_odometry(ref, est)
    loop = _kitti_loop(ref.poses, est.poses)
    np.testing.assert_array_equal(res.pairs, loop[:, :2].astype(int))
    np.testing.assert_allclose(res.errors, loop[:, 3] * 100, rtol=1e-9)
    np.testing.assert_allclose(res.extra["rotation_errors"], np.rad2deg(loop[:, 2]) * 100, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(res.extra["speeds"], loop[:, 5], rtol=1e-12)
    assert res.stats["t_rel"] == pytest.approx(loop[:, 3].mean() * 100, rel=1e-9)
    assert res.stats["r_rel"] == pytest.approx(np.rad2deg(loop[:, 2].mean()) * 100, rel=1e-7)
    assert set(res.extra["lengths"]) == set(ev.KITTI_LENGTHS)


def test_kitti_metric_real_ground_truth(trajgen, shared_data):
    f = shared_data / "kitti" / "poses" / "04.txt"
    if not f.is_file():
        pytest.skip("KITTI 04 poses not in the shared data")
    from vobench.formats import read_kitti

    ref = read_kitti(f)
    est = trajgen.perturbed(ref, seed=9, sigma_t=0.01, sigma_r=0.001)
    res = ev.evaluate(ref, est, "kitti")
    loop = _kitti_loop(ref.poses, est.poses)
    assert res.stats["t_rel"] == pytest.approx(loop[:, 3].mean() * 100, rel=1e-9)
    assert ev.evaluate(ref, ref, "kitti").stats["t_rel"] < 1e-9


# ---------------------------------------------------------------------- failure modes
def test_empty_pair_list_is_metric_error(drive):
    ref, est = drive
    with pytest.raises(MetricError, match="empty pair list"):
        ev.evaluate(ref, est, "rpe", delta=1e6, unit="meters")
    with pytest.raises(MetricError, match="empty pair list"):
        ev.evaluate(ref, est, "rpe", delta=len(ref), unit="frames")


@pytest.mark.parametrize("kw", [dict(relation="translation"), dict(unit="furlongs"), dict(metric="xyz"),
                                dict(delta=1.5), dict(delta=200, unit="degrees"), dict(align="affine"),
                                dict(metric="ape", relation="point_distance_error_ratio")])
def test_bad_parameters_are_metric_errors(drive, kw):
    ref, est = drive
    with pytest.raises(MetricError):
        ev.evaluate(ref, est, **kw)


def test_too_few_poses_for_sim3_is_alignment_error(drive):
    ref, est = drive
    with pytest.raises(AlignmentError, match="at least 3"):
        ev.evaluate(ref.subset([0, 1]), est.subset([0, 1]), "ape", align="sim3")
    with pytest.raises(AlignmentError, match="at least 3"):
        ev.evaluate(ref, est, "ape", align="sim3", n_to_align=2)


def test_no_matches_is_association_error(drive):
    ref, est = drive
    shifted = est.replace(timestamps=est.timestamps + 1e4)
    with pytest.raises(AssociationError, match="no timestamps matched"):
        ev.evaluate(ref, shifted)
    with pytest.raises(AssociationError, match="equal counts"):
        ev.evaluate(ref.replace(timestamps=None), est.subset(np.arange(50)))


def test_pair_indices_accept_evo_names():
    assert ev.PoseRelation.parse("translation_part") is ev.PoseRelation.trans_part
    assert ev.PoseRelation.parse(metrics.PoseRelation.rotation_angle_deg) is ev.PoseRelation.angle_deg
    assert ev.DeltaUnit.parse("m") is ev.DeltaUnit.meters


def test_median_is_numpys_bit_for_bit():
    """statistics' median (no numpy.ma import) equals np.median: odd / even sizes, ties, signed zeros, nan."""
    from vobench.evaluate import _median

    rng = np.random.default_rng(5)
    cases = [np.array([0.0]), np.array([-0.0, 0.0]), np.array([1.0, np.nan, 2.0]), np.array([3.0, 1.0])]
    for n in (1, 2, 3, 4, 7, 10, 101, 1000):
        x = rng.standard_normal(n) * 10.0 ** rng.integers(-5, 6)
        cases += [x, np.round(x, 1), np.repeat(x[: max(1, n // 3)], 3)[:n]]
    for x in cases:
        got, want = _median(x), float(np.median(x))
        assert np.array(got).view(np.uint64) == np.array(want).view(np.uint64), x


def test_evaluate_reads_no_rotation_where_uses_rotations_says_so(trajgen):
    """Where uses_rotations() is False (an APE of the positions after no, an SE(3) or a Sim(3)
    alignment) evaluate() scores trajectories whose rotations cannot be built, to the same bits as
    the eager ones; every other combination is declared as using them."""
    import itertools

    ref = trajgen.random_walk(60, seed=21)
    est = trajgen.perturbed(ref, seed=22, drift=0.01).scale(0.8)

    def unbuildable(traj):
        def fail():
            raise AssertionError("rotations read")
        return Trajectory._deferred(np.array(traj.positions), traj.timestamps, rotations=fail)

    free = []
    for metric, relation, align in itertools.product(ev.METRICS, RELATIONS, ("none", "se3", "sim3", "scale", "origin")):
        if ev.uses_rotations(metric, relation, align):
            continue
        free.append((metric, relation, align))
        got = ev.evaluate(unbuildable(ref), unbuildable(est), metric, relation, align=align)
        want = ev.evaluate(ref, est, metric, relation, align=align)
        assert got.errors.tobytes() == want.errors.tobytes() and got.stats == want.stats
    assert sorted(free) == sorted(itertools.product(["ape"], ["trans_part", "point_distance"],
                                                    ["none", "se3", "sim3"]))
