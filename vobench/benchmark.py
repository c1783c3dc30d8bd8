"""The whole study in one call: render the default data, train the learned methods, run every
method on the test split, write the tables and plots.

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
from vobench.methods import REGISTRY
from vobench.provenance import run_record

__all__ = ["BenchmarkConfig", "QUICK", "FULL", "run_benchmark"]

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


#: the full default study (what results/ holds)
FULL = BenchmarkConfig()

#: a few-minute smoke version on a tiny dataset, kept apart from the committed results
QUICK = BenchmarkConfig(
    data=Path("data/quick"), results=Path("runs/quick/results"), runs=Path("runs/quick"),
    synth={"scenes": 6, "frames": 48},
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
            return {"rendered": False}
        from vobench.synth import generate

        generate(config.data, workers=config.workers, progress=progress, **config.synth)
        return {"rendered": True}

    stage("data", render)
    dataset = open_dataset(config.data)
    methods = [m for m in config.methods if m in REGISTRY]
    for m in config.methods:
        if m not in REGISTRY:
            log(f"[benchmark] {m}: not available in this build, skipped")
    fitted: dict = {}
    encoder_weights = None
    if config.pretrain is not None and any(REGISTRY[m].encoder_weights_field for m in methods):
        info = stage("pretrain encoder", lambda: _pretrain(dataset, config, progress))
        encoder_weights = info["encoder"]
    for method in methods:
        spec = REGISTRY[method]
        if spec.load_fit() is not None:
            # e.g. the EKF is tuned on, and runs on, MC-Fusion's per-camera outputs
            upstream = fitted.get(spec.depends_on, {}).get("checkpoint") if spec.depends_on else None
            if spec.depends_on and upstream is None:
                log(f"[benchmark] {method}: needs {spec.depends_on} in the same benchmark, skipped")
                continue
            fitted[method] = stage(f"fit {method}", lambda m=method, u=upstream: _fit(m, dataset, config, progress, u,
                                                                               encoder_weights))
        elif spec.needs_checkpoint:
            log(f"[benchmark] {method}: needs a checkpoint and has no fit hook, skipped")
            continue
        info = fitted.get(method, {})
        summary = stage(f"run {method}", lambda m=method, i=info: {"summary": run_method(
            m, config.data, results, split=config.split, checkpoint=i.get("checkpoint"), config=i.get("config"),
            workers=config.workers, progress=progress).line()})
        log(summary["summary"])
    stage("tables", lambda: {"files": [str(p) for p in write_tables(results)]})
    stage("plots", lambda: {"files": len(_plots(results, config.data))})
    record.update(run_record(kind="benchmark"))
    formats.atomic_write_text(results / "benchmark.json", json.dumps(record, indent=2) + "\n")
    log((results / "tables" / "table2_rpe.md").read_text())
    return record


def _pretrain(dataset, config: BenchmarkConfig, progress: bool) -> dict:
    """Flow-pretrain the encoder into ``runs/encoder`` (returns at once when it already finished)."""
    from vobench.configs import config_from_dict
    from vobench.learning.flow_pretrain import FlowPretrainConfig, pretrain_encoder

    record = pretrain_encoder(dataset.sequences("train"), dataset.sequences("val"), Path(config.runs) / "encoder",
                              config_from_dict(FlowPretrainConfig, dict(config.pretrain), "benchmark pretrain"),
                              progress=progress, resume=True)
    last = record["history"][-1] if record["history"] else {}
    return {"encoder": record["encoder"], "train_pairs": record["train_pairs"],
            **{k: last[k] for k in ("train_epe", "val_epe_conv6", "val_zero_flow_epe_conv6") if k in last}}


def _fit(method: str, dataset, config: BenchmarkConfig, progress: bool, checkpoint=None, encoder_weights=None) -> dict:
    """Train / tune ``method`` into ``runs/<method>``; resume=True continues a killed run and
    returns at once when it already finished."""
    spec = REGISTRY[method]
    overrides = dict(config.train_overrides.get(method) or {})
    if encoder_weights and spec.encoder_weights_field:
        overrides.setdefault(spec.encoder_weights_field, str(encoder_weights))
    return spec.load_fit()(list(dataset.sequences("train")), list(dataset.sequences("val")), Path(config.runs) / method,
                           overrides=overrides or None, resume=True, checkpoint=checkpoint, progress=progress)


def write_tables(results) -> list:
    """Table II (per condition: RPE, APE, KITTI) and Table I (per camera) as Markdown and CSV."""
    results = Path(results)
    out = results / "tables"
    alignments = tables.alignments_of(results)
    written = []
    for metric in ("rpe", "ape", "kitti"):
        summary = tables.summarise(results, metric=metric, by="condition")
        written.append(formats.atomic_write_text(out / f"table2_{metric}.md", tables.format_table(
            summary, "md", metric=metric, alignments=alignments)))
        written.append(formats.atomic_write_text(out / f"table2_{metric}.csv", tables.format_table(summary, "csv")))
    pooled = tables.summarise(results, metric="rpe", by="condition", aggregate="pooled")
    written.append(formats.atomic_write_text(out / "table2_rpe_pooled.md", tables.format_table(
        pooled, "md", alignments=alignments, aggregate="pooled")))
    cams = tables.summarise(results, metric="rpe", by="camera")
    if len(cams):
        written.append(formats.atomic_write_text(out / "table1_cameras.md", tables.format_table(cams, "md")))
        written.append(formats.atomic_write_text(out / "table1_cameras.csv", tables.format_table(cams, "csv")))
        for cond in ("day", "rain", "night"):
            per = tables.summarise(results, metric="rpe", by="camera", split=cond)
            if len(per):
                written.append(formats.atomic_write_text(out / f"table1_cameras_{cond}.md",
                                                         tables.format_table(per, "md")))
    from vobench.mcfusion.calibration import calibration_frame, summarise_calibration

    frame = calibration_frame(results)
    if len(frame):
        for by, name in ((("camera",), "calibration"), (("condition", "camera"), "calibration_by_condition")):
            table = summarise_calibration(frame, by=by)
            written.append(formats.atomic_write_text(out / f"{name}.md", tables.frame_to_markdown(table)))
            written.append(formats.atomic_write_text(out / f"{name}.csv", table.to_csv(index=False, float_format="%.6g")))
    return written


def _plots(results, data) -> list:
    from vobench.plots import plot_all

    return plot_all(results, Path(results) / "plots", data=data)
