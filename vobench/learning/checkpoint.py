"""Checkpoints of learned methods: atomic writes, safe loading, method/config checks.

A checkpoint is a dict of tensors and primitive containers only, so it loads with
``torch.load(weights_only=True)`` (no pickled code)::

    format "vobench-checkpoint", version 1, method str, config_json str (the config as JSON),
    model (state_dict), optimizer / scheduler (state dicts or None), epoch (completed epochs),
    step_in_epoch (optimiser steps done in the current epoch; 0 at an epoch boundary),
    global_step, best_metric (float or None), best_epoch, history (list of per-epoch dicts),
    rng {"torch": ByteTensor, "cuda": [ByteTensor], "numpy": {...}, "python": [...]}

It is written with ``torch.save`` to a temporary file in the same folder, fsynced, then
``os.replace``d over the target, so a killed process never leaves a half-written checkpoint.
"""

from __future__ import annotations

import io
import random
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch

from vobench.errors import CheckpointError
from vobench.formats import atomic_write_bytes

__all__ = [
    "load_model_cached",
    "FORMAT",
    "VERSION",
    "save_checkpoint",
    "load_checkpoint",
    "rng_state",
    "set_rng_state",
    "check_finite_state",
]

FORMAT = "vobench-checkpoint"
VERSION = 1


def rng_state() -> dict:
    """The torch (CPU and CUDA), numpy and python RNG states as tensors / primitives."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": list(torch.cuda.get_rng_state_all()) if torch.cuda.is_available() else [],
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached": float(cached)},
        "python": [version, list(internal), gauss_next],
    }


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))


def check_finite_state(state_dict: dict) -> str | None:
    """Name of the first floating tensor with a non-finite value, or None."""
    for key, value in state_dict.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not torch.isfinite(value).all():
            return key
    return None


def save_checkpoint(path, payload: dict) -> Path:
    """Write ``payload`` (see module doc) atomically to ``path``.

    Refuses (CheckpointError) a model state with NaN/inf, so a diverged run never replaces the
    last good checkpoint.
    """
    path = Path(path)
    bad = check_finite_state(payload.get("model", {}))
    if bad is not None:
        raise CheckpointError(f"{path}: not written: model tensor {bad!r} holds NaN/inf")
    blob = {"format": FORMAT, "version": VERSION, **payload}
    buffer = io.BytesIO()
    torch.save(blob, buffer)
    return atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path, method: str | None = None, map_location="cpu") -> dict:
    """Load a checkpoint with ``weights_only=True`` and check it is one of ``method``'s.

    Raises:
        CheckpointError: the file is missing, unreadable, not a vobench checkpoint, of another
            format version, or of another method (names the file and what was found).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: cannot read checkpoint (empty file)")
    try:
        blob = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        first = (str(exc).strip().splitlines() or ["no message"])[0]
        raise CheckpointError(f"{path}: cannot read checkpoint ({type(exc).__name__}: {first})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a vobench checkpoint (no format tag {FORMAT!r})")
    if blob.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {blob.get('version')!r}, "
                              f"this vobench reads {VERSION}")
    for key in ("method", "config_json", "model"):
        if key not in blob:
            raise CheckpointError(f"{path}: checkpoint lacks {key!r}")
    if method is not None and blob["method"] != method:
        raise CheckpointError(f"{path}: checkpoint of method {blob['method']!r}, expected {method!r}")
    return blob


_MODEL_CACHE: OrderedDict = OrderedDict()
_MODEL_CACHE_SIZE = 2


def load_model_cached(checkpoint, method: str, build, device=None):
    """``build(path, blob, device)`` of a checkpoint, cached per process by (method, path, mtime, device).

    A run calls a method once per sequence; the cache loads each checkpoint once. ``blob`` is
    :func:`load_checkpoint`'s result; ``build`` returns whatever the method needs (model, config...).
    A rewritten checkpoint (new mtime) is loaded again.
    """
    path = Path(checkpoint).resolve()
    dev = torch.device(device or "cpu")
    key = (method, str(path), path.stat().st_mtime_ns if path.is_file() else None, str(dev))
    if key in _MODEL_CACHE:
        _MODEL_CACHE.move_to_end(key)
        return _MODEL_CACHE[key]
    value = build(path, load_checkpoint(path, method), dev)
    _MODEL_CACHE[key] = value
    while len(_MODEL_CACHE) > _MODEL_CACHE_SIZE:
        _MODEL_CACHE.popitem(last=False)
    return value
