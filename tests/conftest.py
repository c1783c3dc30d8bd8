"""Shared test fixtures: random trajectory generators and the shared-data location (kept generic)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vobench.paths import shared_data_dir
from vobench.trajectory import Trajectory

#: ../shared/data beside the repository (or $VOBENCH_SHARED_DATA); may be absent outside this workplace.
SHARED_DATA = shared_data_dir()


def random_walk(n: int, seed: int = 0, step: float = 1.0, turn: float = 0.05, dt: float = 0.1,
                t0: float = 1000.0, static=()) -> Trajectory:
    """A smooth random 3-D drive of ``n`` poses at ``dt`` s: forward steps of ~``step`` m in the body
    frame, small random rotations (~``turn`` rad per step); ``static`` = (start, stop) index ranges
    where the body does not move at all."""
    rng = np.random.default_rng(seed)
    rel_rot = Rotation.from_rotvec(rng.normal(scale=turn, size=(n - 1, 3))).as_matrix()
    rel_t = np.column_stack([step * (1 + 0.3 * rng.standard_normal(n - 1)),
                             0.1 * rng.standard_normal(n - 1), 0.05 * rng.standard_normal(n - 1)])
    for a, b in static:
        rel_rot[a:b] = np.eye(3)
        rel_t[a:b] = 0.0
    rel = np.zeros((n - 1, 4, 4))
    rel[:, :3, :3], rel[:, :3, 3], rel[:, 3, 3] = rel_rot, rel_t, 1.0
    start = np.eye(4)
    start[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    start[:3, 3] = rng.normal(scale=10, size=3)
    return Trajectory.from_relative(rel, t0 + dt * np.arange(n), start=start, name=f"walk{seed}")


def perturbed(traj: Trajectory, seed: int = 1, sigma_t: float = 0.05, sigma_r: float = 0.01,
              drift: float = 0.0) -> Trajectory:
    """An 'estimate' of ``traj``: per-step noise on the relative motions plus a yaw drift (rad/step)."""
    rng = np.random.default_rng(seed)
    rel = traj.relative_poses().copy()
    noise = Rotation.from_rotvec(rng.normal(scale=sigma_r, size=(len(rel), 3)) + [0, 0, drift]).as_matrix()
    rel[:, :3, :3] = Rotation.from_matrix(rel[:, :3, :3] @ noise).as_matrix()  # re-orthonormalise
    rel[:, :3, 3] += rng.normal(scale=sigma_t, size=(len(rel), 3))
    return Trajectory.from_relative(rel, traj.timestamps, start=traj.poses[0], name="estimate")


@pytest.fixture(scope="session")
def trajgen():
    """The generators above, as a fixture (``import conftest`` is ambiguous with several conftest files)."""
    return SimpleNamespace(random_walk=random_walk, perturbed=perturbed)


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data folder {SHARED_DATA} is absent")
    return SHARED_DATA


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A fresh mini nuScenes-layout folder per test module (``tests/data/nuscenes_fixture.py``:
    scene-0061 and scene-0103 moving, scene-0553 static); a module may define its own ``dataset``."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent / "data"))
    from nuscenes_fixture import build_mini_nuscenes

    root = tmp_path_factory.mktemp("mini_ns")
    build_mini_nuscenes(root)
    return root


@pytest.fixture(scope="session")
def tiny_benchmark(tmp_path_factory):
    """A whole `vobench benchmark` on a tiny synthetic set (every method, trained for one epoch).

    Returns the :class:`vobench.benchmark.BenchmarkConfig` it ran with (``.data``, ``.results``,
    ``.runs``) and its stage record. Shared by the pipeline and notebook tests. The dataset reader
    is instrumented while it runs: every sequence opened and every image decoded, with the stage
    that did it (``pretrain``, ``fit``, ``run``, ``other``), goes to ``<root>/reads.json``.
    """
    import json

    from vobench import benchmark as bench
    from vobench import runner
    from vobench.benchmark import BenchmarkConfig, run_benchmark
    from vobench.data import base as data_base
    from vobench.data.nuscenes import NuScenes

    root = tmp_path_factory.mktemp("tiny_benchmark")
    small = {"image_size": [32, 96], "epochs": 1}
    config = BenchmarkConfig(
        data=root / "data", results=root / "results", runs=root / "runs",
        # train and test: a static route and a moving one each
        synth={"routes": 5, "frames": 18, "size": (32, 96), "seed": 22},
        train_overrides={"deepvo": small, "mcfusion": {**small, "epochs_fusion": 1}},
        pretrain={"image_size": [32, 96], "epochs": 1, "stride": 4}, workers=2)
    reads, current = [], ["other"]

    def in_stage(name, fn):
        def wrapped(*args, **kwargs):
            current[0] = name
            try:
                return fn(*args, **kwargs)
            finally:
                current[0] = "other"
        return wrapped

    real_sequence, real_load = NuScenes.sequence, data_base.load_image

    def sequence(self, name, *args, **kwargs):
        reads.append((current[0], "sequence", name))
        return real_sequence(self, name, *args, **kwargs)

    def load_image(path, *args, **kwargs):
        reads.append((current[0], "image", str(path)))
        return real_load(path, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(NuScenes, "sequence", sequence)
        mp.setattr(data_base, "load_image", load_image)
        mp.setattr(bench, "_pretrain", in_stage("pretrain", bench._pretrain))
        mp.setattr(bench, "_fit", in_stage("fit", bench._fit))
        mp.setattr(runner, "run_method", in_stage("run", runner.run_method))
        record = run_benchmark(config, progress=False, log=lambda *_: None)
    (root / "reads.json").write_text(json.dumps(reads))
    return config, record
