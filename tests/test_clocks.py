"""Camera clocks: own pairs, overlaps, and the re-expression of one camera's motion over the
reference camera's intervals (exact for a constant twist, masked where not covered)."""

import numpy as np
import pytest

from vobench import clocks, geometry
from vobench.learning.labels import relative_pose_labels

# nuScenes: frames on a 50 ms grid with gaps 100/100/50 ms; CAM_FRONT fires 11 ms after the grid
# time, CAM_BACK_LEFT 46 ms (both from vobench.synth.render.FIRE_OFFSETS_US)
GRID = np.array([0, 100, 200, 250, 350, 450, 500, 600, 700, 750]) * 1e-3
REF = GRID + 0.011
OWN = GRID + 0.046
TWIST = np.array([8.0, 0.3, 0.05, 0.02, 0.01, 0.4])  # body twist (m/s, rad/s): a car turning


def constant_twist_poses(times):
    return geometry.se3_exp(np.outer(times, TWIST))


def test_own_pairs_rule():
    t = np.array([0.0, 0.05, 0.15, 0.15, 0.6, np.nan])
    assert clocks.own_pairs(t, max_pair_dt=0.3).tolist() == [True, True, False, False, False]
    assert clocks.own_pairs(np.array([1.0])).shape == (0,)


def test_interval_overlaps_by_hand():
    ov = clocks.interval_overlaps(np.array([0.0, 0.1, 0.2]), np.array([0.05, 0.15, np.nan]))
    np.testing.assert_allclose(ov, [[0.05, 0.0], [0.05, 0.0]])


def test_clip_frames_covers_the_span():
    assert clocks.clip_frames(OWN, REF[0], REF[-1]) == (0, 9)        # no own frame before REF[0]: clamped
    assert clocks.clip_frames(OWN, REF[2], REF[5]) == (1, 5)


@pytest.mark.parametrize("offset", [0.046, 0.003, -0.008, 0.0])
def test_alignment_of_a_constant_twist_is_exact(offset):
    """Own intervals of 50 and 100 ms straddling reference intervals of 50 and 100 ms: the
    re-expressed motion equals the true motion over every covered reference interval."""
    own = GRID + 0.011 + offset
    own_labels = relative_pose_labels(constant_twist_poses(own))
    alignment = clocks.reference_alignment(REF, own, np.ones(len(own) - 1, bool))
    log_alpha = np.log(np.full((len(own) - 1, 2), 0.5))
    mu = np.stack([own_labels, own_labels], axis=1)
    sigma = np.full(mu.shape, 0.1)
    la, mu_ref, sigma_ref = clocks.align_mixture(log_alpha, mu, sigma, alignment)
    truth = relative_pose_labels(constant_twist_poses(REF))
    covered = alignment.covered
    expected_covered = (REF[:-1] >= own[0] - 1e-12) & (REF[1:] <= own[-1] + 1e-12)
    np.testing.assert_array_equal(covered, expected_covered)
    assert covered.sum() >= len(REF) - 2
    np.testing.assert_allclose(mu_ref[covered, 0], truth[covered], atol=1e-12)
    np.testing.assert_allclose(mu_ref[covered, 1], truth[covered], atol=1e-12)
    np.testing.assert_allclose(np.exp(la[covered]).sum(-1), 1.0)
    assert np.isnan(mu_ref[~covered]).all() and np.isnan(la[~covered]).all()
    # sigma: the overlap fractions of the own intervals, summed
    np.testing.assert_allclose(sigma_ref[covered, 0, 0], 0.1 * alignment.fraction[covered].sum(-1))
    assert (alignment.share[covered] > 0.49).all() and (alignment.share <= 1.0 + 1e-12).all()


def test_identical_clocks_align_to_themselves():
    labels = relative_pose_labels(constant_twist_poses(REF)) + np.random.default_rng(0).normal(0, 0.01, (9, 6))
    alignment = clocks.reference_alignment(REF, REF, np.ones(9, bool))
    np.testing.assert_allclose(alignment.fraction, np.eye(9), atol=1e-12)
    la, mu, sigma = clocks.align_mixture(np.zeros((9, 1)), labels[:, None], np.full((9, 1, 6), 0.2), alignment)
    np.testing.assert_allclose(mu[:, 0], labels, atol=1e-12)
    np.testing.assert_allclose(sigma, 0.2)
    np.testing.assert_allclose(alignment.share, 1.0)


def test_twist_sum_is_close_to_se3_interpolation_for_a_varying_twist():
    """For a twist that changes from one own interval to the next, the twist sum differs from the
    SE(3) interpolation of the chained motion only by a second-order (commutator) term."""
    rng = np.random.default_rng(1)
    own = OWN
    # a hard-driven car: the twist changes by ~0.2 m/s (4 m/s^2) and 0.05 rad/s from frame to frame
    twists = TWIST + rng.normal(0, [0.2, 0.05, 0.02, 0.02, 0.02, 0.05], (len(own) - 1, 6))
    rel = geometry.se3_exp(twists * np.diff(own)[:, None])
    poses = geometry.chain_relative_poses(rel)
    alignment = clocks.reference_alignment(REF, own, np.ones(len(own) - 1, bool))
    _, mu, _ = clocks.align_mixture(np.zeros((len(own) - 1, 1)), relative_pose_labels(poses)[:, None],
                                    np.ones((len(own) - 1, 1, 6)), alignment)

    def interp(t):  # SE(3) interpolation of the chained own trajectory at time t
        k = int(np.searchsorted(own, t, side="right") - 1)
        s = (t - own[k]) / (own[k + 1] - own[k])
        return poses[k] @ geometry.se3_exp((s * geometry.se3_log(rel[k:k + 1]))[0][None])[0]

    for j in np.flatnonzero(alignment.covered):
        exact = np.linalg.inv(interp(REF[j])) @ interp(REF[j + 1])
        got = relative_pose_labels(np.stack([np.eye(4), exact]))[0]
        # below 1 mm per 50-100 ms step of ~0.8 m, against ~0.1 m per-pair errors of the learned estimates
        np.testing.assert_allclose(mu[j, 0, :3], got[:3], atol=1e-3)
        np.testing.assert_allclose(mu[j, 0, 3:], got[3:], atol=1e-4)


def test_a_camera_absent_from_an_interval_is_masked():
    own = OWN.copy()
    avail = np.ones(len(own) - 1, bool)
    avail[4] = False                                  # own pair 4 (350+46 -> 450+46 ms) missing
    alignment = clocks.reference_alignment(REF, own, avail)
    overlapping = clocks.interval_overlaps(REF, own)[:, 4] > 0
    assert overlapping.any()
    assert not alignment.covered[overlapping].any()
    assert alignment.covered[~overlapping & (REF[:-1] >= own[0])].all()
    assert (alignment.fraction[~alignment.covered] == 0).all() and (alignment.share[~alignment.covered] == 0).all()
