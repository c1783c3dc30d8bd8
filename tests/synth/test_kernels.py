"""The renderer's compiled kernels against independent references: ray casting against a brute-force
3-D slab test of every ray with every box, value noise / fBm against a pure-Python hash, box pulses
against numerical integration, materials against the street cross-section and the facade layout,
and determinism (repeat calls and a second process)."""

from __future__ import annotations

import dataclasses
import hashlib
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vobench.synth.raycast import SurfaceHits, trace
from vobench.synth.shading import materials
from vobench.synth.textures import _value_noise, box_pulse, fbm
from vobench.synth.world import World

ROOT = Path(__file__).resolve().parents[2]


def _world(rng, n=8) -> World:
    """``n`` boxes with disjoint footprints around the origin (some floating, like lamp heads)."""
    boxes = []
    while len(boxes) < n:
        x0, y0 = rng.uniform(-40, 40, 2)
        w, d = rng.uniform(1, 12, 2)
        fp = np.array([x0, y0, x0 + w, y0 + d])
        if fp[0] < 5 and fp[2] > -5 and fp[1] < 5 and fp[3] > -5:
            continue  # keep the camera's surroundings open
        if any(fp[0] < b[3] + 0.5 and fp[2] > b[0] - 0.5 and fp[1] < b[4] + 0.5 and fp[3] > b[1] - 0.5 for b in boxes):
            continue
        z0 = 0.0 if rng.random() < 0.7 else float(rng.uniform(2.0, 5.0))
        boxes.append([fp[0], fp[1], z0, fp[2], fp[3], z0 + float(rng.uniform(0.3, 15.0))])
    k = len(boxes)
    return World(boxes=np.array(boxes), kind=np.zeros(k, np.int64), albedo=np.full((k, 3), 0.5, np.float32),
                 facade=np.zeros((k, 4), np.float32), box_seed=np.arange(1, k + 1, dtype=np.uint32),
                 streets=np.zeros((0, 4)), crossings=np.zeros((0, 2)), lamps=np.zeros((0, 3)), seed=5)


def _camera(rng):
    """A pose ``T_world_cam`` at 1.5 m with a random yaw and a few degrees of pitch and roll, and K."""
    yaw, pitch, roll = rng.uniform(-np.pi, np.pi), rng.uniform(-4, 4), rng.uniform(-3, 3)
    level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera x, y, z in a yaw-0 world
    R = (Rotation.from_euler("z", yaw).as_matrix() @ level
         @ Rotation.from_euler("xz", [pitch, roll], degrees=True).as_matrix())
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [*rng.uniform(-3, 3, 2), 1.5]
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 19.5], [0, 0, 1]])
    return T, K, (40, 64)


def _brute_force(world: World, centre, rays, no_ground=False):
    """Nearest hit of every ray with every box (3-D slab test) and the ground: (code, t)."""
    o, d = centre[None, None, :], rays[:, None, :]
    lo, hi = world.boxes[None, :, :3], world.boxes[None, :, 3:]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    near, far = np.minimum(t1, t2), np.maximum(t1, t2)
    t_in, t_out = near.max(2), far.min(2)
    hit = (t_in <= t_out) & (t_in > 0)
    t_box = np.where(hit, t_in, np.inf)
    k = np.argmin(t_box, 1)
    t = t_box[np.arange(len(k)), k]
    code = np.where(np.isfinite(t), 1 + 3 * k + np.argmax(near[np.arange(len(k)), k], 1), -1)
    with np.errstate(divide="ignore"):
        t_ground = np.where(rays[:, 2] < 0, -centre[2] / rays[:, 2], np.inf)
    ground = (t_ground < t) & ~no_ground
    return np.where(ground, 0, code), np.where(ground, t_ground, t)


@pytest.mark.parametrize("no_ground", [False, True])
def test_trace_is_the_nearest_hit_of_every_ray(no_ground):
    rng = np.random.default_rng(11)
    n_box = 0  # box pixels checked against the exact intersection
    for _ in range(6):
        world = _world(rng)
        T, K, size = _camera(rng)
        hits = trace(world, T, K, size, no_ground=no_ground)
        code, t = _brute_force(world, T[:3, 3], hits.rays, no_ground)
        h, w = size
        # the rays are the pixels' own (camera z = 1)
        uv = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 2)
        cam = hits.rays @ T[:3, :3]
        assert np.allclose(cam[:, 2], 1.0) and np.allclose(cam[:, :2] * 40.0 + [31.5, 19.5], uv)
        same = hits.surface == code
        assert same.mean() > 0.97
        # where they agree, the depth is that of the exact intersection
        fin = same & np.isfinite(t)
        n_box += int(np.sum(fin & (code > 0)))
        assert np.allclose(hits.depth[fin], t[fin], rtol=1e-9, atol=0)
        assert np.allclose(hits.points[fin], T[:3, 3] + hits.rays[fin] * t[fin, None], rtol=1e-9, atol=1e-9)
        # a disagreement is a silhouette pixel (the level grid's nearest-neighbour lookup, ~1 px): a
        # neighbour of it sees the object (sky, ground, box) trace says it sees
        obj = lambda c: np.where(c > 0, (c - 1) // 3 + 1, c).reshape(h, w)  # noqa: E731
        ref_obj, got_obj = obj(code), obj(hits.surface)
        u, v = np.meshgrid(np.arange(-1, w + 1), np.arange(-1, h + 1))  # one pixel beyond the image too
        rays_pad = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ np.linalg.inv(K).T @ T[:3, :3].T
        code_pad = _brute_force(world, T[:3, 3], rays_pad, no_ground)[0]
        pad = np.where(code_pad > 0, (code_pad - 1) // 3 + 1, code_pad).reshape(h + 2, w + 2)
        for r, c in zip(*np.nonzero(ref_obj != got_obj)):
            assert got_obj[r, c] in pad[r:r + 3, c:c + 3], (r, c)
        # every hit point lies on its surface's plane and the normal faces the camera
        solid = hits.surface >= 0
        assert np.all(hits.depth[solid] > 0) and np.all(np.isinf(hits.depth[~solid]))
        ground = hits.surface == 0
        assert np.allclose(hits.points[ground, 2], 0, atol=1e-9) and np.all(hits.normals[ground] == [0, 0, 1])
        assert np.all(np.sum(hits.normals * hits.rays, 1) < 0)
    assert n_box > 1000


def _py_hash(ix: int, iy: int, seed: int) -> float:
    """The lattice hash in plain Python integers (murmur finaliser on 32 bits)."""
    m = 0xFFFFFFFF
    h = ((ix & m) * 0x8DA6B343 & m) ^ ((iy & m) * 0xD8163841 & m) ^ (seed & m)
    h ^= h >> 16
    h = h * 0x7FEB352D & m
    h ^= h >> 15
    h = h * 0x846CA68B & m
    h ^= h >> 16
    return (h >> 8) / float(1 << 24)


def _py_value_noise(x: float, y: float, seed: int) -> float:
    ix, iy = int(np.floor(x)), int(np.floor(y))
    tx, ty = x - ix, y - iy
    sx, sy = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
    a, b = _py_hash(ix, iy, seed), _py_hash(ix + 1, iy, seed)
    c, d = _py_hash(ix, iy + 1, seed), _py_hash(ix + 1, iy + 1, seed)
    return (a * (1 - sx) + b * sx) * (1 - sy) + (c * (1 - sx) + d * sx) * sy


def test_value_noise_and_fbm_match_a_pure_python_reference():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-3000, 3000, (2, 300))
    x[:20] = np.round(x[:20])  # lattice points: the noise is the hash there
    fp = 10.0 ** rng.uniform(-3, 0.7, 300)
    ref = np.array([_py_value_noise(a, b, 77) for a, b in zip(x, y)])
    assert np.abs(_value_noise(x, y, 77) - ref).max() < 2e-6
    octaves, base, seed = 4, 2.0, 2**31 + 12345  # seeds wrap to 32 bits
    out64 = fbm(x, y, fp, seed, base, octaves)
    out32 = fbm(x.astype(np.float32), y.astype(np.float32), fp.astype(np.float32), seed, base, octaves)
    ref_fbm = np.zeros(300)
    for k in range(octaves):
        wl, amp = base / 2**k, 0.5**k
        fade = np.clip((wl / fp - 2.0) * 0.5, 0, 1)
        n = np.array([_py_value_noise(a / wl, b / wl, seed + 7919 * k) for a, b in zip(x, y)])
        ref_fbm += amp * (0.5 + fade * (n - 0.5))
    ref_fbm /= sum(0.5**k for k in range(octaves))
    assert out64.dtype == np.float32 and out64.shape == (300,)
    assert np.abs(out64 - ref_fbm).max() < 2e-6
    assert np.abs(out32 - ref_fbm).max() < 2e-3  # float32 coordinates of +-3 km: ~0.2 mm lattice error
    # broadcasting of a scalar footprint; a footprint beyond every octave gives the mean
    assert np.array_equal(fbm(x, y, 1e3, 5, base, octaves), np.full(300, 0.5, np.float32))
    assert fbm(x.reshape(20, 15), y.reshape(20, 15), 0.01, seed, base, octaves).shape == (20, 15)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_box_pulse_is_the_filtered_coverage(dtype):
    rng = np.random.default_rng(4)
    x = rng.uniform(-50, 50, 200).astype(dtype)
    width = rng.uniform(0.01, 3.0, 200).astype(np.float32)
    period, start, length = 0.9, 0.2, 0.3
    got = box_pulse(x, width, period, start, length)
    s = (np.arange(20000) + 0.5) / 20000 - 0.5  # midpoint rule over the filter
    u = x[:, None].astype(np.float64) + s[None, :] * width[:, None]
    ref = (np.mod(u - start, period) < length).mean(1)
    assert got.dtype == np.float32
    assert np.abs(got - ref).max() < 2e-3
    assert np.abs(box_pulse(x, 50.0, period, start, length) - length / period).max() < 0.01


_DIGEST = """
import dataclasses, hashlib, sys
from vobench.synth.scene import make_scene
from vobench.synth.raycast import SurfaceHits, trace
from vobench.synth.shading import materials
from vobench.synth.shading import materials, view_geometry
def digest():
    h = hashlib.sha256()
    for i, cond in enumerate(("day", "rain", "night")):
        sc = make_scene(1, i, cond, 12, (36, 64))
        cam = sc.rig[i]
        lighting = dataclasses.replace(sc.lighting, pixel_angle=1.0 / float(cam.K[0, 0]))
        hits = trace(sc.world, sc.ego_poses_us([int(sc.camera_us[cam.channel][5])])[0] @ cam.T_ego_cam, cam.K, cam.size)
        geo = view_geometry(hits, lighting)
        mat = materials(sc.world, hits, lighting, geo[3])
        for a in (hits.surface, hits.depth, hits.points, hits.normals, *geo, mat.albedo, mat.emission, mat.glass,
                  mat.road, mat.kind):
            h.update(a.tobytes())
    return h.hexdigest()
if __name__ == "__main__":
    print(digest())
"""


def test_geometry_and_materials_are_deterministic_across_calls_and_processes(tmp_path):
    script = tmp_path / "digest.py"
    script.write_text(_DIGEST)
    ns: dict = {}
    exec(compile(_DIGEST, str(script), "exec"), ns)
    first = ns["digest"]()
    assert ns["digest"]() == first
    other = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=ROOT,
                           env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, check=True)
    assert other.stdout.strip() == first
    assert hashlib.sha256(b"").hexdigest() != first


def _hits(points, surface) -> SurfaceHits:
    n = len(surface)
    return SurfaceHits(np.asarray(surface, np.int32), np.ones(n), np.asarray(points, np.float64), np.ones((n, 3)),
                       np.zeros((n, 3), np.float32), np.zeros(3), (1, n))


def test_ground_materials_follow_the_street_cross_section():
    """One street along x at y = 0 (no crossings): paint where the markings are, asphalt between them,
    grey paving on the pavement, tinted dirt beyond; wet ground is the dry albedo darkened."""
    world = dataclasses.replace(_world(np.random.default_rng(2), n=1), streets=np.array([[0.0, 0.0, -100.0, 100.0]]))
    cases = {  # name: (along, lateral) in m
        "dash": (1.5, 3.5), "gap": (6.0, 3.5), "centre": (40.0, 0.17), "edge": (20.0, -6.9), "lane": (30.0, 1.8),
        "pavement": (10.0, 11.0), "dirt": (10.0, 30.0), "beyond the street's end": (130.0, 1.8)}
    pts = np.array([[a, lat, 0.0] for a, lat in cases.values()])
    dry = SimpleNamespace(wet=0.0, window_lit_fraction=0.0)
    mat = materials(world, _hits(pts, np.zeros(len(pts))), dry, np.full(len(pts), 0.004))
    alb = dict(zip(cases, mat.albedo))
    road = dict(zip(cases, mat.road))
    assert [road[k] for k in cases] == [True] * 5 + [False] * 3
    for k in ("dash", "edge"):  # white paint (0.62, 0.62, 0.6), worn: x 0.75 .. 1
        assert np.all((alb[k] >= 0.6 * 0.75 - 1e-6) & (alb[k] <= 0.62 + 1e-6)) and alb[k][0] > alb[k][2], k
    assert alb["centre"][0] > alb["centre"][1] > 3 * alb["centre"][2]  # yellow
    for k in ("gap", "lane"):
        assert np.all(alb[k] < 0.2) and np.ptp(alb[k]) == 0, k  # grey asphalt
    assert 0.1 < alb["pavement"][0] < 0.5 and np.ptp(alb["pavement"]) == 0
    for k in ("dirt", "beyond the street's end"):
        assert np.allclose(alb[k] / alb[k][1], [0.9, 1.0, 0.7], rtol=1e-5), k
    assert np.all(mat.kind == -1) and np.all(mat.glass == 0) and np.all(mat.emission == 0)
    wet = materials(world, _hits(pts, np.zeros(len(pts))), SimpleNamespace(wet=1.0, window_lit_fraction=0.0),
                    np.full(len(pts), 0.004))
    assert np.allclose(wet.albedo, mat.albedo * 0.55, rtol=1e-6)


def test_facade_materials_windows_glass_and_lit_windows():
    """A building wall with windows: glass only on window panes, emission only on lit panes, none on a
    blank wall or the sky; the roof is flat grey; texture filtering tends to the mean far away."""
    world = dataclasses.replace(_world(np.random.default_rng(2), n=1),
                                boxes=np.array([[0.0, 0.0, 0.0, 30.0, 20.0, 25.0]]),
                                facade=np.array([[3.0, 3.0, 0.5, 0.5]], np.float32))
    b = world.boxes[0]
    h = np.linspace(b[1] + 0.2, b[4] - 0.2, 60)
    z = np.linspace(3.2, 24.0, 40)  # above the shopfront floor
    hh, zz = np.meshgrid(h, z)
    wall = np.column_stack([np.full(hh.size, b[0]), hh.ravel(), zz.ravel()])  # x = x0: face 0
    pts = np.vstack([wall, [[b[0] + 0.5, b[1] + 0.5, b[5]], [0.0, 0.0, 100.0]]])
    surface = np.array([1] * len(wall) + [3, -1])
    lit = SimpleNamespace(wet=0.0, window_lit_fraction=1.0)
    fp = np.full(len(pts), 0.005)
    mat = materials(world, _hits(pts, surface), lit, fp)
    glass, emission = mat.glass[:-2], mat.emission[:-2]
    assert 0.15 < np.mean(glass > 0.5) < 0.5  # window panes: 0.5 x 0.5 of each cell, less the mullions
    assert np.all(emission[glass == 0] == 0) and np.all(emission[glass > 0.5].max(1) > 0)
    assert np.all(mat.albedo[-2] == np.float32(0.18)) and np.all(mat.albedo[-1] == 0) and mat.kind[-1] == -1
    assert np.all(mat.kind[:-1] == world.kind[0])
    unlit = materials(world, _hits(pts, surface), SimpleNamespace(wet=0.0, window_lit_fraction=0.0), fp)
    assert np.all(unlit.emission == 0) and np.array_equal(unlit.albedo, mat.albedo)
    blank = dataclasses.replace(world, facade=np.array([[3.2, 0.0, 0.0, 0.0]], np.float32))
    assert np.all(materials(blank, _hits(pts, surface), lit, fp).glass == 0)
    far = materials(world, _hits(pts, surface), lit, np.full(len(pts), 50.0))  # a footprint of many windows
    assert np.ptp(far.glass[:-2]) < 0.05 and abs(far.glass[:-2].mean() - glass.mean()) < 0.1


def test_dry_materials_relit_equal_the_materials_of_each_condition():
    from vobench.synth.scene import make_scene
    from vobench.synth.shading import materials_under, view_geometry

    sc = make_scene(2, 0, "day", 12, (36, 64))
    cam = sc.rig[0]
    lighting = dataclasses.replace(sc.lighting, pixel_angle=1.0 / float(cam.K[0, 0]))
    hits = trace(sc.world, sc.ego_poses_us([int(sc.camera_us[cam.channel][3])])[0] @ cam.T_ego_cam, cam.K, cam.size)
    fp = view_geometry(hits, lighting)[3]
    dry = materials(sc.world, hits, dataclasses.replace(lighting, wet=0.0, window_lit_fraction=0.0), fp)
    assert np.all(dry.emission == 0) and np.any(dry.window_emission > 0)
    for wet, lit in ((0.8, 0.0), (0.0, 0.3), (0.5, 0.9)):
        cond = dataclasses.replace(lighting, wet=wet, window_lit_fraction=lit)
        direct, relit = materials(sc.world, hits, cond, fp), materials_under(dry, cond)
        for f in ("albedo", "emission", "glass", "road", "kind"):
            assert np.array_equal(getattr(direct, f), getattr(relit, f)), (wet, lit, f)
        assert (np.any(relit.emission > 0) == (lit > 0)) and (np.any(relit.albedo != dry.albedo) == (wet > 0))
    with pytest.raises(ValueError, match="dry Materials"):
        materials_under(materials(sc.world, hits, dataclasses.replace(lighting, wet=0.5), fp), lighting)
