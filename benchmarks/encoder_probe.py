"""Linear probe of encoder features: how much motion a (frozen) encoder's conv6 features carry.

Not a speed benchmark: it is the diagnostic behind the flow pretraining
(:mod:`vobench.learning.flow_pretrain`). For the default camera of every training sequence it
encodes each consecutive frame pair with the encoder (eval mode, no dropout), fits a ridge
regression from the standardised features to the 6-DoF labels, and reports on the validation
split the translation RMSE (m per frame; features clipped to +-4 training std, since unseen
conditions push single features far outside the training range) and the correlation of the
predicted and true yaw, next to predicting the mean motion and zero motion::

    python benchmarks/encoder_probe.py --data data/default --encoder runs/encoder/encoder.pt
    python benchmarks/encoder_probe.py --data data/default            # a randomly initialised encoder
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from vobench.data import open_dataset
from vobench.learning.encoder import FlowNetEncoder, load_flownet_weights
from vobench.learning.labels import relative_pose_labels
from vobench.learning.windows import image_statistics, normalise_images


def features(encoder, sequences, size, mean, std):
    xs, ys, conds = [], [], []
    for seq in sequences:
        stream = seq.camera()
        imgs = normalise_images(np.stack([stream.image(k, size=size, cache=True) for k in range(len(stream))]),
                                mean, std)
        with torch.no_grad():
            xs.append(encoder(torch.cat([imgs[:-1], imgs[1:]], dim=1)).flatten(1).double().numpy())
        ys.append(relative_pose_labels(stream.ego_poses.poses))
        conds += [seq.condition] * (len(stream) - 1)
    return np.concatenate(xs), np.concatenate(ys), np.array(conds)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="data/default")
    ap.add_argument("--encoder", default=None, help="encoder weights (vobench pretrain / FlowNet); none: random init")
    ap.add_argument("--width", type=float, default=0.25)
    ap.add_argument("--size", default="64x192")
    ap.add_argument("--lambdas", default="100,1000,10000")
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    torch.manual_seed(0)
    dataset = open_dataset(args.data)
    train, val = list(dataset.sequences("train")), list(dataset.sequences("val"))
    mean, std = image_statistics(train, size)
    encoder = FlowNetEncoder(6, args.width, dropout=(0.0,) * 9)
    if args.encoder:
        load_flownet_weights(encoder, args.encoder)
    encoder.eval()
    xt, yt, _ = features(encoder, train, size, mean, std)
    xv, yv, cv = features(encoder, val, size, mean, std)
    mu, sd = xt.mean(axis=0), xt.std(axis=0) + 1e-6
    a, b = (xt - mu) / sd, np.clip((xv - mu) / sd, -4, 4)
    rmse = lambda e: float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))  # noqa: E731
    print(f"{args.encoder or 'random encoder'}: {len(xt)} train / {len(xv)} val pairs, {xt.shape[1]} features")
    print(f"  val translation RMSE: mean motion {rmse(yv[:, :3] - yt[:, :3].mean(axis=0)):.3f} m, "
          f"zero motion {rmse(yv[:, :3]):.3f} m")
    for lam in (float(v) for v in args.lambdas.split(",")):
        w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (yt - yt.mean(axis=0)))
        pred = b @ w + yt.mean(axis=0)
        per = {c: rmse(pred[cv == c, :3] - yv[cv == c, :3]) for c in ("day", "rain", "night") if (cv == c).any()}
        print(f"  ridge {lam:g}: val translation RMSE {rmse(pred[:, :3] - yv[:, :3]):.3f} m "
              f"({', '.join(f'{c} {v:.3f}' for c, v in per.items())}), "
              f"yaw correlation {np.corrcoef(pred[:, 5], yv[:, 5])[0, 1]:.2f}")


if __name__ == "__main__":
    main()
