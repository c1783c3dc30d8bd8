"""Training windows: consecutive frames of one camera, labels from that camera's ego poses."""

import numpy as np
import pytest
import torch

from vobench.errors import DataError
from vobench.learning.labels import stream_labels
from vobench.learning.windows import SyncWindowDataset, WindowDataset, image_statistics, normalise_images, window_starts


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


def test_sync_windows_of_several_cameras(sequence_factory):
    seq = sequence_factory(frames=10, cameras=("CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT"))
    ds = SyncWindowDataset([seq], ("CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT"), window=4, stride=2, size=(24, 72))
    item = ds[0]
    assert item["images"].shape == (3, 4, 3, 24, 72) and bool(item["present"].all())
    np.testing.assert_allclose(item["labels"].numpy(), stream_labels(seq.camera("CAM_FRONT"))[:3], rtol=1e-6, atol=1e-7)
    back = seq.camera("CAM_BACK").image(1, size=(24, 72))
    np.testing.assert_allclose(item["images"][1, 1].permute(1, 2, 0).numpy(), back / 255.0 - 0.5, atol=1e-6)
