"""The four terms of the PlanRL training loss (paper §III-B, "Training Objective"), one function each:

    L = L_ppo + w_ent · L_ent + w_exp · L_exp + w_val · L_val

Each takes tensors for one minibatch and returns a scalar to be minimised; ``update.py`` weights and sums
them. Diagnostics (approximate KL, clip fraction) are separate functions so the loss stays readable.
"""

from __future__ import annotations

import torch

from common.policy import beta as beta_dist


def clipped_surrogate_loss(
    log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantages: torch.Tensor, clip_range: float
) -> torch.Tensor:
    """L_ppo = −E[min(r A, clip(r, 1−ε, 1+ε) A)], r = π_θ(a|s) / π_old(a|s)."""
    ratio = torch.exp(log_prob - old_log_prob)
    unclipped = ratio * advantages
    clipped = ratio.clamp(1.0 - clip_range, 1.0 + clip_range) * advantages
    return -torch.min(unclipped, clipped).mean()


def entropy_loss(entropy: torch.Tensor) -> torch.Tensor:
    """L_ent = −E[H(π_θ(·|s))]: minimising it spreads the policy towards the uniform B(1, 1)."""
    return -entropy.mean()


def exploration_loss(
    alpha: torch.Tensor,
    beta: torch.Tensor,
    prior_alpha: torch.Tensor,
    prior_beta: torch.Tensor,
    prior_mask: torch.Tensor,
) -> torch.Tensor:
    """L_exp = E[ 1{t in the last N_z steps before an event} · KL(π_θ(·|s_t) ‖ p_z) ].

    ``prior_mask`` (B, A) marks which (step, action dimension) pairs carry a prior; the other pairs add
    nothing (the paper leaves the untouched dimension alone). The mean runs over the whole minibatch, so
    the term's weight grows with the share of tagged steps, as in Roach.
    """
    mask = prior_mask.to(alpha.dtype)
    # Untagged entries get a harmless B(1, 1) so their (masked-out) KL stays finite and gradient-free.
    safe_alpha = torch.where(prior_mask, prior_alpha, torch.ones_like(prior_alpha))
    safe_beta = torch.where(prior_mask, prior_beta, torch.ones_like(prior_beta))
    kl = beta_dist.kl_divergence(alpha, beta, safe_alpha, safe_beta)
    return (kl * mask).sum(-1).mean()


def value_loss(value: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """L_val = E[(V_φ(s_t) − R̂_t)²], unclipped (Roach: clip_range_vf none)."""
    return (value - returns).pow(2).mean()


def approximate_kl(log_prob: torch.Tensor, old_log_prob: torch.Tensor) -> torch.Tensor:
    """E[(r − 1) − log r], a low-variance estimator of KL(π_old ‖ π_θ) (always ≥ 0)."""
    log_ratio = log_prob - old_log_prob
    return (torch.exp(log_ratio) - 1.0 - log_ratio).mean()


def clip_fraction(log_prob: torch.Tensor, old_log_prob: torch.Tensor, clip_range: float) -> torch.Tensor:
    """Share of samples whose probability ratio left [1−ε, 1+ε]."""
    return ((torch.exp(log_prob - old_log_prob) - 1.0).abs() > clip_range).float().mean()
