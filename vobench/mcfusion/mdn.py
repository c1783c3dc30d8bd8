"""Mixture Density Network head over the 6-DoF relative vehicle pose, its log-space NLL, moment
matching, and the per-dimension target standardisation.

Pose vector convention (the label and every output of this module): ``y = (x, y, z, roll, pitch,
yaw)``: translation of vehicle(t) in vehicle(t-1) in metres, then the Euler angles in rad of the
relative rotation with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (:mod:`vobench.geometry`).

Internally the network works in *standardised* units ``u = (y - mean) / std`` (per dimension,
fitted on the training labels, stored in the checkpoint as buffers of :class:`TargetScaler`),
because per-frame rotations (~1e-3 rad) and translations (~1 m) differ by three orders of
magnitude; physical quantities are recovered exactly (``mu = mean + std u``,
``Sigma = diag(std) Sigma_u diag(std)``).

Shapes: ``B`` any leading batch dimensions, ``M`` components, ``D = 6`` dimensions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from vobench.errors import ConfigError

__all__ = [
    "POSE_DIM",
    "MixtureParams",
    "MDNHead",
    "mixture_log_prob",
    "mdn_nll",
    "moment_match",
    "TargetScaler",
]

#: translation (3, m) + Euler rpy (3, rad)
POSE_DIM = 6
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass
class MixtureParams:
    """Parameters of a Gaussian mixture with diagonal components.

    Attributes:
        log_alpha: ``(..., M)`` log mixture weights (log-softmax: ``logsumexp = 0``).
        mu: ``(..., M, D)`` component means.
        sigma: ``(..., M, D)`` component standard deviations (> 0). For the isotropic head all D
            entries of a component are equal (stored expanded so every consumer sees one layout).
    """

    log_alpha: torch.Tensor
    mu: torch.Tensor
    sigma: torch.Tensor

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    @property
    def num_components(self) -> int:
        return int(self.mu.shape[-2])

    def map(self, fn) -> MixtureParams:
        """Apply ``fn`` to every tensor (e.g. indexing, ``detach``)."""
        return MixtureParams(fn(self.log_alpha), fn(self.mu), fn(self.sigma))

    @staticmethod
    def join(mixtures, op, **kwargs) -> MixtureParams:
        """Combine mixtures field by field: ``op`` (``torch.stack`` / ``torch.cat``) over each tensor."""
        mixtures = list(mixtures)
        return MixtureParams(*(op([getattr(m, name) for m in mixtures], **kwargs)
                               for name in ("log_alpha", "mu", "sigma")))


class MDNHead(nn.Module):
    """Linear map from a feature ``r`` to mixture parameters.

    ``alpha = softmax(logits)`` (returned as log-softmax), ``mu`` unconstrained,
    ``sigma = softplus(raw) + sigma_min``: the floor prevents the known failure where a component
    collapses onto a training target and the loss runs to ``-inf``.

    Args:
        in_features: size of ``r``.
        num_components: M (5 in the paper).
        dim: D (6).
        covariance: ``"diagonal"`` (one sigma per component and dimension) or ``"isotropic"`` (one
            sigma per component, the paper's formula ``N(y | mu_i, sigma_i^2 I)``).
        sigma_min: floor of sigma, in standardised units.
    """

    def __init__(self, in_features: int, num_components: int = 5, dim: int = POSE_DIM,
                 covariance: str = "diagonal", sigma_min: float = 1e-3):
        super().__init__()
        if covariance not in ("diagonal", "isotropic"):
            raise ConfigError(f"MDN covariance must be 'diagonal' or 'isotropic', got {covariance!r}")
        if num_components < 1 or sigma_min <= 0:
            raise ConfigError(f"MDN needs num_components >= 1 and sigma_min > 0 "
                              f"(got {num_components}, {sigma_min})")
        self.num_components = int(num_components)
        self.dim = int(dim)
        self.covariance = covariance
        self.sigma_min = float(sigma_min)
        n_sigma = self.num_components * (self.dim if covariance == "diagonal" else 1)
        self.logits = nn.Linear(in_features, self.num_components)
        self.mu = nn.Linear(in_features, self.num_components * self.dim)
        self.sigma = nn.Linear(in_features, n_sigma)

    def forward(self, r: torch.Tensor) -> MixtureParams:
        """``r``: ``(..., in_features)`` -> :class:`MixtureParams` with leading dims ``...``."""
        return self.from_raw(self.logits(r), self.mu(r), self.sigma(r))

    def from_raw(self, logits: torch.Tensor, mu_raw: torch.Tensor, sigma_raw: torch.Tensor) -> MixtureParams:
        """Constrain the three linear outputs ``(..., M)``, ``(..., M D)``, ``(..., M or M D)``."""
        lead = logits.shape[:-1]
        log_alpha = F.log_softmax(logits, dim=-1)
        mu = mu_raw.reshape(*lead, self.num_components, self.dim)
        sigma = F.softplus(sigma_raw.reshape(*lead, self.num_components, -1)) + self.sigma_min
        if self.covariance == "isotropic":
            sigma = sigma.expand(*lead, self.num_components, self.dim)
        return MixtureParams(log_alpha, mu, sigma)


def mixture_log_prob(params: MixtureParams, y: torch.Tensor) -> torch.Tensor:
    """Log density ``log sum_m alpha_m prod_d N(y_d | mu_md, sigma_md^2)`` computed in log space.

    Args:
        params: mixture with leading dims ``B``.
        y: ``(B..., D)`` targets (same units as the mixture).

    Returns:
        ``(B...)`` log densities. Finite for any finite target: the product of densities never
        leaves log space (the naive form underflows to ``log 0 = -inf`` 40 sigma out).
    """
    z = (y.unsqueeze(-2) - params.mu) / params.sigma                        # (..., M, D)
    log_comp = -0.5 * (z * z).sum(-1) - params.sigma.log().sum(-1) - 0.5 * params.mu.shape[-1] * _LOG_2PI
    return torch.logsumexp(params.log_alpha + log_comp, dim=-1)


def mdn_nll(params: MixtureParams, y: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean negative log-likelihood of ``y`` under the mixture over the (masked) entries.

    ``mask``: ``(B...)`` bool, True where the sample counts (a missing camera or padding: False).
    Returns a scalar; 0 (with a gradient path) when the mask selects nothing.
    """
    nll = -mixture_log_prob(params, y)
    if mask is None:
        return nll.mean()
    mask = mask.to(nll.dtype)
    return (nll * mask).sum() / mask.sum().clamp_min(1.0)


def moment_match(params: MixtureParams):
    """Collapse the mixture to one Gaussian with the same first two moments.

    ``mean = sum_m alpha_m mu_m``; ``cov = sum_m alpha_m (diag(sigma_m^2) + (mu_m - mean)(mu_m - mean)^T)``.

    Returns:
        ``(mean (..., D), cov (..., D, D))``, same units as the mixture. ``cov`` is symmetric
        positive definite (the diagonal part is >= sigma_min^2).
    """
    alpha = params.alpha.unsqueeze(-1)                                     # (..., M, 1)
    mean = (alpha * params.mu).sum(-2)
    dev = params.mu - mean.unsqueeze(-2)                                   # (..., M, D)
    spread = torch.einsum("...m,...md,...me->...de", params.alpha, dev, dev)
    spread = 0.5 * (spread + spread.transpose(-1, -2))  # exactly symmetric (einsum rounds (d, e) and (e, d) apart)
    within = torch.diag_embed((alpha * params.sigma**2).sum(-2))
    return mean, within + spread


class TargetScaler(nn.Module):
    """Per-dimension affine standardisation ``u = (y - mean) / std`` of the pose targets.

    ``mean`` and ``std`` are buffers, so they travel with the model's ``state_dict`` (the
    checkpoint). Until :meth:`fit` is called they are 0 / 1 and ``fitted`` is False.
    """

    def __init__(self, dim: int = POSE_DIM, std_floor: float = 1e-6):
        super().__init__()
        self.std_floor = float(std_floor)
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("std", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def fit(self, labels) -> TargetScaler:
        """Fit on training labels ``(N, D)`` (numpy or torch; non-finite rows ignored)."""
        arr = np.asarray(labels.detach().cpu() if isinstance(labels, torch.Tensor) else labels, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != self.mean.numel():
            raise ConfigError(f"TargetScaler.fit: expected labels of shape (N, {self.mean.numel()}), got {arr.shape}")
        arr = arr[np.isfinite(arr).all(axis=1)]
        if len(arr) < 2:
            raise ConfigError(f"TargetScaler.fit: need at least 2 finite label rows, got {len(arr)}")
        self.mean.copy_(torch.from_numpy(arr.mean(axis=0)))
        # floor: a dimension that never moves in the training set (e.g. roll in a flat world)
        self.std.copy_(torch.from_numpy(np.maximum(arr.std(axis=0), self.std_floor)))
        self.fitted.fill_(True)
        return self

    def standardise(self, y: torch.Tensor) -> torch.Tensor:
        return (y - self.mean.to(y.dtype)) / self.std.to(y.dtype)

    def destandardise(self, u: torch.Tensor) -> torch.Tensor:
        return u * self.std.to(u.dtype) + self.mean.to(u.dtype)

    def mixture_to_physical(self, params: MixtureParams) -> MixtureParams:
        """Component means and sigmas in physical units (the weights are unit-free)."""
        std = self.std.to(params.mu.dtype)
        return MixtureParams(params.log_alpha, self.destandardise(params.mu), params.sigma * std)

    def cov_to_physical(self, cov: torch.Tensor) -> torch.Tensor:
        """``Sigma_y = diag(std) Sigma_u diag(std)`` (elementwise by the std outer product)."""
        std = self.std.to(cov.dtype)
        return cov * (std.unsqueeze(-1) * std.unsqueeze(-2))

    def log_det_jacobian(self) -> torch.Tensor:
        """``sum_d log std_d``: NLL in physical units = NLL in standardised units + this."""
        return self.std.log().sum()
