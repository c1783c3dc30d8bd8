"""The whole study in one call: render the default data, train the learned methods, run every
method on the test split, write the tables and plots; with ``faults`` (``vobench benchmark
--faults``) then every method again under each camera fault of the standard suite, and the
robustness tables.

Each stage is resumable: an existing dataset is reused, a training run continues from its
``last.pt`` (or is skipped when its ``best.pt`` exists and it finished), finished sequences are
skipped by the runner. Stage timings go to ``<results>/benchmark.json``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from vobench import formats, tables
from vobench.data.splits import DEFAULT_MIN_PATH_LENGTH
from vobench.errors import ConfigError, DataError
from vobench.methods import available_methods, get_method
from vobench.provenance import run_record

__all__ = ["BenchmarkConfig", "QUICK", "FULL", "run_benchmark", "write_fault_tables"]

#: methods in the order they run (EKF consumes MC-Fusion's per-camera outputs)
METHOD_ORDER = ("zero-motion", "constant-velocity", "orb", "deepvo", "mcfusion", "ekf")


@dataclass
class BenchmarkConfig:
    """What :func:`run_benchmark` does.

    Attributes:
        data: dataset folder; rendered with ``synth`` settings when it holds no dataset.
        results: results root (tables in ``results/tables``, figures in ``results/plots``).
        runs: training runs root (``runs/<method>/best.pt``).
        synth: keyword arguments of :func:`vobench.synth.generate` (empty: its defaults).
        train_overrides: per learned method, config fields to override (e.g. epochs).
        pretrain: fields of :class:`vobench.learning.flow_pretrain.FlowPretrainConfig`: the
            encoder is first pretrained on DIS optical flow of the training split (``runs/encoder``)
            and every learned method starts from it (its ``encoder_weights_field``, unless
            ``train_overrides`` sets that field). None: no pretraining (encoders start at random).
        methods: which methods to run.
        workers: parallel processes for rendering and for the runner.
        split: the split methods are scored on.
        drop_static, min_path_length: the paper's protocol, on by default: sequences whose
            ground-truth path is shorter than ``min_path_length`` m are dropped from every split
            (pretraining, training, EKF tuning and the scored split); the dropped names are in
            ``benchmark.json`` (stage ``data``) and the scored split's count in the table footnotes.
        verify_synth: refuse a synthetic dataset already in ``data`` that was rendered with other
            arguments than ``synth`` (on for the study's own folders; the CLI turns it off for a
            ``--data`` the user names).
        faults: camera-fault suite run after the clean benchmark (``vobench benchmark --faults``:
            :data:`vobench.faults.STANDARD_SUITE`), name -> spec; every method that ran is run again
            on the scored split under each fault set (``results/faults/<name>/<method>/``) and the
            robustness tables (``tables/robustness_rpe*.md``, ``robustness.csv``) and the
            degradation figure (``plots/degradation.png``) are written. None: no fault stage.
        fault_seed: the seed of every fault set of the suite.
    """

    data: Path = Path("data/default")
    results: Path = Path("results")
    runs: Path = Path("runs")
    synth: dict = field(default_factory=dict)
    train_overrides: dict = field(default_factory=dict)
    pretrain: dict | None = field(default_factory=dict)
    methods: tuple = METHOD_ORDER
    workers: int = 2
    split: str = "test"
    drop_static: bool = True
    min_path_length: float = DEFAULT_MIN_PATH_LENGTH
    verify_synth: bool = True
    faults: dict | None = None
    fault_seed: int = 0


#: the full default study (what results/ holds)
FULL = BenchmarkConfig()

#: a few-minute smoke version on a tiny dataset, kept apart from the committed results: 4 routes
#: (train, val, 2 test) of a seed whose every route drives at least 30 m in its 48 frames (with v2's
#: paired routes, seed 0's train route is stationary and the static rule emptied the train split)
QUICK = BenchmarkConfig(
    data=Path("data/quick"), results=Path("runs/quick/results"), runs=Path("runs/quick"),
    synth={"routes": 4, "frames": 48, "seed": 4},
    train_overrides={"deepvo": {"epochs": 1}, "mcfusion": {"epochs": 1, "epochs_fusion": 1}},
    pretrain={"epochs": 1, "stride": 8},
)


def _has_dataset(path: Path) -> bool:
    from vobench.data.open import detect_kind

    try:
        detect_kind(path)
        return True
    except Exception:  # noqa: BLE001 - no dataset there yet
        return False


def _check_synthetic_args(root: Path, synth: dict) -> None:
    """Refuse a synthetic dataset at ``root`` rendered with other arguments than the study asks
    for (e.g. the previous version's default data left in ``data/default``): the benchmark would
    otherwise score the new methods on old data without a word. Real datasets pass."""
    from vobench.synth import DEFAULTS
    from vobench.synth.writer import FORMAT_VERSION, MANIFEST

    manifest = root / MANIFEST
    if not manifest.is_file():
        return
    try:
        found = json.loads(manifest.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{manifest}: unreadable synthetic-dataset manifest ({exc})") from None
    want = {**DEFAULTS, **synth}
    want["size"] = [int(v) for v in want["size"]]
    want["conditions"] = list(want["conditions"])
    diff = [f"{k} {found.get(k)!r} (needs {want[k]!r})" for k in sorted(want) if found.get(k) != want[k]]
    if found.get("format_version") != FORMAT_VERSION:
        diff.insert(0, f"format_version {found.get('format_version')!r} (needs {FORMAT_VERSION})")
    if diff:
        raise ConfigError(f"{root}: holds a synthetic dataset rendered with other arguments than this study's: "
                          f"{'; '.join(diff)}. Move it away (the benchmark then renders the right one) or "
                          f"pass the data it was rendered for")


def run_benchmark(config: BenchmarkConfig = FULL, progress: bool = True, log=print) -> dict:
    """Run the study; returns the stage record written to ``<results>/benchmark.json``."""
    from vobench.data import open_dataset
    from vobench.runner import run_method

    record = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(config).items()},
              "stages": {}}
    results = Path(config.results)
    results.mkdir(parents=True, exist_ok=True)

    def stage(name, fn):
        start = time.perf_counter()
        out = fn()
        record["stages"][name] = {"seconds": round(time.perf_counter() - start, 2), **(out or {})}
        log(f"[benchmark] {name}: {record['stages'][name]['seconds']:.1f} s")
        return out

    def render():
        if _has_dataset(Path(config.data)):
            if config.verify_synth:
                _check_synthetic_args(Path(config.data), config.synth)
            return {"rendered": False}
        from vobench.synth import generate

        generate(config.data, workers=config.workers, progress=progress, **config.synth)
        return {"rendered": True}

    stage("data", render)
    dataset = open_dataset(config.data)
    record["stages"]["data"]["static_dropped"] = _static_report(dataset, config)
    known = available_methods()
    methods = [get_method(m).name for m in config.methods if m in known or ":" in m]
    for m in config.methods:
        if m not in known and ":" not in m:
            log(f"[benchmark] {m}: not available in this build, skipped")
    fitted: dict = {}
    ran: dict = {}  # method -> the artifacts its clean run used (the fault runs reuse them)
    encoder_weights = None
    if config.pretrain is not None and any(get_method(m).encoder_weights_field for m in methods):
        info = stage("pretrain encoder", lambda: _pretrain(dataset, config, progress))
        encoder_weights = info["encoder"]
    for method in methods:
        spec = get_method(method)
        if spec.can_fit:
            # e.g. the EKF is tuned on, and runs on, MC-Fusion's per-camera outputs
            upstream = fitted.get(spec.depends_on, {}).get("checkpoint") if spec.depends_on else None
            if spec.depends_on and upstream is None:
                log(f"[benchmark] {method}: needs {spec.depends_on} in the same benchmark, skipped")
                continue
            fitted[method] = stage(f"fit {method}", lambda m=method, u=upstream: _fit(m, dataset, config, progress, u,
                                                                               encoder_weights, log))
        elif spec.needs_checkpoint:
            log(f"[benchmark] {method}: needs a checkpoint and has no fit hook, skipped")
            continue
        info = fitted.get(method, {})
        ran[method] = info
        summary = stage(f"run {method}", lambda m=method, i=info: {"summary": run_method(
            m, config.data, results, split=config.split, checkpoint=i.get("checkpoint"), config=i.get("config"),
            workers=config.workers, progress=progress, drop_static=config.drop_static,
            min_path_length=config.min_path_length, runs_dir=config.runs,
            # the benchmark owns its results folder: results of an earlier checkpoint/config are redone
            replace_other_keys=True).line()})
        log(summary["summary"])
    stage("tables", lambda: {"files": [str(p) for p in write_tables(results)]})
    stage("plots", lambda: {"files": len(_plots(results, config.data))})
    if config.faults:
        _fault_suite(config, ran, stage, progress, log)
    record.update(run_record(kind="benchmark"))
    formats.atomic_write_text(results / "benchmark.json", json.dumps(record, indent=2) + "\n")
    log((results / "tables" / "table2_rpe.md").read_text())
    return record


def _fault_suite(config: BenchmarkConfig, ran: dict, stage, progress: bool, log) -> None:
    """Every method of the clean run again under each fault set of ``config.faults``, then the
    robustness tables and the degradation figure."""
    from vobench.faults import standard_suite
    from vobench.runner import run_method

    results = Path(config.results)
    for faults in standard_suite(config.fault_seed, config.faults):
        for method, info in ran.items():
            summary = stage(f"fault {faults.name} {method}", lambda m=method, i=info, f=faults: {"summary": run_method(
                m, config.data, results, split=config.split, checkpoint=i.get("checkpoint"), config=i.get("config"),
                workers=config.workers, progress=progress, drop_static=config.drop_static,
                min_path_length=config.min_path_length, runs_dir=config.runs, faults=f,
                replace_other_keys=True).line()})
            log(summary["summary"])
    stage("fault tables", lambda: {"files": [str(p) for p in write_fault_tables(results)]})


def write_fault_tables(results) -> list:
    """The robustness tables (``tables/robustness_rpe.md``, ``robustness_rpe_rot.md``,
    ``robustness.csv``, and one row per fault in ``robustness_overview_rpe.md`` /
    ``robustness_overview_rpe_rot.md``; :mod:`vobench.robustness`) and ``plots/degradation.png|pdf``."""
    from vobench import robustness
    from vobench.plots import plot_degradation

    results = Path(results)
    summary = robustness.summarise_faults(results)
    written = [formats.atomic_write_text(results / "tables" / f"robustness_{stem}.md",
                                         robustness.format_fault_table(summary, "md", part))
               for part, stem in (("trans", "rpe"), ("rot", "rpe_rot"))]
    written.append(formats.atomic_write_text(results / "tables" / "robustness.csv",
                                             robustness.format_fault_table(summary, "csv")))
    written += [formats.atomic_write_text(results / "tables" / f"robustness_overview_{stem}.md",
                                          robustness.format_fault_overview(summary, part))
                for part, stem in (("trans", "rpe"), ("rot", "rpe_rot"))]
    try:
        written += plot_degradation(summary, results / "plots" / "degradation")
    except DataError:
        pass  # only reference methods ran: nothing to draw
    return written


def _sequences(dataset, split: str, config: BenchmarkConfig) -> list:
    """The sequences of ``split`` under the benchmark's static-scene rule."""
    return list(dataset.sequences(split, drop_static=config.drop_static, min_path_length=config.min_path_length))


def _static_report(dataset, config: BenchmarkConfig) -> dict:
    """split -> names of the sequences the static rule drops (empty lists when it is off)."""
    from vobench.data.splits import drop_static

    splits = dict.fromkeys(("train", "val", config.split))
    if not config.drop_static:
        return {s: [] for s in splits}
    return {s: drop_static(dataset, dataset.sequence_names(s), config.min_path_length)[1] for s in splits}


def _pretrain(dataset, config: BenchmarkConfig, progress: bool) -> dict:
    """Flow-pretrain the encoder into ``runs/encoder`` (returns at once when it already finished)."""
    from vobench.configs import config_from_dict
    from vobench.learning.flow_pretrain import FlowPretrainConfig, pretrain_encoder

    record = pretrain_encoder(_sequences(dataset, "train", config), _sequences(dataset, "val", config),
                              Path(config.runs) / "encoder",
                              config_from_dict(FlowPretrainConfig, dict(config.pretrain), "benchmark pretrain"),
                              progress=progress, resume=True)
    last = record["history"][-1] if record["history"] else {}
    return {"encoder": record["encoder"], "train_pairs": record["train_pairs"],
            **{k: last[k] for k in ("train_epe", "val_epe_conv6", "val_zero_flow_epe_conv6") if k in last}}


def _fit(method: str, dataset, config: BenchmarkConfig, progress: bool, checkpoint=None, encoder_weights=None,
         log=print) -> dict:
    """Train / tune ``method`` into ``runs/<method>``; resume=True continues a killed run and
    returns at once when it already finished.

    A run folder trained with another config (a preset changed since, or other
    ``train_overrides``) is moved aside to ``<folder>.replaced-<UTC time>``, never deleted, and
    trained afresh: the benchmark owns its runs folder as it owns its results folder. For a
    two-stage method only the stage folder whose stored config differs is moved.
    """
    from vobench.errors import ConfigChangedError

    spec = get_method(method)
    overrides = dict(config.train_overrides.get(method) or {})
    if encoder_weights and spec.encoder_weights_field:
        overrides.setdefault(spec.encoder_weights_field, str(encoder_weights))
    # the shared trainer resumes a config=None run with the config stored in it; naming the preset
    # makes it compare the stored config with today's preset, so a changed preset is seen
    preset = "default" if spec.trainer_module else None
    moved = set()
    while True:
        try:
            return spec.fit(_sequences(dataset, "train", config), _sequences(dataset, "val", config),
                            Path(config.runs) / method, config=preset,
                            overrides=overrides or None, resume=True, checkpoint=checkpoint, progress=progress)
        except ConfigChangedError as exc:
            run_dir = Path(exc.run_dir)
            if run_dir in moved:  # the fresh run itself differs: not a stale folder
                raise
            moved.add(run_dir)
            stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
            aside = run_dir.with_name(f"{run_dir.name}.replaced-{stamp}")
            for n in range(2, 100):
                if not aside.exists():
                    break
                aside = run_dir.with_name(f"{run_dir.name}.replaced-{stamp}-{n}")
            run_dir.rename(aside)
            log(f"[benchmark] {method}: {exc}; moved that run to {aside} and training afresh")


def write_tables(results) -> list:
    """Table II (per condition: RPE translation and rotation, APE, KITTI) and Table I (per camera,
    translation and rotation) as Markdown and CSV (Table II RPE also LaTeX), every cell with its
    95 % interval and sequence count; the paired comparisons of every pair of methods and each
    method's condition effects (``compare_rpe*.md|csv``, ``conditions_rpe*.md``)."""
    from vobench import comparison

    results = Path(results)
    out = results / "tables"
    alignments = tables.alignments_of(results)
    static = tables.static_dropped_of(results)
    rows = tables.load_results(results)
    matching = tables.matching_note(rows)
    written = []

    def write(name, text):
        written.append(formats.atomic_write_text(out / name, text))

    for metric, part, stem in (("rpe", "trans", "rpe"), ("rpe", "rot", "rpe_rot"), ("ape", "trans", "ape"),
                               ("kitti", "trans", "kitti")):
        summary = tables.summarise(rows, metric=metric, by="condition", part=part)
        write(f"table2_{stem}.md", tables.format_table(summary, "md", metric=metric, alignments=alignments, part=part,
                                                       static_dropped=static, matching=matching))
        write(f"table2_{stem}.csv", tables.format_table(summary, "csv"))
        if metric == "rpe":
            write(f"table2_{stem}.tex", tables.format_table(summary, "latex", metric=metric, alignments=alignments,
                                                            part=part, static_dropped=static, matching=matching))
    pooled = tables.summarise(rows, metric="rpe", by="condition", aggregate="pooled")
    write("table2_rpe_pooled.md", tables.format_table(pooled, "md", alignments=alignments, aggregate="pooled",
                                                      static_dropped=static, matching=matching))
    for part, suffix in (("trans", ""), ("rot", "_rot")):
        cams = tables.summarise(rows, metric="rpe", by="camera", part=part)
        if not len(cams):
            continue
        write(f"table1_cameras{suffix}.md", tables.format_table(cams, "md", part=part, static_dropped=static))
        write(f"table1_cameras{suffix}.csv", tables.format_table(cams, "csv"))
        for cond in ("day", "rain", "night"):
            per = tables.summarise(rows, metric="rpe", by="camera", split=cond, part=part)
            if len(per):
                write(f"table1_cameras_{cond}{suffix}.md", tables.format_table(per, "md", part=part,
                                                                                static_dropped=static))
    methods = rows["method"].unique()
    for part, suffix in (("trans", ""), ("rot", "_rot")):
        if len(methods) >= 2:
            pairs = comparison.compare_all(rows, metric="rpe", part=part)
            write(f"compare_rpe{suffix}.md", comparison.format_comparisons(pairs, "md"))
            write(f"compare_rpe{suffix}.csv", comparison.format_comparisons(pairs, "csv"))
        effects = [e for m in tables.summarise(rows, metric="rpe").method.drop_duplicates()
                   for e in comparison.condition_effects(rows, m, "rpe", part,
                                                         keys=comparison.pairing_keys(results, m))]
        if effects:
            write(f"conditions_rpe{suffix}.md", comparison.format_effects(effects, "md", "rpe", part))
    from vobench.mcfusion.calibration import calibration_frame, summarise_calibration

    frame = calibration_frame(results)
    if len(frame):
        for by, name in ((("camera",), "calibration"), (("condition", "camera"), "calibration_by_condition")):
            table = summarise_calibration(frame, by=by)
            written.append(formats.atomic_write_text(out / f"{name}.md", tables.frame_to_markdown(table)))
            written.append(formats.atomic_write_text(out / f"{name}.csv",
                                                     table.to_csv(index=False, float_format="%.6g")))
    from vobench.consistency import consistency_frame, summarise_consistency

    frame = consistency_frame(results)  # EKF NEES vs chi-square bounds, rejected fraction (test split)
    if len(frame):
        table = summarise_consistency(frame)
        written.append(formats.atomic_write_text(out / "ekf_consistency.md", tables.frame_to_markdown(table)))
        written.append(formats.atomic_write_text(out / "ekf_consistency.csv",
                                                 table.to_csv(index=False, float_format="%.6g")))
    return written


def _plots(results, data) -> list:
    from vobench.plots import plot_all

    return plot_all(results, Path(results) / "plots", data=data)
