"""Synthetic world v2: paired renders of a route, nuScenes camera geometry, physical photometry,
traffic."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vobench.synth import DEFAULTS, build_scene, generate
from vobench.synth import conditions as cond
from vobench.synth.lighting import low_beam_intensity
from vobench.synth.rig import _REAL_HW, _REAL_RIG, camera_rig
from vobench.synth.scene import make_scene, render_image, render_route_frame

PAIRED = dict(routes=1, frames=8, size=(36, 64), conditions=("day", "rain", "night"), seed=3)
REAL_CALIB = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "nuscenes" / "scene-0061-first-sample"


@pytest.fixture(scope="module")
def paired(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("paired") / "ds", workers=1, progress=False, **PAIRED)


def _read(root, table):
    return json.loads((root / "v1.0-synth" / f"{table}.json").read_text())


def test_paired_renders_differ_only_in_what_the_condition_changes(paired):
    from vobench.data.nuscenes import NuScenes

    ds = NuScenes(paired)
    names = sorted(s["name"] for s in _read(paired, "scene"))
    assert len(names) == 3
    seqs = [ds.sequence(n) for n in names]
    assert [s.condition for s in seqs] == ["day", "rain", "night"]
    assert len({s.flags["route"] for s in seqs}) == 1  # the pairing key the condition-effect table uses
    ref = seqs[0]
    for other in seqs[1:]:
        for ch, stream in ref.cameras.items():
            o = other.cameras[ch]
            assert np.array_equal(stream.timestamps, o.timestamps)  # same camera clock
            assert np.abs(stream.ego_poses.poses - o.ego_poses.poses).max() < 1e-12  # same ego poses
            assert np.abs(stream.camera_trajectory().poses - o.camera_trajectory().poses).max() < 1e-12
            a = np.asarray(stream.image(3), np.float32)
            b = np.asarray(o.image(3), np.float32)
            assert np.abs(a - b).mean() > 2.0  # ... and different pixels
    gts = [np.loadtxt(paired / "ground_truth" / f"{n}.txt") for n in names]
    assert all(np.array_equal(gts[0], g) for g in gts[1:])
    splits = json.loads((paired / "v1.0-synth" / "vobench_splits.json").read_text())
    assert sum(len(v) for v in splits.values()) == 3 and max(len(v) for v in splits.values()) == 3


def test_scene_draws_do_not_depend_on_the_other_conditions():
    a = make_scene(5, 4, "rain", 8, (36, 64))
    b = build_scene(5, 4 * 3 + 1, ("day", "rain", "night"), 8, (36, 64))
    assert b.condition == "rain" and b.route_index == 4
    assert np.array_equal(a.world.boxes, b.world.boxes) and a.t0_us == b.t0_us
    assert all(np.array_equal(a.camera_us[c], b.camera_us[c]) for c in a.camera_us)
    import dataclasses

    for f in dataclasses.fields(a.lighting):
        assert np.array_equal(getattr(a.lighting, f.name), getattr(b.lighting, f.name)), f.name


def test_route_frame_renders_equal_the_single_scene_renders():
    scenes = [make_scene(2, 1, c, 8, (36, 64), index=i) for i, c in enumerate(("day", "rain", "night"))]
    cam = scenes[0].rig[1]
    t = int(scenes[0].camera_us[cam.channel][4])
    together = render_route_frame(scenes, cam, t, 4)
    for sc, img in zip(scenes, together):
        assert np.array_equal(img, render_image(sc, cam, t, 4))
    with pytest.raises(ValueError, match="one route"):
        render_route_frame([scenes[0], make_scene(2, 2, "day", 8, (36, 64))], cam, t, 4)


def test_default_intrinsics_are_the_nuscenes_ones_scaled():
    h, w = DEFAULTS["size"]
    assert w / h == pytest.approx(16 / 9) and h >= 180
    s = h / _REAL_HW[0]
    assert w / _REAL_HW[1] == pytest.approx(s)
    real = {}
    if (REAL_CALIB / "v1.0-test" / "calibrated_sensor.json").is_file():  # the real records, where present
        sensors = {r["token"]: r["channel"] for r in json.loads((REAL_CALIB / "v1.0-test" / "sensor.json").read_text())}
        for r in json.loads((REAL_CALIB / "v1.0-test" / "calibrated_sensor.json").read_text()):
            if sensors.get(r["sensor_token"], "").startswith("CAM"):
                real[sensors[r["sensor_token"]]] = (np.array(r["camera_intrinsic"]), np.array(r["translation"]),
                                                    np.array(r["rotation"]))
    for cam in camera_rig((h, w)):
        _t, _q, (f, cx, cy) = _REAL_RIG[cam.channel]
        K_real = real[cam.channel][0] if cam.channel in real else np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
        # resizing by s maps pixel centres u -> (u + 0.5) s - 0.5
        expected = np.array([[K_real[0, 0] * s, 0, (K_real[0, 2] + 0.5) * s - 0.5],
                             [0, K_real[1, 1] * s, (K_real[1, 2] + 0.5) * s - 0.5], [0, 0, 1]])
        assert np.allclose(cam.K, expected, rtol=1e-9, atol=1e-9)
        if cam.channel in real:
            assert (np.allclose(cam.translation, real[cam.channel][1])
                    and np.allclose(cam.rotation_wxyz, real[cam.channel][2]))


def test_photometric_constants_are_within_their_cited_ranges():
    rng = np.random.default_rng(0)
    for _ in range(50):
        night = cond.sample_lighting("night", rng)
        wet_night = cond.sample_lighting("night", rng, night_rain=True)
        rain = cond.sample_lighting("rain", rng)
        day = cond.sample_lighting("day", rng)
        # urban sky glow: 0.01-0.3 lux on the ground, 0.001-0.1 cd/m2 overhead
        for n in (night, wet_night):
            assert 0.01 <= n.sky * cond.LUX_PER_UNIT <= 0.5
            assert 0.001 <= float(n.sky_zenith.max()) * cond.CD_M2_PER_UNIT <= 0.1
            assert 1000 <= n.lamp_intensity * cond.LUX_PER_UNIT <= 3000  # street-lamp peak, cd
            assert 8 <= n.emission_scale * cond.CD_M2_PER_UNIT <= 40  # lit windows, cd/m2
            assert n.headlights and n.car_lights and n.sun == 0
        assert not night.raining and wet_night.raining and wet_night.wet > 0
        assert 2000 <= rain.sky * cond.LUX_PER_UNIT <= 20000  # overcast rain, lux
        assert 2.0 <= rain.rain_rate <= 15.0 and rain.fog_distance * 3.912 >= 800  # visibility >= 0.8 km
        assert day.sun * cond.LUX_PER_UNIT == 100000 and not day.raining
    sensor = cond.SensorModel.for_size((180, 320))
    assert sensor.max_exposure == 0.020 and sensor.binning == pytest.approx(25.0)  # nuScenes' 20 ms cap, 5x5 binning


def test_low_beam_has_a_cut_off_and_lights_the_road_like_a_real_one():
    peak, glare = cond.candela(20000.0), cond.candela(400.0)
    above = low_beam_intensity(np.array([-2.0, -0.5, 0.0]), np.zeros(3), peak, glare) * cond.LUX_PER_UNIT
    assert np.all(above <= 625.0)  # ECE B50L-style glare limit above the cut-off
    below = low_beam_intensity(np.array([1.0, 1.5, 3.7]), np.zeros(3), peak, glare) * cond.LUX_PER_UNIT
    assert below[1] == pytest.approx(20000.0, rel=0.01) and below[2] > 10000.0
    # two lamps 0.7 m high light the road 10 m ahead with ~10-30 lux (a low beam), not ~200
    down = np.degrees(np.arctan2(0.7, 10.0))
    e_road = 2 * low_beam_intensity(down, 0.0, 20000.0, 400.0) * (0.7 / np.hypot(0.7, 10.0)) / (10.0**2 + 0.49)
    assert 10.0 <= float(e_road) <= 30.0
    wide = low_beam_intensity(np.full(3, 1.5), np.array([0.0, 10.0, 40.0]), peak, glare)
    assert wide[0] == wide[1] > 10 * wide[2]


def test_night_exposure_stays_within_the_cap_and_lamps_clip_as_points():
    sc = make_scene(4, 0, "night", 8, (90, 160))
    cam = sc.rig[0]
    img = render_image(sc, cam, int(sc.camera_us[cam.channel][3]), 3)
    grey = img.mean(axis=2)
    assert (grey >= 250).mean() <= 0.02  # highlights: point sources clip, not the street
    assert (grey < 20).mean() > 0.2  # unlit surfaces are dark at night


def test_traffic_moves_and_its_boxes_stay_disjoint():
    sc = make_scene(1, 3, "night", 40, (36, 64))
    tr = sc.world.traffic
    assert len(tr.lane_c) > 0 and np.all(np.abs(tr.speed) >= 7.0)
    seen = 0
    for t_us in sc.camera_us["CAM_FRONT"][::6]:
        w = sc.world_at(int(t_us))
        b = w.boxes
        moving = np.flatnonzero(w.moving)
        seen += len(moving)
        for k in moving:  # a moving car overlaps no other box
            others = np.delete(b, k, axis=0)
            overlap = ((b[k, 0] < others[:, 3]) & (b[k, 3] > others[:, 0]) & (b[k, 1] < others[:, 4])
                       & (b[k, 4] > others[:, 1]))
            assert not overlap.any()
        ego = sc.ego_poses_us([int(t_us)])[0][:2, 3]
        centres = (b[moving, :2] + b[moving, 3:5]) / 2
        assert np.all(np.abs(centres - ego).max(axis=1) > 5.0)  # never in the ego's own space
    assert seen > 0
    fp0, vel = tr.footprints(0.0)
    fp1, _ = tr.footprints(0.1)
    wrapped = np.abs(fp1 - fp0).max(axis=1) > 5  # cars that wrapped round a street end
    assert np.allclose((fp1 - fp0)[~wrapped][:, :2], (vel * 0.1)[~wrapped], atol=1e-9)
