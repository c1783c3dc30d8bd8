"""One synthetic scene: route + city + lighting + camera rig + frame schedule, and the
per-frame image pipeline (trace -> radiance -> weather on the lens -> exposure -> 8-bit image).

Timing follows nuScenes: camera frames on the 50 ms lidar grid with gaps of 100/100/50 ms
(12 frames/s), a keyframe every 6th frame (2 Hz, the keyframe = the lidar sweep time), each
camera firing a fixed delay after the grid time (:data:`~vobench.synth.render.FIRE_OFFSETS_US`)
plus a few hundred microseconds of jitter, and an occasional dropped sweep (never a keyframe),
so every camera has its own timestamps, ego poses and frame count.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vobench import geometry
from vobench.synth import conditions as cond
from vobench.synth.render import CHANNELS, FIRE_OFFSETS_US, CameraModel, camera_rig, radiance, trace
from vobench.synth.route import Route, plan_route
from vobench.synth.world import World, build_world

__all__ = [
    "GRID_PATTERN_US",
    "KEYFRAME_EVERY",
    "DROP_PROBABILITY",
    "Scene",
    "make_scene",
    "frame_grid_us",
    "render_image",
]

#: Offsets (us) of the three frames in each 250 ms block: gaps 100, 100, 50 ms.
GRID_PATTERN_US = (0, 100_000, 200_000)
#: A keyframe every 6 camera frames = 500 ms = 2 Hz.
KEYFRAME_EVERY = 6
#: Probability that a non-key camera frame is dropped (nuScenes: ~2 % of sweeps).
DROP_PROBABILITY = 0.02
_JITTER_US = 400
_LOG_EPOCH_US = 1_600_000_000_000_000  # 2020-09-13, first scene's start


def frame_grid_us(n_frames: int) -> np.ndarray:
    """Grid times (us, from the scene start) of ``n_frames`` camera frames: 0, 100, 200, 250, ... ms."""
    i = np.arange(n_frames)
    return (i // 3) * 250_000 + np.asarray(GRID_PATTERN_US)[i % 3]


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything needed to render and record one scene.

    Attributes:
        index: scene number in the dataset (names ``scene-<index + 1:04d>``).
        condition: ``day``, ``rain`` or ``night``.
        route, world, lighting: the scene content.
        rig: the six :class:`~vobench.synth.render.CameraModel`.
        t0_us: absolute start time (us, Unix).
        grid_us: ``(F,)`` grid times (us, relative to ``t0_us``).
        camera_us: channel -> ``(F_c,)`` absolute camera timestamps (us, int64), after drops.
        camera_frame: channel -> ``(F_c,)`` grid frame index of each kept frame.
        weather: channel -> :class:`~vobench.synth.conditions.LensWeather`.
        seed: the dataset seed; ``index`` and ``seed`` fix every random draw.
    """

    index: int
    condition: str
    route: Route
    world: World
    lighting: cond.Lighting
    rig: tuple
    t0_us: int
    grid_us: np.ndarray
    camera_us: dict
    camera_frame: dict
    weather: dict
    seed: int
    sensor: cond.SensorModel = cond.SensorModel()

    @property
    def name(self) -> str:
        return f"scene-{self.index + 1:04d}"

    @property
    def keyframe_us(self) -> np.ndarray:
        """Absolute keyframe (sample) times, us."""
        return self.t0_us + self.grid_us[::KEYFRAME_EVERY]

    def ego_poses_us(self, t_us) -> np.ndarray:
        """Ground-truth ``T_world_ego`` ``(N, 4, 4)`` at absolute times ``t_us`` (int us)."""
        t = (np.asarray(t_us, dtype=np.int64) - self.t0_us).astype(np.float64) * 1e-6
        return self.route.poses_at(t)

    def description(self) -> str:
        """nuScenes-style free text, starting with the condition word (whole word, capitalised)."""
        dur = self.grid_us[-1] * 1e-6
        seen = []
        for t, m in sorted(self.route.maneuvers, key=lambda x: x[0]):
            if t <= dur and m not in seen:
                seen.append(m)
        head = {"day": "Day, city street", "rain": "Rain, wet road, city street",
                "night": "Night, street lamps, city street"}[self.condition]
        return ", ".join([head] + seen)


def make_scene(seed: int, index: int, condition: str, n_frames: int, size) -> Scene:
    """Build scene ``index`` of a dataset with ``seed``: all randomness from ``(seed, index)``."""
    rng = np.random.default_rng([int(seed), int(index), 0x5CE7E])
    grid = frame_grid_us(n_frames)
    duration = grid[-1] * 1e-6 + 0.1
    route = plan_route(rng, duration)
    world = build_world(route, rng)
    lighting = cond.sample_lighting(condition, rng)
    rig = camera_rig(size)
    t0 = _LOG_EPOCH_US + index * 3_600_000_000 + int(rng.integers(0, 1_000_000))
    camera_us, camera_frame, weather = {}, {}, {}
    key = (np.arange(n_frames) % KEYFRAME_EVERY) == 0
    for cam in rig:
        jitter = rng.integers(-_JITTER_US, _JITTER_US + 1, n_frames)
        keep = key | (rng.random(n_frames) >= DROP_PROBABILITY)
        camera_us[cam.channel] = (t0 + grid + FIRE_OFFSETS_US[cam.channel] + jitter)[keep].astype(np.int64)
        camera_frame[cam.channel] = np.flatnonzero(keep)
        # how much the lens faces the oncoming rain: front most, back least
        facing = float(cam.T_ego_cam[0, 2])  # camera z axis projected on ego forward
        weather[cam.channel] = cond.lens_weather(rng, size, lighting, exposed=0.5 + 0.5 * facing)
    return Scene(index=index, condition=condition, route=route, world=world, lighting=lighting, rig=rig,
                 t0_us=t0, grid_us=grid, camera_us=camera_us, camera_frame=camera_frame, weather=weather,
                 seed=int(seed))


def _project(points, T_world_cam, K):
    T_cw = geometry.inverse(T_world_cam)
    pc = points @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = np.maximum(pc[:, 2], 1e-3)
    return np.column_stack([K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]])


def render_image(scene: Scene, cam: CameraModel, t_us: int, frame_key: int, smap=None) -> np.ndarray:
    """Render camera ``cam`` of ``scene`` at absolute time ``t_us``: ``(H, W, 3)`` uint8 RGB.

    The image is exposed around ``t_us`` (the pose used is exactly the ground-truth pose at
    ``t_us``); motion blur integrates the motion over the exposure. ``frame_key`` seeds the
    frame's sensor noise and rain drops (deterministic per scene, camera and frame).
    """
    h, w = cam.size
    T_we = scene.ego_poses_us([t_us])[0]
    T_wc = T_we @ cam.T_ego_cam
    lighting = dataclasses.replace(scene.lighting, pixel_angle=1.0 / float(cam.K[0, 0]))
    hits = trace(scene.world, T_wc, cam.K, cam.size)
    reflection = None
    if lighting.wet > 0:
        reflection = _mirror_radiance(scene, lighting, T_wc, cam)
    rad = radiance(scene.world, hits, lighting, ego_pose=T_we, smap=smap, reflection=reflection)
    rng = np.random.default_rng([scene.seed, scene.index, CHANNELS.index(cam.channel), int(frame_key), 0xF7A3E])
    exposure, gain = cond.auto_exposure(rad, scene.sensor)
    # motion over the exposure, exact from depth (static world)
    half_us = exposure * 0.5e6
    poses = scene.ego_poses_us([t_us - half_us, t_us + half_us]) @ cam.T_ego_cam
    pts = hits.points
    flow = (_project(pts, poses[1], cam.K) - _project(pts, poses[0], cam.K)).reshape(h, w, 2).astype(np.float32)
    rad = cond.motion_blur(rad, flow)
    if lighting.rain_drops:
        v_ego = (scene.ego_poses_us([t_us + 5000])[0][:3, 3] - T_we[:3, 3]) / 0.005
        v_cam = T_wc[:3, :3].T @ v_ego
        drop_radiance = float(np.percentile(rad, 90)) * 1.3
        rad = cond.rain_streaks(rad, rng, cam.K, lighting.rain_drops, exposure, v_cam, drop_radiance)
        rad = cond.apply_lens_weather(rad, scene.weather[cam.channel], (t_us - scene.t0_us) * 1e-6)
    return cond.expose(rad, exposure, gain, scene.sensor, rng, lighting.veiling_glare)


def _mirror_radiance(scene: Scene, lighting, T_wc, cam: CameraModel) -> np.ndarray:
    """Radiance seen along every pixel's ray mirrored in the ground plane (half resolution,
    blurred by the road's micro-roughness), for wet-road reflections."""
    import cv2

    h, w = cam.size
    hh, wh = max(h // 2, 8), max(w // 2, 8)
    k = cam.K.copy()
    k[0] *= wh / w
    k[1] *= hh / h
    k[1, 2] = (hh - 1) - k[1, 2]
    flip_z = np.diag([1.0, 1.0, -1.0])
    flip_y = np.diag([1.0, -1.0, 1.0])
    T = np.eye(4)
    T[:3, :3] = flip_z @ T_wc[:3, :3] @ flip_y
    T[:3, 3] = flip_z @ T_wc[:3, 3]
    dry = dataclasses.replace(lighting, wet=0.0, pixel_angle=lighting.pixel_angle * 2)
    hits = trace(scene.world, T, k, (hh, wh), no_ground=True)
    rad = radiance(scene.world, hits, dry)[::-1]
    rad = cv2.GaussianBlur(np.ascontiguousarray(rad), (0, 0), 1.2)
    return cv2.resize(rad, (w, h), interpolation=cv2.INTER_LINEAR)
