"""K seeds' ``StateActionMLP`` networks (Stein's φ, Q-Prop's Q_w and Q′) as one, their parameters
stacked on a leading seed axis, and their Adam optimisers as one.

The batched forms of the action-dependent baselines (``stein_batched``, ``qprop_batched``) fit
and evaluate every seed's network in one call per step instead of one per seed. Seeds share no
parameter, so the gradient of a sum of per-seed losses is each seed's own gradient, and Adam is
element-wise: one ``torch.optim.Adam`` over the stacked tensors is K independent Adams (all seeds
step together, so their step counts agree). ``write_to`` puts seed i's weights and Adam state
back into its own network and optimiser, which is what gets saved.

Layout: each parameter keeps torch's ``nn.Linear`` layout, stacked — weight (K, out, in), bias
(K, out) — so a seed's tensors copy to and from its network by position. All of them are views
into one (K, P) leaf, ``flat`` (seed i's row is its ``parameters()`` flattened in order): Adam and
the soft target update then run a handful of element-wise kernels on one tensor per step instead
of one set per parameter, with the same arithmetic on every element. The 1-wide output layer
is a product and a sum rather than a matmul (a matmul with one output column may take a
different kernel by batch count, which would make a seed's numbers depend on how many seeds
share the process).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch as th
from torch.nn.utils import parameters_to_vector

from pgbaselines.baselines._nets import StateActionMLP


class StackedStateActionMLP:
    """K ``StateActionMLP`` of one shape. ``flat`` (K, P) is the one leaf; ``params`` its (K, …)
    views in ``nn.Module.parameters()`` order; ``out_mean`` / ``out_std`` (K,) are each seed's
    output affine map (Pop-Art)."""

    def __init__(self, nets: Sequence[StateActionMLP], device: th.device | str = "cpu") -> None:
        if not nets:
            raise ValueError("a stacked network needs at least one seed")
        self.k = len(nets)
        self.act_dim = nets[0].act_dim
        self.device = th.device(device)
        self.shapes = [tuple(p.shape) for p in nets[0].parameters()]
        self.sizes = [math.prod(shape) for shape in self.shapes]
        rows = [parameters_to_vector([p.detach() for p in net.parameters()]) for net in nets]
        self.flat = th.stack(rows).to(self.device).clone().requires_grad_(True)
        self.out_mean = th.stack([net.out_mean.detach() for net in nets]).to(self.device).clone()
        self.out_std = th.stack([net.out_std.detach() for net in nets]).to(self.device).clone()

    @property
    def params(self) -> list[th.Tensor]:
        """The (K, …) views of ``flat``, one per parameter (differentiable)."""
        # one split (its backward is one concatenation), not a slice per parameter
        chunks = th.split(self.flat, self.sizes, dim=1)
        return [chunk.view(self.k, *shape) for chunk, shape in zip(chunks, self.shapes, strict=True)]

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
    def mse_gradient(self, obs: th.Tensor, actions: th.Tensor | None, target: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Each seed's mean squared error L_k = mean_n (f(s, a) − y)² (K,) and the gradient of
        Σ_k L_k with respect to ``flat`` (K, P), by hand: the chain rule through the two ReLU layers
        (what autograd computes for ``((self(obs, actions) − target) ** 2).mean(dim=1).sum()``, the
        same products, without building and walking the graph of a step: Q-Prop's 256 TD steps per
        iteration on minibatches of 64, where that graph is most of the cost)."""
        if self.act_dim and actions is None:
            raise ValueError("this network takes the action as input")
        w1, b1, w2, b2, w3, b3 = self.params
        z1 = th.baddbmm(b1.unsqueeze(1), obs, w1.transpose(1, 2))
        h1 = th.relu(z1)
        x2 = th.cat([h1, actions], dim=-1) if self.act_dim else h1
        z2 = th.baddbmm(b2.unsqueeze(1), x2, w2.transpose(1, 2))
        h2 = th.relu(z2)
        raw = (h2 * w3).sum(dim=-1) + b3
        error = self.out_mean.unsqueeze(1) + self.out_std.unsqueeze(1) * raw - target
        losses = (error**2).mean(dim=1)
        # ∂L/∂raw = 2 (f − y) s_out / N; then back through w₃, ReLU, W₂, ReLU, W₁
        d_raw = (2.0 / error.shape[1]) * error * self.out_std.unsqueeze(1)
        d_w3 = (d_raw.unsqueeze(-1) * h2).sum(dim=1)  # a product and a sum, as the forward's 1-wide layer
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
        w3, b3 = self.params[4], self.params[5]  # views: the in-place updates write into ``flat``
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
        self.flat.lerp_(source.flat, tau)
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
    """Adam over a stacked network's ``flat`` leaf, started from the seeds' own ``torch.optim.Adam``
    (all fresh, or all with state) and written back to them by ``write_to``. Seed i's moments are
    row i of the flat moments, laid out as its parameters in ``flat``.

    ``step`` is torch's single-tensor Adam (``torch.optim.adam._single_tensor_adam``, no weight
    decay, no AMSGrad) written out: the same in-place operations in the same order, on one tensor,
    so the same numbers, without ``Optimizer.step``'s per-call bookkeeping (about three times
    the arithmetic itself on a (K, P) tensor of 10⁵ elements; Q-Prop takes 256 steps per
    iteration)."""

    def __init__(self, net: StackedStateActionMLP, optimizers: Sequence[th.optim.Adam]) -> None:
        group = optimizers[0].param_groups[0]
        plain = {"weight_decay": 0, "amsgrad": False, "maximize": False}
        if any(group.get(key, value) != value for key, value in plain.items()):
            raise ValueError(f"a stacked Adam reproduces Adam with {plain} only")
        self.net = net
        self.lr, self.eps = float(group["lr"]), float(group["eps"])
        self.beta1, self.beta2 = (float(b) for b in group["betas"])
        self.step_count = th.zeros((), dtype=th.float32)  # torch keeps the step as a float32 tensor
        self.exp_avg = th.zeros_like(net.flat, memory_format=th.preserve_format).detach()
        self.exp_avg_sq = th.zeros_like(net.flat, memory_format=th.preserve_format).detach()
        self.started = False
        states = [[opt.state.get(p) for p in opt.param_groups[0]["params"]] for opt in optimizers]
        filled = [all(s for s in seed) for seed in states]
        if any(filled) and not all(filled):
            raise ValueError("the seeds' optimisers must all be fresh or all have state")
        if all(filled):
            device = net.flat.device

            def moments(key: str) -> th.Tensor:
                rows = [th.cat([state[key].reshape(-1) for state in seed]) for seed in states]
                return th.stack(rows).to(device)

            self.step_count = states[0][0]["step"].detach().clone().to(th.float32)
            self.exp_avg, self.exp_avg_sq = moments("exp_avg"), moments("exp_avg_sq")
            self.started = True

    def step(self, loss: th.Tensor) -> None:
        self.net.flat.grad = None
        loss.backward()
        self._update()

    def step_with_gradient(self, grad: th.Tensor) -> None:
        """One step with a gradient computed by hand (``StackedStateActionMLP.mse_gradient``)."""
        self.net.flat.grad = grad
        self._update()

    @th.no_grad()
    def _update(self) -> None:
        grad = self.net.flat.grad
        if grad is None:
            return
        self.step_count += 1
        self.started = True
        self.exp_avg.lerp_(grad, 1 - self.beta1)
        self.exp_avg_sq.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
        step = self.step_count.item()
        bias_correction1 = 1 - self.beta1**step
        bias_correction2 = 1 - self.beta2**step
        step_size = self.lr / bias_correction1
        bias_correction2_sqrt = bias_correction2**0.5
        denom = (self.exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps)
        self.net.flat.addcdiv_(self.exp_avg, denom, value=-step_size)

    @th.no_grad()
    def write_to(self, index: int, optimizer: th.optim.Adam) -> None:
        """Seed ``index``'s moments and step count into its own optimiser."""
        params = optimizer.param_groups[0]["params"]
        if not self.started:
            for p in params:
                optimizer.state.pop(p, None)
            return
        avg = th.split(self.exp_avg[index], self.net.sizes)
        avg_sq = th.split(self.exp_avg_sq[index], self.net.sizes)
        for p, m, v in zip(params, avg, avg_sq, strict=True):
            optimizer.state[p] = {"step": self.step_count.clone(), "exp_avg": m.reshape(p.shape).clone().to(p.device),
                                  "exp_avg_sq": v.reshape(p.shape).clone().to(p.device)}
