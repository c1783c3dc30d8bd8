"""DeepVO speed on this machine: training throughput (frame pairs/s) and inference ms/frame.

    python benchmarks/deepvo.py [--configs default paper] [--steps 10] [--paper-steps 2]

Random input tensors (no image decoding: that is cached after the first epoch in training);
training = forward + loss + backward + clip + optimiser step at the config's batch and window,
model in train mode. Inference, model in eval mode: ``latency`` = one new frame at batch 1 (one
pair through the encoder + the LSTM over the causal window of ``window - 1`` pairs, what
``run_sequence`` does per frame), ``batched`` = ``inference_batch`` pairs per encoder call.
Prints one line per figure.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import torch

from baselines.deepvo import PRESETS, build_method, deepvo_loss
from vobench.learning.trainer import make_optimizer


def train_throughput(config, steps: int, warmup: int) -> tuple[float, float]:
    torch.manual_seed(0)
    method = build_method(config, pretrained=False)
    model = method.model.train()
    opt = make_optimizer(config, model.parameters())
    h, w = config.image_size
    x = torch.randn(config.batch_size, config.window, 3, h, w)
    y = torch.randn(config.batch_size, config.window - 1, 6) * 0.1
    times = []
    for i in range(warmup + steps):
        tick = time.perf_counter()
        loss, _, _ = deepvo_loss(model(x), y, config.rotation_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        if i >= warmup:
            times.append(time.perf_counter() - tick)
    pairs = config.batch_size * (config.window - 1)
    return pairs * len(times) / sum(times), sum(times) / len(times)


@torch.no_grad()
def inference_ms(config, frames: int) -> tuple[float, float]:
    torch.manual_seed(0)
    model = build_method(config, pretrained=False).model.eval()
    h, w = config.image_size
    k = config.window - 1
    pair = torch.randn(1, 6, h, w)
    window = torch.randn(1, k, model.feature_size)
    for _ in range(2):
        model.temporal(torch.cat([window[:, 1:], model.encode_pairs(pair)[:, None]], dim=1))
    tick = time.perf_counter()
    for _ in range(frames):
        window = torch.cat([window[:, 1:], model.encode_pairs(pair)[:, None]], dim=1)
        model.temporal(window)
    latency = 1000 * (time.perf_counter() - tick) / frames
    batch = torch.randn(min(config.inference_batch, frames), 6, h, w)
    model.encode_pairs(batch)
    tick = time.perf_counter()
    feats = model.encode_pairs(batch)
    model.temporal(feats.unfold(0, k, 1).permute(0, 2, 1)[:, :, :] if len(feats) >= k else feats[None])
    batched = 1000 * (time.perf_counter() - tick) / len(batch)
    return latency, batched


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=["default", "paper"])
    parser.add_argument("--steps", type=int, default=10, help="timed training steps (default config)")
    parser.add_argument("--paper-steps", type=int, default=2, help="timed training steps for 'paper' (it is huge)")
    parser.add_argument("--frames", type=int, default=50, help="frames timed at inference")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for name in args.configs:
        config = PRESETS[name]
        big = name == "paper"
        n_params = sum(p.numel() for p in build_method(config, pretrained=False).model.parameters())
        steps = args.paper_steps if big else args.steps
        pairs_s, step_s = train_throughput(config, steps, warmup=1 if big else 2)
        lat, bat = inference_ms(replace(config, inference_batch=16 if big else config.inference_batch),
                                min(args.frames, 8) if big else args.frames)
        print(f"{name}: {config.image_size[0]}x{config.image_size[1]}, {n_params / 1e6:.2f}M parameters, "
              f"batch {config.batch_size} x {config.window - 1} pairs: train {pairs_s:.1f} pairs/s "
              f"({step_s:.2f} s/step over {steps} steps); inference {lat:.2f} ms/frame at batch 1, "
              f"{bat:.2f} ms/frame batched")


if __name__ == "__main__":
    main()
