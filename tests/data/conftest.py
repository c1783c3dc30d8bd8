"""Fixtures of the dataset-reader tests: the hand-written miniature nuScenes folder."""

from __future__ import annotations

import pytest
from nuscenes_fixture import build_mini_nuscenes


@pytest.fixture(scope="session")
def mini_ns(tmp_path_factory):
    """(root, truth) of a miniature nuScenes folder shared by read-only tests."""
    root = tmp_path_factory.mktemp("mini_nuscenes")
    return root, build_mini_nuscenes(root)


@pytest.fixture
def fresh_ns(tmp_path):
    """A private miniature folder the test may break; returns (root, truth)."""
    return tmp_path, build_mini_nuscenes(tmp_path)
