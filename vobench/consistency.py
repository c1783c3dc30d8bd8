"""Consistency of Gaussian motion estimates: NEES against the ground truth, and its chi-square bounds.

A method that reports a posterior twist and its covariance per output step (the EKF baseline) stores
them with :func:`save_outputs` (``<sequence folder>/ekf_outputs.npz``, written while the method runs,
without ground truth); :func:`consistency_frame` and :func:`summarise_consistency` compute the NEES
against the ground truth the runner wrote afterwards (``results/tables/ekf_consistency.md``). Here in
:mod:`vobench` (not in ``baselines``) because the benchmark's tables read it.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from vobench import geometry
from vobench.geometry import relative_poses_to_twists
from vobench.measurements import MeasurementStatus

__all__ = ["nees", "nees_bounds", "save_outputs", "consistency_frame", "summarise_consistency"]


def nees(errors, covariances) -> np.ndarray:
    """Normalised estimation error squared ``e^T P^-1 e`` ``(...)`` of errors ``(..., d)``."""
    errors = np.asarray(errors, dtype=np.float64)
    sol = np.linalg.solve(np.asarray(covariances, dtype=np.float64), errors[..., None])[..., 0]
    return np.einsum("...i,...i->...", errors, sol)


def nees_bounds(dof: int, n_runs: int, probability: float = 0.95):
    """Two-sided ``probability`` bounds of the NEES averaged over ``n_runs`` independent runs:
    ``chi2.ppf((1 -+ p) / 2, n dof) / n`` (Bar-Shalom, Li & Kirubarajan, sec. 5.4.2)."""
    n = int(n_runs) * int(dof)
    return (float(chi2.ppf(0.5 * (1 - probability), n) / n_runs),
            float(chi2.ppf(0.5 * (1 + probability), n) / n_runs))


def save_outputs(result, path):
    """Write what the consistency check needs of ``result`` (the EKF's ``FusedResult``), atomically,
    as ``.npz``: ``timestamps (T + 1,)`` (those of the estimate), ``twists (T, 6)``,
    ``twist_covariances (T, 6, 6)``, ``status (P, C)``, ``mahalanobis_sq (P, C)``, ``channels``,
    ``correlation_model``. No ground truth is involved."""
    import io

    from vobench.formats import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, timestamps=result.timestamps, twists=result.twists, twist_covariances=result.twist_covariances,
             status=result.status, mahalanobis_sq=result.mahalanobis_sq, channels=np.array(result.channels),
             correlation_model=np.array(result.config.correlation_model))
    return atomic_write_bytes(path, buf.getvalue())


def _sequence_consistency(outputs_path, groundtruth_path) -> dict:
    """NEES per output step of one sequence: its stored posterior vs the ground truth's twists."""
    from vobench.formats import read_tum

    with np.load(outputs_path, allow_pickle=False) as z:
        stamps, twists, covs, status = z["timestamps"], z["twists"], z["twist_covariances"], z["status"]
    gt = read_tum(groundtruth_path)
    # groundtruth.tum holds the ground truth at the estimate's frames that had one: match by time
    idx = np.searchsorted(gt.timestamps, stamps)
    idx = np.clip(idx, 0, max(len(gt.timestamps) - 1, 0))
    found = np.abs(gt.timestamps[idx] - stamps) <= 1e-4 if len(gt.timestamps) else np.zeros(len(stamps), bool)
    usable = found[:-1] & found[1:]
    dt = np.diff(stamps)[usable]
    rel = geometry.compose(geometry.inverse(gt.poses[idx[:-1][usable]]), gt.poses[idx[1:][usable]])
    true_tw = relative_poses_to_twists(rel, dt)
    values = nees(twists[usable] - true_tw, covs[usable])
    tested = (status == MeasurementStatus.ACCEPTED) | (status == MeasurementStatus.REJECTED)
    return {"nees": values, "steps": int(usable.sum()), "steps_total": int(len(stamps) - 1),
            "tested": int(tested.sum()), "rejected": int((status == MeasurementStatus.REJECTED).sum()),
            "missing": int((status == MeasurementStatus.MISSING).sum()),
            "outside": int((status == MeasurementStatus.OUTSIDE).sum())}


def consistency_frame(results_dir, method: str = "ekf"):
    """Per-sequence consistency of the EKF runs stored under ``results_dir/<method>/``.

    Reads each complete sequence's ``ekf_outputs.npz`` (written while the filter ran, without
    ground truth) and ``groundtruth.tum`` (written by the runner when scoring), and computes the
    NEES of the posterior twist at every output step against the ground truth's twist
    ``se3_log(inv(T_(t-1)) T_t) / dt_t``.

    Returns:
        pandas DataFrame, one row per sequence: sequence, condition, steps, nees_sum, mean_nees,
        median_nees, nees_steps (the per-step values), nees_in_step_bounds (steps inside the
        per-step 95 % chi-square(6) interval), tested, rejected, rejected_fraction, missing,
        outside. Empty when none has outputs.
    """
    from pathlib import Path

    import pandas as pd

    from vobench.records import read_status_file

    lo1, hi1 = nees_bounds(6, 1)
    rows = []
    for status_path in sorted(Path(results_dir).glob(f"{method}/*/status.json")):
        seq_dir = status_path.parent
        outputs, gt = seq_dir / "ekf_outputs.npz", seq_dir / "groundtruth.tum"
        status = read_status_file(status_path)
        if status.get("status") != "complete" or not outputs.is_file() or not gt.is_file():
            continue
        c = _sequence_consistency(outputs, gt)
        v = c["nees"]
        rows.append({"sequence": status.get("sequence", seq_dir.name), "condition": status.get("condition"),
                     "steps": c["steps"], "nees_sum": float(v.sum()),
                     "mean_nees": float(v.mean()) if len(v) else float("nan"),
                     "median_nees": float(np.median(v)) if len(v) else float("nan"),
                     "nees_steps": v,
                     "nees_in_step_bounds": int(np.sum((v >= lo1) & (v <= hi1))),
                     "tested": c["tested"], "rejected": c["rejected"],
                     "rejected_fraction": c["rejected"] / c["tested"] if c["tested"] else 0.0,
                     "missing": c["missing"], "outside": c["outside"]})
    return pd.DataFrame(rows)


def summarise_consistency(frame, by=("condition",), probability: float = 0.95, dof: int = 6):
    """Per group (``by`` columns) and over all sequences (``all``): the step-pooled mean NEES,
    its two-sided ``probability`` chi-square bounds for that many steps (:func:`nees_bounds`,
    which assumes independent steps: consecutive posteriors are correlated, so the bounds are
    narrower than the real spread), whether the mean lies inside them and within 3x of ``dof``
    (``dof / 3 <= mean <= 3 dof``), the step-pooled median NEES (a few diverged steps dominate
    the mean; chi-square(6) has median 5.35), the fraction of steps inside the per-step interval,
    and the fraction of tested measurements the gate rejected."""
    import pandas as pd

    if frame.empty:
        return frame
    groups = [(key if isinstance(key, tuple) else (key,), part)
              for key, part in frame.groupby(list(by), sort=False)]
    groups.append((("all",) * len(by), frame))
    lo1, hi1 = nees_bounds(dof, 1, probability)
    rows = []
    for key, part in groups:
        steps = int(part["steps"].sum())
        mean = float(part["nees_sum"].sum() / steps) if steps else float("nan")
        lo, hi = nees_bounds(dof, steps, probability) if steps else (float("nan"), float("nan"))
        tested = int(part["tested"].sum())
        pooled = np.concatenate(list(part["nees_steps"])) if steps else np.zeros(0)
        rows.append({**dict(zip(by, key)), "sequences": len(part), "steps": steps, "mean_nees": mean,
                     "median_nees": float(np.median(pooled)) if len(pooled) else float("nan"),
                     "dof": dof, "bound_low": lo, "bound_high": hi, "inside_bounds": bool(lo <= mean <= hi),
                     "within_3x": bool(dof / 3 <= mean <= 3 * dof),
                     "steps_in_step_bounds": (float(part["nees_in_step_bounds"].sum() / steps) if steps
                                              else float("nan")),
                     "step_bounds": f"[{lo1:.2f}, {hi1:.2f}]",
                     "rejected_fraction": float(part["rejected"].sum() / tested) if tested else 0.0,
                     "tested": tested})
    return pd.DataFrame(rows)
