"""The PPO update: settings (``PpoConfig``) and the ``Learner`` that owns the optimiser and the schedule.

One update = up to ``epochs`` passes over a RolloutBatch in shuffled minibatches; each minibatch step
minimises L = L_ppo + w_ent L_ent + w_exp L_exp + w_val L_val (losses.py) with one Adam optimiser and
gradient-norm clipping. Roach's "kl" schedule (roach_facts.md §4): after an epoch whose mean approximate
KL exceeds ``kl_stop_factor`` × ``target_kl`` the remaining epochs are skipped, and every
``lr_halving_stops``-th such early stop halves the learning rate.

Where an update's time goes on a CPU (torch.profiler over the compact preset's minibatch steps, cl +
bf16, one thread): the first convolution (forward and weight gradient) 44 %, the other four 23 %, ReLUs
10 %, the fp32 MLPs 9 %, getting the minibatch ready 9 %, Beta terms and Adam the rest. Before the fast
path below, getting the minibatch ready was 48 % (a fresh 35 MB gather, a channels_last copy, a 70 MB bf16
picture, 460k page faults per 2048 samples, and a division by 255 per step) and a step took 2-2.5x the
CPU time. So:
- ``batch_from_segments`` stores pictures channels_last (it copies every row anyway);
- each minibatch is gathered into buffers kept across steps (``batch.Minibatcher``: no copy of the
  batch per epoch, only a permutation of indices) and converted into a kept bf16 buffer
  (``_conv_ready``); the 1/255 is folded into the first convolution's weights;
- Adam is the fused kernel.
Measured and left out: ``torch.compile`` of the loss (works with torch 2.13's CPU inductor, but paid
minutes of g++ on 2 busy cores for 2-4 %: the convolutions are oneDNN calls either way), and
minibatches of 512 (about 10 % less CPU per sample, but a different schedule that no learning curve has
checked). tests/ppo/test_update_fast_path.py holds the fast path equal to the plain one.

Presets (PPO part; common/presets.py bundles them with the env and network they belong to):
``PpoConfig()`` / ``PRESETS["paper"]`` is the paper and Roach (12288 samples per update, 20 epochs, lr 1e-5):
245,760 sample passes per update, many minutes on 2 cores even with the fast CPU settings
(``python -m benchmarks.bench_ppo`` prints its minutes per update).

``PRESETS["compact"]`` (the CPU default, with the 96 px BEV and the compact encoder): 2048 samples per
update, 2 epochs, lr 1e-4. Why, from measurements on the 2 shared cores (benchmarks/bench_ppo.py,
bench_env.py and a 20k-step ``planrl train --local`` run; all at once slower than quiet, ratios hold):
- Where actors and learner share the cores, collection and learning take turns, so the learned rate is
  1 / (1/collect + epochs/learn). The compact network learns 2-5x faster than Roach's at 192 px
  (bf16 + channels_last; 5.1x in the quietest run) while an env step is only ~1.15x faster (the world,
  SUMO, is 75 % of it), so the update's passes, not the envs, are what epochs trade against: 2 epochs
  instead of 4 halve the learner's turn (in the train run 2 epochs took 30-40 % of each cycle; 4 would
  take about half).
- 2048 samples keep a policy version every few tens of seconds on a quiet 2-core machine, so the KL
  schedule, the evaluator and the progress display see frequent points; more samples per update give
  steadier gradients but no more steps per second.
- lr 1e-4 keeps the paper's step per collected sample (below). In the 20k-step run the approximate KL
  per update stayed at 0.0004-0.011, under the 0.015 early-stop bound, so the KL stop never fired:
  the step is safe, and room is left above it.

``PRESETS["small"]`` is the earlier CPU preset for the paper's 192 px network: 2048 samples per update, 4
epochs, lr 5e-5, kept so its runs resume.

All three keep the paper's step size per collected sample: learning rate × optimiser steps per sample
(1e-5 × 960 / 12288 = 5e-5 × 32 / 2048 = 1e-4 × 16 / 2048 ≈ 7.8e-7), so the policy moves about as far per
sample of experience; the KL early stop still guards each update.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import torch

from common.config import ConfigError, from_dict, to_dict
from common.policy import Policy
from common.policy.network import bf16_convolutions_on
from common.ppo import losses
from common.ppo.batch import Minibatcher, RolloutBatch
from common.ppo.segment import EVENTS

PAPER_PRIORS: tuple[tuple[str, int, float, float], ...] = (
    # (event, action dimension: 0 longitudinal / 1 lateral, prior α, prior β), paper §III-B
    ("collision", 0, 1.0, 2.5),
    ("red_light", 0, 1.0, 2.5),
    ("stop_sign", 0, 1.0, 2.5),
    ("blocked", 0, 2.5, 1.0),
    ("route_deviation", 1, 1.0, 1.0),
)


@dataclasses.dataclass(frozen=True)
class PpoConfig:
    """PPO settings; defaults are the paper's and Roach's (paper §III-B; roach_facts.md §4)."""

    samples_per_update: int = 12288
    """Env steps in one batch (Roach: 6 envs × 2048 steps)."""
    minibatch_size: int = 256
    """Samples per gradient step."""
    epochs: int = 20
    """Passes over the batch per update (fewer when the KL early stop fires)."""
    learning_rate: float = 1e-5
    """Adam step size at the start; halved by the KL schedule."""
    adam_eps: float = 1e-5
    """Adam ε (Roach)."""
    gamma: float = 0.99
    """Discount γ (paper)."""
    gae_lambda: float = 0.9
    """GAE λ (paper)."""
    clip_range: float = 0.2
    """PPO ratio clip ε."""
    entropy_coef: float = 0.01
    """w_ent."""
    exploration_coef: float = 0.05
    """w_exp."""
    value_coef: float = 0.5
    """w_val."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    target_kl: float = 0.01
    """Approximate-KL target of the early stop; ≤ 0 turns the early stop and the lr schedule off."""
    kl_stop_factor: float = 1.5
    """An epoch whose mean approximate KL exceeds kl_stop_factor × target_kl ends the update."""
    lr_halving_stops: int = 8
    """Every this many KL early stops, the learning rate is halved (Roach's lr_schedule_step)."""
    min_learning_rate: float = 0.0
    """The halving stops here (Roach: no floor, 0). With small batches the KL stops come often per env
    step: the compact 1M-step run halved 1e-4 at 164k, 287k and 603k steps and its return held from 500k on."""
    normalize_advantage: bool = True
    """Normalise advantages to zero mean and unit std over the whole batch, for every epoch (Roach, as read,
    skips it in the first epoch by accident; not reproduced)."""
    exploration_steps: int = 100
    """N_z: steps before an event-ended episode's end that get the event's prior (paper)."""
    exploration_priors: tuple[tuple[str, int, float, float], ...] = PAPER_PRIORS
    """(TerminalEvent, action dimension, prior α, prior β) per tagged dimension (paper §III-B)."""

    def __post_init__(self) -> None:
        positive = ("samples_per_update", "minibatch_size", "epochs", "learning_rate", "adam_eps", "lr_halving_stops")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"ppo.{name} must be positive, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"ppo.{name} must lie in [0, 1], got {getattr(self, name)}")
        for name in ("clip_range", "entropy_coef", "exploration_coef", "value_coef", "max_grad_norm"):
            if getattr(self, name) < 0:
                raise ConfigError(f"ppo.{name} must not be negative, got {getattr(self, name)}")
        if not 0.0 <= self.min_learning_rate <= self.learning_rate:
            raise ConfigError(f"ppo.min_learning_rate must lie in [0, learning_rate], got {self.min_learning_rate}")
        if self.exploration_steps < 0:
            raise ConfigError(f"ppo.exploration_steps must not be negative, got {self.exploration_steps}")
        for event, dimension, alpha, beta in self.exploration_priors:
            if event not in EVENTS:
                raise ConfigError(f"ppo.exploration_priors: unknown event {event!r}; known: {', '.join(EVENTS)}")
            if dimension < 0 or alpha <= 0 or beta <= 0:
                raise ConfigError(
                    f"ppo.exploration_priors[{event}]: need dimension ≥ 0 and α, β > 0, got {dimension}, {alpha}, {beta}"
                )


PRESETS: dict[str, PpoConfig] = {
    "paper": PpoConfig(),
    "compact": PpoConfig(samples_per_update=2048, epochs=2, learning_rate=1e-4, min_learning_rate=2.5e-5),
    "small": PpoConfig(samples_per_update=2048, epochs=4, learning_rate=5e-5),
}


def resolve_device(device: str | torch.device) -> torch.device:
    """"auto" → cuda when available, else cpu; anything else as torch understands it."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


class Learner:
    """Adam optimiser + schedule state around a Policy; ``update(batch)`` runs one PPO update."""

    def __init__(self, policy: Policy, config: PpoConfig, device: str | torch.device = "auto", seed: int = 0):
        self.config = config
        self.device = resolve_device(device)
        self.policy = policy.to(self.device)
        self.policy.set_bf16_convolutions(bf16_convolutions_on(policy.config, self.device))
        # The fused kernel: one pass per parameter instead of ~10 (a third of foreach's time on CPU).
        self.optimizer = torch.optim.Adam(
            self.policy.parameters(), lr=config.learning_rate, eps=config.adam_eps, fused=self.device.type in ("cpu", "cuda")
        )
        self.learning_rate = config.learning_rate
        self.kl_early_stops = 0
        """Early stops since the last lr halving."""
        self.update_count = 0
        """Updates done so far; also the version of the current weights."""
        self.env_steps = 0
        """Env steps consumed by the updates so far."""
        self.generator = torch.Generator().manual_seed(seed)
        """Minibatch shuffling, saved in checkpoints so a resumed run shuffles as the original would."""
        self._minibatcher = Minibatcher(config.minibatch_size)
        """Reused minibatch buffers (batch.Minibatcher)."""
        self._bev_buffer: torch.Tensor | None = None
        """The minibatch's BEV as the convolutions read it, reused step after step (see _conv_ready)."""

    def update(self, batch: RolloutBatch) -> dict[str, float]:
        config = self.config
        started = time.perf_counter()
        batch = self._to_device(batch)
        if config.normalize_advantage and batch.advantages.numel() > 1:
            advantages = batch.advantages
            batch = batch._replace(advantages=(advantages - advantages.mean()) / (advantages.std() + 1e-8))
        self.policy.train()
        sums: dict[str, float] = {}
        steps = 0
        epochs_run = 0
        stopped_early = False
        for _ in range(config.epochs):
            epochs_run += 1
            epoch_kls = []
            for minibatch in self._minibatcher.shuffled(batch, self.generator):
                terms = self._minibatch_step(self._conv_ready(minibatch))
                epoch_kls.append(terms["approx_kl"])
                for name, value in terms.items():
                    sums[name] = sums.get(name, 0.0) + value
                steps += 1
            if config.target_kl > 0 and float(np.mean(epoch_kls)) > config.kl_stop_factor * config.target_kl:
                stopped_early = True
                break
        if stopped_early:
            self.kl_early_stops += 1
            if self.kl_early_stops >= config.lr_halving_stops:
                self.learning_rate = max(0.5 * self.learning_rate, config.min_learning_rate)
                self.kl_early_stops = 0
                for group in self.optimizer.param_groups:
                    group["lr"] = self.learning_rate
        samples = len(batch.log_probs)
        self.update_count += 1
        self.env_steps += samples
        elapsed = time.perf_counter() - started
        metrics = {name: total / max(steps, 1) for name, total in sums.items()}
        metrics.update(
            explained_variance=explained_variance(batch.values, batch.returns),
            learning_rate=self.learning_rate,
            epochs=float(epochs_run),
            kl_early_stop=float(stopped_early),
            update_seconds=elapsed,
            update_samples_per_second=samples * epochs_run / elapsed,
        )
        return metrics

    def _minibatch_step(self, minibatch: RolloutBatch) -> dict[str, float]:
        config = self.config
        evaluation = self.policy.evaluate(minibatch.observations, minibatch.unit_actions)
        policy_loss = losses.clipped_surrogate_loss(
            evaluation.log_prob, minibatch.log_probs, minibatch.advantages, config.clip_range
        )
        entropy_loss = losses.entropy_loss(evaluation.entropy)
        exploration_loss = losses.exploration_loss(
            evaluation.alpha, evaluation.beta, minibatch.prior_alpha, minibatch.prior_beta, minibatch.prior_mask
        )
        value_loss = losses.value_loss(evaluation.value, minibatch.returns)
        total = (
            policy_loss
            + config.entropy_coef * entropy_loss
            + config.exploration_coef * exploration_loss
            + config.value_coef * value_loss
        )
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), config.max_grad_norm)
        self.optimizer.step()
        with torch.no_grad():
            return {
                "loss/total": total.item(),
                "loss/policy": policy_loss.item(),
                "loss/entropy": entropy_loss.item(),
                "loss/exploration": exploration_loss.item(),
                "loss/value": value_loss.item(),
                "entropy": evaluation.entropy.mean().item(),
                "approx_kl": losses.approximate_kl(evaluation.log_prob, minibatch.log_probs).item(),
                "clip_fraction": losses.clip_fraction(evaluation.log_prob, minibatch.log_probs, config.clip_range).item(),
                "grad_norm": grad_norm.item(),
            }

    def _conv_ready(self, minibatch: RolloutBatch) -> RolloutBatch:
        """The minibatch with its uint8 BEV converted for the convolutions into a buffer kept across steps:
        a fresh 70 MB picture per step (bf16, 96 px) costs more in page faults than the conversion."""
        encoder = self.policy.bev_encoder
        if encoder is None or minibatch.observations["bev"].dtype != torch.uint8:
            return minibatch
        bev = minibatch.observations["bev"]
        layout = torch.channels_last if encoder.channels_last else torch.contiguous_format
        buffer = self._bev_buffer
        if (
            buffer is None
            or buffer.shape[1:] != bev.shape[1:]
            or len(buffer) < len(bev)
            or buffer.dtype != encoder.conv_dtype
            or buffer.device != bev.device
            or not buffer.is_contiguous(memory_format=layout)
        ):
            buffer = torch.empty(bev.shape, dtype=encoder.conv_dtype, device=bev.device, memory_format=layout)
            self._bev_buffer = buffer
        image = encoder.conv_input(bev, out=buffer[: len(bev)])
        return minibatch._replace(observations={**minibatch.observations, "bev": image})

    def _to_device(self, batch: RolloutBatch) -> RolloutBatch:
        moved = {name: value.to(self.device) for name, value in batch._asdict().items() if name != "observations"}
        observations = {key: value.to(self.device) for key, value in batch.observations.items()}
        return RolloutBatch(observations=observations, **moved)

    def state_dict(self) -> dict[str, Any]:
        """Weights, optimiser, schedule and counters as tensors and plain data (safe for weights_only load)."""
        return {
            "policy": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "learning_rate": self.learning_rate,
            "kl_early_stops": self.kl_early_stops,
            "update_count": self.update_count,
            "env_steps": self.env_steps,
            "generator": self.generator.get_state(),
            "config": to_dict(self.config),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        saved_config = from_dict(PpoConfig, state["config"])
        if saved_config != self.config:
            raise ValueError(
                "the checkpoint was written with other PPO settings; resume with the same settings "
                f"(saved: {saved_config}, now: {self.config})"
            )
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.learning_rate = float(state["learning_rate"])
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate
        self.kl_early_stops = int(state["kl_early_stops"])
        self.update_count = int(state["update_count"])
        self.env_steps = int(state["env_steps"])
        self.generator.set_state(state["generator"])


def explained_variance(values: torch.Tensor, returns: torch.Tensor) -> float:
    """1 − Var(R − V) / Var(R): 1 for a perfect value function, ≤ 0 for one no better than a constant."""
    variance = returns.var().item() if returns.numel() > 1 else 0.0
    if variance == 0.0:
        return float("nan")
    return 1.0 - (returns - values).var().item() / variance
