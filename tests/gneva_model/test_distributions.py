"""The Normal-Wishart maths of docs/design.md checked against Monte Carlo and torch.distributions."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from torch.distributions import Categorical, Chi2, MultivariateNormal, Wishart, kl_divergence

from gneva_model.nn import distributions as dist

N_MC = 200_000
F64 = torch.float64


@dataclass
class NW:
    eta: torch.Tensor  # (2,)
    beta: torch.Tensor  # ()
    V_tril: torch.Tensor  # (2, 2)
    nu: torch.Tensor  # ()


def random_nw(seed: int, nu_range: tuple[float, float] = (1.5, 8.0)) -> NW:
    rng = np.random.default_rng(seed)
    a, c = rng.uniform(0.3, 2.0, size=2)
    b = rng.uniform(-1.0, 1.0)
    return NW(
        eta=torch.tensor(rng.normal(size=2) * 3, dtype=F64),
        beta=torch.tensor(rng.uniform(0.2, 5.0), dtype=F64),
        V_tril=torch.tensor([[a, 0.0], [b, c]], dtype=F64),
        nu=torch.tensor(rng.uniform(*nu_range), dtype=F64),
    )


def sample_nw(p: NW, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """μ (n, 2), Λ (n, 2, 2) from N(μ | η, (βΛ)⁻¹) W(Λ | V, ν) (torch.distributions)."""
    torch.manual_seed(seed)
    # Bartlett: Λ = L A Aᵀ Lᵀ, A = [[√χ²(ν), 0], [N(0, 1), √χ²(ν − 1)]]
    a = torch.zeros(n, 2, 2, dtype=F64)
    a[:, 0, 0] = Chi2(p.nu).sample((n,)).sqrt()
    a[:, 1, 1] = Chi2(p.nu - 1).sample((n,)).sqrt()
    a[:, 1, 0] = torch.randn(n, dtype=F64)
    la = p.V_tril @ a
    lam = la @ la.transpose(-1, -2)
    # μ = η + R⁻ᵀ ε with β Λ = R Rᵀ, so that Cov μ = (β Λ)⁻¹
    r = torch.linalg.cholesky(p.beta * lam)
    eps = torch.randn(n, 2, 1, dtype=F64)
    mu = p.eta + torch.linalg.solve_triangular(r.transpose(-1, -2), eps, upper=True)[..., 0]
    return mu, lam


def log_normal_precision(g: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """ln N(g | μ, Λ⁻¹) = ½ ln|Λ| − ln 2π − ½ (g − μ)ᵀ Λ (g − μ) (D = 2), batched over samples."""
    d = (g - mu).unsqueeze(-1)
    quad = (d.transpose(-1, -2) @ lam @ d)[..., 0, 0]
    return 0.5 * torch.logdet(lam) - math.log(2 * math.pi) - 0.5 * quad


def log_nw(p: NW, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """ln N(μ | η, (βΛ)⁻¹) + ln W(Λ | V, ν) from torch.distributions."""
    ln_n = MultivariateNormal(p.eta.expand_as(mu), precision_matrix=p.beta * lam).log_prob(mu)
    return ln_n + Wishart(df=p.nu, scale_tril=p.V_tril).log_prob(lam)


def within_3se(samples: torch.Tensor, analytic: float) -> tuple[bool, str]:
    mean = float(samples.mean())
    se = float(samples.std()) / math.sqrt(samples.numel())
    return abs(mean - analytic) < 3 * se, f"MC {mean:.5f} ± {se:.5f} vs analytic {analytic:.5f}"


SEEDS = [pytest.param(s, id=f"params{s}") for s in (1, 2, 3, 4, 5)]


@pytest.mark.parametrize("seed", SEEDS)
def test_expected_logdet_matches_monte_carlo(seed: int) -> None:
    p = random_nw(seed)
    _, lam = sample_nw(p, N_MC, seed + 100)
    mc = torch.logdet(lam)
    ok, msg = within_3se(mc, float(dist.wishart_expected_logdet(p.V_tril, p.nu)))
    assert ok, msg


@pytest.mark.parametrize("seed", SEEDS)
def test_expected_log_gaussian_matches_monte_carlo(seed: int) -> None:
    p = random_nw(seed)
    mu, lam = sample_nw(p, N_MC, seed + 200)
    g = p.eta + torch.tensor(np.random.default_rng(seed).normal(size=2), dtype=F64)
    cov_inv_samples = log_normal_precision(g, mu, lam)
    analytic = dist.expected_log_gaussian(
        g[None], p.eta[None, None], p.beta[None, None], p.V_tril[None, None], p.nu[None, None]
    )
    assert analytic.shape == (1, 1)
    ok, msg = within_3se(cov_inv_samples, float(analytic[0, 0]))
    assert ok, msg


@pytest.mark.parametrize("seed", SEEDS)
def test_kl_normal_wishart_matches_monte_carlo(seed: int) -> None:
    q = random_nw(seed, nu_range=(3.0, 10.0))
    p0 = random_nw(seed + 1000, nu_range=(3.0, 10.0))
    mu, lam = sample_nw(q, N_MC // 4, seed + 300)
    mc = log_nw(q, mu, lam) - log_nw(p0, mu, lam)
    analytic = dist.kl_normal_wishart(
        q.eta[None, None],
        q.beta[None, None],
        q.V_tril[None, None],
        q.nu[None, None],
        p0.eta,
        p0.beta,
        p0.V_tril,
        p0.nu,
    )
    ok, msg = within_3se(mc, float(analytic[0, 0]))
    assert ok, msg


def test_kl_normal_wishart_zero_for_identical_and_positive_otherwise() -> None:
    q = random_nw(7)
    same = dist.kl_normal_wishart(
        q.eta[None, None], q.beta[None, None], q.V_tril[None, None], q.nu[None, None],
        q.eta, q.beta, q.V_tril, q.nu,
    )  # fmt: skip
    assert abs(float(same)) < 1e-12
    p0 = random_nw(8)
    other = dist.kl_normal_wishart(
        q.eta[None, None], q.beta[None, None], q.V_tril[None, None], q.nu[None, None],
        p0.eta, p0.beta, p0.V_tril, p0.nu,
    )  # fmt: skip
    assert float(other) > 0


def test_bartlett_sampler_matches_wishart_moments() -> None:
    p = random_nw(9)
    _, lam = sample_nw(p, N_MC, 9)
    v = p.V_tril @ p.V_tril.T
    se = lam.std(0) / math.sqrt(N_MC)
    assert torch.all((lam.mean(0) - p.nu * v).abs() < 4 * se)


def test_sampler_mean_and_log_density_against_torch() -> None:
    p = random_nw(6)
    mu, lam = sample_nw(p, N_MC, 6)
    se = mu.std(0) / math.sqrt(N_MC)
    assert torch.all((mu.mean(0) - p.eta).abs() < 4 * se)
    ref = MultivariateNormal(mu[:50], precision_matrix=lam[:50]).log_prob(p.eta.expand(50, 2))
    assert torch.allclose(log_normal_precision(p.eta, mu[:50], lam[:50]), ref, atol=1e-10)


def test_multivariate_digamma_is_derivative_of_mvlgamma() -> None:
    x = torch.tensor([0.8, 1.3, 4.0, 11.0], dtype=F64, requires_grad=True)
    (grad,) = torch.autograd.grad(torch.mvlgamma(x, p=2).sum(), x)
    assert torch.allclose(dist.multivariate_digamma(x.detach(), 2), grad, atol=1e-12)


def random_batch(seed: int, b: int = 4, c: int = 3) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    diag = torch.rand(b, c, 2, generator=g, dtype=F64) * 1.5 + 0.3
    off = torch.randn(b, c, generator=g, dtype=F64) * 0.5
    tril = torch.diag_embed(diag)
    tril[..., 1, 0] = off
    return {
        "eta": torch.randn(b, c, 2, generator=g, dtype=F64) * 4,
        "beta": torch.rand(b, c, generator=g, dtype=F64) * 3 + 0.3,
        "V_tril": tril,
        "nu": torch.rand(b, c, generator=g, dtype=F64) * 8 + 3.0,
        "z_logits": torch.randn(b, c, generator=g, dtype=F64),
    }


@dataclass
class FakeOut:
    eta: torch.Tensor
    beta: torch.Tensor
    V_tril: torch.Tensor
    nu: torch.Tensor
    z_logits: torch.Tensor


@dataclass
class FakePrior:
    eta0: torch.Tensor
    beta0: torch.Tensor
    V0_tril: torch.Tensor
    nu0: torch.Tensor
    log_pi: torch.Tensor


def fake_prior(c: int = 3) -> FakePrior:
    return FakePrior(
        eta0=torch.tensor([5.0, 0.0], dtype=F64),
        beta0=torch.tensor(0.5, dtype=F64),
        V0_tril=torch.tensor([[0.7, 0.0], [0.2, 0.9]], dtype=F64),
        nu0=torch.tensor(4.0, dtype=F64),
        log_pi=torch.log_softmax(torch.arange(c, dtype=F64) * 0.3, 0),
    )


def test_kl_categorical_exact() -> None:
    out = FakeOut(**random_batch(0))
    prior = fake_prior()
    goal = torch.randn(4, 2, dtype=F64)
    terms = dist.elbo_terms(goal, out, prior)
    ref = kl_divergence(Categorical(probs=terms.resp), Categorical(logits=prior.log_pi))
    assert torch.allclose(terms.kl_z, ref, atol=1e-12)


def test_elbo_is_sum_of_its_terms_and_responsibilities_maximise_it() -> None:
    out = FakeOut(**random_batch(1))
    prior = fake_prior()
    goal = torch.randn(4, 2, dtype=F64) * 3
    t = dist.elbo_terms(goal, out, prior)
    e = dist.expected_log_gaussian(goal, out.eta, out.beta, out.V_tril, out.nu)
    kl = dist.kl_normal_wishart(
        out.eta, out.beta, out.V_tril, out.nu, prior.eta0, prior.beta0, prior.V0_tril, prior.nu0
    )
    assert torch.allclose(t.elbo, (t.resp * e).sum(-1) - kl.sum(-1) - t.kl_z, atol=1e-10)

    # the ELBO as a function of q(z) is maximised by the responsibilities
    def elbo_of(q: torch.Tensor) -> torch.Tensor:
        return (q * e).sum(-1) - kl.sum(-1) - (q * (q.log() - prior.log_pi)).sum(-1)

    g = torch.Generator().manual_seed(5)
    for _ in range(20):
        other = torch.softmax(torch.randn(4, 3, generator=g, dtype=F64) * 2, -1)
        assert bool((elbo_of(other) <= t.elbo + 1e-10).all())


def test_spatial_loss_masks_invalid_and_backpropagates() -> None:
    params = {k: v.clone().requires_grad_(True) for k, v in random_batch(2).items()}
    out = FakeOut(**params)
    prior = fake_prior()
    goal = torch.randn(4, 2, dtype=F64)
    goal[3] = float("nan")  # a padded sample
    valid = torch.tensor([True, True, True, False])
    loss, logs = dist.spatial_loss(goal, out, prior, valid)
    t = dist.elbo_terms(goal[:3], FakeOut(**{k: v[:3] for k, v in params.items()}), prior)
    ce = -(t.resp * torch.log_softmax(params["z_logits"][:3], -1)).sum(-1)
    assert torch.isclose(loss, (-t.elbo + ce).mean())
    assert logs["loss"] == pytest.approx(float(loss.detach()))
    loss.backward()
    for v in params.values():
        assert v.grad is not None and torch.isfinite(v.grad).all()
    # the CE term uses q(z) detached: its gradient w.r.t. z_logits is softmax − resp
    zl = params["z_logits"].grad
    assert zl is not None
    expected = (torch.softmax(params["z_logits"][:3], -1) - t.resp).detach() / 3
    assert torch.allclose(zl[:3], expected, atol=1e-10)
    assert torch.all(zl[3] == 0)


@settings(max_examples=60, deadline=None)
@given(
    e=hnp.arrays(np.float64, (3, 5), elements=st.floats(-200, 50)),
    pi_logits=hnp.arrays(np.float64, (5,), elements=st.floats(-10, 10)),
)
def test_responsibilities_sum_to_one(e: np.ndarray, pi_logits: np.ndarray) -> None:
    log_pi = torch.log_softmax(torch.from_numpy(pi_logits), 0)
    r = dist.responsibilities(log_pi, torch.from_numpy(e))
    assert torch.all(r >= 0)
    assert torch.allclose(r.sum(-1), torch.ones(3, dtype=F64), atol=1e-12)


def test_inverse_cholesky_matches_linalg() -> None:
    tril = random_batch(3)["V_tril"]
    v = tril @ tril.transpose(-1, -2)
    ref = torch.linalg.cholesky(torch.linalg.inv(v))
    assert torch.allclose(dist.inverse_cholesky_2d(tril), ref, atol=1e-12)


def test_student_t_log_prob_matches_closed_form_reference() -> None:
    g = torch.Generator().manual_seed(4)
    tril = random_batch(4)["V_tril"]
    loc = torch.randn(4, 3, 2, generator=g, dtype=F64)
    dof = torch.rand(4, 3, generator=g, dtype=F64) * 5 + 1
    x = torch.randn(4, 3, 2, generator=g, dtype=F64) * 2
    cov = tril @ tril.transpose(-1, -2)
    d = (x - loc).unsqueeze(-1)
    maha = (d.transpose(-1, -2) @ torch.linalg.solve(cov, d))[..., 0, 0]
    ref = (
        torch.lgamma((dof + 2) / 2)
        - torch.lgamma(dof / 2)
        - torch.log(dof * math.pi)
        - 0.5 * torch.logdet(cov)
        - (dof + 2) / 2 * torch.log(1 + maha / dof)
    )
    assert torch.allclose(dist.student_t_log_prob(x, loc, tril, dof), ref, atol=1e-10)


@pytest.mark.parametrize("seed", [pytest.param(s, id=f"mixture{s}") for s in (10, 11, 12)])
def test_student_t_mixture_integrates_to_one(seed: int) -> None:
    params = random_batch(seed, b=1, c=3)
    params["nu"] = params["nu"].clamp(5.0, 12.0)  # dof 4..11: tails fit the grid
    mix = dist.posterior_predictive(FakeOut(**params))
    step, half = 0.1, 60.0
    lin = torch.arange(-half, half + step / 2, step, dtype=F64)
    gx, gy = torch.meshgrid(lin, lin, indexing="ij")
    pts = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)[None]
    mass = float(mix.log_prob(pts).exp().sum() * step * step)
    assert mass == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("seed", [pytest.param(s, id=f"component{s}") for s in (21, 22, 23)])
def test_posterior_predictive_is_monte_carlo_marginal(seed: int) -> None:
    p = random_nw(seed, nu_range=(2.0, 9.0))
    mu, lam = sample_nw(p, N_MC, seed + 400)
    loc, scale_tril, dof = dist.predictive_params(p.eta, p.beta, p.V_tril, p.nu)
    rng = np.random.default_rng(seed)
    sd = torch.linalg.cholesky(torch.linalg.inv(p.V_tril @ p.V_tril.T)).diagonal().max()
    for _ in range(4):
        g = p.eta + torch.tensor(rng.normal(size=2), dtype=F64) * sd
        dens = log_normal_precision(g, mu, lam).exp()
        analytic = float(dist.student_t_log_prob(g, loc, scale_tril, dof).exp())
        ok, msg = within_3se(dens, analytic)
        assert ok, msg


def test_gradients_match_finite_differences() -> None:
    params = {k: v[:2, :2].clone().requires_grad_(True) for k, v in random_batch(6).items()}
    prior = fake_prior(2)
    goal = torch.randn(2, 2, dtype=F64)

    def f(
        eta: torch.Tensor, beta: torch.Tensor, tril: torch.Tensor, nu: torch.Tensor
    ) -> torch.Tensor:
        e = dist.expected_log_gaussian(goal, eta, beta, tril, nu)
        kl = dist.kl_normal_wishart(
            eta, beta, tril, nu, prior.eta0, prior.beta0, prior.V0_tril, prior.nu0
        )
        mix = dist.StudentTMixture(
            params["z_logits"].log_softmax(-1), *dist.predictive_params(eta, beta, tril, nu)
        )
        return torch.cat([e.reshape(-1), kl.reshape(-1), mix.log_prob(goal[:, None]).reshape(-1)])

    args = (params["eta"], params["beta"], params["V_tril"], params["nu"])
    assert torch.autograd.gradcheck(f, args)


def test_float32_agrees_with_float64() -> None:
    p64 = random_batch(7)
    p32 = {k: v.float() for k, v in p64.items()}
    goal = torch.randn(4, 2, dtype=F64)
    prior64 = fake_prior()
    prior32 = FakePrior(**{k: v.float() for k, v in vars(prior64).items()})
    t64 = dist.elbo_terms(goal, FakeOut(**p64), prior64)
    t32 = dist.elbo_terms(goal.float(), FakeOut(**p32), prior32)
    assert t32.elbo.dtype == torch.float32
    assert torch.allclose(t32.elbo.double(), t64.elbo, rtol=1e-4, atol=1e-3)
    x = torch.randn(4, 10, 2, dtype=F64) * 5
    lp64 = dist.posterior_predictive(FakeOut(**p64)).log_prob(x)
    lp32 = dist.posterior_predictive(FakeOut(**p32)).log_prob(x.float())
    assert torch.allclose(lp32.double(), lp64, atol=1e-4)


def test_mixture_samples_follow_the_density() -> None:
    """The share of draws in a box equals the density integrated over that box (grid sum)."""
    from gneva_model.nn.distributions import StudentTMixture

    torch.manual_seed(3)
    g = torch.Generator().manual_seed(4)
    c = 3
    raw = torch.randn(1, c, 2, 2, generator=g, dtype=F64) * 0.3
    tril = torch.tril(raw) + torch.diag_embed(torch.rand(1, c, 2, generator=g, dtype=F64) + 0.5)
    mix = StudentTMixture(
        log_weights=torch.log_softmax(torch.randn(1, c, generator=g, dtype=F64), -1),
        loc=torch.randn(1, c, 2, generator=g, dtype=F64) * 3,
        scale_tril=tril,
        dof=torch.rand(1, c, generator=g, dtype=F64) * 5 + 3,
    )
    n = 100_000
    x = mix.sample(n)[0]
    lo, hi = torch.tensor([-1.0, -2.0], dtype=F64), torch.tensor([2.0, 1.5], dtype=F64)
    share = float(((x >= lo) & (x <= hi)).all(-1).double().mean())
    step = 0.02
    gx = torch.arange(-1.0 + step / 2, 2.0, step, dtype=F64)
    gy = torch.arange(-2.0 + step / 2, 1.5, step, dtype=F64)
    grid = torch.stack(torch.meshgrid(gx, gy, indexing="ij"), -1).reshape(1, -1, 2)
    mass = float(mix.log_prob(grid).exp().sum() * step * step)
    se = (mass * (1 - mass) / n) ** 0.5
    assert abs(share - mass) < 4 * se + 2e-3, (share, mass)


def near_prior_pair(case: int) -> tuple[NW, NW]:
    """(q, p0): a posterior a small step from its prior (KL of a few tenths of a nat)."""
    p0 = random_nw(50 + case, nu_range=(3.0, 12.0))
    rng = np.random.default_rng(60 + case)
    scale = torch.tensor(rng.uniform(0.85, 1.15, size=2), dtype=F64)
    q = NW(
        eta=p0.eta + torch.tensor(rng.normal(size=2) * 0.2, dtype=F64),
        beta=p0.beta * float(rng.uniform(0.7, 1.4)),
        V_tril=p0.V_tril * scale[:, None],
        nu=p0.nu + float(rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 2.0)),
    )
    return q, p0


NEAR_PRIOR = [pytest.param(c, id=f"near_prior{c}") for c in range(4)]
N_NEAR = 40_000


def log_nw_closed_form(p: NW, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """ln N(μ | η, (βΛ)⁻¹) + ln W(Λ | V, ν) from the textbook densities (D = 2), batched.

    ln W = ((ν − 3)/2) ln|Λ| − ½ tr(V⁻¹Λ) − ν ln 2 − (ν/2) ln|V| − ln Γ₂(ν/2); checked
    against :func:`log_nw` (torch.distributions, much slower on many samples).
    """
    v = p.V_tril @ p.V_tril.T
    logdet_lam = torch.logdet(lam)
    d = (mu - p.eta).unsqueeze(-1)
    quad = (d.transpose(-1, -2) @ lam @ d)[..., 0, 0]
    ln_n = 0.5 * (2 * torch.log(p.beta) + logdet_lam) - math.log(2 * math.pi) - 0.5 * p.beta * quad
    trace = torch.linalg.solve(v, lam).diagonal(dim1=-2, dim2=-1).sum(-1)
    ln_w = (
        0.5 * (p.nu - 3) * logdet_lam
        - 0.5 * trace
        - p.nu * math.log(2.0)
        - 0.5 * p.nu * torch.logdet(v)
        - torch.mvlgamma(0.5 * p.nu, p=2)
    )
    return ln_n + ln_w


def test_closed_form_nw_density_matches_torch_distributions() -> None:
    q, _ = near_prior_pair(0)
    mu, lam = sample_nw(q, 64, 7)
    assert torch.allclose(log_nw_closed_form(q, mu, lam), log_nw(q, mu, lam), atol=1e-9)


@pytest.mark.parametrize("case", NEAR_PRIOR)
def test_kl_normal_wishart_near_the_prior_matches_monte_carlo(case: int) -> None:
    """Small KL values, where the ν terms (ln Γ₂, ψ₂) are a large part of the total.

    Deterministic seeds; the tolerance is 4 Monte-Carlo standard errors, and the test checks
    that it can see the ψ₂ term: ψ₂(ν/2) − ψ₁(ν/2) = ψ(ν/2 − ½) shifts the KL by
    ½ (ν − ν0) ψ(ν/2 − ½), which must be far outside that tolerance.
    """
    q, p0 = near_prior_pair(case)
    mu, lam = sample_nw(q, N_NEAR, 400 + case)
    mc = log_nw_closed_form(q, mu, lam) - log_nw_closed_form(p0, mu, lam)
    analytic = float(
        dist.kl_normal_wishart(
            q.eta[None, None], q.beta[None, None], q.V_tril[None, None], q.nu[None, None],
            p0.eta, p0.beta, p0.V_tril, p0.nu,
        )[0, 0]
    )  # fmt: skip
    mean = float(mc.mean())
    se = float(mc.std()) / math.sqrt(mc.numel())
    assert 0.0 < analytic < 3.0, analytic  # near the prior
    assert abs(mean - analytic) < 4 * se, f"MC {mean:.5f} ± {se:.5f} vs analytic {analytic:.5f}"
    psi_term = 0.5 * float(q.nu - p0.nu) * float(torch.digamma(0.5 * q.nu - 0.5))
    assert abs(psi_term) > 10 * se, (psi_term, se)  # the test can tell ψ₂ from ψ₁


# --------------------------------------------------------------------------- density options
def test_nearest_assignment_is_one_hot_on_the_closest_mean() -> None:
    params = random_batch(7, b=6, c=4)
    out = FakeOut(**params)
    goal = torch.randn(6, 2, dtype=F64) * 4
    t = dist.elbo_terms(goal, out, fake_prior(4), assignment="nearest")
    closest = (params["eta"] - goal[:, None]).norm(dim=-1).argmin(-1)
    assert torch.equal(t.resp.argmax(-1), closest)
    assert torch.allclose(t.resp.sum(-1), torch.ones(6, dtype=F64))
    assert float(t.resp.max(-1).values.min()) == pytest.approx(1.0)
    # the expected log-likelihood is the closest component's alone
    e = dist.expected_log_gaussian(goal, out.eta, out.beta, out.V_tril, out.nu)
    assert torch.allclose(t.expected_ll, e.gather(1, closest[:, None])[:, 0])
    assert torch.isfinite(t.kl_z).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nearest_assignment_is_a_looser_lower_bound(seed: int) -> None:
    out = FakeOut(**random_batch(seed, b=8, c=5))
    goal = torch.randn(8, 2, dtype=F64) * 3
    prior = fake_prior(5)
    best = dist.elbo_terms(goal, out, prior, assignment="elbo").elbo
    near = dist.elbo_terms(goal, out, prior, assignment="nearest").elbo
    assert bool((near <= best + 1e-9).all())


def test_kl_weight_scales_only_the_normal_wishart_term() -> None:
    out = FakeOut(**random_batch(3))
    goal = torch.randn(4, 2, dtype=F64)
    prior = fake_prior()
    full, logs_full = dist.spatial_loss(goal, out, prior)
    weighted, logs_w = dist.spatial_loss(goal, out, prior, kl_weight=0.25)
    # loss = −E[ln p] + λ KL_NW + KL_z + CE: λ from 1 to ¼ removes ¾ of the mean KL_NW
    assert float(full - weighted) == pytest.approx(0.75 * logs_full["kl_nw"], rel=1e-9)
    assert logs_w["elbo"] == pytest.approx(logs_full["elbo"])  # the logged ELBO is unweighted


def test_unknown_assignment_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown assignment 'closest'"):
        dist.elbo_terms(
            torch.zeros(4, 2, dtype=F64), FakeOut(**random_batch(0)), fake_prior(), "closest"
        )
