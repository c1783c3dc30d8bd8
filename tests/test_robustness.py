"""The robustness table's verdict and coverage on hand-made rows (:mod:`vobench.robustness`), and
the degradation figure's labels for lost sequences."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from vobench import plots, robustness

SEQUENCES = [f"scene-{i:04d}" for i in range(6)]


def _rows(method, fault, rmse, lost=(), matched=100, expected=100):
    """``load_fault_results``-like rows: one per sequence, RPE RMSE ``rmse[i]`` (rotation twice
    it), NR for the sequences in ``lost``."""
    out = []
    for i, name in enumerate(SEQUENCES):
        nr = name in lost
        out.append({"method": method, "sequence": name, "condition": "day" if i % 2 else "night",
                    "status": "NR" if nr else "complete", "alignment": "none", "camera": "",
                    "rpe_rmse": np.nan if nr else rmse[i], "rpe_rot_rmse": np.nan if nr else 2 * rmse[i],
                    "frames_matched": np.nan if nr else matched, "frames_expected": expected,
                    "fault": fault, "spec": "blackout:cams=CAM_FRONT:t=0.5-1" if fault else ""})
    return out


@pytest.fixture(scope="module")
def summary():
    clean = np.array([0.2, 0.3, 0.25, 0.4, 0.35, 0.3])
    # orb gives up on half the sequences and is scored on half the frames of the rest, which
    # barely degraded; mcfusion keeps every sequence and every frame, 20 % worse
    rows = (_rows("orb", "", clean) + _rows("mcfusion", "", clean)
            + _rows("orb", "front-blackout-half", 0.5 * clean, lost=SEQUENCES[:3], matched=50)
            + _rows("mcfusion", "front-blackout-half", 1.2 * clean))
    return robustness.summarise_faults(pd.DataFrame(rows), resamples=300)


def test_coverage_is_frames_matched_over_ground_truth_on_the_paired_sequences(summary):
    every = summary[(summary["condition"] == "all") & (summary["part"] == "trans")].set_index("method")
    assert every.loc["orb", "n_sequences"] == 3 and every.loc["orb", "n_lost"] == 3
    assert every.loc["orb", "coverage_clean"] == 1.0 and every.loc["orb", "coverage_faulted"] == 0.5
    assert every.loc["mcfusion", "coverage_faulted"] == 1.0
    assert np.isclose(every.loc["mcfusion", "ratio"], 1.2) and np.isclose(every.loc["orb", "ratio"], 0.5)
    text = robustness.format_fault_table(summary, "md", "trans")
    assert "| front-blackout-half | orb | all | 3 |" in text and "| 3 | 100 -> 50 % |" in text
    assert set(robustness.COLUMNS) <= set(pd.read_csv(__import__("io").StringIO(
        robustness.format_fault_table(summary, "csv"))).columns)


def test_least_degraded_ranks_fewest_lost_before_the_ratio(summary):
    [(fault, method, row, overlap)] = robustness.least_degraded(summary, "trans")
    # orb's 0.5x is over the 3 sequences it kept; the method that kept all 6 is the robust one
    assert (fault, method, row.n_lost, overlap) == ("front-blackout-half", "mcfusion", 0, [])
    text = robustness.format_fault_table(summary, "md", "trans")
    assert "front-blackout-half: mcfusion (1.20 [" in text


def test_least_degraded_among_equal_losses_is_the_smallest_ratio(summary):
    fair = summary.copy()
    fair.loc[fair["method"] == "orb", "n_lost"] = 0
    [(_, method, _, _)] = robustness.least_degraded(fair, "trans")
    assert method == "orb"


def test_degradation_figure_says_how_many_sequences_a_ratio_left_out(summary, tmp_path, monkeypatch):
    texts = []

    def keep_texts(fig, out_path):
        texts.extend(t.get_text() for ax in fig.axes for t in ax.texts)
        plots._plt().close(fig)
        return []

    monkeypatch.setattr(plots, "_save", keep_texts)
    plots.plot_degradation(summary, tmp_path / "degradation")
    assert texts == ["3 lost", "3 lost"]  # orb's point in the translation and the rotation panel


def test_overview_puts_each_fault_in_a_row_and_each_method_in_a_column(summary):
    text = robustness.format_fault_overview(summary, "trans")
    header, rule, row = text.splitlines()[:3]
    assert header == "| fault | orb | mcfusion |" and rule == "|---|---|---|"
    every = summary[(summary["condition"] == "all") & (summary["part"] == "trans")].set_index("method")
    orb, mc = every.loc["orb"], every.loc["mcfusion"]
    assert row == (f"| front-blackout-half | 0.50 [{orb.ratio_low:.2f}, {orb.ratio_high:.2f}], 3 lost, "
                   f"frames 100 -> 50 % | 1.20 [{mc.ratio_low:.2f}, {mc.ratio_high:.2f}] |")
    assert "up to n = 6" in text
    with pytest.raises(robustness.DataError, match="condition 'fog'"):
        robustness.format_fault_overview(summary, "trans", condition="fog")
