"""The probabilistic core of GNeVA: Normal-Wishart expectations, KL terms, ELBO, posterior predictive.

Everything follows the formulas in docs/design.md ("Goal heads"), which correct the typos of the
paper's appendix. D = 2 (goal points in the target frame, metres). Shapes: B batch, C mixture
components, N query points. All functions are batched, differentiable and dtype-agnostic
(float32 / float64).

Parameterisation (Bishop, PRML §10.2): the Wishart W(Λ | V, ν) has mean ν V; V is given by its
lower Cholesky factor ``V_tril`` (L, V = L Lᵀ) with a *positive* diagonal.

Numerics: log-determinants as 2 Σ log diag(L), quadratic forms as ‖Lᵀ d‖², traces via triangular
solves, log-domain mixture sums (logsumexp); no explicit matrix inverses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor

from gneva_model.config import ASSIGNMENTS

#: Dimension of the goal space (x, y).
D = 2
_LOG_2PI = math.log(2.0 * math.pi)


class SpatialParams(Protocol):
    """Anything with the attributes of ``gneva_model.nn.model.SpatialOutput`` (docs/design.md "Goal heads")."""

    @property
    def eta(self) -> Tensor:
        """(B, C, 2) posterior mean parameters η_c, target frame, metres."""

    @property
    def beta(self) -> Tensor:
        """(B, C) β_c > 0."""

    @property
    def V_tril(self) -> Tensor:
        """(B, C, 2, 2) lower Cholesky factors of the Wishart scales V_c."""

    @property
    def nu(self) -> Tensor:
        """(B, C) Wishart degrees of freedom ν_c > D − 1."""

    @property
    def z_logits(self) -> Tensor:
        """(B, C) z-proxy logits p̃(z | x, s)."""


class PriorParams(Protocol):
    """Anything with the attributes of ``gneva_model.nn.model.NormalWishartPrior``."""

    @property
    def eta0(self) -> Tensor:
        """(2,) prior mean, target frame, metres."""

    @property
    def beta0(self) -> Tensor:
        """() prior precision scale β0 > 0."""

    @property
    def V0_tril(self) -> Tensor:
        """(2, 2) lower Cholesky factor of the prior Wishart scale V0."""

    @property
    def nu0(self) -> Tensor:
        """() prior Wishart degrees of freedom ν0 > D − 1."""

    @property
    def log_pi(self) -> Tensor:
        """(C,) log prior mixture weights ln π_c."""


# --------------------------------------------------------------------------- special functions
def multivariate_digamma(x: Tensor, d: int = D) -> Tensor:
    """ψ_d(x) = Σ_{i=1..d} ψ(x + (1 − i)/2), the derivative of ln Γ_d(x)."""
    return sum((torch.digamma(x - 0.5 * i) for i in range(d)), torch.zeros_like(x))


def multivariate_lgamma(x: Tensor, d: int = D) -> Tensor:
    """Log multivariate gamma ln Γ_d(x) (torch.mvlgamma; needs x > (d − 1)/2)."""
    return torch.mvlgamma(x, p=d)


def tril_logdet(tril: Tensor) -> Tensor:
    """Log-determinant ln |L Lᵀ| = 2 Σ ln diag(L) of lower-triangular L (..., D, D), diag > 0."""
    return 2.0 * torch.log(torch.diagonal(tril, dim1=-2, dim2=-1)).sum(-1)


def _quad_tril_t(tril: Tensor, d: Tensor) -> Tensor:
    """dᵀ (L Lᵀ) d = ‖Lᵀ d‖² for L (..., D, D), d (..., D) (broadcasting)."""
    lt_d = torch.einsum("...ji,...j->...i", tril, d)
    return lt_d.pow(2).sum(-1)


def _solve_tril_2d(tril: Tensor, d: Tensor) -> Tensor:
    """Solve y = L⁻¹ d for 2×2 lower-triangular L (..., 2, 2) and d (..., 2), broadcasting.

    Closed form forward substitution (D = 2), cheaper than a batched LAPACK call and free of the
    batch-shape restrictions of ``torch.linalg.solve_triangular``.
    """
    a, b, c = tril[..., 0, 0], tril[..., 1, 0], tril[..., 1, 1]
    y0 = d[..., 0] / a
    y1 = (d[..., 1] - b * y0) / c
    return torch.stack([y0, y1], dim=-1)


def inverse_cholesky_2d(tril: Tensor) -> Tensor:
    """Lower Cholesky factor of (L Lᵀ)⁻¹ for 2×2 lower-triangular L (..., 2, 2), positive diagonal.

    With L = [[a, 0], [b, c]] and r = hypot(b, c): chol((L Lᵀ)⁻¹) = [[r/(a c), 0], [−b/(c r), 1/r]]
    (expand (L Lᵀ)⁻¹ = L⁻ᵀ L⁻¹ and factor; no subtraction, so no cancellation).
    """
    a, b, c = tril[..., 0, 0], tril[..., 1, 0], tril[..., 1, 1]
    r = torch.hypot(b, c)
    zero = torch.zeros_like(a)
    row0 = torch.stack([r / (a * c), zero], dim=-1)
    row1 = torch.stack([-b / (c * r), 1.0 / r], dim=-1)
    return torch.stack([row0, row1], dim=-2)


# --------------------------------------------------------------------------- expectations
def wishart_expected_logdet(V_tril: Tensor, nu: Tensor) -> Tensor:
    """E_W(Λ|V,ν)[ln |Λ|] = Σ_{i=1..D} ψ((ν + 1 − i)/2) + D ln 2 + ln |V|.

    Args:
        V_tril: (..., D, D) Cholesky factor of V.
        nu: (...) degrees of freedom, ν > D − 1.

    Returns:
        (...) expected log-determinant.
    """
    return multivariate_digamma(0.5 * nu, D) + D * math.log(2.0) + tril_logdet(V_tril)


def expected_log_gaussian(
    g: Tensor, eta: Tensor, beta: Tensor, V_tril: Tensor, nu: Tensor
) -> Tensor:
    """E_q[ln N(g | μ_c, Λ_c⁻¹)] under q(μ, Λ) = N(μ | η, (βΛ)⁻¹) W(Λ | V, ν).

    = ½ E[ln|Λ|] − (D/2) ln 2π − ½ (D/β + ν (g − η)ᵀ V (g − η)).

    Args:
        g: (B, 2) goal, target frame, metres.
        eta: (B, C, 2) posterior mean parameters η_c, metres.
        beta: (B, C) β_c > 0.
        V_tril: (B, C, 2, 2) lower Cholesky factors of V_c.
        nu: (B, C) degrees of freedom ν_c > D − 1.

    Returns:
        (B, C) expected log-likelihood per component (nats).
    """
    diff = g.unsqueeze(-2) - eta
    quad = _quad_tril_t(V_tril, diff)
    e_logdet = wishart_expected_logdet(V_tril, nu)
    return 0.5 * e_logdet - 0.5 * D * _LOG_2PI - 0.5 * (D / beta + nu * quad)


def kl_normal_wishart(
    eta: Tensor,
    beta: Tensor,
    V_tril: Tensor,
    nu: Tensor,
    eta0: Tensor,
    beta0: Tensor,
    V0_tril: Tensor,
    nu0: Tensor,
) -> Tensor:
    """KL( NW(η, β, V, ν) ‖ NW(η0, β0, V0, ν0) ) per component (docs/design.md, exactly).

    KL = ½ (D β0/β − D − D ln(β0/β) + β0 ν (η − η0)ᵀ V (η − η0))
       + (ν0/2)(ln|V0| − ln|V|) + (ν/2)(tr(V0⁻¹ V) − D)
       + ln Γ_D(ν0/2) − ln Γ_D(ν/2) + ((ν − ν0)/2) ψ_D(ν/2)

    The prior's tensors broadcast against the posterior's.

    Args:
        eta: (B, C, 2) posterior mean parameters η_c, metres.
        beta: (B, C) posterior β_c.
        V_tril: (B, C, 2, 2) lower Cholesky factors of the posterior V_c.
        nu: (B, C) posterior degrees of freedom ν_c.
        eta0: (2,) prior mean η0, metres (or (B, 1, 2): η0 + the head's anchor).
        beta0: () prior β0.
        V0_tril: (2, 2) lower Cholesky factor of the prior V0.
        nu0: () prior degrees of freedom ν0.

    Returns:
        (B, C) KL divergences (nats, ≥ 0).
    """
    ratio = beta0 / beta
    gauss = 0.5 * (
        D * ratio - D - D * torch.log(ratio) + beta0 * nu * _quad_tril_t(V_tril, eta - eta0)
    )
    logdet_v = tril_logdet(V_tril)
    logdet_v0 = tril_logdet(V0_tril)
    # tr(V0⁻¹ V) = ‖L0⁻¹ L‖_F²
    l0 = V0_tril.expand(V_tril.shape)
    trace = torch.linalg.solve_triangular(l0, V_tril, upper=False).pow(2).sum((-2, -1))
    wish = (
        0.5 * nu0 * (logdet_v0 - logdet_v)
        + 0.5 * nu * (trace - D)
        + multivariate_lgamma(0.5 * nu0 * torch.ones_like(nu), D)
        - multivariate_lgamma(0.5 * nu, D)
        + 0.5 * (nu - nu0) * multivariate_digamma(0.5 * nu, D)
    )
    return gauss + wish


def responsibilities(log_pi: Tensor, e_log_n: Tensor) -> Tensor:
    """q(z = c) = softmax_c(ln π_c + E[ln N(g | μ_c, Λ_c⁻¹)]); log_pi (C,), e_log_n (B, C) → (B, C)."""
    return torch.softmax(log_pi + e_log_n, dim=-1)


def kl_categorical(log_q: Tensor, log_pi: Tensor) -> Tensor:
    """KL(q(z) ‖ Cat(π)) = Σ_c q_c (ln q_c − ln π_c); log_q (B, C), log_pi (C,) → (B,)."""
    q = log_q.exp()
    return (q * (log_q - log_pi)).sum(-1)


@dataclass
class ElboTerms:
    """Per-sample ELBO pieces (nats).

    Attributes:
        elbo: (B,) Σ_c q_c E[ln N_c] − Σ_c KL_NW,c − KL(q(z) ‖ π).
        resp: (B, C) responsibilities q(z = c).
        expected_ll: (B,) Σ_c q_c E[ln N_c].
        kl_nw: (B,) Σ_c KL_NW,c.
        kl_z: (B,) KL(q(z) ‖ Cat(π)).
    """

    elbo: Tensor
    resp: Tensor
    expected_ll: Tensor
    kl_nw: Tensor
    kl_z: Tensor


def assignment_log_q(
    goal: Tensor, out: SpatialParams, log_pi: Tensor, e_log_n: Tensor, assignment: str
) -> Tensor:
    """Log q(z) (B, C) for one of :data:`ASSIGNMENTS`.

    ``elbo`` (the paper): the optimal q(z) ∝ π_c exp(E[ln N_c]). ``nearest``: q(z) is one-hot on
    the component whose posterior mean η_c is closest to the goal (winner-takes-all, as the
    regression comparator assigns its goals). Any q(z) gives a valid lower bound on ln p(g); the
    ``nearest`` one is looser but gives every component the goals nearest to it, so components
    cannot be left at the prior by a component that happens to be broader.
    """
    if assignment == "elbo":
        return torch.log_softmax(log_pi + e_log_n, dim=-1)
    if assignment == "nearest":
        dist = (out.eta - goal.unsqueeze(-2)).pow(2).sum(-1)  # (B, C)
        hard = torch.nn.functional.one_hot(dist.argmin(-1), dist.shape[-1]).to(goal.dtype)
        # log of a one-hot: 0 on the winner, a large negative (not −inf: 0·(−inf) is NaN) elsewhere
        return torch.log(hard.clamp_min(torch.finfo(goal.dtype).tiny))
    raise ValueError(f"unknown assignment {assignment!r}; expected one of {ASSIGNMENTS}")


def elbo_terms(
    goal: Tensor, out: SpatialParams, prior: PriorParams, assignment: str = "elbo"
) -> ElboTerms:
    """ELBO of goal (B, 2) (target frame, metres) under the posterior ``out`` and the prior.

    ``assignment`` picks q(z) (:func:`assignment_log_q`); the default is the paper's.
    """
    e_log_n = expected_log_gaussian(goal, out.eta, out.beta, out.V_tril, out.nu)
    log_pi = prior.log_pi
    log_q = assignment_log_q(goal, out, log_pi, e_log_n, assignment)
    resp = log_q.exp()
    expected_ll = (resp * e_log_n).sum(-1)
    # the prior mean moves with the head's anchor (GnevaConfig.goal_anchor; None: the origin)
    anchor: Tensor | None = getattr(out, "anchor", None)
    eta0 = prior.eta0 if anchor is None else prior.eta0 + anchor.unsqueeze(1)
    kl_nw = kl_normal_wishart(
        out.eta, out.beta, out.V_tril, out.nu, eta0, prior.beta0, prior.V0_tril, prior.nu0
    ).sum(-1)
    kl_z = kl_categorical(log_q, log_pi)
    return ElboTerms(
        elbo=expected_ll - kl_nw - kl_z,
        resp=resp,
        expected_ll=expected_ll,
        kl_nw=kl_nw,
        kl_z=kl_z,
    )


def spatial_loss(
    goal: Tensor,
    out: SpatialParams,
    prior: PriorParams,
    valid: Tensor | None = None,
    *,
    kl_weight: float = 1.0,
    assignment: str = "elbo",
) -> tuple[Tensor, dict[str, float]]:
    """Loss = −(E[ln p] − λ KL_NW − KL_z) + CE(q(z) detached, z-proxy p̃(z | x, s)), averaged over valid samples.

    Args:
        goal: (B, 2) ground-truth goal, target frame, metres.
        out: The model's spatial output (posterior parameters and z-proxy logits).
        prior: The Normal-Wishart prior.
        valid: (B,) bool, samples that have a goal (None: all). With no valid sample the loss is
            a zero that still depends on the parameters (so ``backward`` works).
        kl_weight: λ, weight of the Normal-Wishart KL (1: the paper's ELBO; < 1 lets a scene
            move several components away from the shared prior; docs/design.md "Goal heads").
        assignment: How q(z) is chosen (:func:`assignment_log_q`; ``elbo``: the paper's).

    Returns:
        (scalar loss, floats for logging: loss, elbo, expected_ll, kl_nw, kl_z, ce_z). ``elbo``
        is the unweighted ELBO whatever ``kl_weight`` is.
    """
    if valid is not None:
        # zero the goals of invalid samples first: NaN padding would poison the gradients
        goal = torch.where(valid.unsqueeze(-1), goal, torch.zeros_like(goal))
    terms = elbo_terms(goal, out, prior, assignment)
    ce = -(terms.resp.detach() * torch.log_softmax(out.z_logits, dim=-1)).sum(-1)
    objective = terms.expected_ll - kl_weight * terms.kl_nw - terms.kl_z
    per_sample = -objective + ce
    if valid is None:
        valid = torch.ones_like(per_sample, dtype=torch.bool)
    w = valid.to(per_sample.dtype)
    n = w.sum().clamp_min(1.0)
    # where() keeps NaNs of invalid (e.g. padded) samples out of the sum and its gradient
    safe = torch.where(valid, per_sample, torch.zeros_like(per_sample))
    loss = (safe * w).sum() / n

    def mean(x: Tensor) -> float:
        return float((torch.where(valid, x, torch.zeros_like(x)) * w).sum().detach() / n)

    logs = {
        "loss": float(loss.detach()),
        "elbo": mean(terms.elbo),
        "expected_ll": mean(terms.expected_ll),
        "kl_nw": mean(terms.kl_nw),
        "kl_z": mean(terms.kl_z),
        "ce_z": mean(ce),
    }
    return loss, logs


# --------------------------------------------------------------------------- posterior predictive
def student_t_log_prob(x: Tensor, loc: Tensor, scale_tril: Tensor, dof: Tensor) -> Tensor:
    """Log density ln St(x | loc, Σ = S Sᵀ, dof) for D = 2 (broadcasting over leading dims).

    ln Γ((ν+D)/2) − ln Γ(ν/2) − (D/2) ln(νπ) − ½ ln|Σ| − ((ν+D)/2) ln(1 + δ²/ν),
    δ² = ‖S⁻¹ (x − loc)‖².

    All arguments broadcast against each other.

    Args:
        x: (..., 2) query points.
        loc: (..., 2) location.
        scale_tril: (..., 2, 2) lower Cholesky factor S of the scale matrix Σ.
        dof: (...) degrees of freedom ν > 0.

    Returns:
        (...) log density (nats).
    """
    y = _solve_tril_2d(scale_tril, x - loc)
    maha = y.pow(2).sum(-1)
    half_logdet = torch.log(torch.diagonal(scale_tril, dim1=-2, dim2=-1)).sum(-1)
    return (
        torch.lgamma(0.5 * (dof + D))
        - torch.lgamma(0.5 * dof)
        - 0.5 * D * torch.log(dof * math.pi)
        - half_logdet
        - 0.5 * (dof + D) * torch.log1p(maha / dof)
    )


@dataclass
class StudentTMixture:
    """p(g*) = Σ_c w_c St(g* | loc_c, S_c S_cᵀ, dof_c), target frame, metres.

    Attributes:
        log_weights: (B, C) log mixture weights (log_softmax of the z-proxy logits).
        loc: (B, C, 2) component locations η_c.
        scale_tril: (B, C, 2, 2) Cholesky factor of the scale matrix Σ_c.
        dof: (B, C) degrees of freedom ν_c + 1 − D.
    """

    log_weights: Tensor
    loc: Tensor
    scale_tril: Tensor
    dof: Tensor

    def component_log_prob(self, x: Tensor) -> Tensor:
        """Component log densities: x (B, N, 2) → (B, N, C) ln St_c(x) (without the weights)."""
        return student_t_log_prob(
            x.unsqueeze(-2),
            self.loc.unsqueeze(-3),
            self.scale_tril.unsqueeze(-4),
            self.dof.unsqueeze(-2),
        )

    def log_prob(self, x: Tensor) -> Tensor:
        """Mixture log density: x (B, N, 2) → (B, N) ln p(x), logsumexp over components."""
        return torch.logsumexp(self.component_log_prob(x) + self.log_weights.unsqueeze(-2), dim=-1)

    def sample(self, num_samples: int) -> Tensor:
        """(B, num_samples, 2) draws from the mixture (uses torch's global RNG).

        A draw picks a component c ~ Cat(w), then x = loc_c + S_c z · sqrt(dof_c / χ²(dof_c)),
        z ~ N(0, I).
        """
        b, n = self.log_weights.shape[0], num_samples
        comp = torch.multinomial(self.log_weights.exp(), n, replacement=True)  # (B, n)
        loc = torch.gather(self.loc, 1, comp[..., None].expand(b, n, D))
        tril = torch.gather(self.scale_tril, 1, comp[..., None, None].expand(b, n, D, D))
        dof = torch.gather(self.dof, 1, comp)
        z = torch.randn(b, n, D, dtype=loc.dtype, device=loc.device)
        chi2 = torch.distributions.Chi2(dof).sample()
        scale = (dof / chi2).sqrt()[..., None]
        return loc + (tril @ z[..., None])[..., 0] * scale


def predictive_params(
    eta: Tensor, beta: Tensor, V_tril: Tensor, nu: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Student-t parameters of ∫ N(g | μ, Λ⁻¹) NW(μ, Λ) dμ dΛ, per component.

    Returns:
        (loc η (…, 2), scale_tril chol(Σ) (…, 2, 2), dof ν + 1 − D (…)) with
        Σ = (1 + β) / (β (ν + 1 − D)) V⁻¹.
    """
    dof = nu + 1 - D
    scale = (1.0 + beta) / (beta * dof)
    scale_tril = inverse_cholesky_2d(V_tril) * scale.sqrt()[..., None, None]
    return eta, scale_tril, dof


def posterior_predictive(
    out: SpatialParams, *, scale_temperature: float = 1.0, dof_override: float | None = None
) -> StudentTMixture:
    """The posterior predictive mixture, weighted by the z-proxy p̃(z | x, s) = softmax(z_logits).

    Args:
        out: The model's spatial output.
        scale_temperature: Post-hoc calibration τ > 0 (docs/design.md "Density calibration"):
            every component's Cholesky scale factor is multiplied by τ (Σ_c × τ², lengths × τ,
            areas × τ²). τ = 1 is the paper's predictive.
        dof_override: Post-hoc calibration: every component's Student-t dof is replaced by this
            value (> 0); None keeps the paper's ν_c + 1 − D.
    """
    loc, scale_tril, dof = predictive_params(out.eta, out.beta, out.V_tril, out.nu)
    if scale_temperature != 1.0:
        if not scale_temperature > 0:
            raise ValueError(f"scale_temperature must be > 0, found {scale_temperature}")
        scale_tril = scale_tril * scale_temperature
    if dof_override is not None:
        if not dof_override > 0:
            raise ValueError(f"dof_override must be > 0, found {dof_override}")
        dof = torch.full_like(dof, float(dof_override))
    return StudentTMixture(
        log_weights=torch.log_softmax(out.z_logits, dim=-1),
        loc=loc,
        scale_tril=scale_tril,
        dof=dof,
    )
