"""MC-Fusion network: per-camera arms (encoder + BiLSTM over a sliding window + MDN) and the
uncertainty-based fusion module.

Shapes: ``B`` batch, ``C`` cameras, ``M`` mixture components, ``D = 6`` pose dimensions ``(x, y,
z, roll, pitch, yaw)`` of the vehicle's relative motion ``T_vehicle(t-1) <- vehicle(t)`` (m, rad;
``R = Rz Ry Rx``). Two clocks (:mod:`vobench.clocks`):

* the arms run on each camera's **own clock**: ``P`` own pairs per camera, tensors ``(B, P, C,
  ...)`` where column ``c`` is camera ``c``'s own consecutive frame pairs (so index ``p`` of two
  cameras is *not* the same instant). Images enter as ``(B, P, C, 6, H, W)`` float tensors (the
  two RGB frames of a pair stacked on channels, normalised the way the encoder expects);
  ``available`` ``(B, P, C)`` bool says which own pairs exist; missing pairs never reach the encoder;
* the fusion module runs on the **reference clock**: ``T`` reference steps, every camera's
  mixture re-expressed over each reference interval (:meth:`McFusionNet.align_to_reference`),
  ``(B, T, C, ...)``, with the per-camera timing feature ``share`` ``(B, T, C)``.

Missing-camera behaviour (defined and tested):

* Arm: a camera's window at ``t`` is the run of *consecutive available* pairs ending at ``t``,
  at most ``window`` long: a gap restarts the BiLSTM from a zero state exactly like the start of
  a sequence ("state zero at t = 1"). A missing pair has no mixture (outputs are zeroed and
  flagged unavailable).
* Fusion: each camera's ``(alpha, mu, sigma)`` re-expressed over the reference step are zeroed
  when missing (the camera has no own pairs covering the step) and an availability flag (1 / 0)
  and the interpolation share per camera are appended to the MLP input; stage-2 training drops
  cameras at random (``camera_dropout``) so the module learns to rely on the remaining ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from vobench.errors import ConfigError
from vobench.mcfusion.config import McFusionConfig
from vobench.mcfusion.mdn import POSE_DIM, MDNHead, MixtureParams, TargetScaler, moment_match

__all__ = [
    "window_lengths",
    "CameraArm",
    "FusionModule",
    "McFusionNet",
    "McFusionOutput",
    "zero_missing",
    "build_encoder",
    "xavier_init",
    "fusion_loss",
]


def build_encoder(config: McFusionConfig, pretrained: bool = True) -> tuple[nn.Module, int]:
    """The shared 9-layer FlowNet-like encoder (:class:`vobench.learning.encoder.FlowNetEncoder`)
    sized by ``config``, followed by a flatten.

    Dropout: ``config.encoder_dropout`` after the first 8 layers, ``config.encoder_last_dropout``
    after the last (DeepVO: 0.2 and 0.5).
    LeakyReLU(0.1) as in FlowNet / DeepVO: the paper's "ReLU" cites Maas et al. 2013, the
    leaky rectifier paper. FlowNet weights (``config.pretrained_encoder``) load strictly.

    Returns ``(module, feature_dim)``: ``module`` maps ``(N, 6, H, W)`` to ``(N, feature_dim)``.
    """
    from vobench.learning.encoder import FlowNetEncoder, load_flownet_weights

    conv = FlowNetEncoder(in_channels=6, width=config.encoder_width,
                          dropout=(config.encoder_dropout,) * 8 + (config.encoder_last_dropout,))
    if pretrained and config.pretrained_encoder:
        load_flownet_weights(conv, config.pretrained_encoder)
    c, h, w = conv.output_shape(config.image_size)
    return nn.Sequential(conv, nn.Flatten()), int(c * h * w)


def xavier_init(module: nn.Module) -> None:
    """Xavier-uniform for every weight matrix of ``module`` (the paper's init of non-CNN
    parameters), zero biases; LSTM forget-gate biases 1 (standard practice, so early gradients
    pass through the cell)."""
    for name, p in module.named_parameters():
        if p.dim() >= 2:
            nn.init.xavier_uniform_(p)
        elif "bias" in name:
            nn.init.zeros_(p)
            if name.split(".")[-1].startswith("bias_"):  # nn.LSTM biases (gate order i, f, g, o)
                hidden = p.numel() // 4
                with torch.no_grad():
                    p[hidden:2 * hidden].fill_(0.5)  # b_ih + b_hh forget gates together = 1


def window_lengths(available: torch.Tensor, window: int) -> torch.Tensor:
    """Length of each sliding window: consecutive available pairs ending at ``t``, capped at ``window``.

    ``available``: ``(B, T)`` bool. Returns ``(B, T)`` int64, 0 where the pair is missing.
    Vectorised: distance to the last missing step via a running maximum.
    """
    b, t = available.shape
    steps = torch.arange(t, device=available.device).expand(b, t)
    last_missing = torch.where(available, torch.full_like(steps, -1), steps).cummax(dim=1).values
    return (steps - last_missing).clamp(max=window) * available


class CameraArm(nn.Module):
    """One camera's arm: BiLSTM over the window of encoder features, then the MDN head.

    The encoder is passed in (shared by several arms, or owned by this one).
    """

    def __init__(self, encoder: nn.Module, feature_dim: int, config: McFusionConfig):
        super().__init__()
        self.encoder = encoder
        self.window = int(config.lstm_window)
        self.lstm = nn.LSTM(feature_dim, config.lstm_hidden, num_layers=config.lstm_layers,
                            batch_first=True, bidirectional=True)
        self.head = MDNHead(2 * config.lstm_hidden, config.num_components, POSE_DIM,
                            config.covariance, config.sigma_min)
        xavier_init(self.lstm)
        xavier_init(self.head)

    def encode(self, pairs: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        """Features ``(B, T, F)`` of pairs ``(B, T, 6, H, W)``; zero where not ``available`` (B, T)."""
        b, t = available.shape
        flat_avail = available.reshape(-1)
        if flat_avail.any():
            feats = self.encoder(pairs.reshape(b * t, *pairs.shape[2:])[flat_avail])
            out = feats.new_zeros(b * t, feats.shape[-1])
            out[flat_avail] = feats
        else:
            out = pairs.new_zeros(b * t, self.lstm.input_size)
        return out.reshape(b, t, -1)

    def represent(self, feats: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        """``r_t`` ``(B, T, 2 hidden)`` from features ``(B, T, F)``: the final hidden states of both
        directions of a BiLSTM run (zero initial state) over the window ending at ``t``.

        Both directions' *final* states are used so each has seen the whole window (the forward
        state ends at ``t``, the backward one at the window's first frame). Zero where missing.
        """
        b, t, f = feats.shape
        lengths = window_lengths(available, self.window)                    # (B, T)
        k = torch.arange(self.window, device=feats.device)
        # window frames in time order at positions 0..L-1 (padding after them, for packing)
        pos = (torch.arange(t, device=feats.device)[None, :, None] - lengths[..., None] + 1 + k).clamp(0, t - 1)
        windows = feats[torch.arange(b, device=feats.device)[:, None, None], pos]   # (B, T, W, F)
        flat_len = lengths.reshape(-1)
        valid = flat_len > 0
        out = feats.new_zeros(b * t, 2 * self.lstm.hidden_size)
        if valid.any():
            packed = pack_padded_sequence(windows.reshape(b * t, self.window, f)[valid],
                                          flat_len[valid].cpu(), batch_first=True, enforce_sorted=False)
            _, (h_n, _) = self.lstm(packed)
            out[valid] = torch.cat([h_n[-2], h_n[-1]], dim=-1)
        return out.reshape(b, t, -1)

    def forward(self, pairs: torch.Tensor, available: torch.Tensor) -> MixtureParams:
        """Standardised mixture ``(B, T, M, D)`` for pairs ``(B, T, 6, H, W)``, available ``(B, T)``."""
        return self.head(self.represent(self.encode(pairs, available), available))


class FusionModule(nn.Module):
    """Fuse all cameras' mixtures: MLP (ReLU, dropout) -> LSTM -> MLP -> standardised 6-DoF pose.

    Input per camera and reference step: ``alpha (M), mu (M D), sigma or log sigma (M D)`` over
    the reference interval, zeroed when the camera is missing, its availability flag and its
    interpolation share (:attr:`vobench.clocks.ReferenceAlignment.share`, 0 when missing); all
    cameras concatenated in config order.
    """

    def __init__(self, config: McFusionConfig):
        super().__init__()
        m, d, c = config.num_components, POSE_DIM, len(config.cameras)
        self.num_cameras = c
        self.log_sigma = config.fusion_sigma_input == "log_sigma"
        self.in_features = c * (m * (1 + 2 * d) + 2)
        layers, width = [], self.in_features
        for _ in range(max(1, config.fusion_layers)):
            layers += [nn.Linear(width, config.fusion_hidden), nn.ReLU(), nn.Dropout(config.fusion_dropout)]
            width = config.fusion_hidden
        self.mlp_in = nn.Sequential(*layers)
        self.rnn = nn.LSTM(width, config.fusion_rnn_hidden, batch_first=True)
        self.mlp_out = nn.Sequential(nn.Linear(config.fusion_rnn_hidden, config.fusion_hidden), nn.ReLU(),
                                     nn.Linear(config.fusion_hidden, d))
        xavier_init(self)

    def inputs(self, params: MixtureParams, available: torch.Tensor, share: torch.Tensor) -> torch.Tensor:
        """Fusion MLP input ``(B, T, in_features)`` from mixtures ``(B, T, C, M, D)``, available
        and share ``(B, T, C)``."""
        # clamp: a missing camera's sigma is 0 (masked below; keeps log's gradient finite)
        sigma = params.sigma.clamp_min(1e-12).log() if self.log_sigma else params.sigma
        per_cam = torch.cat([params.alpha, params.mu.flatten(-2), sigma.flatten(-2)], dim=-1)
        avail = available.to(per_cam.dtype).unsqueeze(-1)
        # where() rather than multiply: a missing camera's parameters may be anything (even NaN)
        per_cam = torch.where(avail > 0, per_cam, torch.zeros_like(per_cam))
        share = torch.where(avail > 0, share.to(per_cam.dtype).unsqueeze(-1), torch.zeros_like(avail))
        return torch.cat([per_cam, avail, share], dim=-1).flatten(-2)

    def forward(self, params: MixtureParams, available: torch.Tensor, share: torch.Tensor, state=None):
        """Returns ``(z (B, T, D) standardised fused pose, rnn_state)``; pass the state back to stream."""
        q, state = self.rnn(self.mlp_in(self.inputs(params, available, share)), state)
        return self.mlp_out(q), state


def fusion_loss(pred: torch.Tensor, target: torch.Tensor, lambda_rot: float, mask: torch.Tensor | None = None):
    """The paper's loss ``mean_t ||y_rho - z_rho||^2 + lambda ||y_phi - z_phi||^2`` in physical units
    (m, rad) for ``(..., 6)`` tensors; ``mask`` ``(...)`` selects the steps that count."""
    err = (pred - target) ** 2
    per_step = err[..., :3].sum(-1) + lambda_rot * err[..., 3:].sum(-1)
    if mask is None:
        return per_step.mean()
    mask = mask.to(per_step.dtype)
    return (per_step * mask).sum() / mask.sum().clamp_min(1.0)


@dataclass
class McFusionOutput:
    """Network outputs for ``(B, T)`` steps (standardised units unless stated)."""

    mixtures: MixtureParams            # (B, T, C, M, D) over the reference steps, zeros where missing
    available: torch.Tensor            # (B, T, C) bool
    fused: torch.Tensor                # (B, T, D) physical units (m, rad)
    state: tuple | None = None         # fusion LSTM state after the last step
    share: torch.Tensor | None = None  # (B, T, C) interpolation share of each camera (vobench.clocks)


class McFusionNet(nn.Module):
    """All arms, the target scaler and the fusion module.

    Args:
        config: :class:`McFusionConfig`.
        encoder_factory: ``config -> (module, feature_dim)``; :func:`build_encoder` by default
            (tests pass a small stand-in).
        pretrained: load ``config.pretrained_encoder`` (False when a checkpoint follows).
    """

    def __init__(self, config: McFusionConfig, encoder_factory=None, pretrained: bool = True):
        super().__init__()
        self.config = config
        factory = encoder_factory or (lambda cfg: build_encoder(cfg, pretrained=pretrained))
        self.cameras = tuple(config.cameras)
        self.scaler = TargetScaler(POSE_DIM)
        if config.target_mean is not None and config.target_std is not None:
            with torch.no_grad():
                self.scaler.mean.copy_(torch.tensor(config.target_mean, dtype=torch.float64))
                self.scaler.std.copy_(torch.tensor(config.target_std, dtype=torch.float64))
                self.scaler.fitted.fill_(True)
        if config.share_encoder:
            shared, fdim = factory(config)
            self.arms = nn.ModuleList(CameraArm(shared, fdim, config) for _ in self.cameras)
        else:
            arms = []
            for _ in self.cameras:
                enc, fdim = factory(config)
                arms.append(CameraArm(enc, fdim, config))
            self.arms = nn.ModuleList(arms)
        self.fusion = FusionModule(config)

    # ----------------------------------------------------------------- stage 1: arms
    def _check_cameras(self, available: torch.Tensor, *others) -> None:
        if available.shape[2] != len(self.arms) or any(o.shape[2] != len(self.arms) for o in others):
            raise ConfigError(f"McFusionNet: expected {len(self.arms)} cameras on dim 2, got "
                              f"{[tuple(o.shape) for o in (*others, available)]}")

    def encode_features(self, pairs: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        """Encoder features ``(B, T, C, F)`` of pairs ``(B, T, C, 6, H, W)`` (zero where missing).

        All arms must share one feature size (true for every encoder built from one config).
        """
        self._check_cameras(available, pairs)
        return torch.stack([arm.encode(pairs[:, :, c], available[:, :, c]) for c, arm in enumerate(self.arms)], dim=2)

    def mixtures_from_features(self, feats: torch.Tensor, available: torch.Tensor) -> MixtureParams:
        """Standardised mixtures ``(B, T, C, M, D)`` from features ``(B, T, C, F)`` (zeros where missing)."""
        self._check_cameras(available, feats)
        outs = [arm.head(arm.represent(feats[:, :, c], available[:, :, c])) for c, arm in enumerate(self.arms)]
        mix = MixtureParams.join(outs, torch.stack, dim=2)
        return zero_missing(mix, available)

    def arm_mixtures(self, pairs: torch.Tensor, available: torch.Tensor) -> MixtureParams:
        """Standardised mixtures ``(B, T, C, M, D)`` (zeros where missing).

        ``pairs`` ``(B, T, C, 6, H, W)``, ``available`` ``(B, T, C)`` bool.
        """
        return self.mixtures_from_features(self.encode_features(pairs, available), available)

    def arm_losses(self, pairs, available, targets) -> list:
        """Each camera's mean NLL (standardised targets) of stage 1, a list of C scalars.

        ``targets`` ``(B, P, C, D)``: each camera's own-pair vehicle motion (physical units).
        The cameras' losses are independent (with a shared encoder only the conv weights receive
        several of them).
        """
        from vobench.mcfusion.mdn import mdn_nll

        mix = self.arm_mixtures(pairs, available)
        if targets.shape[:3] != available.shape:
            raise ConfigError(f"McFusionNet.arm_losses: targets {tuple(targets.shape)} must be (B, P, C, 6) "
                              f"like available {tuple(available.shape)}")
        u = self.scaler.standardise(targets).to(mix.mu.dtype)
        # missing entries carry sigma = 0: give them a harmless 1 (they are masked out anyway)
        sigma = torch.where(available[..., None, None], mix.sigma, torch.ones_like(mix.sigma))
        return [mdn_nll(MixtureParams(mix.log_alpha[:, :, c], mix.mu[:, :, c], sigma[:, :, c]), u[:, :, c],
                        available[:, :, c]) for c in range(len(self.arms))]

    def arm_loss(self, pairs, available, targets) -> torch.Tensor:
        """Stage-1 loss: the sum over cameras of :meth:`arm_losses`."""
        return torch.stack(self.arm_losses(pairs, available, targets)).sum()

    @property
    def arms_frozen(self) -> bool:
        return self.config.stage == "fusion" and not self.config.finetune_arms

    def train(self, mode: bool = True):
        """Frozen arms (stage 2) stay in eval mode: no dropout, BatchNorm statistics fixed."""
        super().train(mode)
        if mode and self.arms_frozen:
            self.arms.eval()
        return self

    # ----------------------------------------------------------------- clocks
    def align_to_reference(self, mixtures: MixtureParams, available: torch.Tensor, camera_times, reference_times):
        """Own-clock mixtures re-expressed over the reference steps (:mod:`vobench.clocks`).

        Args:
            mixtures: standardised ``(B, P, C, M, D)`` over each camera's own pairs.
            available: ``(B, P, C)`` bool own pairs.
            camera_times: ``(B, C, P + 1)`` own frame times (s, NaN padding).
            reference_times: ``(B, T + 1)`` reference frame times (s, same origin).

        Returns:
            ``(mixtures (B, T, C, M, D) standardised, zeros where missing; available (B, T, C);
            share (B, T, C))``. Computed in float64 without gradient (stage 2 trains the fusion
            on frozen arms).
        """
        from vobench.clocks import align_mixture, reference_alignment

        device, dtype = mixtures.mu.device, mixtures.mu.dtype
        with torch.no_grad():
            phys = self.scaler.mixture_to_physical(mixtures.map(lambda x: x.detach().double()))
            la, mu, sigma = (x.cpu().numpy().swapaxes(1, 2)
                             for x in (phys.log_alpha, phys.mu, phys.sigma))                           # (B,C,P,..)
            cam_t = np.asarray(torch.as_tensor(camera_times).double().cpu())
            ref_t = np.asarray(torch.as_tensor(reference_times).double().cpu())
            own_avail = available.cpu().numpy().swapaxes(1, 2)                                         # (B, C, P)
            alignment = reference_alignment(ref_t[:, None, :], cam_t, own_avail)
            la_r, mu_r, sigma_r = align_mixture(la, mu, sigma, alignment)                              # (B, C, T, ..)
            covered = torch.from_numpy(alignment.covered.swapaxes(1, 2).copy()).to(device)
            share = torch.from_numpy(alignment.share.swapaxes(1, 2).copy()).to(device=device, dtype=dtype)
            mean, std = self.scaler.mean, self.scaler.std
            mu_std = (torch.from_numpy(mu_r.swapaxes(1, 2).copy()).to(device) - mean) / std
            sigma_std = torch.from_numpy(sigma_r.swapaxes(1, 2).copy()).to(device) / std
            la_t = torch.from_numpy(la_r.swapaxes(1, 2).copy()).to(device)
            aligned = MixtureParams(la_t.to(dtype), mu_std.to(dtype), sigma_std.to(dtype))
        return zero_missing(aligned, covered), covered, share

    # ----------------------------------------------------------------- stage 2: fusion
    def fuse(self, mixtures: MixtureParams, available: torch.Tensor, share: torch.Tensor, state=None):
        """Fused pose ``(B, T, D)`` in physical units and the fusion LSTM state, from reference-clock
        mixtures ``(B, T, C, M, D)``, available and share ``(B, T, C)``."""
        z, state = self.fusion(mixtures, available, share, state)
        return self.scaler.destandardise(z), state

    def fuse_windowed(self, mixtures: MixtureParams, available: torch.Tensor, share: torch.Tensor, steps: int):
        """Fused pose ``(1, T, D)``, step ``t`` from the fusion LSTM run from a zero state over
        the ``steps`` steps ending at ``t`` (the first ``steps`` steps from the first window): the
        clips it was trained on, instead of one state carried over the whole sequence."""
        t = available.shape[1]
        if t <= steps:
            return self.fuse(mixtures, available, share)[0]

        def windows(x):  # (1, T, ...) -> (T - steps + 1, steps, ...)
            return x[0].unfold(0, steps, 1).movedim(-1, 1)

        out, _ = self.fuse(mixtures.map(windows), windows(available), windows(share))
        return torch.cat([out[:1, :-1], out[None, :, -1]], dim=1)

    def forward(self, pairs, available, state=None, targets=None, mode: str = "outputs", camera_times=None,
                reference_times=None):
        """``mode="outputs"``: :class:`McFusionOutput`; ``"arm_losses"``: ``(C,)`` stage-1 NLLs;
        ``"fusion_loss"``: the stage-2 scalar. The losses go through ``forward`` so a
        DistributedDataParallel wrapper synchronises their gradients. ``pairs``/``available`` are
        own-clock (``(B, P, C, ...)``); the fusion needs ``camera_times`` and ``reference_times``
        (see :meth:`align_to_reference`)."""
        if mode == "arm_losses":
            return torch.stack(self.arm_losses(pairs, available, targets))
        if mode == "fusion_loss":
            return self.fusion_loss(pairs, available, targets, camera_times, reference_times)
        if mode != "outputs":
            raise ConfigError(f"McFusionNet.forward: unknown mode {mode!r}")
        mix, ref_avail, share = self.align_to_reference(self.arm_mixtures(pairs, available), available, camera_times,
                                                        reference_times)
        fused, state = self.fuse(mix, ref_avail, share, state)
        return McFusionOutput(mix, ref_avail, fused, state, share)

    def fusion_loss(self, pairs, available, targets, camera_times, reference_times,
                    generator: torch.Generator | None = None):
        """Stage-2 loss (paper's weighted MSE) on the reference steps; arms frozen.

        ``pairs``/``available`` own-clock, ``targets`` ``(B, T, D)`` the reference steps' motion.
        Random camera dropout (``config.camera_dropout``) on the reference steps while training.
        """
        with torch.no_grad():
            mix = self.arm_mixtures(pairs, available)
        mix, ref_avail, share = self.align_to_reference(mix, available, camera_times, reference_times)
        if self.training and self.config.camera_dropout > 0:
            keep = (torch.rand(ref_avail.shape, generator=generator, device=ref_avail.device)
                    >= self.config.camera_dropout)
            ref_avail = ref_avail & keep
        fused, _ = self.fuse(mix, ref_avail, share)
        return fusion_loss(fused, targets.to(fused.dtype), self.config.lambda_rot)

    def fusion_parameters(self):
        """Parameters stage 2 optimises."""
        return list(self.parameters()) if self.config.finetune_arms else list(self.fusion.parameters())

    def arm_parameters(self):
        return [p for n, p in self.named_parameters() if n.startswith("arms.")]

    # ----------------------------------------------------------------- physical outputs
    def physical_moments(self, mixtures: MixtureParams, available: torch.Tensor):
        """Moment-matched mean ``(..., C, D)`` and covariance ``(..., C, D, D)`` in physical units
        (m, rad), NaN where the camera is missing."""
        # float64 before matching: the EKF requires covariances symmetric and PSD to 1e-9
        mean, cov = moment_match(mixtures.map(torch.Tensor.double))
        mean = self.scaler.destandardise(mean)
        cov = self.scaler.cov_to_physical(cov)
        nan = torch.tensor(float("nan"), dtype=torch.float64)
        mean = torch.where(available[..., None], mean, nan)
        cov = torch.where(available[..., None, None], cov, nan)
        return mean, cov

    def vo_estimates(self, mixtures: MixtureParams, available: torch.Tensor) -> torch.Tensor:
        """Each camera's VO estimate ``(..., C, D)`` in physical units (``config.vo_estimate``), NaN if missing."""
        mixtures = mixtures.map(torch.Tensor.double)  # as physical_moments: the mixture mean equals its mean
        if self.config.vo_estimate == "mixture_mean":
            est = (mixtures.alpha.unsqueeze(-1) * mixtures.mu).sum(-2)
        else:
            best = mixtures.log_alpha.argmax(-1, keepdim=True)
            est = torch.gather(mixtures.mu, -2, best[..., None].expand(*best.shape, mixtures.mu.shape[-1])).squeeze(-2)
        est = self.scaler.destandardise(est)
        return torch.where(available[..., None], est, torch.tensor(float("nan"), dtype=torch.float64))


def zero_missing(mix: MixtureParams, available: torch.Tensor) -> MixtureParams:
    """Mixtures with every parameter of a missing camera set to 0 (``available`` ``(..., C)``)."""
    a = available.unsqueeze(-1)
    return MixtureParams(torch.where(a, mix.log_alpha, torch.zeros_like(mix.log_alpha)),
                         torch.where(a[..., None], mix.mu, torch.zeros_like(mix.mu)),
                         torch.where(a[..., None], mix.sigma, torch.zeros_like(mix.sigma)))


def __getattr__(name):
    # McFusionStream moved to vobench.mcfusion.stream (it imports this module); the old import
    # path keeps working, resolved only when the name is used
    if name == "McFusionStream":
        from vobench.mcfusion.stream import McFusionStream

        return McFusionStream
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
