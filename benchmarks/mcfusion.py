"""MC-Fusion inference speed: milliseconds per six-camera frame at batch 1 on this CPU.

One "frame" is one causal streaming step (:class:`vobench.mcfusion.stream.McFusionStream`): the
six cameras' new image pairs through their encoders, each camera's BiLSTM over its last 5
features, the six MDN heads (``step``), the re-expression of the six mixtures over the reference
interval (:meth:`McFusionNet.align_to_reference`, here of cameras firing together) and one fusion
step (``fuse_step``): the per-frame work of a vehicle running the model live. Random inputs, eval
mode, ``torch.no_grad``. Also reports the encoder share and the parameter count. The paper reports
20 ms per frame on a Titan X GPU.

Usage::

    python benchmarks/mcfusion.py [--threads 2] [--steps 50] [--configs default paper]
    python benchmarks/mcfusion.py --synthetic DATA --out RUN [--epochs 6 --epochs-fusion 6]

The second form is a short two-stage training run of the ``default`` config on a dataset folder
(e.g. one rendered by ``vobench.synth.generate``): train / val / test splits of the dataset, then
per-condition consecutive-frame RPE (translation RMSE, m; rotation RMSE, deg) of every camera's
MDN mean and of the fused pose on the test split, against the zero-motion reference, plus each
camera's 1-/2-sigma Mahalanobis coverage.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from vobench.mcfusion.config import McFusionConfig
from vobench.mcfusion.model import McFusionNet
from vobench.mcfusion.stream import McFusionStream


def time_config(name: str, steps: int, warmup: int = 5, fold_batchnorm: bool = True, batched: bool = True) -> dict:
    config = McFusionConfig.presets()[name]
    torch.manual_seed(0)
    build = time.perf_counter()
    net = McFusionNet(config, pretrained=False).eval()
    build = time.perf_counter() - build
    c = len(config.cameras)
    h, w = config.image_size
    pairs = torch.randn(c, 6, h, w)
    avail = torch.ones(c, dtype=torch.bool)
    stream = McFusionStream(net, fold_batchnorm=fold_batchnorm, batched=batched)
    one_step = torch.tensor([[0.0, 0.1]], dtype=torch.float64)
    cam_t, ref_t = one_step[:, None].expand(1, c, 2), one_step
    total, enc, cpu = [], [], []
    with torch.no_grad():
        for k in range(warmup + steps):
            cpu_tick = time.process_time()
            tick = time.perf_counter()
            mix = stream.step(pairs, avail)
            stream.fuse_step(*net.align_to_reference(mix, avail[None, None], cam_t, ref_t))
            mid = time.perf_counter()
            cpu_mid = time.process_time()
            if config.share_encoder:
                stream.encoders[0](pairs)
            else:
                for encoder in stream.encoders:
                    encoder(pairs[:1])
            end = time.perf_counter()
            if k >= warmup:
                total.append(1000 * (mid - tick))
                enc.append(1000 * (end - mid))
                cpu.append(1000 * (cpu_mid - cpu_tick))
    params = sum(p.numel() for p in net.parameters())
    tag = ("" if fold_batchnorm else " BN unfolded") + ("" if batched else " LSTM loop")
    return {"config": name + (f" ({tag.strip()})" if tag else ""), "image": f"{h}x{w}", "cameras": c,
            "share_encoder": config.share_encoder,
            "params_M": params / 1e6, "build_s": build, "median_ms": statistics.median(total),
            "mean_ms": statistics.fmean(total), "min_ms": min(total),
            "cpu_ms": statistics.median(cpu), "encoder_min_ms": min(enc),
            "p90_ms": sorted(total)[int(0.9 * (len(total) - 1))],
            "encoder_ms": statistics.median(enc)}


def synthetic_run(data, out, epochs: int, epochs_fusion: int, stride: int = 4, workers: int = 0) -> None:
    import numpy as np

    from vobench.data import open_dataset
    from vobench.learning.metrics import consecutive_rpe
    from vobench.mcfusion import run_sequence, train_two_stage
    from vobench.trajectory import Trajectory

    ds = open_dataset(data)
    seqs = {split: [ds.sequence(n) for n in ds.sequence_names(split)] for split in ("train", "val", "test")}
    print(f"{data}: {', '.join(f'{k} {len(v)}' for k, v in seqs.items())} sequences")
    tick = time.perf_counter()
    first, second = train_two_stage(seqs["train"], seqs["val"], out, config="default", workers=workers,
                                    overrides={"epochs": epochs, "epochs_fusion": epochs_fusion, "stride": stride},
                                    progress=False)
    print(f"trained in {time.perf_counter() - tick:.0f} s: stage 1 best val {first.best_metric:.4f} m at epoch "
          f"{first.best_epoch}, stage 2 best val {second.best_metric:.4f} m at epoch {second.best_epoch}")
    from vobench.trajectory import associate

    rows = {}
    for seq in seqs["test"]:
        res = run_sequence(seq, checkpoint=second.best_checkpoint)
        ref = seq.camera("CAM_FRONT").ego_poses
        cond = rows.setdefault(seq.condition, {})
        entries = {"FUSION": (res.estimate, ref), "zero-motion": (
            Trajectory(np.broadcast_to(np.eye(4), ref.poses.shape)), ref)}
        # each camera against its own ground truth, on its own frames
        entries.update({cam: (traj, seq.cameras[cam].ego_poses) for cam, traj in res.camera_estimates.items()})
        for name, (traj, truth) in entries.items():
            if traj.timestamps is not None and truth.timestamps is not None:
                truth, traj = associate(truth, traj, max_diff=1e-4)
            m = consecutive_rpe(truth, traj)
            acc = cond.setdefault(name, [0.0, 0.0, 0])
            acc[0] += m["rpe_trans_rmse"] ** 2 * m["pairs"]
            acc[1] += m["rpe_rot_rmse"] ** 2 * m["pairs"]
            acc[2] += m["pairs"]
        for cam, cal in res.info.get("calibration", {}).items():
            if cal["n"]:
                acc = cond.setdefault(f"cov:{cam}", [0.0, 0.0, 0])
                acc[0] += cal["mahalanobis_1sigma"] * cal["n"]
                acc[1] += cal["mahalanobis_2sigma"] * cal["n"]
                acc[2] += cal["n"]
    for cond, table in rows.items():
        print(f"-- test, {cond}: RPE (delta 1 frame) translation RMSE m / rotation RMSE deg; "
              "6-D coverage at 1/2 sigma (nominal 0.68 / 0.95)")
        for name, (st, sr, n) in table.items():
            if name.startswith("cov:"):
                continue
            cov = table.get(f"cov:{name}")
            extra = f"   coverage {cov[0] / cov[2]:.2f} / {cov[1] / cov[2]:.2f}" if cov else ""
            print(f"   {name:>15}: {np.sqrt(st / n):.4f} m / {np.sqrt(sr / n):.3f} deg ({n} pairs){extra}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--paper-steps", type=int, default=3, help="steps for the (slow) paper preset")
    parser.add_argument("--configs", nargs="+", default=["default", "paper"])
    parser.add_argument("--synthetic", metavar="DATA", help="short two-stage training run on this dataset instead")
    parser.add_argument("--out", default="runs/mcfusion-synthetic", help="run folder of --synthetic")
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--epochs-fusion", type=int, default=6)
    parser.add_argument("--stride", type=int, default=4, help="frames between training window starts")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.synthetic:
        synthetic_run(args.synthetic, args.out, args.epochs, args.epochs_fusion, args.stride)
        return 0
    import os

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch 1, six-camera streaming step; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other jobs inflate wall medians)")
    rows = []
    # the effect of the two inference optimisations: one nn.LSTM call per camera and window
    # instead of the batched recurrence over cached input projections, and unfolded BatchNorm
    if "default" in args.configs:
        rows.append(time_config("default", args.steps, fold_batchnorm=False, batched=False))
        rows.append(time_config("default", args.steps, fold_batchnorm=False))
    for name in args.configs:
        row = time_config(name, args.paper_steps if name == "paper" else args.steps, warmup=1 if name == "paper" else 5)
        rows.append(row)
    for row in rows:
        print(f"{row['config']:>34}: {row['image']} x{row['cameras']} cams, shared encoder {row['share_encoder']}, "
              f"{row['params_M']:.1f}M params: wall median {row['median_ms']:.1f} ms/frame, best {row['min_ms']:.1f} "
              f"(mean {row['mean_ms']:.1f}, p90 {row['p90_ms']:.1f}); CPU time {row['cpu_ms']:.1f} ms/frame "
              f"(all threads); encoders alone: median {row['encoder_ms']:.1f}, best {row['encoder_min_ms']:.1f} ms")
    default = next((r for r in rows if r["config"] == "default"), None)
    if default is not None:
        for key, label in (("median_ms", "median"), ("min_ms", "best")):
            verdict = "meets" if default[key] <= 20.0 else "MISSES"
            print(f"default ({label}): {default[key]:.1f} ms/frame {verdict} the 20 ms target "
                  f"({1000 / default[key]:.0f} frames/s; nuScenes cameras run at 12 Hz)")
    paper = next((r for r in rows if r["config"] == "paper"), None)
    if default is not None and paper is not None:
        print(f"paper / default time ratio: {paper['median_ms'] / default['median_ms']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
