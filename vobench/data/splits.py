"""Train / val / test splits: the official nuScenes scene lists, split files, the static-scene rule.

* :data:`OFFICIAL_SPLITS`: the nuScenes devkit's scene-name lists (``utils/splits.py``), packaged
  as ``vobench/data/splits.json``: ``train`` (700), ``val`` (150), ``test`` (150), ``mini_train``
  (8), ``mini_val`` (2), ``train_detect`` / ``train_track`` (350 each). Note ``mini_train``
  contains scene-0553 and scene-0796, which are official *val* scenes.
* A **split file** (``vobench_splits.json``, written by the synthetic generator or by hand) is a
  JSON object mapping split name -> list of scene/sequence names, e.g.
  ``{"train": ["scene-0001", ...], "val": [...], "test": [...]}``; keys starting with ``_`` are
  comments and ignored. Its splits take precedence over the official lists of the same name.
* The paper's protocol removes static scenes: :func:`is_static` calls a sequence static when the
  ground-truth ego path over its default camera's frames is shorter than ``min_path_length``
  (10 m by default; a 20 s nuScenes scene at walking pace already covers ~25 m, a parked or
  queueing ego a few metres of jitter at most).
"""

from __future__ import annotations

import json
from pathlib import Path

from vobench.errors import DataError

__all__ = [
    "OFFICIAL_SPLITS",
    "official_splits",
    "official_split_of",
    "read_split_file",
    "check_disjoint",
    "is_static",
    "drop_static",
    "DEFAULT_MIN_PATH_LENGTH",
    "split_sizes",
    "empty_split_message",
]

#: Paper protocol: sequences whose ego path is shorter than this (m) are static and dropped.
DEFAULT_MIN_PATH_LENGTH = 10.0

_PACKAGED = Path(__file__).with_name("splits.json")


def official_splits() -> dict:
    """``{split: tuple(scene names)}`` from the packaged ``splits.json`` (27 kB, read at import)."""
    return {k: tuple(v) for k, v in read_split_file(_PACKAGED).items()}


def official_split_of(scene_name: str, mini: bool = False) -> str | None:
    """The official split holding ``scene_name``: ``mini_train``/``mini_val`` when ``mini`` (a
    v1.0-mini folder), else ``train``/``val``/``test``; None when it is in none."""
    order = ("mini_train", "mini_val") if mini else ("train", "val", "test")
    for split in order:
        if scene_name in OFFICIAL_SPLITS[split]:
            return split
    return None


def read_split_file(path) -> dict:
    """Read a split file (JSON object: split name -> list of names; ``_``-prefixed keys ignored).

    Raises:
        DataError: unreadable JSON, a value that is not a list of strings (names the key), or a
            scene listed in more than one of train/val/test (names the scenes).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"{path}: split file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object mapping split name -> list of scene names")
    out = {}
    for key, names in data.items():
        if key.startswith("_"):
            continue
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise DataError(f"{path}: split {key!r} must be a list of scene-name strings")
        out[key] = list(names)
    check_disjoint(out, where=path)
    return out


#: Splits that must never share a scene: a scene in two of them would leak into training or scoring.
DISJOINT_SPLITS = ("train", "val", "test")


def check_disjoint(splits: dict, where, names=DISJOINT_SPLITS) -> None:
    """Raise :class:`DataError` when a scene is listed in more than one of ``names`` (train/val/test).

    Args:
        splits: split name -> iterable of scene/sequence names; splits not in ``names`` are ignored
            (e.g. the devkit's ``mini_train`` holds two official val scenes by design).
        where: the file (or dataset) the splits come from, named in the message.

    Raises:
        DataError: naming ``where`` and every scene found in more than one split, with its splits.
    """
    seen: dict = {}
    for split in names:
        for name in dict.fromkeys(splits.get(split, ())):
            seen.setdefault(name, []).append(split)
    shared = {name: found for name, found in seen.items() if len(found) > 1}
    if shared:
        listed = ", ".join(f"{name} ({'/'.join(found)})" for name, found in sorted(shared.items()))
        raise DataError(f"{where}: {len(shared)} scene(s) in more than one of "
                        f"{'/'.join(names)}: {listed}")


def is_static(sequence, min_path_length: float = DEFAULT_MIN_PATH_LENGTH) -> bool:
    """True when the sequence's ground-truth ego path is shorter than ``min_path_length`` metres.

    Sequences without ground truth are never called static (nothing to decide it from).
    """
    gt = sequence.groundtruth
    if gt is None:
        return False
    return gt.path_length() < float(min_path_length)


def drop_static(dataset, names, min_path_length: float = DEFAULT_MIN_PATH_LENGTH) -> tuple:
    """The paper's static-scene rule on a list of sequence names of ``dataset``.

    Returns:
        ``(kept, dropped)``: the names of the moving sequences and of the static ones
        (:func:`is_static`), each in the order given.
    """
    kept, dropped = [], []
    for name in names:
        (dropped if is_static(dataset.sequence(name), min_path_length) else kept).append(name)
    return kept, dropped


#: Official nuScenes split name -> tuple of scene names.
OFFICIAL_SPLITS = official_splits()


def split_sizes(dataset) -> dict:
    """``{split: number of sequences}`` for every split ``dataset`` knows, in its order, plus
    ``"all"`` (every sequence of the folder) last."""
    sizes = {split: len(dataset.sequence_names(split)) for split in dataset.split_names()}
    sizes["all"] = len(dataset.sequence_names(None))
    return sizes


def _why_empty(dataset, split: str) -> str:
    """Why ``split`` holds no sequence of ``dataset``, in words (one clause)."""
    names = dataset.sequence_names(None)
    custom = getattr(dataset, "custom_splits", None) or getattr(dataset, "_custom", None) or {}
    if not names:
        return "the folder holds no sequence at all"
    if dataset.kind == "kitti" and split in ("train", "test") and split not in custom:
        if split == "test":
            return (f"in a KITTI folder the test split is the sequences without ground truth (officially 11-21), "
                    f"and all {len(names)} here ({', '.join(names[:6])}{', ...' if len(names) > 6 else ''}) have "
                    f"a pose file")
        return "in a KITTI folder the train split is the sequences with a pose file, and none here has one"
    if "synth" in (dataset.version or ""):
        by_condition: dict = {}
        for name in names:
            cond = dataset.condition_of(name)
            by_condition[cond] = by_condition.get(cond, 0) + 1
        per = ", ".join(f"{c} {n}" for c, n in sorted(by_condition.items()))
        return (f"this synthetic set of {len(names)} scenes ({per}) is too small for it: `vobench synth` splits "
                f"by route and gives a route to test from 2 routes and to val from 3; render more routes "
                f"(e.g. `vobench synth --routes 4`)")
    if split in custom:
        return f"its split file lists no scene of this folder under {split!r}"
    return (f"none of the folder's {len(names)} scenes is in the official nuScenes {split!r} list "
            f"(a split file, vobench_splits.json, can define the splits)")


def empty_split_message(dataset, split: str, option: str = "--split",
                        suggest: tuple = ("val", "test", "train", "all")) -> str:
    """The error for an empty ``split``: why it is empty, the splits that exist with their
    sizes, and up to three of the ``suggest`` splits that hold sequences, as ``option S`` (the
    flag the user gave; ``suggest``: the splits that option accepts and a user would mean, in
    order of preference: val before train, since a run on train scores data the methods saw)."""
    sizes = split_sizes(dataset)
    present = {k: v for k, v in sizes.items() if v and k != split}
    listing = ", ".join(f"{k} ({v})" for k, v in present.items()) or "none"
    picks = [k for k in suggest if k in present][:3]
    tried = " or ".join(f"`{option} {k}`" for k in picks)
    return (f"{dataset.root}: split {split!r} holds no sequence: {_why_empty(dataset, split)}. Splits here "
            f"(sequences): {listing}" + (f"; try {tried}" if tried else ""))
