"""The Beta action distribution of the PlanRL / Roach policy (paper §III-B, "Output Representation").

Each action dimension is an independent Beta(α, β) on the open unit interval, rescaled linearly to the
env's bounds (plan mode: a_lon ∈ [−3.2, 3.5] m/s², a_lat ∈ [−3.5, 3.5] m; control mode: [−1, 1]²).
Everything here is a pure function of (α, β) tensors of shape (..., A), so the policy, the losses and the
tests share one definition. The closed forms (B = the Beta function, ψ = digamma):

    log p(x)   = (α−1) log x + (β−1) log(1−x) − log B(α, β)
    H          = log B(α, β) − (α−1) ψ(α) − (β−1) ψ(β) + (α+β−2) ψ(α+β)
    KL(p ‖ q)  = log B(α_q, β_q) − log B(α_p, β_p) + (α_p−α_q) ψ(α_p) + (β_p−β_q) ψ(β_p)
                 + (α_q−α_p + β_q−β_p) ψ(α_p+β_p)

Roach's head ends in a softplus *without* +1 (roach_facts.md §4), so α, β < 1 and U-shaped densities are
allowed; ``concentration`` only adds a small floor and a ceiling to keep them strictly positive and finite.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

CONCENTRATION_MIN = 1e-3
"""Floor added after the softplus: α, β ≥ 1e-3 keeps lgamma/digamma finite in fp32."""
CONCENTRATION_MAX = 1e4
"""Ceiling: beyond it the Beta is a spike narrower than fp32 resolves and log B loses all precision."""
UNIT_EPSILON = 1e-6
"""Unit actions are kept in [ε, 1−ε] before a log-prob, so a sample that rounded to 0 or 1 stays finite."""


def concentration(raw: torch.Tensor) -> torch.Tensor:
    """α or β from a head's raw output: softplus (no +1, as Roach) plus a floor, clamped finite."""
    return (F.softplus(raw) + CONCENTRATION_MIN).clamp(max=CONCENTRATION_MAX)


def log_beta_function(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """log B(α, β) = lgamma(α) + lgamma(β) − lgamma(α+β)."""
    return torch.lgamma(alpha) + torch.lgamma(beta) - torch.lgamma(alpha + beta)


def clamp_unit(unit_action: torch.Tensor) -> torch.Tensor:
    return unit_action.clamp(UNIT_EPSILON, 1.0 - UNIT_EPSILON)


def log_prob(alpha: torch.Tensor, beta: torch.Tensor, unit_action: torch.Tensor) -> torch.Tensor:
    """Log-density per dimension (..., A) of unit actions in (0, 1)."""
    x = clamp_unit(unit_action)
    return (
        (alpha - 1.0) * torch.log(x)
        + (beta - 1.0) * torch.log1p(-x)
        - log_beta_function(alpha, beta)
    )


def entropy(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Differential entropy per dimension (..., A) [nats]; 0 for the uniform B(1, 1), negative when peaked."""
    total = alpha + beta
    return (
        log_beta_function(alpha, beta)
        - (alpha - 1.0) * torch.digamma(alpha)
        - (beta - 1.0) * torch.digamma(beta)
        + (total - 2.0) * torch.digamma(total)
    )


def kl_divergence(
    alpha: torch.Tensor, beta: torch.Tensor, prior_alpha: torch.Tensor, prior_beta: torch.Tensor
) -> torch.Tensor:
    """KL(B(α, β) ‖ B(α_prior, β_prior)) per dimension (..., A); the policy is the first argument."""
    total = alpha + beta
    return (
        log_beta_function(prior_alpha, prior_beta)
        - log_beta_function(alpha, beta)
        + (alpha - prior_alpha) * torch.digamma(alpha)
        + (beta - prior_beta) * torch.digamma(beta)
        + (prior_alpha - alpha + prior_beta - beta) * torch.digamma(total)
    )


def sample(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Unit actions drawn from B(α, β) with torch's global generator, kept inside [ε, 1−ε]."""
    with torch.no_grad():
        drawn = torch.distributions.Beta(alpha, beta).sample()
    return clamp_unit(drawn)


def mode(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """The deterministic (evaluation) action, Roach's rule for every (α, β):

    - α > 1 and β > 1: the mode (α−1)/(α+β−2);
    - α ≤ 1 < β: 0 (density highest at the left edge);
    - β ≤ 1 < α: 1;
    - α ≤ 1 and β ≤ 1 (U-shaped or uniform, no single mode): the mean α/(α+β).
    """
    interior = (alpha - 1.0) / (alpha + beta - 2.0).clamp(min=torch.finfo(alpha.dtype).tiny)
    mean = alpha / (alpha + beta)
    result = torch.where((alpha > 1.0) & (beta > 1.0), interior, mean)
    result = torch.where((alpha <= 1.0) & (beta > 1.0), torch.zeros_like(result), result)
    return torch.where((alpha > 1.0) & (beta <= 1.0), torch.ones_like(result), result)


def to_action(unit_action: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Map unit actions in [0, 1] linearly onto the env's [low, high] per dimension."""
    return low + unit_action * (high - low)


def to_unit(action: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Inverse of ``to_action``: env-unit actions back to [0, 1] (clamped, so bounds map to 0 and 1)."""
    return ((action - low) / (high - low)).clamp(0.0, 1.0)
