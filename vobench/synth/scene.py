"""One synthetic scene: a route (motion, city, traffic, camera timing) under one condition
(lighting, weather), and the per-frame image pipeline (trace -> radiance -> weather on the lens ->
exposure -> 8-bit image).

Paired conditions: everything of a route is drawn from ``(seed, route)`` alone, everything of a
condition from ``(seed, route, condition)``; the renders of one route under every condition
therefore share ego poses, timestamps, city and traffic exactly, and differ only in what the
condition physically changes. :func:`render_route_frame` renders one camera frame of a route
under several conditions at once, tracing the frame and computing its materials only once.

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

from vobench.errors import ConfigError
from vobench.synth import conditions as cond
from vobench.synth.flow import image_flow
from vobench.synth.lighting import SurfaceShading
from vobench.synth.render import CHANNELS, FIRE_OFFSETS_US, CameraModel, camera_rig, radiance, trace
from vobench.synth.route import Route, plan_route
from vobench.synth.world import World, build_world, plan_traffic

__all__ = [
    "NIGHT_RAIN_FRACTION",
    "GRID_PATTERN_US",
    "KEYFRAME_EVERY",
    "DROP_PROBABILITY",
    "Scene",
    "make_scene",
    "frame_grid_us",
    "render_image",
    "render_route_frame",
]

#: Offsets (us) of the three frames in each 250 ms block: gaps 100, 100, 50 ms.
GRID_PATTERN_US = (0, 100_000, 200_000)
#: A keyframe every 6 camera frames = 500 ms = 2 Hz.
KEYFRAME_EVERY = 6
#: Probability that a non-key camera frame is dropped (nuScenes: ~2 % of sweeps).
DROP_PROBABILITY = 0.02
_JITTER_US = 400
#: Share of routes whose night is rainy ("Night, rain": a night-with-rain scene, flagged as night).
NIGHT_RAIN_FRACTION = 1.0 / 3.0
_CONDITION_CODE = {"day": 1, "rain": 2, "night": 3}
_LOG_EPOCH_US = 1_600_000_000_000_000  # 2020-09-13, first scene's start


def frame_grid_us(n_frames: int) -> np.ndarray:
    """Grid times (us, from the scene start) of ``n_frames`` camera frames: 0, 100, 200, 250, ... ms."""
    i = np.arange(n_frames)
    return (i // 3) * 250_000 + np.asarray(GRID_PATTERN_US)[i % 3]


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything needed to render and record one scene (one route under one condition).

    Attributes:
        index: scene number in the dataset (names ``scene-<index + 1:04d>``).
        route_index: the route's number; the scenes of one route are its paired renders.
        condition: ``day``, ``rain`` or ``night`` (a rainy night is ``night`` with ``lighting.raining``).
        route, world, lighting: the scene content (``world`` static; :meth:`world_at` adds traffic).
        rig: the six :class:`~vobench.synth.render.CameraModel`.
        t0_us: absolute start time (us, Unix), the route's.
        grid_us: ``(F,)`` grid times (us, relative to ``t0_us``).
        camera_us: channel -> ``(F_c,)`` absolute camera timestamps (us, int64), after drops.
        camera_frame: channel -> ``(F_c,)`` grid frame index of each kept frame.
        weather: channel -> :class:`~vobench.synth.conditions.LensWeather`.
        lit_fraction: share of windows lit at night (a property of the route's city).
        seed: the dataset seed; ``route_index``, ``condition`` and ``seed`` fix every random draw.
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
    route_index: int = 0
    lit_fraction: float = 0.2

    @property
    def name(self) -> str:
        return f"scene-{self.index + 1:04d}"

    @property
    def route_name(self) -> str:
        return f"route-{self.route_index + 1:04d}"

    @property
    def keyframe_us(self) -> np.ndarray:
        """Absolute keyframe (sample) times, us."""
        return self.t0_us + self.grid_us[::KEYFRAME_EVERY]

    def ego_poses_us(self, t_us) -> np.ndarray:
        """Ground-truth ``T_world_ego`` ``(N, 4, 4)`` at absolute times ``t_us`` (int us)."""
        t = (np.asarray(t_us, dtype=np.int64) - self.t0_us).astype(np.float64) * 1e-6
        return self.route.poses_at(t)

    def world_at(self, t_us: int, T_world_ego=None) -> World:
        """The world at absolute time ``t_us``: the city and the traffic where it is then.
        ``T_world_ego``: the ego pose at ``t_us`` (``ego_poses_us([t_us])[0]``) when the caller has it."""
        if T_world_ego is None:
            T_world_ego = self.ego_poses_us([t_us])[0]
        return self.world.at((int(t_us) - self.t0_us) * 1e-6, ego_xy=T_world_ego[:2, 3])

    def description(self) -> str:
        """nuScenes-style free text, starting with the condition words (whole words, capitalised)."""
        dur = self.grid_us[-1] * 1e-6
        seen = []
        for t, m in sorted(self.route.maneuvers, key=lambda x: x[0]):
            if t <= dur and m not in seen:
                seen.append(m)
        if self.condition == "night":
            head = "Night, rain, wet road, street lamps, city street" if self.lighting.raining else \
                "Night, street lamps, city street"
        else:
            head = {"day": "Day, city street", "rain": "Rain, wet road, city street"}[self.condition]
        return ", ".join([head] + seen)


def make_scene(seed: int, route: int, condition: str, n_frames: int, size, index: int | None = None) -> Scene:
    """Route ``route`` of a dataset with ``seed`` under ``condition``, as scene number ``index``
    (default ``route``). The route (motion, city, traffic, camera timing, whether its night is
    rainy) comes from ``(seed, route)`` only; the lighting and lens weather from
    ``(seed, route, condition)``."""
    rng = np.random.default_rng([int(seed), int(route), 0x5CE7E])
    grid = frame_grid_us(n_frames)
    duration = grid[-1] * 1e-6 + 0.1
    path = plan_route(rng, duration)
    world = build_world(path, rng)
    world = dataclasses.replace(world, traffic=plan_traffic(path, rng))
    lit_fraction = float(rng.uniform(0.1, 0.3))
    night_rain = bool(rng.random() < NIGHT_RAIN_FRACTION)
    rig = camera_rig(size)
    t0 = _LOG_EPOCH_US + int(route) * 3_600_000_000 + int(rng.integers(0, 1_000_000))
    camera_us, camera_frame = {}, {}
    key = (np.arange(n_frames) % KEYFRAME_EVERY) == 0
    for cam in rig:
        jitter = rng.integers(-_JITTER_US, _JITTER_US + 1, n_frames)
        keep = key | (rng.random(n_frames) >= DROP_PROBABILITY)
        camera_us[cam.channel] = (t0 + grid + FIRE_OFFSETS_US[cam.channel] + jitter)[keep].astype(np.int64)
        camera_frame[cam.channel] = np.flatnonzero(keep)
    if condition not in _CONDITION_CODE:
        raise ConfigError(f"unknown condition {condition!r}; expected one of {', '.join(_CONDITION_CODE)}")
    crng = np.random.default_rng([int(seed), int(route), _CONDITION_CODE[condition], 0xC0D1])
    lighting = cond.sample_lighting(condition, crng, night_rain=night_rain, lit_fraction=lit_fraction)
    weather = {}
    for cam in rig:
        # how much the lens faces the oncoming rain: front most, back least
        facing = float(cam.T_ego_cam[0, 2])  # camera z axis projected on ego forward
        weather[cam.channel] = cond.lens_weather(crng, size, lighting, exposed=0.5 + 0.5 * facing)
    return Scene(index=int(route if index is None else index), condition=condition, route=path, world=world,
                 lighting=lighting, rig=rig, t0_us=t0, grid_us=grid, camera_us=camera_us, camera_frame=camera_frame,
                 weather=weather, seed=int(seed), sensor=cond.SensorModel.for_size(size), route_index=int(route),
                 lit_fraction=lit_fraction)


#: Half-interval (s) over which the image motion per second is measured for motion blur.
_FLOW_HALF_S = 0.005


@dataclass(frozen=True, eq=False)
class _FrameGeometry:
    """What one camera frame of a route looks like under any condition: the world then, its trace
    and shading, the image motion per second of exposure, and (when a condition is wet) the
    mirror view's trace and shading."""

    world: World
    T_we: np.ndarray
    T_wc: np.ndarray
    hits: object
    shading: SurfaceShading
    flow_per_s: np.ndarray
    mirror: tuple | None
    v_ego: np.ndarray | None  # ego velocity (m/s, world) over the next 5 ms, for rain; None when dry


def _frame_geometry(scene: Scene, cam: CameraModel, t_us: int, wet: bool, raining: bool = False) -> _FrameGeometry:
    h, w = cam.size
    T_we = scene.ego_poses_us([t_us])[0]
    world = scene.world_at(t_us, T_we)
    T_wc = T_we @ cam.T_ego_cam
    hits = trace(world, T_wc, cam.K, cam.size)
    shading = SurfaceShading.of(world, hits, 1.0 / float(cam.K[0, 0]), scene.lit_fraction)
    # image motion over the exposure, exact from depth; traffic points move with their car
    half_us = _FLOW_HALF_S * 1e6
    poses = scene.ego_poses_us([t_us - half_us, t_us + half_us]) @ cam.T_ego_cam
    flow_per_s = image_flow(hits.points, hits.surface, world.velocity, _FLOW_HALF_S, poses, cam.K).reshape(h, w, 2)
    mirror = _mirror_geometry(world, T_wc, cam, scene.lit_fraction) if wet else None
    v_ego = (scene.ego_poses_us([t_us + 5000])[0][:3, 3] - T_we[:3, 3]) / 0.005 if raining else None
    return _FrameGeometry(world, T_we, T_wc, hits, shading, flow_per_s, mirror, v_ego)


def _mirror_geometry(world: World, T_wc, cam: CameraModel, lit_fraction: float) -> tuple:
    """Trace and shading of the view along every pixel's ray mirrored in the ground plane, at half
    resolution (wet-road reflections)."""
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
    hits = trace(world, T, k, (hh, wh), no_ground=True)
    return hits, SurfaceShading.of(world, hits, 2.0 / float(cam.K[0, 0]), lit_fraction)


def _mirror_radiance(geo: _FrameGeometry, lighting, size) -> np.ndarray:
    """Radiance of the mirror view under ``lighting`` at full size, blurred by the wet road's
    micro-roughness: more along the view (vertically in the image) than across it, which is
    what stretches real reflections of lamps into streaks."""
    import cv2

    h, w = size
    hits, shading = geo.mirror
    dry = dataclasses.replace(lighting, wet=0.0, pixel_angle=lighting.pixel_angle * 2)
    rad = radiance(geo.world, hits, dry, shading=shading)[::-1]
    rad = cv2.GaussianBlur(np.ascontiguousarray(rad), (0, 0), sigmaX=0.8, sigmaY=2.5)
    return cv2.resize(rad, (w, h), interpolation=cv2.INTER_LINEAR)


def _shade_and_expose(scene: Scene, cam: CameraModel, t_us: int, frame_key: int, geo: _FrameGeometry,
                      smap) -> np.ndarray:
    h, w = cam.size
    lighting = dataclasses.replace(scene.lighting, pixel_angle=1.0 / float(cam.K[0, 0]))
    reflection = _mirror_radiance(geo, lighting, cam.size) if lighting.wet > 0 else None
    rad = radiance(geo.world, geo.hits, lighting, ego_pose=geo.T_we, smap=smap, reflection=reflection,
                   shading=geo.shading)
    rng = np.random.default_rng([scene.seed, scene.index, CHANNELS.index(cam.channel), int(frame_key), 0xF7A3E])
    exposure, gain = cond.auto_exposure(rad, scene.sensor)
    rad = cond.motion_blur(rad, geo.flow_per_s * np.float32(exposure))
    if lighting.raining:
        v_cam = geo.T_wc[:3, :3].T @ geo.v_ego
        drop_radiance = float(np.mean(rad[: h // 2]))
        rad = cond.rain_streaks(rad, rng, cam.K, lighting.rain_rate, exposure, v_cam, drop_radiance)
        rad = cond.apply_lens_weather(rad, scene.weather[cam.channel], (t_us - scene.t0_us) * 1e-6)
    return cond.expose(rad, exposure, gain, scene.sensor, rng, lighting.glare_fraction)


def render_image(scene: Scene, cam: CameraModel, t_us: int, frame_key: int, smap=None) -> np.ndarray:
    """Render camera ``cam`` of ``scene`` at absolute time ``t_us``: ``(H, W, 3)`` uint8 RGB.

    The image is exposed around ``t_us`` (the pose used is exactly the ground-truth pose at
    ``t_us``); motion blur integrates the motion over the exposure. ``frame_key`` seeds the
    frame's sensor noise and rain drops (deterministic per scene, camera and frame).
    """
    return render_route_frame([scene], cam, t_us, frame_key, [smap])[0]


def render_route_frame(scenes, cam: CameraModel, t_us: int, frame_key: int, smaps=None) -> list:
    """Camera ``cam`` at ``t_us`` in each of ``scenes`` (renders of one route under different
    conditions: same world, poses and timing), tracing the frame and shading its materials once.
    ``smaps``: each scene's sun shadow raster (or None). Returns one uint8 image per scene, each
    identical to :func:`render_image` of that scene alone."""
    scenes = list(scenes)
    smaps = [None] * len(scenes) if smaps is None else list(smaps)
    first = scenes[0]
    for sc in scenes[1:]:
        if sc.route_index != first.route_index or sc.seed != first.seed or sc.t0_us != first.t0_us:
            raise ValueError("render_route_frame: the scenes must be renders of one route")
    geo = _frame_geometry(first, cam, t_us, wet=any(sc.lighting.wet > 0 for sc in scenes),
                          raining=any(sc.lighting.raining for sc in scenes))
    return [_shade_and_expose(sc, cam, t_us, frame_key, geo, sm) for sc, sm in zip(scenes, smaps)]
