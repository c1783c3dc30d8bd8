"""Relative-pose labels: SE(3) composition in the earlier vehicle frame, exact round trip."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vobench import geometry
from vobench.errors import DataError
from vobench.learning.labels import (
    labels_to_relative_poses,
    relative_pose_labels,
    stream_labels,
    trajectory_from_labels,
)


def random_trajectory(n=200, seed=0):
    rng = np.random.default_rng(seed)
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.2, (n, 3)), axis=0)).as_matrix()
    return geometry.make_poses(rot, np.cumsum(rng.normal(0, 2.0, (n, 3)), axis=0))


def test_labels_match_independent_composition():
    poses = random_trajectory()
    labels = relative_pose_labels(poses)
    assert labels.shape == (199, 6) and labels.dtype == np.float64
    # independent reference: general matrix inverse + scipy's extrinsic xyz Euler angles
    rel = np.linalg.inv(poses[:-1]) @ poses[1:]
    np.testing.assert_allclose(labels[:, :3], rel[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(labels[:, 3:], Rotation.from_matrix(rel[:, :3, :3]).as_euler("xyz"), atol=1e-12)


def test_label_is_in_the_earlier_vehicle_frame():
    # heading 90 deg (facing world +y), moving 1 m along world +y: 1 m straight ahead (+x) in the vehicle frame
    a = geometry.poses_from_translation_euler_rpy([0, 0, 0], [0, 0, np.pi / 2])
    b = geometry.poses_from_translation_euler_rpy([0, 1, 0], [0, 0, np.pi / 2 + 0.1])
    label = relative_pose_labels(np.stack([a, b]))[0]
    np.testing.assert_allclose(label, [1, 0, 0, 0, 0, 0.1], atol=1e-12)


def test_labels_are_not_euler_differences():
    # with roll and pitch moving, differences of absolute Euler angles are not the relative rotation
    poses = random_trajectory(50, seed=3)
    labels = relative_pose_labels(poses)
    rpy = geometry.matrix_to_euler_rpy(poses[:, :3, :3])
    assert np.max(np.abs(labels[:, 3:] - np.diff(rpy, axis=0))) > 0.05


def test_round_trip_rebuilds_the_trajectory_to_1e_9():
    poses = random_trajectory(500, seed=1)
    stamps = np.arange(500) / 12.0
    traj = trajectory_from_labels(relative_pose_labels(poses), stamps, start=poses[0])
    np.testing.assert_allclose(traj.poses, poses, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(traj.timestamps, stamps)
    # from the identity: the same trajectory up to the first pose
    from_identity = trajectory_from_labels(relative_pose_labels(poses))
    np.testing.assert_allclose(geometry.compose(poses[0], from_identity.poses), poses, atol=1e-9, rtol=0)


def test_labels_to_relative_poses_inverts_labels():
    poses = random_trajectory(30, seed=2)
    rel = labels_to_relative_poses(relative_pose_labels(poses))
    np.testing.assert_allclose(rel, geometry.consecutive_relative_poses(poses), atol=1e-12)
    with pytest.raises(DataError, match="6 columns"):
        labels_to_relative_poses(np.zeros((3, 7)))


def test_each_camera_uses_its_own_ego_poses(sequence_factory):
    seq = sequence_factory(cameras=("CAM_FRONT", "CAM_BACK"), frames=10)
    front, back = seq.camera("CAM_FRONT"), seq.camera("CAM_BACK")
    assert not np.array_equal(front.timestamps, back.timestamps)
    np.testing.assert_allclose(stream_labels(back), relative_pose_labels(back.ego_poses.poses), atol=0)
    assert np.abs(stream_labels(back) - stream_labels(front)).max() > 1e-6
