"""The PPO update of K seeds at once: SB3's ``PPO.train`` loop over stacked minibatches.

Seed k's minibatches come from its own permutation of its rollout; each minibatch step computes
every seed's clipped surrogate, value loss and entropy loss in one batched forward, sums the
per-seed losses (seeds share no parameter, so the gradient of the sum is each seed's own
gradient), then clips each seed's gradient norm and takes each seed's Adam step. A seed whose
approximate KL passes 1.5 × ``target_kl`` stops for the rest of the iteration, as in SB3 (its
minibatch is logged, not stepped). A baseline with its own actor loss gets every seed's
minibatch at once (``StackedMinibatch``, through its ``SeedGroup``; the default group hands each
seed its ``Minibatch``, slices of the stacked tensors, so its loss's gradient reaches that
seed's weights).

A seed that is dead (``faults``, ``engine.faults``) takes no step: it starts the iteration
inactive. A seed dies here when its own actor-loss hook raises (``PerSeedGroup``), or when its minibatch loss or its
gradient norm is not finite (the norm is computed for the clipping anyway: checking it costs one
comparison per seed); it then takes no step from that minibatch on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch as th

from pgbaselines.baselines import StackedMinibatch
from pgbaselines.engine.faults import SeedFaults
from pgbaselines.engine.stacked import LOG_SQRT_2PI, StackedActorCritic
from pgbaselines.nn.optim import StackedAdam, clip_grad_norm_per_seed

if TYPE_CHECKING:
    from pgbaselines.run.trial_config import PPOConfig

# every seed's actor loss at once: StackedMinibatch → (K,) losses; None for the clipped surrogate
StackedLossHook = Callable[[StackedMinibatch], th.Tensor] | None


@dataclass(frozen=True)
class UpdateSettings:
    """The PPO keys the update reads: fields of ``PPOConfig`` by the same names (``of``)."""

    n_epochs: int
    batch_size: int
    clip_range: float
    ent_coef: float
    vf_coef: float
    max_grad_norm: float
    normalize_advantage: bool
    target_kl: float | None
    measure_pg_variance: bool

    @classmethod
    def of(cls, ppo: PPOConfig) -> UpdateSettings:
        """The settings of a PPO config, every field taken by its name (one that ``PPOConfig``
        lacks is an AttributeError here, not a silent default)."""
        return cls(**{f.name: getattr(ppo, f.name) for f in dataclasses.fields(cls)})


@dataclass
class UpdateBatch:
    """Per-seed training data, (K, N, …) with N = n_steps · n_envs in SB3's flattened order."""

    observations: th.Tensor
    actions: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor


class SeedLog:
    """What SB3's ``train`` averages and logs, kept per seed. Each minibatch step adds one record
    (epoch, which seeds were active, their five logged values); ``finish`` turns the records into
    SB3's per-seed lists (the KL of the seed's last epoch only: SB3 resets that list per epoch)."""

    NAMES = ("pg", "value", "entropy", "clip", "kl")

    def __init__(self, k: int) -> None:
        self.k = k
        self.gradients: list[list[th.Tensor]] = [[] for _ in range(k)]
        self.n_updates = np.zeros(k, dtype=np.int64)
        self._records: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.pg: list[np.ndarray] = []
        self.value: list[np.ndarray] = []
        self.entropy: list[np.ndarray] = []
        self.clip: list[np.ndarray] = []
        self.kl: list[np.ndarray] = []

    def add(self, epoch: int, active: np.ndarray, values: np.ndarray) -> None:
        self._records.append((epoch, active, values))

    def finish(self) -> None:
        epochs = np.array([e for e, _, _ in self._records])
        masks = np.stack([m for _, m, _ in self._records])  # (R, K)
        values = np.stack([v for _, _, v in self._records])  # (R, 5, K)
        for j, name in enumerate(self.NAMES):
            per_seed = []
            for i in range(self.k):
                rows = masks[:, i].copy()
                if name == "kl" and rows.any():
                    rows &= epochs == epochs[masks[:, i]].max()
                per_seed.append(values[rows, j, i].astype(np.float64))  # a 1-D copy, as SB3's list
            setattr(self, name, per_seed)


def ppo_update(net: StackedActorCritic, optimizer: StackedAdam, batch: UpdateBatch, settings: UpdateSettings,
               orders: Callable[[int], np.ndarray], stacked_loss: StackedLossHook = None,
               faults: SeedFaults | None = None) -> SeedLog:
    """One iteration's epochs. ``orders(epoch)`` gives each seed's sample order (K, N);
    ``faults`` the cell's alive seeds (all, if None), updated as seeds fail."""
    k, n = batch.advantages.shape
    log = SeedLog(k)
    faults = faults or SeedFaults(k)
    active = faults.alive.clone()
    actor_columns = net.actor_mask()
    # the observation statistics do not move during the epochs: normalise the batch once
    with th.no_grad():
        features = net.features(batch.observations)
    for epoch in range(settings.n_epochs):
        if not bool(active.any()):
            break
        log.n_updates += active.numpy()
        order = th.as_tensor(orders(epoch), dtype=th.long, device=batch.advantages.device)
        # the epoch's data in each seed's sample order, gathered once; minibatches are then slices
        columns = [features, batch.actions, batch.old_log_prob, batch.advantages, batch.returns]
        if stacked_loss is not None:
            columns.append(batch.observations)  # a baseline's own loss reads the raw states
        shuffled = [th.take_along_dim(t, order.view(k, n, *([1] * (t.dim() - 2))), dim=1) for t in columns]
        for start in range(0, n, settings.batch_size):
            part = slice(start, start + settings.batch_size)
            idx = order[:, part]
            feats, actions, old_log_prob, raw_adv, returns = (t[:, part] for t in shuffled[:5])
            mean, values, log_std = net.forward_features(feats)
            # torch Normal's log_prob and entropy (SB3's DiagGaussianDistribution), σ broadcast
            std = log_std.exp().unsqueeze(1)
            log_scale = std.log()
            log_prob = (-((actions - mean) ** 2) / (2 * std**2) - log_scale - LOG_SQRT_2PI).sum(dim=-1)
            entropy = (0.5 + LOG_SQRT_2PI + log_scale).sum(dim=-1).expand(k, idx.shape[1])
            adv = raw_adv
            if settings.normalize_advantage and idx.shape[1] > 1:
                adv = (adv - adv.mean(dim=1, keepdim=True)) / (adv.std(dim=1, keepdim=True) + 1e-8)
            ratio = th.exp(log_prob - old_log_prob)
            surrogate = -th.min(adv * ratio, adv * th.clamp(ratio, 1 - settings.clip_range,
                                                            1 + settings.clip_range)).mean(dim=1)
            losses = surrogate
            if stacked_loss is not None:
                minibatch = StackedMinibatch(
                    observations=shuffled[5][:, part], actions=actions, old_log_prob=old_log_prob,
                    raw_advantages=raw_adv, advantages=adv, indices=idx, log_prob=log_prob, ratio=ratio, mean=mean,
                    log_std=log_std, clip_range=float(settings.clip_range), clipped_surrogate=surrogate,
                    normalize_advantage=settings.normalize_advantage, epoch=epoch)
                losses = stacked_loss(minibatch)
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
                logged = th.stack([losses, value_loss, entropy_loss, clip_fraction, approx_kl]).cpu().numpy()
            log.add(epoch, was_active.numpy().copy(), logged)
            if settings.target_kl is not None:
                active = active & ~(approx_kl > 1.5 * settings.target_kl)
            faults.check_finite(th.where(active, loss.detach(), 0.0), f"loss in epoch {epoch + 1}")
            active = active & faults.alive
            if not bool(active.any()):
                break
            optimizer.zero_grad()
            th.where(active, loss, 0.0).sum().backward()
            norms = clip_grad_norm_per_seed([net.flat], settings.max_grad_norm)
            faults.check_finite(th.where(active, norms, 0.0), f"gradient norm in epoch {epoch + 1}")
            active = active & faults.alive
            if not bool(active.any()):
                break
            optimizer.step(active)
    optimizer.zero_grad()
    net.refresh_numpy()
    log.finish()
    return log
