"""Score estimates made outside vobench as a method of their own (``vobench score``).

One trajectory file per sequence, named by the sequence (``<DIR>/scene-0061.tum``, ``00.txt``),
in TUM, KITTI (no timestamps: the poses are taken to be the reference camera's frames, one to one)
or EuRoC format. The files become a :class:`ExternalEstimates` method run through
:func:`vobench.runner.run_method`, so the results are keyed, locked, staged and scored exactly
like a ``vobench run`` (same layout, same association tolerance, same coverage rule), and
``vobench table`` / ``plot`` / ``compare`` treat them as any method.

Before anything is written, :func:`plan_estimates` checks the folder and every problem is listed,
one line each: a file named after no sequence of the dataset, a sequence of the split without a
file (or with two), a file that cannot be read in the stated format.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from vobench.errors import DataError, VobenchError
from vobench.formats import TrajectoryFormat
from vobench.method_api import Alignment, Method, MethodResult, RunContext, Status

__all__ = ["TrajectoryFormat", "ExternalConfig", "ExternalEstimates", "plan_estimates", "score_estimates"]


@dataclass(frozen=True)
class ExternalConfig:
    """What an external-estimates run read (stored in ``run.json``; part of the results' key).

    Attributes:
        estimates: the folder of trajectory files (resolved path).
        format: a :class:`TrajectoryFormat` value.
        files: sequence -> file name inside ``estimates``.
        files_sha256: SHA-256 over the files' names and contents: a changed file is another key.
        alignment: the :class:`Alignment` the estimates are scored with; the method's alignment is
            chosen per run here (a built-in method's is fixed by its class), so it is part of the
            key: the same files under another ``--align`` are another result, never a stale one.
    """

    estimates: str = ""
    format: str = TrajectoryFormat.TUM.value
    files: dict | None = None
    files_sha256: str = ""
    alignment: str = Alignment.NONE.value


class ExternalEstimates(Method):
    """A method whose estimates were made elsewhere: :meth:`run` reads the sequence's file.

    Args:
        name: the method name the results are stored under (``OUT/<name>/``).
        alignment: how the evaluator aligns them (``sim3`` for monocular, up-to-scale estimates).
    """

    config_class = ExternalConfig
    description = "estimates made outside vobench, one trajectory file per sequence (vobench score)"

    def __init__(self, name: str, alignment: Alignment | str = Alignment.NONE):
        self.name = name
        self.alignment = Alignment(alignment)

    def run(self, sequence, config: ExternalConfig, context: RunContext) -> MethodResult:
        from vobench import formats

        if not config.files or sequence.name not in config.files:
            raise DataError(f"{config.estimates}: no estimate file for sequence {sequence.name}")
        path = Path(config.estimates) / config.files[sequence.name]
        estimate = formats.read_trajectory(path, config.format, name=sequence.name)
        stream = sequence.camera(context.camera)
        n = len(stream)
        if len(estimate) > n:
            raise DataError(f"{path}: {len(estimate)} poses, but {sequence.name} has {n} frames of {stream.channel}: "
                            "one pose per frame at most")
        if config.format == TrajectoryFormat.KITTI:
            if len(estimate) != n:
                raise DataError(f"{path}: a KITTI file has no timestamps, so it needs one pose per frame of "
                                f"{stream.channel} ({n}), got {len(estimate)}")
            from vobench.trajectory import Trajectory

            estimate = Trajectory(estimate.poses, stream.timestamps, name=sequence.name)
        return MethodResult(estimate, Status.COMPLETE, frames_total=n, frames_tracked=len(estimate),
                            reference_camera=stream.channel, info={"file": str(path)})


def _stem(path: Path) -> str:
    return path.name[: -len(path.suffix)] if path.suffix else path.name


def plan_estimates(estimates_dir, dataset, names, fmt: TrajectoryFormat | str) -> tuple[dict, list]:
    """Match the files of ``estimates_dir`` to the sequences ``names`` of ``dataset``.

    Returns:
        ``(files, problems)``: sequence -> file name for every readable file of a sequence in
        ``names``, and one line per problem (files named after no sequence of the dataset,
        sequences of ``names`` without a file or with several, unreadable files). Files of
        sequences outside ``names`` (another split, static ones) are ignored.
    """
    from vobench import formats

    folder = Path(estimates_dir)
    if not folder.is_dir():
        raise DataError(f"{folder}: estimates folder not found")
    fmt = TrajectoryFormat(fmt)
    known = set(dataset.sequence_names(None))
    wanted = list(names)
    by_name: dict = {}
    problems = []
    for path in sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")):
        stem = _stem(path)
        if stem not in known:
            problems.append(f"{path}: named after no sequence of {dataset.root} (expected <sequence>.<ext>, "
                            f"e.g. {wanted[0] if wanted else 'NAME'}{path.suffix or '.txt'})")
            continue
        by_name.setdefault(stem, []).append(path)
    files = {}
    for name in wanted:
        paths = by_name.get(name, [])
        if not paths:
            problems.append(f"{folder}: no estimate file for sequence {name}")
            continue
        if len(paths) > 1:
            problems.append(f"{folder}: several files for sequence {name}: {', '.join(p.name for p in paths)}")
            continue
        try:
            formats.read_trajectory(paths[0], fmt.value, name=name)
        except VobenchError as exc:
            problems.append(f"unreadable as {fmt.value}: {exc}")
            continue
        except OSError as exc:
            problems.append(f"{paths[0]}: cannot read ({exc.strerror or exc})")
            continue
        files[name] = paths[0].name
    return files, problems


def score_estimates(method: str, estimates_dir, data, out_dir, split: str | None = "test",
                    alignment: Alignment | str = Alignment.NONE, fmt: TrajectoryFormat | str = TrajectoryFormat.TUM,
                    camera: str | None = None, rerun: bool = False, drop_static: bool = True, workers: int = 1,
                    progress: bool = True):
    """Score one trajectory file per sequence as method ``method`` into ``out_dir/<method>/``.

    Returns the :class:`vobench.runner.RunSummary`. Raises DataError listing every problem with the
    files (one line each) before anything is written; ConfigError as :func:`vobench.runner.run_method`.
    """
    from vobench.data import open_dataset
    from vobench.data.splits import DEFAULT_MIN_PATH_LENGTH
    from vobench.data.splits import drop_static as drop
    from vobench.errors import ConfigError
    from vobench.methods import REGISTRY
    from vobench.provenance import file_sha256
    from vobench.runner import run_method

    if method in REGISTRY or ":" in method:
        raise ConfigError(f"--method {method}: that names a registered method; give the outside estimates a name "
                          f"of their own (e.g. {method.split(':')[-1].lower()}-external)")
    dataset = open_dataset(data)
    names = list(dataset.sequence_names(split))
    if drop_static:
        names = drop(dataset, names, DEFAULT_MIN_PATH_LENGTH)[0]
    if not names:
        raise DataError(f"{data}: no sequences in split {split!r}")
    files, problems = plan_estimates(estimates_dir, dataset, names, fmt)
    if problems:
        raise DataError(f"{len(problems)} problem(s) with the estimates in {estimates_dir}; nothing was scored:\n"
                        + "\n".join(f"  {p}" for p in problems))
    folder = Path(estimates_dir).resolve()
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(f"{files[name]}\0{file_sha256(folder / files[name])}\n".encode())
    config = ExternalConfig(estimates=str(folder), format=TrajectoryFormat(fmt).value, files=files,
                            files_sha256=h.hexdigest(), alignment=Alignment(alignment).value)
    return run_method(ExternalEstimates(method, alignment), data, out_dir, split=split, config=config, camera=camera,
                      workers=workers, rerun=rerun, only=names, progress=progress, drop_static=drop_static)
