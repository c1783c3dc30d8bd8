"""MDN head, log-space NLL, moment matching and target standardisation against independent references."""

import math

import numpy as np
import pytest
import torch
from scipy.special import logsumexp
from scipy.stats import multivariate_normal, norm

from vobench.errors import ConfigError
from vobench.mcfusion.mdn import MDNHead, MixtureParams, TargetScaler, mdn_nll, mixture_log_prob, moment_match


def random_mixture(rng, batch=7, m=5, d=6):
    logits = rng.normal(size=(batch, m))
    log_alpha = logits - logsumexp(logits, axis=1, keepdims=True)
    mu = rng.normal(scale=2.0, size=(batch, m, d))
    sigma = np.exp(rng.normal(scale=0.7, size=(batch, m, d)))
    return log_alpha, mu, sigma


def as_params(log_alpha, mu, sigma):
    return MixtureParams(*(torch.from_numpy(np.asarray(a, dtype=np.float64)) for a in (log_alpha, mu, sigma)))


def scipy_log_density(log_alpha, mu, sigma, y):
    """log sum_m alpha_m N(y | mu_m, diag(sigma_m^2)) with scipy, one sample at a time."""
    out = []
    for b in range(len(y)):
        comps = [multivariate_normal(mu[b, m], np.diag(sigma[b, m] ** 2)).logpdf(y[b]) for m in range(mu.shape[1])]
        out.append(logsumexp(log_alpha[b] + np.array(comps)))
    return np.array(out)


def test_nll_matches_scipy_diagonal():
    rng = np.random.default_rng(0)
    log_alpha, mu, sigma = random_mixture(rng)
    y = rng.normal(scale=3.0, size=(7, 6))
    ours = mixture_log_prob(as_params(log_alpha, mu, sigma), torch.from_numpy(y)).numpy()
    np.testing.assert_allclose(ours, scipy_log_density(log_alpha, mu, sigma, y), rtol=1e-10, atol=1e-10)
    nll = mdn_nll(as_params(log_alpha, mu, sigma), torch.from_numpy(y)).item()
    assert nll == pytest.approx(-scipy_log_density(log_alpha, mu, sigma, y).mean(), rel=1e-10)


def test_isotropic_head_matches_scipy_isotropic_gaussians():
    """The isotropic head is the paper's N(y | mu_i, sigma_i^2 I), with the correct D-dim normaliser."""
    torch.manual_seed(0)
    head = MDNHead(10, 5, 6, covariance="isotropic").double()
    params = head(torch.randn(4, 10, dtype=torch.float64))
    assert torch.all(params.sigma == params.sigma[..., :1])  # one sigma per component
    y = torch.randn(4, 6, dtype=torch.float64)
    la, mu, s = (t.detach().numpy() for t in (params.log_alpha, params.mu, params.sigma))
    ref = [logsumexp(la[b] + np.array([norm.logpdf(y[b].numpy(), mu[b, m], s[b, m, 0]).sum() for m in range(5)]))
           for b in range(4)]
    np.testing.assert_allclose(mixture_log_prob(params, y).detach().numpy(), ref, rtol=1e-10)


def test_nll_finite_40_sigma_away_matches_methods_reference():
    """methods.md: 6-D target 40 sigma away (every dimension) with sigma = 1e-3 gives 4764.07 in log space."""
    mu = np.zeros((1, 1, 6))
    sigma = np.full((1, 1, 6), 1e-3)
    y = np.full((1, 6), 40 * 1e-3)
    params = as_params(np.zeros((1, 1)), mu, sigma)
    nll = mdn_nll(params, torch.from_numpy(y)).item()
    expected = 6 * (0.5 * 40**2 + math.log(1e-3) + 0.5 * math.log(2 * math.pi))
    assert nll == pytest.approx(expected, abs=1e-9)
    assert round(nll, 2) == 4764.07
    # the naive probability-space product underflows to 0 -> NLL inf (why log space matters)
    naive = np.prod(norm.pdf(y[0], mu[0, 0], sigma[0, 0]))
    assert naive == 0.0
    # five identical components: same density; float32 also finite
    params5 = MixtureParams(torch.full((1, 5), -math.log(5)), torch.zeros(1, 5, 6), torch.full((1, 5, 6), 1e-3))
    assert mdn_nll(params5, torch.full((1, 6), 0.04)).item() == pytest.approx(expected, rel=1e-5)


def test_moment_matching_matches_sampling():
    rng = np.random.default_rng(1)
    log_alpha, mu, sigma = random_mixture(rng, batch=1)
    mean, cov = moment_match(as_params(log_alpha, mu, sigma))
    n = 400_000
    comp = rng.choice(5, size=n, p=np.exp(log_alpha[0]))
    samples = mu[0, comp] + sigma[0, comp] * rng.normal(size=(n, 6))
    sample_mean, sample_cov = samples.mean(0), np.cov(samples.T)
    # tolerances: several standard errors of the sample moments
    se_mean = np.sqrt(np.diag(sample_cov) / n)
    assert np.all(np.abs(mean[0].numpy() - sample_mean) < 5 * se_mean)
    scale = np.sqrt(np.outer(np.diag(sample_cov), np.diag(sample_cov)))
    assert np.max(np.abs(cov[0].numpy() - sample_cov) / scale) < 0.02
    assert np.allclose(cov[0].numpy(), cov[0].numpy().T)
    assert np.all(np.linalg.eigvalsh(cov[0].numpy()) > 0)


def test_moment_matching_single_component_is_identity():
    mu = torch.randn(3, 1, 6, dtype=torch.float64)
    sigma = torch.rand(3, 1, 6, dtype=torch.float64) + 0.1
    mean, cov = moment_match(MixtureParams(torch.zeros(3, 1, dtype=torch.float64), mu, sigma))
    assert torch.allclose(mean, mu[:, 0])
    assert torch.allclose(cov, torch.diag_embed(sigma[:, 0] ** 2))


def test_head_constraints_and_gradients_finite_at_extreme_inputs():
    torch.manual_seed(0)
    head = MDNHead(8, 5, 6, sigma_min=1e-3)
    r = torch.tensor([[1e4] * 8, [-1e4] * 8, [0.0] * 8], requires_grad=True)
    params = head(r)
    assert torch.all(params.sigma >= 1e-3)
    assert torch.allclose(params.alpha.sum(-1), torch.ones(3))
    y = torch.tensor([[1e3] * 6, [-1e3] * 6, [0.0] * 6])
    loss = mdn_nll(params, y)
    loss.backward()
    assert torch.isfinite(loss)
    assert torch.isfinite(r.grad).all()
    assert all(torch.isfinite(p.grad).all() for p in head.parameters())


def test_masked_nll_ignores_masked_entries():
    rng = np.random.default_rng(2)
    params = as_params(*random_mixture(rng, batch=4))
    y = torch.from_numpy(rng.normal(size=(4, 6)))
    mask = torch.tensor([True, False, True, False])
    full = -mixture_log_prob(params, y)
    assert mdn_nll(params, y, mask).item() == pytest.approx(full[mask].mean().item())


def test_target_scaler_roundtrip_and_physical_units():
    rng = np.random.default_rng(3)
    labels = rng.normal(size=(500, 6)) * np.array([1.0, 0.1, 0.02, 1e-3, 1e-3, 1e-2]) + np.array([1, 0, 0, 0, 0, 0.001])
    scaler = TargetScaler().fit(labels)
    assert bool(scaler.fitted)
    np.testing.assert_allclose(scaler.std.numpy(), labels.std(0))
    y = torch.from_numpy(labels[:10])
    torch.testing.assert_close(scaler.destandardise(scaler.standardise(y)), y)
    # a mixture in standardised units: physical density = standardised density / prod(std)
    log_alpha, mu, sigma = random_mixture(rng, batch=10)
    pu = as_params(log_alpha, mu, sigma)
    phys = scaler.mixture_to_physical(pu)
    lp_phys = mixture_log_prob(phys, y).numpy()
    ref = scipy_log_density(log_alpha, phys.mu.numpy(), phys.sigma.numpy(), labels[:10])
    np.testing.assert_allclose(lp_phys, ref, rtol=1e-9)
    lp_std = mixture_log_prob(pu, scaler.standardise(y)).numpy()
    np.testing.assert_allclose(lp_phys, lp_std - scaler.log_det_jacobian().item(), rtol=1e-9)
    # covariance: moment matching commutes with the affine map
    _, cov_u = moment_match(pu)
    _, cov_phys = moment_match(phys)
    torch.testing.assert_close(scaler.cov_to_physical(cov_u), cov_phys)
    # stored in the state dict (so in the checkpoint)
    fresh = TargetScaler()
    fresh.load_state_dict(scaler.state_dict())
    torch.testing.assert_close(fresh.std, scaler.std)


def test_bad_configuration_is_rejected():
    with pytest.raises(ConfigError):
        MDNHead(4, covariance="full")
    with pytest.raises(ConfigError):
        TargetScaler().fit(np.zeros((5, 3)))
