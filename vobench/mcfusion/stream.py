"""Causal frame-by-frame MC-Fusion inference (:class:`McFusionStream`): the trained
:class:`~vobench.mcfusion.model.McFusionNet` run one own-clock pair and one reference step at a
time with hand-written LSTM cells (batch 1), optionally with BatchNorm folded into the encoder's
convolutions. What a vehicle would run, and what ``benchmarks/mcfusion.py`` times; it agrees with
the offline network (tests/mcfusion/test_model.py).
"""

from __future__ import annotations

import torch
from torch import nn

from vobench.mcfusion.mdn import MixtureParams
from vobench.mcfusion.model import McFusionNet, McFusionOutput, zero_missing

__all__ = ["McFusionStream"]


def _fold_batchnorm(encoder: nn.Module) -> nn.Module:
    """An eval-mode copy of ``encoder`` with every ``Conv2d -> BatchNorm2d`` pair fused."""
    import copy

    from torch.nn.utils.fusion import fuse_conv_bn_eval

    enc = copy.deepcopy(encoder).eval()
    for module in enc.modules():
        if isinstance(module, nn.Sequential):
            for i in range(len(module) - 1):
                if isinstance(module[i], nn.Conv2d) and isinstance(module[i + 1], nn.BatchNorm2d):
                    module[i] = fuse_conv_bn_eval(module[i], module[i + 1])
                    module[i + 1] = nn.Identity()
    return enc


class McFusionStream:
    """Causal frame-by-frame inference (batch 1): what a vehicle runs, and what the benchmark times.

    Two calls, one per clock (:mod:`vobench.clocks`): :meth:`step` takes every camera's next *own*
    pair (own step ``p`` of each camera; a camera without a new pair passes ``available = False``)
    and returns the arms' mixtures; :meth:`fuse_step` takes one reference step's mixtures as
    re-expressed by :meth:`McFusionNet.align_to_reference` and returns the fused pose. Keeps each
    camera's last ``lstm_window`` encoder features (reset at a missing pair, matching
    the offline :meth:`McFusionNet.arm_mixtures`) and the fusion LSTM state, or, with
    ``fusion_inference = "window"``, the last ``window - 1`` steps' mixtures the fusion reruns over. Build it after the
    weights are loaded and with the net in ``eval()``: the per-camera BiLSTM (one layer) and MDN
    weights are stacked once, so each step runs all cameras' recurrences as batched matrix
    products, and each frame's LSTM input projection is computed once (not once per window it
    appears in). Multi-layer BiLSTMs fall back to one ``nn.LSTM`` call per camera.
    """

    def __init__(self, net: McFusionNet, fold_batchnorm: bool = True, batched: bool = True):
        self.net = net
        self.window = net.config.lstm_window
        # inference copies of the encoders with each BatchNorm folded into its conv (eval-mode
        # statistics): same function up to float rounding, ~10-20 % less encoder time here
        self.encoders = [arm.encoder for arm in net.arms]
        if fold_batchnorm:
            folded = {}
            self.encoders = [folded.setdefault(id(e), _fold_batchnorm(e)) for e in self.encoders]
        self.hidden = net.arms[0].lstm.hidden_size
        self.fast = batched and net.config.lstm_layers == 1
        if self.fast:
            with torch.no_grad():
                def stack(name):
                    return torch.stack([getattr(arm.lstm, name) for arm in net.arms])

                # input weights stay per camera (views, no copy: they dominate the paper preset's
                # memory); forward then backward gate pre-activations of one frame's features
                self.w_ih = [(arm.lstm.weight_ih_l0, arm.lstm.weight_ih_l0_reverse) for arm in net.arms]
                self.b = torch.cat([stack("bias_ih_l0") + stack("bias_hh_l0"),
                                    stack("bias_ih_l0_reverse") + stack("bias_hh_l0_reverse")], 1)   # (C, 8H)
                self.w_hh = (stack("weight_hh_l0").transpose(1, 2).contiguous(),
                             stack("weight_hh_l0_reverse").transpose(1, 2).contiguous())   # (C, H, 4H)
                heads = [arm.head for arm in net.arms]
                self.w_head = [torch.stack([getattr(h, k).weight for h in heads]).transpose(1, 2).contiguous()
                               for k in ("logits", "mu", "sigma")]
                self.b_head = [torch.stack([getattr(h, k).bias for h in heads]) for k in ("logits", "mu", "sigma")]
        self.reset()

    def reset(self) -> None:
        c = len(self.net.arms)
        self.length = torch.zeros(c, dtype=torch.long)    # valid frames in each camera's window
        self.proj = None                                  # (W, C, 8H) input projections, newest last
        self.buffers = [[] for _ in range(c)]             # fallback path: raw features
        self.state = None                                 # fusion LSTM state ("sequence" fusion)
        self.history = []                                 # last steps' (mixtures, available) ("window")

    def _features(self, pairs, avail):
        net = self.net
        if net.config.share_encoder:
            if bool(avail.all()):
                return self.encoders[0](pairs)
            feats = pairs.new_zeros(len(net.arms), net.arms[0].lstm.input_size)
            if avail.any():
                feats[avail] = self.encoders[0](pairs[avail])
            return feats
        feats = pairs.new_zeros(len(net.arms), net.arms[0].lstm.input_size)
        for c in torch.nonzero(avail).flatten().tolist():
            feats[c] = self.encoders[c](pairs[c:c + 1])[0]
        return feats

    def _represent_fast(self, feats, avail):
        c, h, w = len(self.net.arms), self.hidden, self.window
        proj = torch.cat([torch.cat([wf @ feats[i], wr @ feats[i]]) for i, (wf, wr) in enumerate(self.w_ih)])
        proj = proj.reshape(c, 8 * h) + self.b                                      # (C, 8H)
        self.proj = (proj[None] if self.proj is None
                     else torch.cat([self.proj[-(w - 1):], proj[None]]) if w > 1 else proj[None])
        self.length = torch.where(avail, (self.length + 1).clamp(max=w), torch.zeros_like(self.length))
        n = self.proj.shape[0]
        out = []
        for d, order in ((0, range(n)), (1, range(n - 1, -1, -1))):
            hs = feats.new_zeros(c, h)
            cs = feats.new_zeros(c, h)
            for p in order:
                valid = (p >= n - self.length)[:, None]                            # (C, 1)
                g = self.proj[p, :, 4 * h * d:4 * h * (d + 1)] + torch.bmm(hs[:, None], self.w_hh[d])[:, 0]
                i, f, gg, o = g.chunk(4, dim=-1)
                c_new = torch.sigmoid(f) * cs + torch.sigmoid(i) * torch.tanh(gg)
                h_new = torch.sigmoid(o) * torch.tanh(c_new)
                cs = torch.where(valid, c_new, cs)
                hs = torch.where(valid, h_new, hs)
            out.append(hs)
        return torch.cat(out, dim=-1)                                                # (C, 2H)

    def _represent_loop(self, feats, avail):
        r = []
        for c, arm in enumerate(self.net.arms):
            if not avail[c]:
                self.buffers[c] = []
                r.append(feats.new_zeros(2 * arm.lstm.hidden_size))
                continue
            buf = self.buffers[c]
            buf.append(feats[c])
            del buf[:-self.window]
            _, (h_n, _) = arm.lstm(torch.stack(buf)[None])
            r.append(torch.cat([h_n[-2, 0], h_n[-1, 0]]))
        return torch.stack(r)

    @torch.no_grad()
    def step(self, pairs: torch.Tensor, available: torch.Tensor) -> MixtureParams:
        """One own-clock step of every arm: ``pairs`` ``(C, 6, H, W)``, ``available`` ``(C,)`` bool ->
        standardised mixtures ``(1, 1, C, M, D)`` (zeros where missing)."""
        net = self.net
        avail = available.bool()
        feats = self._features(pairs, avail)
        if self.fast:
            r = self._represent_fast(feats, avail)
            raw = [torch.baddbmm(b[:, None], r[:, None], wt)[:, 0] for wt, b in zip(self.w_head, self.b_head)]
            mix = net.arms[0].head.from_raw(*raw)                                     # heads share their sizes
        else:
            r = self._represent_loop(feats, avail)
            mixes = [arm.head(r[c]) for c, arm in enumerate(net.arms)]
            mix = MixtureParams.join(mixes, torch.stack)
        return zero_missing(mix.map(lambda x: x[None, None]), avail[None, None])

    @torch.no_grad()
    def fuse_step(self, mixtures: MixtureParams, available: torch.Tensor, share: torch.Tensor) -> McFusionOutput:
        """One reference step of the fusion: mixtures ``(1, 1, C, M, D)``, available and share
        ``(1, 1, C)`` (from :meth:`McFusionNet.align_to_reference`) -> outputs with B = T = 1."""
        net = self.net
        if net.config.fusion_inference == "window":
            # the fusion LSTM from a zero state over the last window - 1 steps (causal, so equal to
            # McFusionNet.fuse_windowed on the whole sequence)
            self.history.append((mixtures, available, share))
            del self.history[:-(net.config.window - 1)]
            clip = MixtureParams.join((m for m, _, _ in self.history), torch.cat, dim=1)
            fused, _ = net.fuse(clip, torch.cat([a for _, a, _ in self.history], dim=1),
                                torch.cat([s for _, _, s in self.history], dim=1))
            return McFusionOutput(mixtures, available, fused[:, -1:], None, share)
        fused, self.state = net.fuse(mixtures, available, share, self.state)
        return McFusionOutput(mixtures, available, fused, self.state, share)
