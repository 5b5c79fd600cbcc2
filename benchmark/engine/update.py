"""The PPO update of K seeds at once: SB3's ``PPO.train`` loop over stacked minibatches.

Seed k's minibatches come from its own permutation of its rollout; each minibatch step computes
every seed's clipped surrogate, value loss and entropy loss in one batched forward, sums the
per-seed losses (seeds share no parameter, so the gradient of the sum is each seed's own
gradient), then clips each seed's gradient norm and takes each seed's Adam step. A seed whose
approximate KL passes 1.5 × ``target_kl`` stops for the rest of the iteration, as in SB3 (its
minibatch is logged, not stepped). A baseline with its own actor loss gets each seed's
``Minibatch`` (slices of the stacked tensors, so its loss's gradient reaches that seed's weights).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution

from pgbaselines.baselines import Minibatch
from pgbaselines.engine.optim import StackedAdam, clip_grad_norm_per_seed
from pgbaselines.engine.stacked import StackedActorCritic

# per-seed actor-loss hook: (seed index, Minibatch) → loss, or None for the clipped surrogate
PolicyLossHook = Callable[[int, Minibatch], th.Tensor] | None


@dataclass(frozen=True)
class UpdateSettings:
    """The PPO keys the update reads (a subset of ``PPOConfig``)."""

    n_epochs: int
    batch_size: int
    clip_range: float
    ent_coef: float
    vf_coef: float
    max_grad_norm: float
    normalize_advantage: bool
    target_kl: float | None
    measure_pg_variance: bool


@dataclass
class UpdateBatch:
    """Per-seed training data, (K, N, …) with N = n_steps · n_envs in SB3's flattened order."""

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor


class SeedLog:
    """What SB3's ``train`` averages and logs, kept per seed."""

    def __init__(self, k: int) -> None:
        self.pg = [[] for _ in range(k)]
        self.value = [[] for _ in range(k)]
        self.entropy = [[] for _ in range(k)]
        self.clip = [[] for _ in range(k)]
        self.kl = [[] for _ in range(k)]  # of the seed's last epoch only (SB3 resets it per epoch)
        self.gradients: list[list[th.Tensor]] = [[] for _ in range(k)]
        self.n_updates = np.zeros(k, dtype=np.int64)


def ppo_update(net: StackedActorCritic, optimizer: StackedAdam, batch: UpdateBatch, settings: UpdateSettings,
               orders: Callable[[int], np.ndarray], policy_loss: PolicyLossHook = None,
               policies: Sequence[Any] | None = None) -> SeedLog:
    """One iteration's epochs. ``orders(epoch)`` gives each seed's sample order (K, N)."""
    k, n = batch.advantages.shape
    log = SeedLog(k)
    active = th.ones(k, dtype=th.bool)
    actor_columns = net.actor_mask()
    act_dim = batch.actions.shape[-1]
    for epoch in range(settings.n_epochs):
        if not bool(active.any()):
            break
        for i in np.flatnonzero(active.numpy()).tolist():
            log.kl[i] = []
            log.n_updates[i] += 1
        order = th.as_tensor(orders(epoch), dtype=th.long, device=batch.advantages.device)
        # the epoch's data in each seed's sample order, gathered once; minibatches are then slices
        shuffled = [th.take_along_dim(t, order.view(k, n, *([1] * (t.dim() - 2))), dim=1)
                    for t in (batch.observations, batch.actions, batch.old_log_prob, batch.advantages, batch.returns)]
        for start in range(0, n, settings.batch_size):
            part = slice(start, start + settings.batch_size)
            idx = order[:, part]
            obs, actions, old_log_prob, raw_adv, returns = (t[:, part] for t in shuffled)
            mean, values, log_std = net.forward(obs)
            std = th.ones_like(mean) * log_std.exp().unsqueeze(1)
            normal = th.distributions.Normal(mean, std)
            log_prob = normal.log_prob(actions).sum(dim=-1)
            entropy = normal.entropy().sum(dim=-1)
            adv = raw_adv
            if settings.normalize_advantage and idx.shape[1] > 1:
                adv = (adv - adv.mean(dim=1, keepdim=True)) / (adv.std(dim=1, keepdim=True) + 1e-8)
            ratio = th.exp(log_prob - old_log_prob)
            surrogate = -th.min(adv * ratio, adv * th.clamp(ratio, 1 - settings.clip_range,
                                                            1 + settings.clip_range)).mean(dim=1)
            losses = surrogate
            if policy_loss is not None:
                per_seed = []
                for i in range(k):
                    dist = DiagGaussianDistribution(act_dim).proba_distribution(mean[i], log_std[i])
                    mb = Minibatch(observations=obs[i], actions=actions[i], old_log_prob=old_log_prob[i],
                                   raw_advantages=raw_adv[i], advantages=adv[i], indices=idx[i].numpy(),
                                   log_prob=log_prob[i], ratio=ratio[i], distribution=dist,
                                   clip_range=float(settings.clip_range), clipped_surrogate=surrogate[i],
                                   policy=policies[i] if policies is not None else None, epoch=epoch)
                    per_seed.append(policy_loss(i, mb))
                losses = th.stack(per_seed)
            was_active = active.clone()
            mask = was_active.to(losses.dtype)
            if epoch == 0 and settings.measure_pg_variance:
                (grad,) = th.autograd.grad((losses * mask).sum(), [net.flat], retain_graph=True)
                flat = grad[:, actor_columns].detach()
                for i in np.flatnonzero(was_active.numpy()).tolist():
                    log.gradients[i].append(flat[i])
            value_loss = ((returns - values) ** 2).mean(dim=1)
            entropy_loss = -entropy.mean(dim=1)
            loss = losses + settings.ent_coef * entropy_loss + settings.vf_coef * value_loss
            with th.no_grad():
                log_ratio = log_prob - old_log_prob
                approx_kl = ((th.exp(log_ratio) - 1) - log_ratio).mean(dim=1)
                clip_fraction = (th.abs(ratio - 1) > settings.clip_range).float().mean(dim=1)
            rows = (losses.detach(), value_loss.detach(), entropy_loss.detach(), clip_fraction, approx_kl)
            columns = [t.numpy() for t in rows]
            for i in np.flatnonzero(was_active.numpy()).tolist():
                for store, column in zip((log.pg, log.value, log.entropy, log.clip, log.kl), columns, strict=True):
                    store[i].append(float(column[i]))
            if settings.target_kl is not None:
                active = active & ~(approx_kl > 1.5 * settings.target_kl)
            if not bool(active.any()):
                break
            optimizer.zero_grad()
            (loss * active.to(loss.dtype)).sum().backward()
            clip_grad_norm_per_seed([net.flat], settings.max_grad_norm)
            optimizer.step(active)
    optimizer.zero_grad()
    net.refresh_numpy()
    return log
