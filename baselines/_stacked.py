"""K seeds' ``StateActionMLP`` networks (Stein's φ, Q-Prop's Q_w and Q′) as one, their parameters
stacked on a leading seed axis, and their Adam optimisers as one.

The batched forms of the action-dependent baselines (``stein_batched``, ``qprop_batched``) fit
and evaluate every seed's network in one call per step instead of one per seed. Seeds share no
parameter, so the gradient of a sum of per-seed losses is each seed's own gradient, and Adam is
element-wise: one ``torch.optim.Adam`` over the stacked tensors is K independent Adams (all seeds
step together, so their step counts agree). ``write_to`` puts seed i's weights and Adam state
back into its own network and optimiser, which is what gets saved.

Layout: each parameter keeps torch's ``nn.Linear`` layout, stacked — weight (K, out, in), bias
(K, out) — so a seed's tensors copy to and from its network by position. The 1-wide output layer
is a product and a sum rather than a matmul (a matmul with one output column may take a
different kernel by batch count, which would make a seed's numbers depend on how many seeds
share the process).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th

from pgbaselines.baselines._nets import StateActionMLP


class StackedStateActionMLP:
    """K ``StateActionMLP`` of one shape. ``params`` are (K, …) leaves in ``nn.Module.parameters()``
    order; ``out_mean`` / ``out_std`` (K,) are each seed's output affine map (Pop-Art)."""

    def __init__(self, nets: Sequence[StateActionMLP], device: th.device | str = "cpu") -> None:
        if not nets:
            raise ValueError("a stacked network needs at least one seed")
        self.k = len(nets)
        self.act_dim = nets[0].act_dim
        self.device = th.device(device)
        per_seed = [list(net.parameters()) for net in nets]
        self.params = [th.stack([p[j].detach() for p in per_seed]).to(self.device).clone().requires_grad_(True)
                       for j in range(len(per_seed[0]))]
        self.out_mean = th.stack([net.out_mean.detach() for net in nets]).to(self.device).clone()
        self.out_std = th.stack([net.out_std.detach() for net in nets]).to(self.device).clone()

    def __call__(self, obs: th.Tensor, actions: th.Tensor | None = None, frozen: bool = False) -> th.Tensor:
        """f(s, a) per seed and sample: obs (K, N, obs_dim), actions (K, N, act_dim) → (K, N).
        ``frozen`` cuts the parameters from the graph (gradients reach the inputs only)."""
        w1, b1, w2, b2, w3, b3 = (p.detach() for p in self.params) if frozen else self.params
        hidden = th.relu(th.baddbmm(b1.unsqueeze(1), obs, w1.transpose(1, 2)))
        if self.act_dim:
            if actions is None:
                raise ValueError("this network takes the action as input")
            hidden = th.cat([hidden, actions], dim=-1)
        hidden = th.relu(th.baddbmm(b2.unsqueeze(1), hidden, w2.transpose(1, 2)))
        raw = (hidden * w3).sum(dim=-1) + b3  # w3 (K, 1, h2) against hidden (K, N, h2); b3 (K, 1)
        return self.out_mean.unsqueeze(1) + self.out_std.unsqueeze(1) * raw

    @th.no_grad()
    def set_output_stats(self, mean: th.Tensor, std: th.Tensor) -> None:
        """``StateActionMLP.set_output_stats`` for every seed at once: (mean, std) are (K,)."""
        std = std.clamp(min=1e-6).to(self.out_std.dtype)
        mean = mean.to(self.out_mean.dtype)
        w3, b3 = self.params[4], self.params[5]
        fresh = (self.out_mean == 0.0) & (self.out_std == 1.0) & ~w3.flatten(1).any(dim=1) & ~b3.any(dim=1)
        ratio = th.where(fresh, th.ones_like(std), self.out_std / std)
        w3.mul_(ratio.view(-1, 1, 1))
        shifted = (self.out_std.unsqueeze(1) * b3 + (self.out_mean - mean).unsqueeze(1)) / std.unsqueeze(1)
        b3.copy_(th.where(fresh.unsqueeze(1), b3, shifted))
        self.out_mean.copy_(mean)
        self.out_std.copy_(std)

    @th.no_grad()
    def soft_update_from(self, source: StackedStateActionMLP, tau: float) -> None:
        """θ′ ← τ θ + (1 − τ) θ′ for every seed (``_nets.soft_update``)."""
        for t, s in zip(self.params, source.params, strict=True):
            t.lerp_(s, tau)
        self.out_mean.copy_(source.out_mean)
        self.out_std.copy_(source.out_std)

    @th.no_grad()
    def write_to(self, index: int, net: StateActionMLP) -> None:
        """Seed ``index``'s weights and output map into its own network."""
        for stacked, p in zip(self.params, net.parameters(), strict=True):
            p.copy_(stacked[index].to(p.device))
        net.out_mean.copy_(self.out_mean[index])
        net.out_std.copy_(self.out_std[index])


class StackedAdam:
    """One ``torch.optim.Adam`` over a stacked network's parameters, started from the seeds' own
    optimisers (all fresh, or all with state) and written back to them by ``write_to``."""

    def __init__(self, params: Sequence[th.Tensor], optimizers: Sequence[th.optim.Adam]) -> None:
        group = optimizers[0].param_groups[0]
        self.optimizer = th.optim.Adam(list(params), lr=group["lr"], betas=group["betas"], eps=group["eps"])
        states = [[opt.state.get(p) for p in opt.param_groups[0]["params"]] for opt in optimizers]
        filled = [all(s for s in seed) for seed in states]
        if any(filled) and not all(filled):
            raise ValueError("the seeds' optimisers must all be fresh or all have state")
        if all(filled):
            for j, p in enumerate(self.optimizer.param_groups[0]["params"]):
                self.optimizer.state[p] = {
                    "step": states[0][j]["step"].clone(),
                    "exp_avg": th.stack([seed[j]["exp_avg"] for seed in states]).to(p.device),
                    "exp_avg_sq": th.stack([seed[j]["exp_avg_sq"] for seed in states]).to(p.device),
                }

    def step(self, loss: th.Tensor) -> None:
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()

    @th.no_grad()
    def write_to(self, index: int, optimizer: th.optim.Adam) -> None:
        """Seed ``index``'s moments and step count into its own optimiser."""
        for stacked, p in zip(self.optimizer.param_groups[0]["params"], optimizer.param_groups[0]["params"],
                              strict=True):
            state = self.optimizer.state.get(stacked)
            if not state:
                optimizer.state.pop(p, None)
                continue
            optimizer.state[p] = {"step": state["step"].clone(),
                                  "exp_avg": state["exp_avg"][index].clone().to(p.device),
                                  "exp_avg_sq": state["exp_avg_sq"][index].clone().to(p.device)}
