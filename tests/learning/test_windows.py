"""Training windows: frames of one camera, labels from that camera's ego poses; skip/reverse augmentation."""

import numpy as np
import pytest
import torch

from vobench import geometry
from vobench.errors import DataError
from vobench.learning.labels import labels_to_relative_poses, stream_labels
from vobench.learning.windows import (
    MultiCameraWindowDataset,
    WindowDataset,
    image_statistics,
    normalise_images,
    window_index,
    window_starts,
)


def test_window_starts():
    np.testing.assert_array_equal(window_starts(10, 4, 3), [0, 3, 6])
    assert len(window_starts(3, 4, 1)) == 0


def test_items_are_consecutive_frames_with_their_labels(sequence_factory):
    seq = sequence_factory(frames=12)
    ds = WindowDataset([seq], window=5, stride=3, size=(24, 72))
    assert len(ds) == 3  # starts 0, 3, 6
    item = ds[1]
    assert item["images"].shape == (5, 3, 24, 72) and item["images"].dtype == torch.float32
    np.testing.assert_allclose(item["labels"].numpy(), stream_labels(seq.camera())[3:7], rtol=1e-6, atol=1e-7)
    frame4 = seq.camera().image(4, size=(24, 72))
    np.testing.assert_allclose(item["images"][1].permute(1, 2, 0).numpy(), frame4 / 255.0 - 0.5, atol=1e-6)


def test_normalisation_uses_measured_statistics(sequence_factory):
    seq = sequence_factory(frames=6)
    mean, std = image_statistics([seq], (24, 72))
    x = normalise_images(np.stack([seq.camera().image(k, size=(24, 72)) for k in range(6)]), mean, std)
    np.testing.assert_allclose(x.mean(dim=(0, 2, 3)).numpy(), 0, atol=1e-4)
    np.testing.assert_allclose(x.std(dim=(0, 2, 3)).numpy(), 1, atol=1e-2)


def test_short_streams_raise_data_error(sequence_factory):
    seq = sequence_factory(frames=3)
    with pytest.raises(DataError, match=r"shorter than the window of 5 frames.*3 frames"):
        WindowDataset([seq], window=5)


def test_short_streams_are_skipped_when_others_suffice(sequence_factory):
    short, long = sequence_factory("short", frames=3), sequence_factory("long", frames=8)
    ds = WindowDataset([short, long], window=5, stride=1)
    assert len(ds) == 4 and ds.skipped == [("short", "CAM_FRONT", 3)]


def test_multicamera_windows_of_one_clock(sequence_factory):
    """Cameras on one clock: each camera's own frames are the reference window's frames (the
    nuScenes firing pattern is tested in tests/mcfusion/test_clocks_pipeline.py)."""
    seq = sequence_factory(frames=10, cameras=("CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT"))
    ds = MultiCameraWindowDataset([seq], ("CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT"), window=4, stride=2,
                                  size=(24, 72))
    item = ds[0]
    # padded to the most frames any window needs; the reference camera's own frames are the window's 4
    n = ds.frames_per_camera
    assert n >= 4 and item["images"].shape == (3, n, 3, 24, 72) and item["present"][0].sum() == 4
    np.testing.assert_allclose(item["labels"].numpy(), stream_labels(seq.camera("CAM_FRONT"))[:3], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(item["camera_labels"][1, :3].numpy(), stream_labels(seq.camera("CAM_BACK"))[:3],
                               rtol=1e-6, atol=1e-7)
    back = seq.camera("CAM_BACK").image(1, size=(24, 72))
    np.testing.assert_allclose(item["images"][1, 1].permute(1, 2, 0).numpy(), back / 255.0 - 0.5, atol=1e-6)


def test_window_index_rows_fit_the_stream():
    rows = window_index(10, 4, 3, skips=(1, 2), reverse=True)
    # skip 1: starts 0, 3, 6; skip 2 spans 7 frames: starts 0, 3; each forwards and backwards
    assert len(rows) == 2 * (3 + 2)
    last = rows[:, 0] + (4 - 1) * rows[:, 1]
    assert last.max() == 9 and (last < 10).all()
    np.testing.assert_array_equal(window_index(10, 4, 3)[:, 0], window_starts(10, 4, 3))
    with pytest.raises(DataError, match="frame skips"):
        WindowDataset([], window=3, skips=(0,))


def test_skipped_and_reversed_windows_carry_the_motion_of_the_served_frames(sequence_factory):
    seq = sequence_factory(frames=12)
    stream = seq.camera()
    ds = WindowDataset([seq], window=3, stride=4, size=(24, 72), skips=(2,), reverse=True)
    poses = stream.ego_poses.poses
    for i in range(len(ds)):
        start, skip, rev = ds.index[i, 1:]
        item = ds[i]
        ks = start + skip * np.arange(3)
        ks = ks[::-1] if rev else ks
        # labels composed back give the served frames' relative poses (full SE(3))
        rel = labels_to_relative_poses(item["labels"].numpy().astype(np.float64))
        expected = geometry.consecutive_relative_poses(poses[ks])
        np.testing.assert_allclose(rel, expected, atol=2e-6)
        frame = stream.image(int(ks[1]), size=(24, 72))
        np.testing.assert_allclose(item["images"][1].permute(1, 2, 0).numpy(), frame / 255.0 - 0.5, atol=1e-6)
    # a reversed window's motions are the inverses of the forward window's, in reverse order
    j = int(np.flatnonzero((ds.index[:, 1] == ds.index[0, 1]) & (ds.index[:, 3] == 1))[0])
    assert ds.index[0, 3] == 0
    fwd, bwd = ds[0]["labels"].numpy().astype(np.float64), ds[j]["labels"].numpy().astype(np.float64)
    np.testing.assert_allclose(labels_to_relative_poses(bwd)[::-1],
                               geometry.inverse(labels_to_relative_poses(fwd)), atol=2e-6)
