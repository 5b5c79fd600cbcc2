"""The Stein control variate of K seeds at once (``SteinBaseline.seed_group``, the vectorised
engine's form): every seed's φ and its Adam stacked (``_stacked``, ``pgbaselines.nn``), one
fitting step and one frozen φ term per call for all seeds. Seed by seed it computes what
``stein.SteinBaseline`` computes (the same equations, batch units, toggles and loss forms; see
``stein``'s docstring), in batched matmuls.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import torch as th

from pgbaselines.baselines._action_dependent import ActionDependentSeedGroup, harness_scales, stacked_rollout
from pgbaselines.baselines._nets import control_variate_stats, gaussian_kl, target_std
from pgbaselines.baselines._stacked import StackedStateActionMLP
from pgbaselines.baselines.batch import Rollout, SeedPolicies, StackedMinibatch
from pgbaselines.nn.optim import StackedAdam


@dataclass
class StackedSteinBatch:
    """``stein.SteinBatch`` of every seed: (K, N, …) tensors and the (K,) target scales."""

    obs: th.Tensor
    actions: th.Tensor
    adv: th.Tensor
    mu: th.Tensor
    sigma: th.Tensor
    xi: th.Tensor
    xi_grad: th.Tensor
    scale: th.Tensor

    def in_phi_units(self) -> StackedSteinBatch:
        return replace(self, adv=self.adv / self.scale.unsqueeze(1))


class SteinSeedGroup(ActionDependentSeedGroup):
    name = "stein"

    def __init__(self, baselines: Sequence[Any], policies: SeedPolicies,
                 sample_gradients: Callable[..., tuple[th.Tensor, th.Tensor]]) -> None:
        """``baselines``: the seeds' ``SteinBaseline`` instances (their φ, optimiser and noise);
        ``sample_gradients``: ``stein.stein_sample_gradients`` (element-wise, so it takes (K, N, …))."""
        super().__init__(baselines, policies)
        self.sample_gradients = sample_gradients
        self.phi = StackedStateActionMLP([b.cv.phi for b in self.baselines], self.device)
        self.adam = StackedAdam.resuming([self.phi.flat], [b.cv.optimizer for b in self.baselines])
        # each seed's stored s of φ's last fit (``stein.SteinControlVariate.scale``)
        self.scale = th.tensor([b.cv.scale for b in self.baselines], dtype=th.float32, device=self.device)
        self._batch: StackedSteinBatch | None = None

    # ---- φ ---------------------------------------------------------------------------------------
    def _make_batch(self, rollouts: Sequence[Rollout]) -> StackedSteinBatch:
        obs, actions, adv = stacked_rollout(rollouts, self.device)
        mu, sigma = self.policies.distribution(obs)
        sigma = sigma.unsqueeze(1).expand_as(mu)
        xi = (actions - mu) / sigma
        if self.config.extra_sample:  # each seed's own generator, as the per-seed form draws
            noise = [th.randn(mu.shape[1:], generator=b.cv.generator) for b in self.baselines]
            xi_grad = th.stack(noise).to(self.device)
        else:
            xi_grad = xi
        scale = th.ones(adv.shape[0], device=self.device)
        if self.config.target_scale == "batch" and adv.shape[1] > 1:
            scale = target_std(adv, dim=1)
        return StackedSteinBatch(obs, actions, adv, mu, sigma, xi, xi_grad, scale)

    def _objective(self, b: StackedSteinBatch, create_graph: bool = True) -> th.Tensor:
        """Each seed's fitting loss (K,): fitq MSE or the minvar variance (``stein.minvar_objective``)."""
        if self.config.objective == "fitq":
            return ((self.phi(b.obs, b.actions) - b.adv) ** 2).mean(dim=1)
        at = b.mu + b.sigma * b.xi_grad if self.config.extra_sample else b.actions
        with th.enable_grad():
            a = at.detach().requires_grad_(True)
            phi_at = self.phi(b.obs, a if self.phi.act_dim else None)
            if self.phi.act_dim:
                (grad_phi,) = th.autograd.grad(phi_at.sum(), a, create_graph=create_graph)
            else:
                grad_phi = th.zeros_like(b.mu)
        phi_sa = self.phi(b.obs, b.actions) if self.config.extra_sample else phi_at
        g_mu, g_var = self.sample_gradients(b.adv, phi_sa, grad_phi, b.xi, b.xi_grad, b.sigma)
        return g_mu.var(dim=1, unbiased=False).sum(dim=-1) + g_var.var(dim=1, unbiased=False).sum(dim=-1)

    def _fit(self, batch: StackedSteinBatch) -> list[dict[str, float]]:
        steps = self.config.phi_steps
        if self.config.target_scale == "popart" and batch.adv.shape[1] > 1:
            self.phi.set_output_stats(batch.adv.mean(dim=1), batch.adv.std(dim=1))
        self.scale = batch.scale.clone()
        b = batch.in_phi_units()
        before = None
        for step in range(steps):
            # autograd, not ``mse_gradient``: on the full batch (K × 1024 samples) the fit is the
            # matmuls' own work, and the hand-written backward measured twice autograd's CPU time
            losses = self._objective(b)
            self.adam.zero_grad()
            losses.sum().backward()
            self.adam.step()
            if step == 0:
                before = losses.detach().clone()
        after = self._objective(b, create_graph=False).detach()
        before = after if before is None else before
        return [{"phi_loss_before": float(x), "phi_loss_after": float(y)}
                for x, y in zip(before.tolist(), after.tolist(), strict=True)]

    def _output_scale(self, b: StackedSteinBatch) -> th.Tensor:
        """(K, 1): each seed's factor from φ's output to Â's units, the stored s of its own fit."""
        return self.scale.unsqueeze(1)

    def _values(self, b: StackedSteinBatch) -> th.Tensor:
        """φ(s, a) in Â's units (s φ), (K, N)."""
        with th.no_grad():
            return self._output_scale(b) * self.phi(b.obs, b.actions if self.phi.act_dim else None)

    # ---- the hooks -------------------------------------------------------------------------------
    def fit_before_update(self, rollouts: Sequence[Rollout]) -> list[dict[str, float]]:
        batch = self._make_batch(rollouts)
        diagnostics = [{} for _ in rollouts] if self.config.unbiased else self._fit(batch)
        phi_sa = self._values(batch)
        corrected = batch.adv - phi_sa
        for i, d in enumerate(diagnostics):
            d.update(control_variate_stats(batch.adv[i], phi_sa[i], corrected[i], "phi"))
        self._batch = batch
        self.keep_advantages(corrected, rollouts)
        return diagnostics

    def policy_loss(self, mb: StackedMinibatch) -> th.Tensor:
        assert self._batch is not None
        b = self._batch
        sigma = mb.log_std.exp().unsqueeze(1).expand_as(mb.mean)
        reparam = th.zeros(mb.mean.shape[0], device=mb.mean.device)
        if not self.config.state_only:
            xi = th.take_along_dim(b.xi_grad, mb.indices.unsqueeze(-1), dim=1)
            phi = self.phi(mb.observations, mb.mean + sigma * xi, frozen=True)
            reparam = (self._output_scale(b) * phi).mean(dim=1)
        reparam = reparam / harness_scales(mb)
        if self.config.loss_form == "clipped":
            return mb.clipped_surrogate - reparam
        old_mu = th.take_along_dim(b.mu, mb.indices.unsqueeze(-1), dim=1)
        old_sigma = th.take_along_dim(b.sigma, mb.indices.unsqueeze(-1), dim=1)
        kl = gaussian_kl(old_mu, old_sigma, mb.mean, sigma).mean(dim=1)
        return -(mb.ratio * mb.advantages).mean(dim=1) - reparam + self.config.kl_coef * kl

    def fit_after_update(self, rollouts: Sequence[Rollout]) -> list[dict[str, float]]:
        if not self.config.unbiased or self._batch is None:
            return [{} for _ in rollouts]
        return self._fit(self._batch)

    def sync(self) -> None:
        for i, b in enumerate(self.baselines):
            self.phi.write_to(i, b.cv.phi)
            self.adam.write_seed_state(i, b.cv.optimizer)
            b.cv.scale = float(self.scale[i])
