"""The EKF as a benchmark method: :func:`run_sequence` on MC-Fusion's outputs, and :func:`fit` (tuning)."""

from __future__ import annotations

import json

from baselines.ekf.config import EkfConfig, load_config
from baselines.ekf.filter import fuse
from baselines.ekf.tuning import TuneSpec, tune
from vobench.consistency import save_outputs
from vobench.errors import ConfigError
from vobench.measurements import CameraMeasurements

__all__ = ["run_sequence", "mcfusion_measurements", "tune_on_sequences", "fit"]


def run_sequence(sequence, config: EkfConfig | None = None, camera: str | None = None, checkpoint=None,
                 measurements: CameraMeasurements | None = None, output_dir=None):
    """Run the EKF baseline on one sequence.

    The EKF consumes MC-Fusion's per-camera MDN outputs; until MC-Fusion inference is wired here,
    they must be passed as ``measurements``. ``camera`` restricts the fusion to one channel
    (a single-camera EKF). The trajectory starts at the identity, like DeepVO's and MC-Fusion's:
    a method never reads ground truth (RPE does not depend on the start; APE aligns first).
    With ``output_dir`` (the runner passes the sequence folder) the posterior twists, their
    covariances and every measurement's status go to ``<output_dir>/ekf_outputs.npz``
    (:func:`save_outputs`), from which :func:`consistency_frame` computes the NEES afterwards.

    Returns:
        :class:`vobench.methods.MethodResult` whose ``info`` holds the per-camera
        accepted/rejected/missing counts and the config.

    Raises:
        ConfigError: no ``measurements`` given (MC-Fusion outputs are required), unknown camera.
    """
    from vobench.method_api import MethodResult

    config = config or EkfConfig()
    if measurements is None:
        if checkpoint is None:
            raise ConfigError(
                "ekf: the EKF fuses MC-Fusion's per-camera MDN means and covariances; pass "
                "checkpoint=<MC-Fusion checkpoint> (vobench run --method ekf "
                "--checkpoint runs/mcfusion/fusion/best.pt) "
                f"or measurements=CameraMeasurements(...) (sequence {getattr(sequence, 'name', sequence)!r})")
        measurements = mcfusion_measurements(sequence, checkpoint)
    if camera is not None:
        measurements = measurements.select([camera])
    result = fuse(measurements, config)
    name = f"ekf:{getattr(sequence, 'name', measurements.name)}"
    info = {"counts": result.counts(), "config": config.to_dict(), "channels": list(measurements.channels)}
    if output_dir is not None:
        from pathlib import Path

        info["outputs"] = str(save_outputs(result, Path(output_dir) / "ekf_outputs.npz"))
    return MethodResult(result.trajectory(name=name), "complete",
                        frames_total=measurements.n_steps + 1, frames_tracked=measurements.n_steps + 1,
                        reference_camera=(getattr(sequence, "default_camera", None)
                                          if measurements.camera_timestamps is None
                                          else _mcfusion_reference_camera(checkpoint, sequence)),
                        info=info)


def mcfusion_measurements(sequence, checkpoint) -> CameraMeasurements:
    """Each camera's moment-matched MDN Gaussian from an MC-Fusion checkpoint, as EKF input.

    Runs the checkpoint's per-camera arms over ``sequence`` (the fusion module's output is not
    used); each camera's measurements are over its own frame pairs (``camera_timestamps``), the
    output steps the reference camera's frame pairs; missing pairs are NaN rows.
    """
    from vobench.mcfusion.inference import load_model, predict

    net, mcf_config, _ = load_model(checkpoint)
    prediction = predict(net, mcf_config, sequence, device=next(net.parameters()).device)
    return prediction.to_ekf_measurements(split=getattr(sequence, "split", None))


def _mcfusion_reference_camera(checkpoint, sequence=None) -> str | None:
    """The camera whose frame times MC-Fusion's (and so the EKF's) output steps are: the
    checkpoint's reference camera, or for a ``sequence`` that lacks it (a camera-missing fault)
    the camera MC-Fusion falls back to (:func:`vobench.mcfusion.inference.reference_camera_of`)."""
    if checkpoint is None:
        return None
    from vobench.mcfusion.inference import load_model, reference_camera_of

    config = load_model(checkpoint)[1]
    return config.reference_camera if sequence is None else reference_camera_of(sequence, config)


def tune_on_sequences(sequences, checkpoint, out_dir, spec: TuneSpec | None = None, progress: bool = True):
    """Tune the EKF on training/validation ``sequences`` with MC-Fusion's outputs from ``checkpoint``.

    Writes ``out_dir/config.json`` (the chosen :class:`EkfConfig`, what ``vobench run --method ekf
    --config`` takes) and ``out_dir/tuning.json`` (the whole search table, grid and streams).

    Returns:
        ``(TuneResult, path of config.json)``.

    Raises:
        ConfigError: a test-split sequence among ``sequences``, or none with ground truth.
    """
    from pathlib import Path

    from vobench.formats import atomic_write_text

    streams, truths = [], []
    for seq in sequences:
        if getattr(seq, "split", None) == "test":
            raise ConfigError(f"ekf tuning: sequence {seq.name} is in the test split; tune on train/val only")
        meas = mcfusion_measurements(seq, checkpoint)
        ref = seq.camera(_mcfusion_reference_camera(checkpoint)).ego_poses
        if ref is None or len(ref) != meas.n_steps + 1:
            continue
        streams.append(meas)
        truths.append(ref)
    if not streams:
        raise ConfigError("ekf tuning: no training/validation sequence with ground truth")
    result = tune(streams, truths, spec, progress=progress)
    out_dir = Path(out_dir)
    result.save(out_dir / "tuning.json")
    config_path = atomic_write_text(out_dir / "config.json", json.dumps(result.config.to_dict(), indent=2) + "\n")
    return result, config_path


def fit(train_sequences, val_sequences, out_dir, *, config=None, overrides=None, resume=False, checkpoint=None,
        progress=True, **_unused) -> dict:
    """What the built-in method's :meth:`vobench.method_api.Method.fit` calls: tune on train + val.

    ``checkpoint`` is the MC-Fusion checkpoint whose per-camera outputs the EKF fuses; its SHA-256
    is recorded in ``out_dir/upstream.json``. With ``resume=True`` an existing
    ``out_dir/config.json`` is reused only when it was tuned on that same checkpoint and with the
    same base config; otherwise (MC-Fusion retrained, or a folder without the record) the EKF is
    tuned again, saying why on stderr. Returns ``{"config": out_dir/config.json, "checkpoint":
    checkpoint}``.
    """
    import sys
    from pathlib import Path

    from vobench.formats import atomic_write_text
    from vobench.provenance import file_sha256

    if checkpoint is None:
        raise ConfigError("ekf tuning needs the MC-Fusion checkpoint whose outputs it fuses (--checkpoint)")
    out_dir = Path(out_dir)
    config_path, upstream_path = out_dir / "config.json", out_dir / "upstream.json"
    base = load_config(config) if isinstance(config, (str, Path)) else (config or EkfConfig())
    if overrides:
        base = base.replace(**overrides)
    upstream = {"checkpoint": str(checkpoint), "checkpoint_sha256": file_sha256(checkpoint),
                "base_config": json.loads(json.dumps(base.to_dict()))}  # as read back from the file
    if resume and config_path.is_file():
        try:
            stored = json.loads(upstream_path.read_text())
        except (OSError, ValueError):
            stored = None
        if stored is not None and all(stored.get(k) == upstream[k] for k in ("checkpoint_sha256", "base_config")):
            return {"config": str(config_path), "checkpoint": str(checkpoint)}
        reason = ("has no record of the checkpoint it was tuned on" if stored is None else
                  "was tuned on another MC-Fusion checkpoint" if stored.get("checkpoint_sha256")
                  != upstream["checkpoint_sha256"] else "was tuned from another base config")
        print(f"ekf: {config_path} {reason}; tuning again", file=sys.stderr)
    _, config_path = tune_on_sequences(list(train_sequences) + list(val_sequences), checkpoint, out_dir,
                                       TuneSpec(base=base), progress=progress)
    atomic_write_text(upstream_path, json.dumps(upstream, indent=2) + "\n")
    return {"config": str(config_path), "checkpoint": str(checkpoint)}
