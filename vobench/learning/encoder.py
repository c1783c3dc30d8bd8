"""The 9-layer FlowNet-like convolutional encoder of DeepVO (and MC-Fusion's per-camera CNN).

Layers (DeepVO-pytorch, ``width = 1``; FlowNetS's first 9 layers), each
``Conv2d(k, s, pad (k-1)//2, bias=False) -> BatchNorm2d -> LeakyReLU(0.1) -> Dropout``::

    conv1 6->64 k7 s2 | conv2 64->128 k5 s2 | conv3 128->256 k5 s2 | conv3_1 256->256 k3 s1
    conv4 256->512 k3 s2 | conv4_1 512->512 k3 s1 | conv5 512->512 k3 s2 | conv5_1 512->512 k3 s1
    conv6 512->1024 k3 s2

Channel widths are scaled by ``width`` (rounded, at least 4) so the same network fits a CPU.
Parameter names (``conv1.0.weight`` conv, ``conv1.1.*`` batch norm) are those of FlowNetS
(ClementPinard/FlowNetPytorch) and DeepVO-pytorch, so FlowNet weights load by key name
(:func:`load_flownet_weights`), strictly.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from vobench.errors import CheckpointError
from vobench.learning.checkpoint import FORMAT as CHECKPOINT_FORMAT

__all__ = ["LAYERS", "FlowNetEncoder", "load_flownet_weights", "conv_output_size"]

#: (name, out_channels at width 1, kernel, stride)
LAYERS = (
    ("conv1", 64, 7, 2),
    ("conv2", 128, 5, 2),
    ("conv3", 256, 5, 2),
    ("conv3_1", 256, 3, 1),
    ("conv4", 512, 3, 2),
    ("conv4_1", 512, 3, 1),
    ("conv5", 512, 3, 2),
    ("conv5_1", 512, 3, 1),
    ("conv6", 1024, 3, 2),
)

DEFAULT_DROPOUT = (0.2,) * 8 + (0.5,)


def conv_output_size(size: int, kernel: int, stride: int) -> int:
    """Output length of a conv with padding ``(k-1)//2`` along one axis."""
    pad = (kernel - 1) // 2
    return (size + 2 * pad - kernel) // stride + 1


class FlowNetEncoder(nn.Module):
    """Stacked frame pairs ``(B, in_channels, H, W)`` -> features ``(B, C6, H6, W6)``.

    Args:
        in_channels: 6 for two stacked RGB frames.
        width: channel multiplier of the table above.
        dropout: 9 dropout probabilities (one per layer).
        batch_norm: BatchNorm after each conv (FlowNetS-bn / DeepVO); without it the conv has a bias.
        negative_slope: LeakyReLU slope (0.1 in DeepVO/FlowNet; 0 gives the paper's plain ReLU).
    """

    def __init__(self, in_channels: int = 6, width: float = 1.0, dropout=DEFAULT_DROPOUT,
                 batch_norm: bool = True, negative_slope: float = 0.1):
        super().__init__()
        dropout = tuple(dropout)
        if len(dropout) != len(LAYERS):
            raise ValueError(f"dropout needs {len(LAYERS)} values, got {len(dropout)}")
        self.channels = tuple(max(4, int(round(c * width))) for _, c, _, _ in LAYERS)
        prev = in_channels
        for (name, _, k, s), out, p in zip(LAYERS, self.channels, dropout):
            layers = [nn.Conv2d(prev, out, k, s, (k - 1) // 2, bias=not batch_norm)]
            layers.append(nn.BatchNorm2d(out) if batch_norm else nn.Identity())
            layers += [nn.LeakyReLU(negative_slope, inplace=True), nn.Dropout(p)]
            self.add_module(name, nn.Sequential(*layers))
            prev = out
        self.out_channels = prev
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, a=negative_slope, nonlinearity="leaky_relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def output_shape(self, image_size) -> tuple[int, int, int]:
        """``(C6, H6, W6)`` for input images of ``image_size = (H, W)``."""
        h, w = image_size
        for _, _, k, s in LAYERS:
            h, w = conv_output_size(h, k, s), conv_output_size(w, k, s)
        return self.out_channels, h, w

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for name, _, _, _ in LAYERS:
            x = getattr(self, name)(x)
        return x


def load_flownet_weights(encoder: FlowNetEncoder, path) -> int:
    """Load FlowNet encoder weights from a user-supplied ``state_dict`` file, strictly.

    The file may hold a bare state dict, ``{"state_dict": ...}`` (FlowNetPytorch checkpoints), or
    be a vobench checkpoint whose model has an ``encoder`` (DeepVO's: its ``encoder.*`` tensors are
    used, so MC-Fusion can start from a DeepVO encoder trained on the same split); keys may carry a
    ``module.`` prefix (saved from DataParallel). Extra keys (conv6_1, decoder) are ignored. Every
    encoder parameter and buffer must be present with the same shape (BatchNorm's
    ``num_batches_tracked`` counter excepted: old files lack it). Returns the number of tensors
    loaded.

    Raises:
        CheckpointError: missing/unreadable file, or any encoder key missing or of another shape
            (the message lists them), e.g. a width multiplier other than 1.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: FlowNet weights file not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"{path}: cannot read FlowNet weights ({exc})") from None
    if isinstance(blob, dict) and blob.get("format") == CHECKPOINT_FORMAT and isinstance(blob.get("model"), dict):
        # a vobench checkpoint (e.g. DeepVO trained on the same split): its encoder's tensors
        state = {k[len("encoder."):]: v for k, v in blob["model"].items() if k.startswith("encoder.")}
        if not state:
            raise CheckpointError(f"{path}: vobench {blob.get('method')} checkpoint holds no encoder.* tensors")
    else:
        state = blob.get("state_dict", blob) if isinstance(blob, dict) else None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected a state_dict (a dict of tensors)")
    state = {(k[7:] if k.startswith("module.") else k): v for k, v in state.items()}
    own = encoder.state_dict()
    missing, mismatched, load = [], [], {}
    for key, tensor in own.items():
        if key not in state:
            if not key.endswith("num_batches_tracked"):
                missing.append(key)
            continue
        other = state[key]
        if not isinstance(other, torch.Tensor) or tuple(other.shape) != tuple(tensor.shape):
            mismatched.append(f"{key} {tuple(getattr(other, 'shape', ()))} != {tuple(tensor.shape)}")
            continue
        load[key] = other
    if missing or mismatched:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing key(s): {', '.join(missing[:6])}{' ...' if len(missing) > 6 else ''}")
        if mismatched:
            parts.append(f"{len(mismatched)} shape mismatch(es): "
                         f"{'; '.join(mismatched[:4])}{' ...' if len(mismatched) > 4 else ''}")
        raise CheckpointError(f"{path}: FlowNet weights do not fit the encoder (width {encoder.channels}): "
                              + "; ".join(parts))
    encoder.load_state_dict(load, strict=False)
    return len(load)
