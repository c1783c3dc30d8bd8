"""ORB VO as a benchmark method: :func:`run_sequence` on one camera of a sequence, camera -> vehicle frame."""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np

from baselines.orb.backend import track_frames
from baselines.orb.config import OrbConfig
from vobench import geometry
from vobench.errors import DataError
from vobench.method_api import MethodResult
from vobench.trajectory import Trajectory

__all__ = ["run_sequence", "camera_to_vehicle"]


def _check_intrinsics(stream, K):
    if K is None:
        raise DataError(f"camera {stream.channel}: no intrinsics (K) given; monocular VO needs them")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] == 0:
        raise DataError(f"camera {stream.channel}: intrinsics must be a finite (3, 3) K with fx, fy > 0, got {K!r}")
    return K


def camera_to_vehicle(cam_poses, T_vehicle_camera) -> np.ndarray:
    """Map camera poses ``(N, 4, 4)`` (world = first camera frame, unknown unit) to ``world <- vehicle``
    with the world = the vehicle frame at the first pose.

    ``T_world_vehicle = [R_vc | 0] @ T_cam0_cam @ inv([R_vc | 0])``: the extrinsic's rotation only,
    because its lever arm is in metres and the monocular trajectory is not (the camera centre
    stands in for the vehicle origin; exact when the lever arm is zero, as for KITTI).
    """
    R = geometry.make_poses(np.asarray(T_vehicle_camera, dtype=np.float64)[:3, :3], np.zeros(3))
    cam = np.asarray(cam_poses, dtype=np.float64)
    cam0 = geometry.compose(geometry.inverse(cam[:1]), cam)  # re-anchor at the first pose
    return geometry.compose(geometry.compose(R, cam0), geometry.inverse(R))


def run_sequence(sequence, config: OrbConfig | None = None, camera: str | None = None) -> MethodResult:
    """Monocular VO on one camera of ``sequence``.

    Args:
        sequence: a :class:`vobench.data.Sequence`.
        config: :class:`OrbConfig` (defaults when None).
        camera: channel name; None = ``sequence.default_camera``.

    Returns:
        :class:`MethodResult` with ``estimate`` = world <- vehicle poses (world = vehicle at the
        first tracked frame, unknown scale) at the camera's timestamps of the tracked frames, or
        status ``NR`` with a reason (fewer than 2 frames, never initialised -- also when every
        frame it saw was static, since a trajectory without translation has no scale to align --,
        or fewer than ``min_tracked_fraction`` of the frames tracked).

    Raises:
        DataError: missing/invalid intrinsics, or an image that cannot be read (names the file).
    """
    import cv2

    config = config or OrbConfig()
    stream = sequence.camera(camera)
    n_frames = len(stream)
    if n_frames < 2:
        return MethodResult(None, "NR",
                            f"camera {stream.channel} has {n_frames} frame(s); monocular VO needs at least 2",
                            n_frames, 0, {"camera": stream.channel})
    size = config.size or tuple(int(v) for v in stream.image_size)
    K = _check_intrinsics(stream, stream.intrinsics if config.size is None else
                          (None if stream.intrinsics is None else stream.intrinsics_at(size)))
    T_vc = np.asarray(stream.T_vehicle_camera, dtype=np.float64)

    def images():
        for k in range(n_frames):
            img = stream.image(k, size=size, gray=True)
            if img.shape[:2] != tuple(size):  # a native frame of another size: resize to the K we use
                img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)
            yield img

    t0 = time.perf_counter()
    vo = track_frames(images(), K, size, config, total=n_frames, timestamps=stream.timestamps)
    elapsed = time.perf_counter() - t0
    idx = np.array(sorted(vo.poses), dtype=np.int64)
    info = vo.info()
    info.update(camera=stream.channel, size=list(size), frames_static_or_held=info.pop("static"),
                fraction_tracked=len(idx) / n_frames, seconds=elapsed, fps=n_frames / elapsed if elapsed > 0 else 0.0,
                unit="first initialisation baseline", config=asdict(config))
    info["initialised"] = vo.initialised
    if len(idx) == 0:
        return MethodResult(None, "NR", f"never initialised on {stream.channel} ({vo.last_failure or 'no parallax'})",
                            n_frames, 0, info)
    if not vo.initialised:
        # only held poses of a static start: no translation, so no scale and no Sim(3) alignment
        return MethodResult(None, "NR", f"never initialised on {stream.channel}: the {len(idx)} frames it saw "
                            f"as static hold the origin pose and nothing moved them "
                            f"({vo.last_failure or 'no parallax in any frame'})", n_frames, 0, info)
    if len(idx) < config.min_tracked_fraction * n_frames:
        return MethodResult(None, "NR",
                            f"tracked {len(idx)} of {n_frames} frames ({100 * len(idx) / n_frames:.0f} %) < "
                            f"min_tracked_fraction={config.min_tracked_fraction} (last failure: {vo.last_failure})",
                            n_frames, int(len(idx)), info)
    vehicle = camera_to_vehicle(np.stack([vo.poses[k] for k in idx]), T_vc)
    est = Trajectory(vehicle, np.asarray(stream.timestamps, dtype=np.float64)[idx], frame="world<-vehicle",
                     name=f"orb {sequence.name} {stream.channel}")
    return MethodResult(est, "complete", "", n_frames, int(len(idx)), info)
