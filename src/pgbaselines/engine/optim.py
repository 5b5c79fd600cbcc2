"""Per-seed gradient-norm clipping and Adam over stacked (K, …) parameters.

Both reproduce, seed by seed, what SB3's PPO does to one model per minibatch:
``th.nn.utils.clip_grad_norm_(policy.parameters(), max_grad_norm)`` then
``th.optim.Adam(lr, eps=1e-5).step()`` (torch's single-tensor Adam, its order of operations).
A seed that is not ``active`` (its ``target_kl`` stop has fired, or it has failed:
``engine.faults``) is left exactly as it is: no step, no moment update, its step count unchanged.
While the active seeds have taken the same number of steps, they step with torch Adam's own
in-place operations (the inactive rows put back afterwards), so an active seed's weights do not
depend on whether another seed of its cell is active.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th


def clip_grad_norm_per_seed(params: Sequence[th.Tensor], max_norm: float) -> th.Tensor:
    """Scale each seed's gradients so that their joint 2-norm is at most ``max_norm``; returns the
    norms before clipping (K,). As ``clip_grad_norm_``: the norm of the per-parameter norms,
    coefficient ``max_norm / (norm + 1e-6)`` clamped to 1."""
    grads = [p.grad for p in params if p.grad is not None]
    k = grads[0].shape[0]
    per_param = th.stack([th.linalg.vector_norm(g.reshape(k, -1), 2, dim=1) for g in grads], dim=1)
    total = th.linalg.vector_norm(per_param, 2, dim=1)
    coef = th.clamp(max_norm / (total + 1e-6), max=1.0)
    for g in grads:
        g.mul_(coef.view(k, *([1] * (g.dim() - 1))))
    return total


class StackedAdam:
    """Adam with one state per seed over parameters stacked on dim 0."""

    def __init__(self, params: Sequence[th.Tensor], lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-5) -> None:
        self.params = list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        self.k = self.params[0].shape[0]
        self.steps = th.zeros(self.k, dtype=th.float64)
        self.exp_avg = [th.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [th.zeros_like(p) for p in self.params]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @th.no_grad()
    def step(self, active: th.Tensor) -> None:
        """One Adam step for the seeds where ``active`` (K,) is true."""
        beta1, beta2 = self.betas
        steps = self.steps + active.to(self.steps.dtype)
        bias1 = 1.0 - beta1 ** steps.clamp(min=1.0)
        bias2 = 1.0 - beta2 ** steps.clamp(min=1.0)
        step_size = (self.lr / bias1).to(self.params[0].dtype)
        bias2_sqrt = bias2.sqrt().to(self.params[0].dtype)
        # the active seeds have all taken the same number of steps: one step size for them, torch
        # Adam's own in-place operations on every row, and the inactive rows restored
        taken = steps[active]
        in_step = taken.numel() > 0 and bool((taken == taken[0]).all())
        idle = (~active).nonzero().flatten()
        for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True):
            if p.grad is None:
                continue
            shape = (self.k, *([1] * (p.dim() - 1)))
            g = p.grad
            if in_step:
                kept = [t[idle].clone() for t in (p, m, v)] if idle.numel() else []
                step = float(taken[0])
                m.lerp_(g, 1.0 - beta1)
                v.mul_(beta2).addcmul_(g, g, value=1.0 - beta2)
                denom = (v.sqrt() / ((1.0 - beta2**step) ** 0.5)).add_(self.eps)
                p.addcdiv_(m, denom, value=-self.lr / (1.0 - beta1**step))
                for t, rows in zip((p, m, v), kept, strict=False):
                    t[idle] = rows
                continue
            mask = active.view(shape)
            new_m = m.lerp(g, 1.0 - beta1)
            new_v = v * beta2 + (1.0 - beta2) * g * g
            denom = new_v.sqrt() / bias2_sqrt.view(shape) + self.eps
            new_p = p - step_size.view(shape) * (new_m / denom)
            m.copy_(th.where(mask, new_m, m))
            v.copy_(th.where(mask, new_v, v))
            p.copy_(th.where(mask, new_p, p))
        self.steps = steps

    @th.no_grad()
    def write_seed_state(self, index: int, optimizer: th.optim.Optimizer) -> None:
        """Seed ``index``'s Adam state into ``optimizer``, a torch Adam over that seed's own
        parameters in the order of the stacked columns (SB3's ``policy.optimizer``, whose
        ``state_dict`` ``PPO.save`` stores): step count, first and second moments, learning rate."""
        params = [p for group in optimizer.param_groups for p in group["params"]]
        sizes = [p.numel() for p in params]
        exp_avg = th.cat([m[index].reshape(-1) for m in self.exp_avg])
        exp_avg_sq = th.cat([v[index].reshape(-1) for v in self.exp_avg_sq])
        if sum(sizes) != exp_avg.numel():
            raise ValueError(f"the optimizer holds {sum(sizes)} parameters, seed {index} has {exp_avg.numel()}")
        for group in optimizer.param_groups:
            group["lr"] = self.lr
        if not self.steps[index] > 0:  # torch's Adam has no state before its first step
            return
        step = float(self.steps[index])
        for p, m, v in zip(params, exp_avg.split(sizes), exp_avg_sq.split(sizes), strict=True):
            # torch's scalar step tensor (float32 unless the default dtype is float64)
            optimizer.state[p] = {"step": th.tensor(step, dtype=th.float64 if th.get_default_dtype() == th.float64
                                                    else th.float32),
                                  "exp_avg": m.view_as(p).to(p.device).clone(),
                                  "exp_avg_sq": v.view_as(p).to(p.device).clone()}
