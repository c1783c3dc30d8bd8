"""Camera faults (vobench.faults): each fault gives exactly the pixels / timestamps its spec says
on a known image and stream, the same spec and seed give byte-identical input, a malformed spec
is one line and exit 2, a fault never changes the ground truth, results of two specs stay apart."""

from __future__ import annotations

import json
import zlib

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vobench import geometry
from vobench.data.base import CameraStream, Sequence
from vobench.errors import ConfigError
from vobench.faults import CameraMissingError, apply_faults, parse_fault, parse_faults
from vobench.trajectory import Trajectory

H, W = 20, 40
TIMES = np.round(np.arange(11) * 0.1, 10)  # 0.0 .. 1.0 s: frame k is at fraction k / 10
CAMS = ("CAM_FRONT", "CAM_LEFT", "CAM_RIGHT")


def _image(k: int, cam: int) -> np.ndarray:
    """A known RGB image per frame and camera (mid-grey with a gradient, no 0 / 255 values)."""
    v, u = np.mgrid[0:H, 0:W]
    base = 60 + (u * 2 + v * 3 + 7 * k + 11 * cam) % 120
    return np.stack([base, base + 5, base + 10], axis=-1).astype(np.uint8)


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    """A 3-camera sequence of 11 PNG frames at 0.0 .. 1.0 s (lossless: decoded = written)."""
    root = tmp_path_factory.mktemp("fault_images")
    streams = {}
    for c, cam in enumerate(CAMS):
        paths = []
        for k in range(len(TIMES)):
            p = root / f"{cam}_{k:02d}.png"
            cv2.imwrite(str(p), cv2.cvtColor(_image(k, c), cv2.COLOR_RGB2BGR))
            paths.append(str(p))
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", 0.3 * c).as_matrix()
        T[:3, 3] = [1.0, 0.2 * c, 1.5]
        poses = geometry.identity(len(TIMES))
        poses[:, 0, 3] = np.arange(len(TIMES)) * 1.5
        streams[cam] = CameraStream(cam, TIMES + 0.001 * c, tuple(paths),
                                    np.array([[30.0, 0, 20], [0, 30, 10], [0, 0, 1]]),
                                    (H, W), T, Trajectory(poses, TIMES + 0.001 * c))
    return Sequence("seq-known", "nuscenes", streams, "CAM_FRONT")


def _clean(seq, cam, k):
    return seq.cameras[cam].image(k)


def _frames(view, cam):
    s = view.cameras[cam]
    return [s.image(k) for k in range(len(s))]


def test_blackout_zeroes_exactly_the_window_of_the_named_camera(known):
    view = apply_faults(known, parse_faults("blackout:cams=CAM_FRONT:t=0.5-1"))
    for k, img in enumerate(_frames(view, "CAM_FRONT")):
        if TIMES[k] >= 0.5:
            assert not img.any()
        else:
            assert np.array_equal(img, _clean(known, "CAM_FRONT", k))
    for cam in CAMS[1:]:
        assert all(np.array_equal(a, _clean(known, cam, k)) for k, a in enumerate(_frames(view, cam)))
    assert np.array_equal(view.camera().timestamps, known.camera().timestamps)


def test_window_in_seconds_and_the_other_cameras_by_their_own_clocks(known):
    view = apply_faults(known, parse_faults("blackout:t=0.25s-0.45s"))
    for c, cam in enumerate(CAMS):
        t = known.cameras[cam].timestamps - TIMES[0]
        black = [not img.any() for img in _frames(view, cam)]
        assert black == list((t >= 0.25) & (t <= 0.45)), cam  # frames 3, 4 on every camera


def test_frozen_repeats_the_last_frame_before_the_window_with_advancing_stamps(known):
    view = apply_faults(known, parse_faults("frozen:cams=CAM_LEFT:t=0.5-0.8"))
    s = view.cameras["CAM_LEFT"]
    rel = known.cameras["CAM_LEFT"].timestamps - TIMES[0]  # 1 ms after the front camera: frame 8 is at 0.801
    assert list(np.flatnonzero((rel >= 0.5) & (rel <= 0.8))) == [5, 6, 7]
    for k in range(len(TIMES)):
        want = 4 if k in (5, 6, 7) else k
        assert np.array_equal(s.image(k), _clean(known, "CAM_LEFT", want)), k
    assert np.array_equal(s.timestamps, known.cameras["CAM_LEFT"].timestamps)


def test_gaussian_noise_is_the_documented_seeded_draw(known):
    seed, sigma = 7, 9.0
    view = apply_faults(known, parse_faults(f"noise:cams=CAM_RIGHT:sigma={sigma}:t=0-0.2", seed=seed))
    rel = known.cameras["CAM_RIGHT"].timestamps - TIMES[0]  # 2 ms after the front camera: frames 0, 1 inside
    for k in range(len(TIMES)):
        got = view.cameras["CAM_RIGHT"].image(k)
        clean = _clean(known, "CAM_RIGHT", k)
        if rel[k] > 0.2:
            assert np.array_equal(got, clean)
            continue
        # the module's documented draw: SeedSequence([seed, fault index, crc32(sequence), crc32(camera), frame + 1])
        rng = np.random.default_rng(np.random.SeedSequence(
            [seed, 0, zlib.crc32(b"seq-known"), zlib.crc32(b"CAM_RIGHT"), k + 1]))
        want = np.clip(np.rint(clean + rng.normal(0, sigma, clean.shape)), 0, 255).astype(np.uint8)
        assert np.array_equal(got, want)
        diff = got.astype(float) - clean
        assert abs(diff.mean()) < 1.0 and 0.9 * sigma < diff.std() < 1.1 * sigma


def test_salt_and_pepper_sets_a_fraction_p_of_pixels_to_0_or_255(known):
    view = apply_faults(known, parse_faults("saltpepper:cams=CAM_FRONT:p=0.3", seed=1))
    got = np.stack(_frames(view, "CAM_FRONT"))
    clean = np.stack([_clean(known, "CAM_FRONT", k) for k in range(len(TIMES))])
    salt, pepper = (got == 255).all(-1), (got == 0).all(-1)
    changed = (got != clean).any(-1)
    assert np.array_equal(changed, salt | pepper)  # every changed pixel is all-0 or all-255
    assert 0.26 < changed.mean() < 0.34 and 0.12 < salt.mean() < 0.18 and 0.12 < pepper.mean() < 0.18


def test_occluder_covers_exactly_the_disc_of_pixel_centres(known):
    view = apply_faults(known, parse_faults("occluder:cams=CAM_FRONT:r=0.25:x=0.5:y=0.5:value=7"))
    img, clean = view.camera().image(3), _clean(known, "CAM_FRONT", 3)
    for v in range(H):
        for u in range(W):  # centre (u + 0.5, v + 0.5), disc centre (20, 10), radius 0.25 * 20 = 5
            inside = (u + 0.5 - 20) ** 2 + (v + 0.5 - 10) ** 2 <= 25
            assert (img[v, u] == 7).all() if inside else np.array_equal(img[v, u], clean[v, u]), (u, v)
    # the default position is drawn once per sequence and camera: the same blob on every frame
    drawn = apply_faults(known, parse_faults("occluder:cams=CAM_FRONT:value=0"))
    masks = {(drawn.camera().image(k) != _clean(known, "CAM_FRONT", k)).any(-1).tobytes()
             for k in range(len(TIMES))}
    assert len(masks) == 1


def test_flare_is_gain_plus_glow_rounded_and_clipped(known):
    view = apply_faults(known, parse_faults("flare:cams=CAM_LEFT:gain=1.5:glow=0.5:size=0.2:x=0.25:y=0.5"))
    img, clean = view.cameras["CAM_LEFT"].image(0), _clean(known, "CAM_LEFT", 0).astype(float)
    for v, u in ((0, 0), (10, 10), (10, 9), (19, 39), (5, 30)):
        d2 = (u + 0.5 - 10) ** 2 + (v + 0.5 - 10) ** 2
        want = np.clip(np.rint(clean[v, u] * 1.5 + 255 * 0.5 * np.exp(-d2 / (2 * 4.0 ** 2))), 0, 255)
        assert np.array_equal(img[v, u], want.astype(np.uint8)), (u, v)


def test_dropped_frames_remove_round_rate_n_of_the_window(known):
    view = apply_faults(known, parse_faults("drop:cams=CAM_FRONT:rate=0.2", seed=3))
    s, clean = view.camera(), known.camera()
    assert len(s) == 11 - 2  # round(0.2 * 11) = 2 dropped
    kept = np.searchsorted(clean.timestamps, s.timestamps)
    assert np.array_equal(clean.timestamps[kept], s.timestamps)
    for k, src in enumerate(kept):
        assert np.array_equal(s.image(k), _clean(known, "CAM_FRONT", src))
        assert np.array_equal(s.ego_poses.poses[k], clean.ego_poses.poses[src])
    half = apply_faults(known, parse_faults("drop:cams=CAM_FRONT:rate=0.5:t=0.5-1", seed=3)).camera()
    # round(0.5 * 6) of the 6 in [0.5, 1]
    assert set(clean.timestamps[:5]) <= set(half.timestamps) and len(half) == 11 - 3


def test_jitter_moves_stamps_within_bounds_and_restamp_undoes_it(known):
    view = apply_faults(known, parse_faults("jitter:cams=CAM_FRONT:sigma=0.02:t=0.5-1", seed=2))
    s, clean = view.camera(), known.camera()
    d = s.timestamps - clean.timestamps
    assert np.all(d[TIMES < 0.5] == 0) and np.any(d[TIMES >= 0.5] != 0)
    assert np.all(np.abs(d) <= 0.45 * 0.1 + 1e-12) and np.all(np.diff(s.timestamps) > 0)
    assert np.array_equal(s.true_timestamps, clean.timestamps)
    est = Trajectory(geometry.identity(len(s)), s.timestamps)
    assert np.array_equal(view.restamp(est).timestamps, clean.timestamps)
    assert np.array_equal(s.image(7), _clean(known, "CAM_FRONT", 7))  # pixels untouched


def test_missing_camera_is_absent_and_random_k_is_seeded(known):
    view = apply_faults(known, parse_faults("missing:cams=CAM_FRONT"))
    assert "CAM_FRONT" not in view.cameras and view.missing == ("CAM_FRONT",)
    with pytest.raises(CameraMissingError, match="CAM_FRONT is missing"):
        view.camera()
    picks = {seed: apply_faults(known, parse_faults("missing:cams=random:2", seed=seed)).missing for seed in range(8)}
    assert all(len(p) == 2 and set(p) <= set(CAMS) for p in picks.values())
    assert len(set(picks.values())) > 1  # the draw depends on the seed ...
    assert apply_faults(known, parse_faults("missing:cams=random:2", seed=5)).missing == picks[5]  # ... only


def test_extrinsic_rotates_by_the_stated_angle_about_the_camera_axis(known):
    view = apply_faults(known, parse_faults("extrinsic:cams=CAM_LEFT:deg=3:axis=z+extrinsic:cams=CAM_RIGHT:deg=2"))
    for cam, deg in (("CAM_LEFT", 3.0), ("CAM_RIGHT", 2.0)):
        T0, T1 = known.cameras[cam].T_vehicle_camera, view.cameras[cam].T_vehicle_camera
        delta = np.linalg.inv(T0) @ T1  # the change, in the camera frame
        assert np.allclose(T1[:3, 3], T0[:3, 3])
        assert np.isclose(np.rad2deg(np.linalg.norm(Rotation.from_matrix(delta[:3, :3]).as_rotvec())), deg)
    rv = Rotation.from_matrix((np.linalg.inv(known.cameras["CAM_LEFT"].T_vehicle_camera)
                               @ view.cameras["CAM_LEFT"].T_vehicle_camera)[:3, :3]).as_rotvec()
    assert np.allclose(rv[:2], 0.0)
    assert np.array_equal(view.camera().T_vehicle_camera, known.camera().T_vehicle_camera)


def test_same_spec_and_seed_give_byte_identical_input_another_seed_does_not(known):
    spec = ["noise:sigma=20:t=0.2-0.9", "saltpepper:cams=random:1:p=0.1", "occluder:cams=CAM_FRONT",
            "drop:rate=0.3", "jitter:sigma=0.01", "frozen:cams=CAM_LEFT:t=0.6-0.7"]

    def dump(seed):
        view = apply_faults(known, parse_faults(spec, seed=seed))
        return b"".join(s.timestamps.tobytes() + b"".join(s.image(k).tobytes() for k in range(len(s)))
                        for s in view.cameras.values())

    assert dump(4) == dump(4)
    assert dump(4) != dump(5)


def test_a_fault_never_changes_the_clean_sequence(known):
    before = {c: (s.timestamps.copy(), s.ego_poses.poses.copy(), s.T_vehicle_camera.copy(), s.image(5).copy())
              for c, s in known.cameras.items()}
    apply_faults(known, parse_faults(["drop:rate=0.5", "jitter:sigma=0.03", "extrinsic:deg=5", "blackout",
                                      "missing:cams=CAM_LEFT"], seed=1))
    for c, s in known.cameras.items():
        t, poses, T, img = before[c]
        assert np.array_equal(s.timestamps, t) and np.array_equal(s.ego_poses.poses, poses)
        assert np.array_equal(s.T_vehicle_camera, T) and np.array_equal(s.image(5), img)


@pytest.mark.parametrize("spec, words", [
    ("", "empty"), ("smoke", "unknown fault kind"), ("blackout:t=0.5", "expected A-B"),
    ("blackout:t=0.8-0.2", "before its end"), ("blackout:t=0.5-2", r"in \[0, 1\]"), ("blackout:t=1s-2", "both bounds"),
    ("missing:cams=CAM_FRONT:t=0-0.5", "takes no time window"), ("noise:sigma=-3", "must be in"),
    ("noise:sigma=loud", "not a number"), ("drop:rate=1.5", "must be in"), ("blackout:cams=random:0", "count >= 1"),
    ("blackout:cams=", "camera names"), ("blackout:cams=A,A", "named twice"), ("occluder:sides=3", "unknown key"),
    ("noise:sigma=1:sigma=2", "given twice"), ("extrinsic:axis=w", "expected one of"),
    ("blackout:CAM_FRONT", "KEY=VALUE"),
])
def test_malformed_specs_are_refused_with_one_line(spec, words):
    with pytest.raises(ConfigError, match=words) as exc:
        parse_fault(spec)
    assert "\n" not in str(exc.value) and repr(spec) in str(exc.value)


def test_canonical_spec_and_name(known):
    a = parse_faults("noise:cams=all")
    b = parse_faults("noise:sigma=25")
    assert a.key == b.key == "noise:cams=all:sigma=25;seed=0" and a.name == b.name
    assert parse_faults("noise", seed=1).name != a.name
    assert parse_faults("blackout:cams=random:2:t=0.5-1").spec == "blackout:cams=random:2:t=0.5-1"
    with pytest.raises(ConfigError, match="fault name"):
        parse_faults("noise", name="a/b")
    with pytest.raises(ConfigError, match="fault-seed"):
        parse_faults("noise", seed=-1)


def test_cli_malformed_spec_is_one_line_and_exit_2(dataset, capsys):
    from vobench.cli import main

    for spec in ("blackout:t=0.5", "blackout:cams=CAM_NOSE", "missing:cams=random:7"):
        rc = main(["run", "--method", "zero-motion", "--data", str(dataset), "--fault", spec,
                   "--out", "/nonexistent/x"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and "fault spec" in err, err


def _tum_rows(path):
    return {round(float(line.split()[0]), 6): tuple(map(float, line.split()[1:]))
            for line in path.read_text().splitlines() if line and not line.startswith("#")}


def test_run_under_faults_scores_on_the_unchanged_ground_truth_and_specs_stay_apart(dataset, tmp_path):
    from vobench.runner import run_method

    out = tmp_path / "out"
    kw = dict(split=None, progress=False, workers=2)
    clean = run_method("zero-motion", dataset, out, **kw)
    drop = run_method("zero-motion", dataset, out, faults=["drop:rate=0.2", "jitter:sigma=0.02"], fault_seed=1,
                      fault_name="drop-jitter", **kw)
    gone = run_method("zero-motion", dataset, out, faults="missing:cams=CAM_FRONT", fault_name="front-missing", **kw)
    names = clean.sequences
    assert names and drop.sequences == names and gone.counts == {"NR": len(names)}
    for name in names:
        ref = _tum_rows(out / "zero-motion" / name / "groundtruth.tum")
        faulted_dir = out / "faults" / "drop-jitter" / "zero-motion" / name
        got = _tum_rows(faulted_dir / "groundtruth.tum")
        # scored on the clean ground truth at the true frame times (jitter undone), 20 % fewer frames
        assert got and set(got) < set(ref) and all(got[t] == ref[t] for t in got)
        st = json.loads((faulted_dir / "status.json").read_text())
        assert st["key"]["fault"] == "drop:cams=all:rate=0.2+jitter:cams=all:sigma=0.02;seed=1"
        assert st["fault"]["name"] == "drop-jitter" and st["frames_matched"] < st["frames_expected"]
        nr = json.loads((out / "faults" / "front-missing" / "zero-motion" / name / "status.json").read_text())
        assert nr["status"] == "NR" and "CAM_FRONT is missing" in nr["reason"]
        assert "fault" not in json.loads((out / "zero-motion" / name / "status.json").read_text())["key"]
    run = json.loads((out / "faults" / "drop-jitter" / "zero-motion" / "run.json").read_text())
    assert run["fault"]["spec"] == "drop:cams=all:rate=0.2+jitter:cams=all:sigma=0.02" and run["fault"]["seed"] == 1
    # a rerun of one spec skips its own results and never touches another's
    stamp = {p: p.stat().st_mtime_ns for p in (out / "faults" / "front-missing").rglob("status.json")}
    again = run_method("zero-motion", dataset, out, faults=["drop:rate=0.2", "jitter:sigma=0.02"], fault_seed=1,
                       fault_name="drop-jitter", **kw)
    assert again.skipped == len(names)
    assert stamp == {p: p.stat().st_mtime_ns for p in (out / "faults" / "front-missing").rglob("status.json")}
    # another seed under the same name is another key: refused, nothing overwritten
    with pytest.raises(ConfigError, match="fault spec"):
        run_method("zero-motion", dataset, out, faults=["drop:rate=0.2", "jitter:sigma=0.02"], fault_seed=2,
                   fault_name="drop-jitter", **kw)
    from vobench import tables

    assert set(tables.load_results(out)["method"]) == {"zero-motion"}  # the clean table never reads faults/
    assert len(tables.load_results(out / "faults" / "drop-jitter")) == len(names)

    # the robustness table on these runs: zero motion never looks at a pixel, so under a blackout
    # its ratio is exactly 1 (interval too); with its camera missing it lost every sequence
    from vobench import robustness

    run_method("zero-motion", dataset, out, faults="blackout:cams=CAM_FRONT:t=0.5-1", fault_name="front-blackout-half",
               **kw)
    summary = robustness.summarise_faults(out, resamples=200)
    assert [n for n, _ in robustness.fault_names(out)] == ["front-blackout-half", "drop-jitter", "front-missing"]
    every = summary[summary["condition"] == "all"].set_index(["fault", "part"])
    for part in ("trans", "rot"):
        black = every.loc[("front-blackout-half", part)]
        assert black["ratio"] == 1.0 and black["ratio_low"] == 1.0 and black["ratio_high"] == 1.0
        assert black["n_sequences"] == len(names) and black["n_lost"] == 0
        gone = every.loc[("front-missing", part)]
        assert gone["n_sequences"] == 0 and gone["n_lost"] == len(names) and np.isnan(gone["ratio"])
        clean_mean = np.mean([json.loads((out / "zero-motion" / n / "metrics.json").read_text())
                              ["rpe" if part == "trans" else "rpe_rot"]["rmse"] for n in names])
        assert np.isclose(every.loc[("drop-jitter", part), "clean"], clean_mean)
    # frames scored: every frame clean, under the drop only the frames it kept (their own status counts)
    statuses = [json.loads((out / "faults" / "drop-jitter" / "zero-motion" / n / "status.json").read_text())
                for n in names]
    kept = sum(st["frames_matched"] for st in statuses) / sum(st["frames_expected"] for st in statuses)
    drop = every.loc[("drop-jitter", "trans")]
    assert drop["coverage_clean"] == 1.0 and np.isclose(drop["coverage_faulted"], kept) and 0.7 < kept < 0.9
    assert every.loc[("front-blackout-half", "trans"), "coverage_faulted"] == 1.0
    text = robustness.format_fault_table(summary, "md", "trans")
    assert "| front-missing | zero-motion | all | 0 | – | – | NR |" in text
    assert f"| {100 * kept:.0f} %" not in text and f"100 -> {100 * kept:.0f} % |" in text


def test_one_fault_name_holds_one_fault_set_never_two(dataset, tmp_path, capsys):
    from vobench.cli import main
    from vobench.runner import run_method

    out = tmp_path / "out"
    base = ["run", "--data", str(dataset), "--split", "all", "--out", str(out), "--no-progress", "--fault-name", "X"]
    assert main([*base, "--method", "zero-motion", "--fault", "blackout:cams=CAM_FRONT"]) == 0
    capsys.readouterr()
    for extra in ([], ["--rerun"]):  # --rerun redoes a method's own folder, never another method's
        assert main([*base, "--method", "constant-velocity", "--fault", "noise:sigma=10", *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "fault name 'X'" in err, err
        assert "zero-motion: blackout:cams=CAM_FRONT (seed 0)" in err and "noise:cams=all:sigma=10 (seed 0)" in err, err
        assert not (out / "faults" / "X" / "constant-velocity").exists()
    again = [*base, "--method", "constant-velocity", "--fault", "blackout:cams=CAM_FRONT"]
    assert main([*again, "--fault-seed", "1"]) == 2
    assert "seed 1" in capsys.readouterr().err
    # the same fault set under the name: one more method of it
    assert main(again) == 0
    # a folder mixed anyway (a pipeline that owns its results, or by hand) is refused by the table
    run_method("constant-velocity", dataset, out, split=None, progress=False, faults="noise:sigma=10", fault_name="X",
               replace_other_keys=True)
    run_method("constant-velocity", dataset, out, split=None, progress=False)
    capsys.readouterr()
    assert main(["table", "--by", "fault", "--results", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(out / "faults" / "X") in err and "2 different fault sets" in err, err


def test_a_method_with_fault_results_but_no_clean_run_is_listed_not_dropped(dataset, tmp_path, capsys):
    from vobench import robustness
    from vobench.cli import main
    from vobench.runner import run_method

    out = tmp_path / "out"
    kw = dict(split=None, progress=False, faults="blackout:cams=CAM_FRONT", fault_name="front-blackout")
    run_method("zero-motion", dataset, out, split=None, progress=False)
    run_method("zero-motion", dataset, out, **kw)
    run_method("constant-velocity", dataset, out, **kw)  # never run clean
    summary = robustness.summarise_faults(out, resamples=100)
    alone = summary[summary["method"] == "constant-velocity"]
    assert set(alone["condition"]) == {"day", "rain", "all"} and set(alone["part"]) == {"trans", "rot"}
    assert (alone["n_sequences"] == 0).all() and alone[["clean", "faulted", "ratio"]].isna().all().all()
    assert main(["table", "--by", "fault", "--results", str(out), "--resamples", "100"]) == 0
    text = capsys.readouterr().out
    assert "| front-blackout | constant-velocity | all | 0 | – | – | n/a (no clean result) | 0 |" in text
    assert "No clean run (no ratio): constant-velocity (front-blackout)" in text
    assert main(["table", "--by", "fault", "--results", str(out), "--format", "csv", "--resamples", "100"]) == 0
    assert "front-blackout,blackout:cams=CAM_FRONT,constant-velocity,all,trans,0,0" in capsys.readouterr().out
