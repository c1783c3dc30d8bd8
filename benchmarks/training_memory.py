"""Resident memory of MC-Fusion stage-2 training steps, with and without ``malloc_trim`` per step.

Loads a stage-2 checkpoint (default ``runs/mcfusion/fusion/last.pt``, from ``vobench benchmark``),
builds its training windows on the dataset's train split and runs ``--steps`` optimiser steps of
the fusion module (frozen arms), printing the process's resident memory (``VmRSS``) every 10 steps
and the seconds taken; ``--no-trim`` skips :func:`vobench.learning.trainer.release_freed_memory`::

    python benchmarks/training_memory.py --steps 30
    python benchmarks/training_memory.py --steps 30 --no-trim

Measured on the default data (2 cores, other jobs running): 30 steps without trimming 8.2 GB
resident (growing ~280 MB per step), with trimming 0.98 GB (the growth left is the image cache,
bounded at 2 GB), 22 s vs 17 s.
"""

from __future__ import annotations

import argparse
import time

import torch

from vobench.configs import config_from_json
from vobench.data import open_dataset
from vobench.learning.checkpoint import load_checkpoint
from vobench.learning.trainer import release_freed_memory
from vobench.mcfusion import method as mcfusion_method
from vobench.mcfusion.config import McFusionConfig


def resident_gb() -> float:
    with open("/proc/self/status") as f:
        return int(f.read().split("VmRSS:")[1].split()[0]) / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="data/default")
    ap.add_argument("--checkpoint", default="runs/mcfusion/fusion/last.pt")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--no-trim", action="store_true")
    args = ap.parse_args()
    blob = load_checkpoint(args.checkpoint, "mcfusion")
    config = config_from_json(McFusionConfig, blob["config_json"], args.checkpoint)
    learned = mcfusion_method.build_method(config, pretrained=False)
    model = learned.model
    model.load_state_dict(blob["model"])
    model.train()
    data = learned.train_dataset(list(open_dataset(args.data).sequences("train")))
    loader = torch.utils.data.DataLoader(data, batch_size=config.batch_size, shuffle=True,
                                         generator=torch.Generator().manual_seed(0))
    optimizer = torch.optim.Adam(model.fusion_parameters(), lr=1e-4)
    print(f"start: {resident_gb():.2f} GB resident; trimming {'off' if args.no_trim else 'on'}")
    start = time.perf_counter()
    for i, batch in enumerate(loader, 1):
        loss, _ = learned.loss(model, batch, "cpu")
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if not args.no_trim:
            release_freed_memory()
        if i % 10 == 0:
            print(f"step {i}: {resident_gb():.2f} GB resident, {time.perf_counter() - start:.0f} s")
        if i >= args.steps:
            break


if __name__ == "__main__":
    main()
