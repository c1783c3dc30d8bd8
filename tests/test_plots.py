"""Figures: one order and colour per method in every figure and result set, reference rows
optional, n per box, units on the axes, ground truth on top, the sample frame labelled or dropped,
the per-condition error-over-time summary. Rendered into tmp folders only."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vobench import plots
from vobench.formats import write_tum
from vobench.style import GROUNDTRUTH_STYLE, METHOD_ORDER, ordered, style_of

pytest.importorskip("matplotlib")


def _write(root, method, name, condition, gt, est, rng):
    d = root / method / name
    d.mkdir(parents=True)
    (d / "status.json").write_text(json.dumps({"method": method, "sequence": name, "condition": condition,
                                               "status": "complete"}))
    write_tum(d / "groundtruth.tum", gt)
    write_tum(d / "estimate_aligned.tum", est)
    e = rng.uniform(0, 0.2, len(gt) - 1)
    block = {"rmse": float(np.sqrt(np.mean(e**2))), "max": float(e.max()), "mean": float(e.mean()),
             "std": float(e.std()), "errors": e.tolist()}
    (d / "metrics.json").write_text(json.dumps({"rpe": block, "rpe_rot": block}))


def _results(root, trajgen, methods, conditions=("day", "rain", "night")):
    rng = np.random.default_rng(0)
    for k, cond in enumerate(conditions):
        gt = trajgen.random_walk(30, seed=k)
        for j, method in enumerate(methods):
            _write(root, method, f"scene-{k:04d}", cond, gt, trajgen.perturbed(gt, seed=10 * k + j), rng)
    return root


@pytest.fixture
def figures(monkeypatch):
    """The figures the plot functions draw (saving is replaced by keeping them open)."""
    drawn = []
    monkeypatch.setattr(plots, "_save", lambda fig, out_path: drawn.append(fig) or [])
    yield drawn
    import matplotlib.pyplot as plt

    for fig in drawn:
        plt.close(fig)


def _line_colours(ax) -> dict:
    import matplotlib.colors as mc

    return {line.get_label(): mc.to_hex(line.get_color()) for line in ax.get_lines() if line.get_xdata().size}


def test_order_and_colour_fixed_across_result_sets(tmp_path, trajgen, figures):
    a = _results(tmp_path / "a", trajgen, ["mcfusion", "orb", "zero-motion"])
    b = _results(tmp_path / "b", trajgen, ["ekf", "deepvo", "mcfusion"])
    plots.plot_error_over_time(a, "scene-0000", tmp_path / "x")
    plots.plot_error_over_time(b, "scene-0000", tmp_path / "y")
    ca, cb = (_line_colours(f.axes[0]) for f in figures)
    assert ca["MC-Fusion"] == cb["MC-Fusion"] == style_of("mcfusion")["color"]
    assert list(ca) == ["ORB VO", "MC-Fusion"]  # fixed order; zero-motion (a reference) left out
    assert list(cb) == ["DeepVO", "EKF", "MC-Fusion"]
    assert ordered(["zero-motion", "mcfusion", "new-method", "orb"]) == ["orb", "mcfusion", "zero-motion", "new-method"]
    assert list(METHOD_ORDER[-2:]) == ["zero-motion", "constant-velocity"]


def test_boxes_n_units_and_optional_references(tmp_path, trajgen, figures):
    root = _results(tmp_path, trajgen, ["orb", "mcfusion", "zero-motion"])
    plots.plot_condition_boxes(root, tmp_path / "b")
    plots.plot_condition_boxes(root, tmp_path / "b", references=True)
    without, with_refs = figures
    labels = [t.get_text() for t in without.axes[0].get_xticklabels()]
    assert labels == ["ORB VO\nn=1", "MC-Fusion\nn=1"]
    assert [t.get_text().split("\n")[0] for t in with_refs.axes[0].get_xticklabels()][-1] == "zero motion"
    assert without.axes[0].get_ylabel() == "per-sequence RPE RMSE (m per frame)"
    colours = [p.get_facecolor()[:3] for p in without.axes[0].patches]
    import matplotlib.colors as mc

    assert [mc.to_hex(c) for c in colours] == [style_of("orb")["color"], style_of("mcfusion")["color"]]


def test_trajectory_ground_truth_on_top_and_sample_frame_labelled(tmp_path, trajgen, figures):
    root = _results(tmp_path, trajgen, ["orb", "deepvo"])
    image = np.zeros((20, 60), np.uint8)
    plots.plot_trajectories(root, "scene-0000", tmp_path / "t", image)  # no label: the frame is dropped
    plots.plot_trajectories(root, "scene-0000", tmp_path / "t", image, "CAM_FRONT, t = 1.5 s")
    unlabelled, labelled = figures
    assert len(unlabelled.axes) == 1
    assert len(labelled.axes) == 2 and labelled.axes[1].get_title() == "CAM_FRONT, t = 1.5 s"
    ax = labelled.axes[0]
    gt = next(line for line in ax.get_lines() if line.get_label() == "ground truth")
    assert gt.get_zorder() == GROUNDTRUTH_STYLE["zorder"] > max(
        line.get_zorder() for line in ax.get_lines() if line.get_label() in ("ORB VO", "DeepVO"))
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"


def test_error_over_time_summary_per_condition(tmp_path, trajgen, figures):
    root = _results(tmp_path, trajgen, ["orb", "mcfusion"], conditions=("day", "day", "night"))
    frame = plots.error_over_time_frame(root)
    assert set(frame["condition"]) == {"day", "night"} and (frame["time"] > 0).all()
    plots.plot_error_over_time_by_condition(root, tmp_path / "s", bin_s=0.5)
    (fig,) = figures
    assert [ax.get_title() for ax in fig.axes] == ["day", "night"]
    day_labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert day_labels == ["ORB VO (n=2)", "MC-Fusion (n=2)"]
    assert fig.axes[0].get_ylabel() == "mean RPE translation (m per frame)"
    # the line is the mean per-frame error of the bin, over both day sequences
    day = frame[(frame["condition"] == "day") & (frame["method"] == "orb")]
    first = day[day["time"] < 0.5]["error"].mean()
    assert fig.axes[0].get_lines()[0].get_ydata()[0] == pytest.approx(first)


def test_plot_all_writes_into_the_given_folder_only(tmp_path, trajgen):
    root = _results(tmp_path / "res", trajgen, ["orb", "deepvo"])  # mcfusion would need calibration records
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    written = plots.plot_all(root, tmp_path / "figs")
    assert written and all(p.parent == tmp_path / "figs" for p in written)
    assert {p.name for p in written} >= {"rpe_by_condition.png", "rpe_over_time_by_condition.png"}
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before


def test_plot_on_a_truncated_status_file_is_one_line_and_exit_2(tmp_path, trajgen, capsys):
    from vobench.cli import main

    root = _results(tmp_path / "r", trajgen, ["orb"], conditions=("day",))
    status = root / "orb" / "scene-0000" / "status.json"
    status.write_text(status.read_text()[:20])  # cut mid-record, as a full disk leaves it
    assert main(["plot", "--results", str(root), "--out", str(tmp_path / "figs")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(status) in err and "corrupt status file" in err, err
    assert "Traceback" not in err


def _scored(d, gt, estimate, alignment):
    """A sequence folder as the runner writes it (every file) for ``estimate`` scored against ``gt``."""
    from vobench.records import write_metrics
    from vobench.runner import score_estimate

    metrics, gt_matched, aligned = score_estimate(estimate, gt, alignment)
    d.mkdir(parents=True)
    (d / "status.json").write_text(json.dumps({"status": "complete", "condition": "night"}))
    write_tum(d / "estimate.tum", estimate)
    write_tum(d / "estimate_aligned.tum", aligned)
    write_tum(d / "groundtruth.tum", gt_matched)
    write_metrics(d / "metrics.json", metrics)


@pytest.mark.parametrize("alignment", ["sim3", "none"])
def test_a_compact_fault_run_plots_the_trajectories_its_full_outputs_held(tmp_path, trajgen, alignment):
    """Committed fault runs keep estimate.tum, metrics.json and status.json only: the plotted,
    aligned estimate is rebuilt from the clean run's ground truth and the stored alignment."""
    gt = trajgen.random_walk(40, seed=3)
    dropped = gt.subset(np.r_[0:12, 15:40])  # a fault left frames out
    estimate = trajgen.perturbed(dropped, seed=4)
    if alignment == "sim3":  # a monocular estimate: another frame and scale
        from scipy.spatial.transform import Rotation

        move = np.eye(4)
        move[:3, :3], move[:3, 3] = Rotation.from_rotvec([0.1, -0.2, 0.7]).as_matrix(), [3.0, -1.0, 0.5]
        estimate = estimate.scale(0.37).transform(move)
    full, compact = tmp_path / "full", tmp_path / "results"
    _scored(full / "faults" / "drop" / "orb" / "scene-0001", gt, estimate, alignment)
    _scored(compact / "deepvo" / "scene-0001", gt, gt, "none")  # the clean run: its ground truth, every frame
    fault = compact / "faults" / "drop" / "orb" / "scene-0001"
    fault.mkdir(parents=True)
    for name in ("estimate.tum", "metrics.json", "status.json"):
        (fault / name).write_bytes((full / "faults" / "drop" / "orb" / "scene-0001" / name).read_bytes())
    want = plots.sequence_results(full / "faults" / "drop", "scene-0001")["orb"]
    got = plots.sequence_results(compact / "faults" / "drop", "scene-0001")["orb"]
    assert len(got["estimate"]) == len(dropped) == len(want["estimate"])
    np.testing.assert_array_equal(got["groundtruth"].timestamps, want["groundtruth"].timestamps)
    np.testing.assert_allclose(got["groundtruth"].poses, want["groundtruth"].poses, atol=1e-12)
    np.testing.assert_allclose(got["estimate"].poses, want["estimate"].poses, atol=1e-9)
    np.testing.assert_array_equal(got["rpe_errors"], want["rpe_errors"])
    assert got["frames_matched"] == len(dropped)
    # an estimate on another clock (MC-Fusion's fallback camera, 3 ms off) is not matched to the nearest clean frames
    fallback = compact / "faults" / "drop" / "mcfusion" / "scene-0001"
    fallback.mkdir(parents=True)
    for name in ("metrics.json", "status.json"):
        (fallback / name).write_bytes((fault / name).read_bytes())
    write_tum(fallback / "estimate.tum", estimate.replace(timestamps=estimate.timestamps + 0.003))
    assert "estimate" not in plots.sequence_results(compact / "faults" / "drop", "scene-0001")["mcfusion"]
    # without the clean run there is nothing to match it to: the method is listed by its status only
    (compact / "deepvo" / "scene-0001" / "groundtruth.tum").unlink()
    assert plots.sequence_results(compact / "faults" / "drop", "scene-0001")["orb"].keys() == {
        "status", "condition", "reason"}
