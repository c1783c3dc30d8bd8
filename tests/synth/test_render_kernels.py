"""The light transport's and the camera's compiled kernels against the numpy formulas they replaced,
bit for bit on random inputs: numpy's float32 normals (values and generator state), the image flow,
motion blur, the glare's halo, the tone curve, fBm over arrays, the traffic's overlap test; and the
per-frame terms a route shares between conditions do not depend on the condition."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from numba import njit
from scipy.spatial.transform import Rotation

from vobench.synth import conditions as cond
from vobench.synth.flow import _fma, image_flow, project
from vobench.synth.lighting import SurfaceShading, radiance
from vobench.synth.randn import standard_normal_f32
from vobench.synth.raycast import trace
from vobench.synth.scene import make_scene
from vobench.synth.textures import _fbm_s, fbm
from vobench.synth.world import _overlaps


def _bits_equal(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a.view(np.uint8), b.view(np.uint8))


@pytest.mark.parametrize("before", ["fresh", "half word buffered", "after normals"])
def test_standard_normal_f32_is_numpys_draws_and_leaves_the_same_state(before):
    for seed in range(3):
        for n in (1, 2, 3, 1000, 172_800, 1_000_001):
            ours, numpys = np.random.default_rng([seed, n]), np.random.default_rng([seed, n])
            for rng in (ours, numpys):
                if before == "half word buffered":
                    rng.random(dtype=np.float32)  # uses half a 64-bit word, keeps the other half
                elif before == "after normals":
                    rng.standard_normal(5, dtype=np.float32)
                    rng.random()
            got, want = standard_normal_f32(ours, n), numpys.standard_normal(n, dtype=np.float32)
            assert _bits_equal(got, want), (seed, n)
            assert ours.bit_generator.state == numpys.bit_generator.state, (seed, n)
            assert _bits_equal(ours.standard_normal(9, dtype=np.float32), numpys.standard_normal(9, dtype=np.float32))


def test_standard_normal_f32_covers_the_ziggurat_tail_and_other_generators():
    # 2e7 values: ~2e5 rejected first words, ~2e4 of them in the tail beyond r (log1p path)
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    got, want = standard_normal_f32(a, 20_000_000), b.standard_normal(20_000_000, dtype=np.float32)
    assert _bits_equal(got, want) and np.abs(want).max() > 3.6541528853610088  # beyond r: the tail was drawn
    other = np.random.Generator(np.random.MT19937(3))  # not PCG64: numpy draws them itself
    assert _bits_equal(standard_normal_f32(other, 100),
                       np.random.Generator(np.random.MT19937(3)).standard_normal(100, dtype=np.float32))


@njit
def _fma_chain(p, r, out):
    for i in range(p.shape[0]):
        for j in range(3):
            out[i, j] = _fma(p[i, 2], r[j, 2], _fma(p[i, 1], r[j, 1], p[i, 0] * r[j, 0]))


def test_image_flow_is_the_numpy_projection_of_the_shifted_points():
    rng = np.random.default_rng(4)
    probe, R = rng.normal(size=(1000, 3)) * 50, Rotation.random(random_state=1).as_matrix()
    chain = np.empty_like(probe)
    _fma_chain(probe, R, chain)
    if not _bits_equal(probe @ R.T, chain):
        pytest.skip("numpy's matmul here does not round as fused multiply-add chains (the flow kernel's model)")
    for trial in range(12):
        n = int(rng.integers(1, 20_000))
        points = rng.normal(size=(n, 3)) * rng.uniform(1, 300)
        surface = rng.integers(-1, 31, n).astype(np.int32)
        velocity = None if trial % 3 == 0 else rng.normal(size=(10, 2)) * 10 * (rng.random((10, 1)) < 0.5)
        poses = np.tile(np.eye(4), (2, 1, 1))
        for p in poses:
            p[:3, :3], p[:3, 3] = Rotation.random(random_state=trial).as_matrix(), rng.normal(size=3) * 100
        K = np.array([[rng.uniform(100, 300), 0, 160], [0, rng.uniform(100, 300), 90], [0, 0, 1]])
        shift = np.zeros_like(points)
        if velocity is not None:
            on_box = surface > 0
            shift[on_box, :2] = velocity[(surface[on_box] - 1) // 3] * 0.005
        want = ((project(points + shift, poses[1], K) - project(points - shift, poses[0], K)) / 0.01).astype(np.float32)
        assert _bits_equal(image_flow(points, surface, velocity, 0.005, poses, K), want), trial


def _motion_blur_numpy(img, flow):
    """The numpy motion blur that :func:`cond.motion_blur` replaced."""
    mag = float(np.percentile(np.linalg.norm(flow, axis=2), 99))
    steps = int(np.clip(np.ceil(mag * 1.5), 1, 12))
    if steps <= 1:
        return img
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    acc = np.zeros_like(img)
    for f in np.linspace(-0.5, 0.5, steps, dtype=np.float32):
        acc += cv2.remap(img, xx + f * flow[..., 0], yy + f * flow[..., 1], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    return acc / steps


def test_motion_blur_is_the_numpy_formula():
    rng = np.random.default_rng(5)
    img = rng.random((36, 64, 3)).astype(np.float32)
    for scale in (0.0, 0.2, 0.66, 0.7, 1.5, 4.0, 30.0):  # one sample up to 12
        flow = (rng.normal(size=(36, 64, 2)) * scale).astype(np.float32)
        assert _bits_equal(cond.motion_blur(img, flow), _motion_blur_numpy(img, flow)), scale


def test_glare_is_the_numpy_mix_of_its_layers():
    rng = np.random.default_rng(6)
    rad = (rng.random((45, 80, 3)) ** 6 * 50).astype(np.float32)
    fraction = 0.05
    h, w = rad.shape[:2]
    r0, halo = cond._GLARE_R0 * w / 320.0, np.zeros_like(rad)
    for weight, sigma in zip(cond._GLARE_WEIGHTS_F32, cond._GLARE_SIGMAS):
        sig = sigma * r0
        scale = int(max(1, min(sig // 2, min(h, w) // 8)))
        if scale > 1:
            small = cv2.resize(rad, (max(w // scale, 2), max(h // scale, 2)), interpolation=cv2.INTER_AREA)
            small = cv2.GaussianBlur(small, (0, 0), sig / scale, borderType=cv2.BORDER_REFLECT)
            layer = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
        else:
            layer = cv2.GaussianBlur(rad, (0, 0), sig, borderType=cv2.BORDER_REFLECT)
        halo += weight * layer
    assert _bits_equal(cond.glare(rad, fraction), rad * np.float32(1 - fraction) + halo * np.float32(fraction))


def test_tone_curve_is_the_numpy_formula():
    rng = np.random.default_rng(7)
    for black in (0.002, 0.0074, 0.008):
        knee = np.float32(black) + np.float32(1 - black) * np.float32(0.0031308)
        for img in (rng.random((40, 60, 3)).astype(np.float32), np.linspace(-0.1, 1.2, 50_001, dtype=np.float32),
                    knee + np.arange(-500, 500, dtype=np.float32) * np.float32(1e-9)):
            x = np.clip((img - black) / (1 - black), 0, 1)
            want = np.clip(np.round(cond._srgb(x) * 255.0), 0, 255).astype(np.uint8)
            assert _bits_equal(cond._tone_curve(img, black), want), black


@njit
def _fbm_per_sample(x, y, fp, seed, base, octaves, out):
    for i in range(x.shape[0]):
        out[i] = _fbm_s(x[i], y[i], fp[i], seed, base, octaves)


def test_fbm_over_arrays_is_the_per_sample_fbm():
    rng = np.random.default_rng(8)
    x, y = (rng.uniform(-300, 300, (2, 20_000))).astype(np.float32)
    fp = (rng.random(20_000) ** 3 * 4).astype(np.float32)
    fp[:50], fp[50:60] = 0.0, np.nan
    for seed, base, octaves in ((11, 0.6, 4), (23, 1.5, 3), (-15, 9.0, 2), (2**40 + 5, 6.0, 1)):
        want = np.empty(x.shape, np.float32)
        _fbm_per_sample(x, y, fp, seed, base, octaves, want)
        assert _bits_equal(fbm(x, y, fp, seed, base, octaves), want), (seed, base)


def test_traffic_is_kept_clear_as_the_numpy_overlap_test_keeps_it():
    sc = make_scene(0, 1, "day", 121, (90, 160))
    world, dropped = sc.world, 0
    for t in np.linspace(0.0, 10.0, 120):
        ego = sc.route.poses_at([t])[0][:2, 3]
        fps, _ = world.traffic.footprints(t)
        keep = np.ones(len(fps), bool)
        for i, fp in enumerate(fps):  # the loop World.at replaced
            keep[i] = not (_overlaps(fp, world.boxes[:, [0, 1, 3, 4]], margin=0.3)
                           or _overlaps(fp, [[ego[0] - 5.0, ego[1] - 5.0, ego[0] + 5.0, ego[1] + 5.0]])
                           or _overlaps(fp, fps[:i][keep[:i]], margin=0.3))
        cars = world.at(t, ego_xy=ego).boxes[len(world.boxes):]
        assert np.array_equal(cars[:, [0, 1, 3, 4]], fps[keep]), t
        dropped += int((~keep).sum())
    assert dropped > 0  # some cars were left out: the test saw both outcomes


def test_shared_shading_terms_do_not_depend_on_the_condition():
    """A frame's radiance under each condition is the same whether its SurfaceShading was already
    used for other conditions (the terms it keeps, computed under them) or is fresh."""
    scenes = [make_scene(0, 0, c, 13, (48, 80), index=i) for i, c in enumerate(("day", "rain", "night"))]
    cam = scenes[0].rig[0]
    t = int(scenes[0].camera_us[cam.channel][6])
    T_we = scenes[0].ego_poses_us([t])[0]
    world = scenes[0].world_at(t)
    hits = trace(world, T_we @ cam.T_ego_cam, cam.K, cam.size)
    shared = SurfaceShading.of(world, hits, 1.0 / float(cam.K[0, 0]), scenes[0].lit_fraction)
    for sc in scenes[::-1] + scenes:
        lighting = dataclasses.replace(sc.lighting, pixel_angle=1.0 / float(cam.K[0, 0]))
        fresh = SurfaceShading.of(world, hits, 1.0 / float(cam.K[0, 0]), sc.lit_fraction)
        assert _bits_equal(radiance(world, hits, lighting, ego_pose=T_we, shading=shared),
                           radiance(world, hits, lighting, ego_pose=T_we, shading=fresh)), sc.condition
    assert {"fresnel", "solid", "puddle"} <= set(shared._memo)
