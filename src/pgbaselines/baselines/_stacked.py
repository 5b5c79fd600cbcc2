"""K seeds' ``StateActionMLP`` networks (Stein's φ, Q-Prop's Q_w and Q′) as one, their parameters
stacked on a leading seed axis (``pgbaselines.nn.stacked.FlatParameters``).

The action-dependent baselines' seed groups (``stein.SteinGroup``, ``qprop.QPropGroup``) fit
and evaluate every seed's network in one call per step instead of one per seed, with one
``pgbaselines.nn.optim.StackedAdam`` over the stack's leaf for the seeds' optimisers.
``write_to`` puts seed i's weights back into its own network, which is what gets saved. Each
parameter keeps torch's ``nn.Linear`` layout, stacked: weight (K, out, in), bias (K, out).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th

from pgbaselines.baselines._nets import StateActionMLP
from pgbaselines.nn.stacked import FlatParameters, stacked_linear


class StackedStateActionMLP(FlatParameters):
    """K ``StateActionMLP`` of one shape: ``flat`` (K, P) and its views (``FlatParameters``) in the
    order of ``nn.Module.parameters()``; ``out_mean`` / ``out_std`` (K,) are each seed's output
    affine map (Pop-Art)."""

    def __init__(self, nets: Sequence[StateActionMLP], device: th.device | str = "cpu") -> None:
        super().__init__(nets, device)
        self.act_dim = nets[0].act_dim
        self.out_mean = th.stack([net.out_mean.detach() for net in nets]).to(self.device).clone()
        self.out_std = th.stack([net.out_std.detach() for net in nets]).to(self.device).clone()

    def __call__(self, obs: th.Tensor, actions: th.Tensor | None = None, frozen: bool = False) -> th.Tensor:
        """f(s, a) per seed and sample: obs (K, N, obs_dim), actions (K, N, act_dim) → (K, N).
        ``frozen`` cuts the parameters from the graph (gradients reach the inputs only)."""
        w1, b1, w2, b2, w3, b3 = (p.detach() for p in self.views()) if frozen else self.views()
        hidden = th.relu(stacked_linear(obs, w1, b1))
        if self.act_dim:
            if actions is None:
                raise ValueError("this network takes the action as input")
            hidden = th.cat([hidden, actions], dim=-1)
        hidden = th.relu(stacked_linear(hidden, w2, b2))
        raw = stacked_linear(hidden, w3, b3).squeeze(-1)
        return self.out_mean.unsqueeze(1) + self.out_std.unsqueeze(1) * raw

    def frozen(self, obs: th.Tensor, actions: th.Tensor | None = None) -> th.Tensor:
        """``self(obs, actions, frozen=True)``: the network as a function of its inputs alone."""
        return self(obs, actions, frozen=True)

    @th.no_grad()
    def mse_gradient(self, obs: th.Tensor, actions: th.Tensor | None, target: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Each seed's mean squared error L_k = mean_n (f(s, a) − y)² (K,) and the gradient of
        Σ_k L_k with respect to ``flat`` (K, P), by hand: the chain rule through the two ReLU layers
        (what autograd computes for ``((self(obs, actions) − target) ** 2).mean(dim=1).sum()``, the
        same products, without building and walking the graph of a step: Q-Prop's 256 TD steps per
        iteration on minibatches of 64, where that graph is most of the cost)."""
        if self.act_dim and actions is None:
            raise ValueError("this network takes the action as input")
        w1, b1, w2, b2, w3, b3 = self.views()
        z1 = stacked_linear(obs, w1, b1)
        h1 = th.relu(z1)
        x2 = th.cat([h1, actions], dim=-1) if self.act_dim else h1
        z2 = stacked_linear(x2, w2, b2)
        h2 = th.relu(z2)
        raw = stacked_linear(h2, w3, b3).squeeze(-1)
        error = self.out_mean.unsqueeze(1) + self.out_std.unsqueeze(1) * raw - target
        losses = (error**2).mean(dim=1)
        # ∂L/∂raw = 2 (f − y) s_out / N; then back through w₃, ReLU, W₂, ReLU, W₁
        d_raw = (2.0 / error.shape[1]) * error * self.out_std.unsqueeze(1)
        d_w3 = (d_raw.unsqueeze(-1) * h2).sum(dim=1)  # a product and a sum, as ``stacked_linear``'s
        d_z2 = (d_raw.unsqueeze(-1) * w3) * (z2 > 0)
        d_w2 = th.bmm(d_z2.transpose(1, 2), x2)
        d_z1 = th.bmm(d_z2, w2[:, :, : h1.shape[-1]]) * (z1 > 0)
        d_w1 = th.bmm(d_z1.transpose(1, 2), obs)
        parts = (d_w1, d_z1.sum(dim=1), d_w2, d_z2.sum(dim=1), d_w3, d_raw.sum(dim=1))
        return losses, th.cat([g.reshape(self.k, -1) for g in parts], dim=1)

    @th.no_grad()
    def set_output_stats(self, mean: th.Tensor, std: th.Tensor) -> None:
        """``StateActionMLP.set_output_stats`` for every seed at once: (mean, std) are (K,)."""
        std = std.clamp(min=1e-6).to(self.out_std.dtype)
        mean = mean.to(self.out_mean.dtype)
        w3, b3 = self.views()[4:]  # views: the in-place updates write into ``flat``
        fresh = (self.out_mean == 0.0) & (self.out_std == 1.0) & ~w3.flatten(1).any(dim=1) & ~b3.any(dim=1)
        ratio = th.where(fresh, th.ones_like(std), self.out_std / std)
        w3.mul_(ratio.view(-1, 1, 1))
        shifted = (self.out_std.unsqueeze(1) * b3 + (self.out_mean - mean).unsqueeze(1)) / std.unsqueeze(1)
        b3.copy_(th.where(fresh.unsqueeze(1), b3, shifted))
        self.out_mean.copy_(mean)
        self.out_std.copy_(std)

    @th.no_grad()
    def soft_update_from(self, source: StackedStateActionMLP, tau: float) -> None:
        """θ′ ← τ θ + (1 − τ) θ′ for every seed (DDPG's soft target update); the output map is copied."""
        self.flat.lerp_(source.flat, tau)
        self.out_mean.copy_(source.out_mean)
        self.out_std.copy_(source.out_std)

    @th.no_grad()
    def write_to(self, index: int, net: StateActionMLP) -> None:
        """Seed ``index``'s weights and output map into its own network."""
        self.write_row(index, net)
        net.out_mean.copy_(self.out_mean[index])
        net.out_std.copy_(self.out_std[index])
