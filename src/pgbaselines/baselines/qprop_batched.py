"""Q-Prop of K seeds at once (``QPropBaseline.seed_group``, the vectorised engine's form): every
seed's Q_w, Q′ and Adam stacked (``_stacked``, ``pgbaselines.nn``), one TD step and one frozen
analytic term per call for all seeds. Each seed keeps its own replay buffer (fed per seed by its
callback) and its own sampling generator, so it draws exactly the transitions the per-seed form
draws; seed by seed it computes what ``qprop.QPropBaseline`` computes (see ``qprop``'s
docstring), in batched matmuls.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch as th

from pgbaselines.baselines._action_dependent import ActionDependentSeedGroup, harness_scales, stacked_rollout
from pgbaselines.baselines._nets import control_variate_stats
from pgbaselines.baselines._stacked import StackedStateActionMLP
from pgbaselines.baselines.batch import Rollout, SeedPolicies, StackedMinibatch
from pgbaselines.nn.optim import StackedAdam


class QPropSeedGroup(ActionDependentSeedGroup):
    name = "qprop"

    def __init__(self, baselines: Sequence[Any], policies: SeedPolicies,
                 eta_rule: Callable[[th.Tensor, th.Tensor, str], th.Tensor]) -> None:
        """``baselines``: the seeds' ``QPropBaseline`` instances; ``eta_rule``: ``qprop.qprop_eta``."""
        super().__init__(baselines, policies)
        self.eta_rule = eta_rule
        critics = [b.critic for b in self.baselines]
        self.q = StackedStateActionMLP([c.q for c in critics], self.device)
        self.q_target = StackedStateActionMLP([c.q_target for c in critics], self.device)
        self.q_target.flat.requires_grad_(False)
        self.adam = StackedAdam.resuming([self.q.flat], [c.optimizer for c in critics])
        self.low = critics[0].boxed.low.to(self.device)
        self.high = critics[0].boxed.high.to(self.device)
        self.gamma = critics[0].gamma
        self._eta: th.Tensor | None = None

    def _boxed(self, net: StackedStateActionMLP, obs: th.Tensor, actions: th.Tensor, frozen: bool = False) -> th.Tensor:
        """Q(s, clip(a)) per seed (``qprop.BoxedActionQ``)."""
        return net(obs, th.clamp(actions, self.low, self.high), frozen=frozen)

    def _fit(self) -> list[dict[str, float]]:
        """``QPropCritic.fit`` of every seed: its own draws from its own replay, one stacked TD step
        per step."""
        steps, b = self.config.critic_steps, self.config.critic_batch_size
        sizes = [float(x.replay.size() * x.replay.n_envs) for x in self.baselines]
        if steps == 0 or self.baselines[0].replay.size() == 0:
            return [{"q_loss": float("nan"), "replay_size": s} for s in sizes]
        draws = [x.critic.sample(x.replay, steps * b) for x in self.baselines]
        data = {key: th.stack([d[key] for d in draws]).to(self.device) for key in draws[0]}
        next_mu, _ = self.policies.distribution(data["next_obs"])
        scale, gamma, tau = self.config.reward_scale, self.gamma, self.config.tau
        losses = th.empty(steps, len(self.baselines))
        for step in range(steps):
            sl = slice(step * b, (step + 1) * b)
            with th.no_grad():
                target = self._boxed(self.q_target, data["next_obs"][:, sl], next_mu[:, sl])
                y = scale * data["rewards"][:, sl] + gamma * (1.0 - data["dones"][:, sl]) * target
            actions = th.clamp(data["actions"][:, sl], self.low, self.high)  # Q(s, clip(a)), as ``_boxed``
            loss, grad = self.q.mse_gradient(data["obs"][:, sl], actions, y)  # the TD loss's gradient by hand
            self.q.flat.grad = grad
            self.adam.step()
            self.q_target.soft_update_from(self.q, tau)
            losses[step] = loss.detach()
        # each seed's mean over its own contiguous column: a reduction across the seed axis would
        # sum in an order that depends on K
        per_seed = [float(losses[:, i].contiguous().mean()) for i in range(losses.shape[1])]
        return [{"q_loss": q, "replay_size": s} for q, s in zip(per_seed, sizes, strict=True)]

    def fit_before_update(self, rollouts: Sequence[Rollout]) -> list[dict[str, float]]:
        diagnostics = self._fit()
        obs, actions, adv = stacked_rollout(rollouts, self.device)
        mu, _ = self.policies.distribution(obs)
        with th.enable_grad():  # Ā = ∇_a Q_w(s, μ)/reward_scale · (a − μ), Q_w∘clip frozen
            at = mu.detach().requires_grad_(True)
            (grad,) = th.autograd.grad(self._boxed(self.q, obs, at, frozen=True).sum(), at)
        cv = ((grad / self.config.reward_scale) * (actions - mu)).sum(dim=-1).detach()
        eta = self.eta_rule(adv, cv, self.config.eta)
        corrected = adv - eta * cv
        for i, d in enumerate(diagnostics):
            d["eta_mean"] = float(eta[i].mean())
            d.update(control_variate_stats(adv[i], cv[i], corrected[i], "cv"))
        self._eta = eta
        self.keep_advantages(corrected, rollouts)
        return diagnostics

    def policy_loss(self, mb: StackedMinibatch) -> th.Tensor:
        assert self._eta is not None
        eta = th.take_along_dim(self._eta, mb.indices, dim=1)
        analytic = (eta * self._boxed(self.q, mb.observations, mb.mean, frozen=True)
                    / self.config.reward_scale).mean(dim=1)
        if self.config.analytic_scale == "std":
            analytic = analytic / harness_scales(mb)
        return mb.clipped_surrogate - analytic

    def sync(self) -> None:
        for i, b in enumerate(self.baselines):
            self.q.write_to(i, b.critic.q)
            self.q_target.write_to(i, b.critic.q_target)
            self.adam.write_seed_state(i, b.critic.optimizer)
