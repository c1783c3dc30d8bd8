"""Choosing the EKF's noise settings and camera correlation on train/val streams (:func:`tune`)."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from baselines.ekf.config import STATE_MODELS, EkfConfig, _pair_key
from baselines.ekf.filter import FusedResult, _sym_inv_sqrt, fuse
from baselines.ekf.measurements import _prepare, _Prepared
from vobench import geometry
from vobench.errors import ConfigError, DataError
from vobench.geometry import relative_poses_to_twists
from vobench.measurements import CameraMeasurements
from vobench.trajectory import Trajectory

log = logging.getLogger(__name__)

__all__ = ["CORRELATION_OPTIONS", "estimate_camera_correlation", "TuneSpec", "TuneResult", "evaluate_config", "tune"]


#: options of :attr:`TuneSpec.correlation_options`: how each maps onto the config
CORRELATION_OPTIONS = ("independent", "joint", "joint_pairs", "covariance_intersection", "base")

#: hard limits of the widening of each searched scale (a range is never widened past them)
_SEARCH_LIMITS = {"measurement_covariance_scale": (1e-4, 1e4), "process_noise_scale": (1e-4, 1e9),
                  "initial_covariance_scale": (1e-6, 1e6), "camera": (1e-3, 1e3), "gate_tail": (1e-12, 0.5)}


def _whitened_residuals(prep: _Prepared, true_twists: np.ndarray) -> np.ndarray:
    """``(T, C, 6)`` residuals ``R_i^-1/2 (z_i - x_true)`` of each camera's first measurement in each
    output step (NaN where the camera has none); ``x_true`` the true twist of that output step."""
    m = prep.measurements
    out = np.full((m.n_steps, m.n_cameras, 6), np.nan)
    for t, (ks, cs) in enumerate(prep.events):
        seen = set()
        for k, c in zip(ks.tolist(), cs.tolist()):
            if c in seen:
                continue
            seen.add(c)
            out[t, c] = _sym_inv_sqrt(prep.r[k, c] + 1e-12 * np.trace(prep.r[k, c]) * np.eye(6)) @ (
                prep.z[k, c] - true_twists[t])
    return out


def estimate_camera_correlation(streams, truths, trim_probability: float = 0.999) -> dict:
    """Cross-camera error correlation of the ``joint`` model, from train/val residuals.

    Each camera's twist residual against the truth is whitened by the symmetric inverse square
    root of its own covariance, ``u_i = R_i^-1/2 (z_i - x)``; under the model
    ``Cov(e_i, e_j) = rho_ij R_i^1/2 R_j^1/2`` (module docstring) ``E[u_i u_j^T] = rho_ij I``, so
    ``rho_ij = sum u_i . u_j / sqrt(sum |u_i|^2 sum |u_j|^2)`` over the output steps where both
    cameras measured (the normalisation makes it independent of each camera's covariance scale,
    which :func:`tune` searches separately). Outliers are trimmed first: a residual whose
    ``|u_i|^2`` exceeds the ``trim_probability`` chi-square(6) quantile times that camera's
    robust scale (median ``|u_i|^2`` / chi-square(6) median) is left out of every pair. Estimates
    are clipped to ``[0, 0.95]`` (a negative estimate would let the filter claim more information
    than the cameras carry), the pair matrix is floored to be positive definite, and the scalar
    ``correlation`` is the pair-count-weighted mean of the pairs.

    Args:
        streams: :class:`CameraMeasurements` of train/val sequences (``split="test"`` refused).
        truths: their ground truths (world <- vehicle poses at the stream timestamps).

    Returns:
        ``{"correlation": rho, "pair_correlations": {"A|B": rho}, "pair_counts": {"A|B": n},
        "raw_pair_correlations": {...}}``.
    """
    streams, truths = list(streams), list(truths)
    for s in streams:
        meas = s.measurements if isinstance(s, _Prepared) else s
        if meas.split is not None and meas.split.lower() == "test":
            raise ConfigError(f"estimate_camera_correlation: stream {meas.name!r} is in the test split")
    preps = [s if isinstance(s, _Prepared) else _prepare(s) for s in streams]
    channels = sorted({c for p in preps for c in p.measurements.channels})
    resid = []
    for prep, truth in zip(preps, truths):
        m = prep.measurements
        tw = relative_poses_to_twists(_true_relative(truth, m.n_steps, m.name), m.dt)
        u = _whitened_residuals(prep, tw)
        full = np.full((m.n_steps, len(channels), 6), np.nan)
        full[:, [channels.index(c) for c in m.channels]] = u
        resid.append(full)
    if not resid:
        raise ConfigError("estimate_camera_correlation: no streams")
    u = np.concatenate(resid, axis=0)                                             # (N, C, 6)
    sq = np.einsum("nci,nci->nc", u, u)
    import warnings

    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a camera without any residual: all-NaN
        robust = np.nanmedian(np.where(np.isfinite(sq), sq, np.nan), axis=0) / chi2.median(6)
        keep = np.isfinite(sq) & (sq <= chi2.ppf(trim_probability, 6) * robust[None, :])
    n_cam = len(channels)
    raw = np.zeros((n_cam, n_cam))
    counts = np.zeros((n_cam, n_cam), dtype=int)
    for i in range(n_cam):
        for j in range(i + 1, n_cam):
            both = keep[:, i] & keep[:, j]
            counts[i, j] = counts[j, i] = int(both.sum())
            if both.sum() < 2:
                continue
            ui, uj = u[both, i], u[both, j]
            raw[i, j] = raw[j, i] = float(np.sum(ui * uj) / np.sqrt(np.sum(ui * ui) * np.sum(uj * uj)))
    rho = np.clip(raw, 0.0, 0.95)
    np.fill_diagonal(rho, 1.0)
    w, v = np.linalg.eigh(rho)
    if w[0] < 0.05:
        rho = (v * np.maximum(w, 0.05)) @ v.T
        d = np.sqrt(np.diag(rho))
        rho = np.clip(rho / d[:, None] / d[None, :], 0.0, 0.95)
    iu = np.triu_indices(n_cam, 1)
    total = counts[iu].sum()
    scalar = float(np.sum(rho[iu] * counts[iu]) / total) if total else 0.0
    name = lambda i, j: _pair_key(channels[i], channels[j])  # noqa: E731
    return {"correlation": min(max(scalar, 0.0), 0.95),
            "pair_correlations": {name(i, j): float(rho[i, j]) for i, j in zip(*iu) if counts[i, j] >= 2},
            "pair_counts": {name(i, j): int(counts[i, j]) for i, j in zip(*iu)},
            "raw_pair_correlations": {name(i, j): float(raw[i, j]) for i, j in zip(*iu)},
            "trim_probability": trim_probability}


@dataclass
class TuneSpec:
    """What :func:`tune` searches: the starting value lists of a coordinate search.

    Every numeric list is a log-spaced grid (the gate's as ``1 - p``); a list of one value fixes
    that setting. The search (see :func:`tune`) sweeps one setting at a time over its list with
    the others held, widens a list by one log step past an edge whose value wins (up to
    ``max_widen`` times, never past the hard limits), repeats rounds until nothing changes, then
    ``refine`` times inserts the geometric midpoints next to the chosen value and sweeps again.
    The first round tries every value of each list; later sweeps are line searches that try the
    neighbours of the current value and walk while one of them is better.

    Attributes:
        base: config whose other fields are kept.
        correlation_options: of :data:`CORRELATION_OPTIONS`: ``independent``; ``joint`` with one
            scalar ``rho`` and ``joint_pairs`` with a ``rho`` per camera pair, both estimated by
            :func:`estimate_camera_correlation` on the tuning streams; ``covariance_intersection``;
            ``base`` keeps the base config's correlation fields.
        measurement_covariance_scales: global multiplier of every camera's covariance.
        camera_covariance_scales: per-camera multiplier (one coordinate per camera); ``(1.0,)``
            disables the per-camera search.
        process_noise_scales, initial_covariance_scales: as the config fields.
        gate_probabilities: chi-square gate probabilities (searched on ``1 - p``).
        state_models: of :data:`STATE_MODELS`.
        objective: ``rpe_combined`` (default): per stream ``trans RMSE [m] + rotation_weight x
            rotation RMSE [rad]`` of the per-frame RPE, averaged over streams; or
            ``rpe_translation_rmse`` / ``rpe_rotation_rmse_deg`` alone.
        rotation_weight: metres per radian in ``rpe_combined``. 10 = sqrt(100): MC-Fusion's fusion
            loss weights squared angle errors by lambda = 100 against squared translation errors,
            i.e. 10 on RMSE-scale errors; on the default data (~0.15 m, ~0.007 rad per frame) this
            gives rotation about a third of the objective, so neither part can be ignored.
        widen, max_widen, refine, max_rounds, max_evaluations: search control (see above);
            ``max_evaluations`` bounds the configs run (each runs every stream).
        refine_cameras: also refine the per-camera scales (off by default: six more coordinates
            at half steps roughly double the search for little gain).
        tolerance: relative objective difference below which two values of a sweep tie (ties
            keep the current value, else the one nearest the middle of the list, so a flat
            direction, e.g. an ever broader initial covariance, does not walk to an edge).
        calibrate_nees: after the search, scale ``R`` (all cameras), ``Q`` and ``P0`` by one factor
            ``k`` = train/val mean NEES / 6 and the gate threshold by ``k`` (every gate decision, so
            the estimate and its RPE, unchanged) so the train/val NEES is 6. This is how the
            *global* measurement-noise scale is chosen: a Kalman filter's mean depends only on the
            ratios of ``R``, ``Q``, ``P0`` (and the gate decisions), so the RPE cannot identify their
            common factor, and a search of it by RPE only drifts along that flat direction; the
            per-camera scales are renormalised to geometric mean 1 into the global one. The
            global scale list (default ``(1.0,)``) can still be searched by RPE before that.
    """

    base: EkfConfig = field(default_factory=EkfConfig)
    correlation_options: tuple = ("independent", "joint", "joint_pairs", "covariance_intersection")
    measurement_covariance_scales: tuple = (1.0,)
    camera_covariance_scales: tuple = (0.5, 1.0, 2.0)
    process_noise_scales: tuple = (1.0, 10.0, 100.0)
    initial_covariance_scales: tuple = (0.01, 1.0, 100.0)
    gate_probabilities: tuple = (0.99, 0.999, 0.9999)
    state_models: tuple = ("constant_velocity",)
    objective: str = "rpe_combined"
    rotation_weight: float = 10.0
    widen: bool = True
    max_widen: int = 6
    refine: int = 1
    max_rounds: int = 4
    max_evaluations: int = 200
    tolerance: float = 1e-4
    refine_cameras: bool = False
    calibrate_nees: bool = True

    OBJECTIVES = ("rpe_combined", "rpe_translation_rmse", "rpe_rotation_rmse_deg")

    def __post_init__(self):
        if self.objective not in self.OBJECTIVES:
            raise ConfigError(f"TuneSpec.objective: {self.objective!r} is not one of {self.OBJECTIVES}")
        for name in ("correlation_options", "measurement_covariance_scales", "camera_covariance_scales",
                     "process_noise_scales", "initial_covariance_scales", "gate_probabilities", "state_models"):
            values = tuple(getattr(self, name))
            if not values:
                raise ConfigError(f"TuneSpec.{name}: needs at least one value")
            if len(set(values)) != len(values):
                raise ConfigError(f"TuneSpec.{name}: duplicate values {values}")
            setattr(self, name, values)
        bad = [o for o in self.correlation_options if o not in CORRELATION_OPTIONS]
        if bad:
            raise ConfigError(f"TuneSpec.correlation_options: {bad[0]!r} is not one of {CORRELATION_OPTIONS}")
        bad = [o for o in self.state_models if o not in STATE_MODELS]
        if bad:
            raise ConfigError(f"TuneSpec.state_models: {bad[0]!r} is not one of {STATE_MODELS}")
        for name in ("measurement_covariance_scales", "camera_covariance_scales", "process_noise_scales",
                     "initial_covariance_scales"):
            values = tuple(float(v) for v in getattr(self, name))
            if not all(np.isfinite(v) and v > 0 for v in values):
                raise ConfigError(f"TuneSpec.{name}: expected positive numbers, got {values}")
            setattr(self, name, values)
        gates = tuple(float(v) for v in self.gate_probabilities)
        if not all(0.0 < g < 1.0 for g in gates):
            raise ConfigError(f"TuneSpec.gate_probabilities: expected probabilities in (0, 1), got {gates}")
        self.gate_probabilities = gates
        if not (np.isfinite(self.rotation_weight) and self.rotation_weight >= 0):
            raise ConfigError(f"TuneSpec.rotation_weight: expected >= 0, got {self.rotation_weight!r}")

    def to_dict(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, EkfConfig) else (list(v) if isinstance(v, tuple) else v)
        return out


@dataclass
class TuneResult:
    """What :func:`tune` found: the chosen config, every config run, what was searched.

    ``search`` holds, per searched setting, its final value list, the chosen value, how often its
    range was widened and whether the choice sits on an edge (``on_edge``; only where a hard limit
    or the evaluation budget stopped the widening, ``stopped_by``). ``correlation`` is the
    :func:`estimate_camera_correlation` result (None when no joint option was searched).
    """

    config: EkfConfig
    table: list
    spec: TuneSpec
    streams: list
    search: dict = field(default_factory=dict)
    correlation: dict | None = None
    best: dict | None = None

    def to_dict(self) -> dict:
        versions = {}
        for pkg in ("numpy", "scipy", "filterpy"):
            try:
                versions[pkg] = importlib.metadata.version(pkg)
            except importlib.metadata.PackageNotFoundError:
                versions[pkg] = None
        return {"method": "ekf", "config": self.config.to_dict(), "spec": self.spec.to_dict(),
                "best": self.best, "search": self.search, "correlation": self.correlation,
                "streams": self.streams, "table": self.table, "versions": versions}

    def save(self, path):
        """Write the result as JSON atomically; :func:`load_config` reads the config back."""
        from vobench.formats import atomic_write_text

        return atomic_write_text(path, json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")


def _true_relative(truth, n_steps: int, name: str) -> np.ndarray:
    poses = truth.poses if isinstance(truth, Trajectory) else geometry.as_poses(truth, f"truth of {name!r}")
    if poses.shape[0] != n_steps + 1:
        raise DataError(f"truth of {name!r}: expected {n_steps + 1} poses (one per timestamp), got {poses.shape[0]}")
    return geometry.consecutive_relative_poses(poses)


def evaluate_config(prepared, true_relative, true_twists, config: EkfConfig, rotation_weight: float = 10.0) -> dict:
    """Scores of one config over prepared streams (what :func:`tune` ranks): per-frame RPE RMSE
    (translation m, rotation deg) per stream averaged over streams, ``rpe_combined`` (m + weight x
    rad), mean NEES of the posterior twist, fraction of tested measurements the gate rejected."""
    trans, rot, mean_nees, rejected, tested = [], [], [], 0, 0
    for prep, rel, tw in zip(prepared, true_relative, true_twists):
        res = fuse(None, config, _prepared=prep)
        err = geometry.compose(geometry.inverse(rel), res.relative_poses)   # == consecutive-frame RPE (tested)
        trans.append(float(np.sqrt(np.mean(np.sum(err[:, :3, 3] ** 2, axis=1)))))
        rot.append(float(np.sqrt(np.mean(geometry.rotation_angle(err[:, :3, :3]) ** 2))))
        mean_nees.append(float(np.mean(res.nees(tw))))
        rejected += int(np.sum(res.status == FusedResult.REJECTED))
        tested += int(np.sum((res.status == FusedResult.ACCEPTED) | (res.status == FusedResult.REJECTED)))
    trans, rot = np.array(trans), np.array(rot)
    return {"rpe_translation_rmse": float(trans.mean()), "rpe_rotation_rmse_deg": float(np.degrees(rot).mean()),
            "rpe_combined": float(np.mean(trans + rotation_weight * rot)), "mean_nees": float(np.mean(mean_nees)),
            "rejected_fraction": rejected / tested if tested else 0.0}


def tune(train_streams, truths, spec: TuneSpec | None = None, progress: bool = True) -> TuneResult:
    """Choose the EKF's noise settings and correlation treatment on train/val streams.

    Searched (:class:`TuneSpec`): the correlation treatment, the global and per-camera measurement
    covariance scales, the process-noise scale, the initial-covariance scale, the gate
    probability (and the state model if several are listed), by coordinate descent: one setting
    at a time is swept over its list with the others held at their current best; a numeric list
    whose edge value wins is widened by one log step past that edge and swept again (so the
    chosen value ends with a tried value on each side, unless a hard limit or the budget stopped
    it, which ``search[...]["on_edge"]`` records); rounds repeat until no setting changes
    (``max_rounds``); then ``refine`` times the geometric midpoints next to each chosen value are
    added and the rounds rerun. Every config is run on every stream once (cached). Ties keep the
    current value (then the first in list order): deterministic, no randomness.

    Args:
        train_streams: :class:`CameraMeasurements` of training/validation sequences only; a stream
            whose ``split`` is ``"test"`` raises :class:`ConfigError` (the paper tuned on its test
            sequences; vobench does not).
        truths: one ground truth per stream: world <- vehicle poses ``(T + 1, 4, 4)`` or a
            :class:`Trajectory` at the stream's timestamps.
        spec: the search (default :class:`TuneSpec`).

    Returns:
        :class:`TuneResult`.
    """
    import time

    spec = spec or TuneSpec()
    streams = list(train_streams)
    truths = list(truths)
    if not streams:
        raise ConfigError("tune: needs at least one training/validation stream")
    if len(truths) != len(streams):
        raise ConfigError(f"tune: {len(truths)} ground truths for {len(streams)} streams")
    for s in streams:
        if not isinstance(s, CameraMeasurements):
            raise ConfigError(f"tune: expected CameraMeasurements, got {type(s).__name__}")
        if s.split is not None and s.split.lower() == "test":
            raise ConfigError(f"tune: stream {s.name!r} is marked split='test'; tune only on train/val data")
    tick = time.perf_counter()
    true_rel = [_true_relative(tr, s.n_steps, s.name) for s, tr in zip(streams, truths)]
    true_tw = [relative_poses_to_twists(rel, s.dt) for rel, s in zip(true_rel, streams)]
    prepared = [_prepare(s) for s in streams]
    correlation = None
    if {"joint", "joint_pairs"} & set(spec.correlation_options):
        correlation = estimate_camera_correlation(prepared, truths)
    channels = sorted({c for s in streams for c in s.channels})
    base = spec.base

    # ---- the settings searched: (name, kind, values); numeric values are in log space order
    params = [("correlation", "cat", list(spec.correlation_options)),
              ("measurement_covariance_scale", "log", sorted(spec.measurement_covariance_scales)),
              ("process_noise_scale", "log", sorted(spec.process_noise_scales))]
    if len(spec.camera_covariance_scales) > 1:
        params += [(f"camera:{c}", "log", sorted(spec.camera_covariance_scales)) for c in channels]
    params += [("gate_tail", "log", sorted(1.0 - g for g in spec.gate_probabilities)),
               ("initial_covariance_scale", "log", sorted(spec.initial_covariance_scales)),
               ("state_model", "cat", list(spec.state_models))]
    names = [p[0] for p in params]
    kinds = {p[0]: p[1] for p in params}
    grids = {p[0]: list(p[2]) for p in params}

    def start_value(name):
        grid = grids[name]
        if name == "correlation":
            return next((o for o in ("base", "independent") if o in grid), grid[0])
        current = {"measurement_covariance_scale": base.measurement_covariance_scale,
                   "process_noise_scale": base.process_noise_scale,
                   "gate_tail": None if base.gate_probability is None else 1.0 - base.gate_probability,
                   "initial_covariance_scale": base.initial_covariance_scale,
                   "state_model": base.state_model}.get(name)
        if name.startswith("camera:"):
            current = base.camera_covariance_scales.get(name[7:], 1.0)
        for v in grid:
            if current is not None and (v == current or (kinds[name] == "log" and np.isclose(v, current, rtol=1e-9))):
                return v
        return grid[(len(grid) - 1) // 2] if kinds[name] == "log" else grid[0]

    point = {n: start_value(n) for n in names}

    def make_config(pt) -> EkfConfig:
        opt = pt["correlation"]
        changes = {}
        if opt == "independent":
            changes = {"correlation_model": "independent", "correlation": 0.0, "pair_correlations": {}}
        elif opt == "joint":
            changes = {"correlation_model": "joint", "correlation": correlation["correlation"], "pair_correlations": {}}
        elif opt == "joint_pairs":
            changes = {"correlation_model": "joint", "correlation": correlation["correlation"],
                       "pair_correlations": dict(correlation["pair_correlations"])}
        elif opt == "covariance_intersection":
            changes = {"correlation_model": "covariance_intersection"}
        cams = dict(base.camera_covariance_scales)
        cams.update({n[7:]: float(pt[n]) for n in names if n.startswith("camera:")})
        return base.replace(state_model=pt["state_model"], process_noise_scale=float(pt["process_noise_scale"]),
                            initial_covariance_scale=float(pt["initial_covariance_scale"]),
                            measurement_covariance_scale=float(pt["measurement_covariance_scale"]),
                            gate_probability=float(1.0 - pt["gate_tail"]), camera_covariance_scales=cams,
                            **changes)

    cache: dict = {}
    table: list = []
    budget = {"left": int(spec.max_evaluations)}

    def score(pt) -> float:
        key = tuple(pt[n] for n in names)
        if key not in cache:
            if budget["left"] <= 0:
                return np.inf
            budget["left"] -= 1
            cfg = make_config(pt)
            row = {"correlation_option": pt["correlation"], "correlation_model": cfg.correlation_model,
                   "state_model": cfg.state_model, "process_noise_scale": cfg.process_noise_scale,
                   "initial_covariance_scale": cfg.initial_covariance_scale,
                   "measurement_covariance_scale": cfg.measurement_covariance_scale,
                   "gate_probability": cfg.gate_probability,
                   "camera_covariance_scales": {n[7:]: float(pt[n]) for n in names if n.startswith("camera:")}}
            row.update(evaluate_config(prepared, true_rel, true_tw, cfg.replace(fast_update=True),
                                       spec.rotation_weight))
            if not np.isfinite(row[spec.objective]):
                raise ConfigError("tune: a candidate produced a non-finite objective; check the streams")
            table.append(row)
            cache[key] = row
        return cache[key][spec.objective]

    widened = {n: 0 for n in names}
    stopped = {n: None for n in names}

    def limits(name):
        return _SEARCH_LIMITS["camera" if name.startswith("camera:") else name]

    def sweep(name, full: bool) -> bool:
        """Line search along one setting: a categorical one tries every option; a numeric one tries
        its whole list (``full``, the first round) or the neighbours of the current value, and walks
        while one is better, widening the list past an edge that wins. Returns whether the value
        changed."""
        grid = grids[name]
        changed = False
        while True:
            cur = grid.index(point[name])
            window = list(range(len(grid))) if kinds[name] != "log" or full else \
                [j for j in (cur - 1, cur, cur + 1) if 0 <= j < len(grid)]
            vals = {j: score({**point, name: grid[j]}) for j in window}
            best = min(vals.values())
            if not np.isfinite(best):
                stopped[name] = stopped[name] or "budget"
                return changed
            # values within the tolerance of the best tie: keep the current value if it is interior
            # (or categorical), else the tied value nearest the middle of the list
            tied = [j for j in window if vals[j] <= best + spec.tolerance * abs(best)]
            edge = (0, len(grid) - 1)
            if cur in tied and (kinds[name] != "log" or cur not in edge or len(tied) == 1):
                i = cur
            elif kinds[name] != "log":
                i = tied[0]
            else:
                i = min(tied, key=lambda j: (abs(j - 0.5 * (len(grid) - 1)), j))
            if i != cur:
                point[name] = grid[i]
                changed = True
                if kinds[name] == "log":
                    continue  # walk on from the new value
                return changed
            if kinds[name] == "log" and len(grid) > 1 and spec.widen and i in edge:
                j = 1 if i == 0 else len(grid) - 2
                new = grid[i] * (grid[i] / grid[j])  # the edge wins: one log step further
                lo, hi = limits(name)
                if widened[name] >= spec.max_widen:
                    stopped[name] = "max_widen"
                elif not lo <= new <= hi:
                    stopped[name] = "hard limit"
                elif budget["left"] <= 0:
                    stopped[name] = "budget"
                else:
                    widened[name] += 1
                    grid.insert(0, new) if i == 0 else grid.append(new)
                    continue
            return changed

    def rounds(first: bool = False):
        for r in range(spec.max_rounds):
            if not any([sweep(n, first and r == 0) for n in names if len(grids[n]) > 1]):
                break

    rounds(first=True)
    for _ in range(spec.refine):
        for n in names:
            grid = grids[n]
            if kinds[n] != "log" or len(grid) < 2 or (n.startswith("camera:") and not spec.refine_cameras):
                continue
            i = grid.index(point[n])
            extra = [np.sqrt(grid[i] * grid[j]) for j in (i - 1, i + 1) if 0 <= j < len(grid)]
            grids[n] = sorted(set(grid) | set(extra))
        rounds()

    chosen = make_config(point)
    best_row = cache[tuple(point[n] for n in names)]
    calibration = None
    if spec.calibrate_nees and np.isfinite(best_row["mean_nees"]) and best_row["mean_nees"] > 0:
        # the mean of a Kalman filter is unchanged when R, Q and P0 are all scaled by one factor k
        # (and the gate threshold by k, which keeps every gate decision): RPE cannot choose that
        # factor, consistency can. k = train/val mean NEES / 6 makes it 6 (NEES scales as 1/k).
        k = best_row["mean_nees"] / 6.0
        cams = {c: v for c, v in chosen.camera_covariance_scales.items()}
        gm = float(np.exp(np.mean(np.log(list(cams.values()))))) if cams else 1.0
        threshold = chi2.isf(1.0 - chosen.gate_probability, 6)
        tail = max(float(chi2.sf(threshold * 1.0 / k, 6)), 1e-15)
        chosen = chosen.replace(measurement_covariance_scale=chosen.measurement_covariance_scale * gm * k,
                                camera_covariance_scales={c: v / gm for c, v in cams.items()},
                                process_noise_scale=chosen.process_noise_scale * k,
                                initial_covariance_scale=chosen.initial_covariance_scale * k,
                                min_variance=chosen.min_variance * k,  # part of R: scaled with it
                                gate_probability=1.0 - tail)
        row = dict(best_row, measurement_covariance_scale=chosen.measurement_covariance_scale,
                   camera_covariance_scales=dict(chosen.camera_covariance_scales),
                   process_noise_scale=chosen.process_noise_scale,
                   initial_covariance_scale=chosen.initial_covariance_scale,
                   gate_probability=chosen.gate_probability, calibrated=True)
        row.update(evaluate_config(prepared, true_rel, true_tw, chosen.replace(fast_update=True), spec.rotation_weight))
        table.append(row)
        calibration = {"nees_before": best_row["mean_nees"], "factor": k, "camera_geometric_mean": gm,
                       "nees_after": row["mean_nees"], "gate_probability_before": 1.0 - float(point["gate_tail"]),
                       "gate_probability_after": chosen.gate_probability}
        best_row = row
    chosen = chosen.replace(fast_update=base.fast_update)
    search = {}
    for n in names:
        grid = grids[n]
        value = point[n]
        on_edge = kinds[n] == "log" and len(grid) > 1 and value in (grid[0], grid[-1])
        shown = (lambda v: float(1.0 - v)) if n == "gate_tail" else (lambda v: v)
        search["gate_probability" if n == "gate_tail" else n] = {
            "values": [shown(v) for v in grid], "chosen": shown(value), "widened": widened[n],
            "on_edge": bool(on_edge), "stopped_by": stopped[n] if on_edge else None}
    best_row = dict(best_row, calibration=calibration, evaluations=len(table),
                    seconds=round(time.perf_counter() - tick, 2),
                    objective=spec.objective, rotation_weight=spec.rotation_weight)
    result = TuneResult(chosen, table, spec, [{"name": s.name, "split": s.split, "steps": s.n_steps} for s in streams],
                        search=search, correlation=correlation, best=best_row)
    if progress:
        log.info("ekf tune: %d configs x %d streams in %.0f s; best %s meas_scale=%.3g process_noise_scale=%.3g "
                 "gate=%.6g %s=%.4f (trans %.4f m, rot %.4f deg, NEES %.2f)", len(table), len(streams),
                 best_row["seconds"], point["correlation"], chosen.measurement_covariance_scale,
                 chosen.process_noise_scale, chosen.gate_probability, spec.objective, best_row[spec.objective],
                 best_row["rpe_translation_rmse"], best_row["rpe_rotation_rmse_deg"], best_row["mean_nees"])
    return result
