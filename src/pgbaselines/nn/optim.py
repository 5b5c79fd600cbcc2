"""Per-seed gradient-norm clipping and Adam over parameters stacked on a leading seed axis (K, …),
in practice the one (K, P) leaf of ``stacked.FlatParameters``.

Both reproduce, seed by seed, what one model's training does: ``clip_grad_norm_`` of its
parameters (SB3's PPO, ``max_grad_norm``) and a ``torch.optim.Adam`` step (the engine's PPO
update, Stein's φ, Q-Prop's Q_w). A seed that is not ``active`` (its ``target_kl`` stop has fired,
or it has failed: ``engine.faults``) is left exactly as it is: no step, no moment update, its step
count unchanged. While the active seeds have taken the same number of steps (always, when every
seed steps), they step with torch Adam's own in-place operations and the inactive rows are put
back afterwards, so an active seed's numbers are those of its own torch Adam and do not depend on
whether another seed of its group is active.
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


def _scalar_dtype() -> th.dtype:
    """The dtype of torch Adam's ``step`` tensor (``torch.optim.optimizer._get_scalar_dtype``)."""
    return th.float64 if th.get_default_dtype() == th.float64 else th.float32


def _adam_settings(optimizer: th.optim.Optimizer) -> tuple[float, tuple[float, float], float]:
    """(lr, betas, eps) of a torch Adam with one parameter group and no weight decay, AMSGrad or
    maximize, the Adam a stacked Adam reproduces; anything else is refused."""
    plain = {"weight_decay": 0, "amsgrad": False, "maximize": False}
    if len(optimizer.param_groups) != 1:
        raise ValueError("a stacked Adam reproduces an Adam with one parameter group only")
    group = optimizer.param_groups[0]
    if any(group.get(key, value) != value for key, value in plain.items()):
        raise ValueError(f"a stacked Adam reproduces Adam with {plain} only")
    beta1, beta2 = (float(b) for b in group["betas"])
    return float(group["lr"]), (beta1, beta2), float(group["eps"])


class StackedAdam:
    """Adam with one state per seed over parameters stacked on dim 0: row i of ``exp_avg[j]`` /
    ``exp_avg_sq[j]`` and ``steps[i]`` are seed i's moments of parameter j and its step count.

    ``step`` is torch's single-tensor Adam (``torch.optim.adam._single_tensor_adam``, no weight
    decay, AMSGrad or maximize) written out: the same in-place operations in the same order on
    the stacked tensors, so each seed's own torch Adam's numbers, without ``Optimizer.step``'s
    per-call bookkeeping, which outweighs the arithmetic of a step on one small tensor."""

    def __init__(self, params: Sequence[th.Tensor], lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-5) -> None:
        self.params = list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        self.k = self.params[0].shape[0]
        self.steps = th.zeros(self.k, dtype=th.float64)
        self.exp_avg = [th.zeros_like(p).detach() for p in self.params]
        self.exp_avg_sq = [th.zeros_like(p).detach() for p in self.params]

    @classmethod
    def resuming(cls, params: Sequence[th.Tensor], optimizers: Sequence[th.optim.Optimizer]) -> StackedAdam:
        """A stacked Adam that goes on from the seeds' own torch Adams (``optimizers[i]`` over seed
        i's parameters, in the order of its row of ``params``; all fresh, or all with state): their
        learning rate, betas, eps, step counts and moments."""
        settings = _adam_settings(optimizers[0])
        if any(_adam_settings(opt) != settings for opt in optimizers):
            raise ValueError("the seeds' optimisers must share their learning rate, betas and eps")
        lr, betas, eps = settings
        adam = cls(params, lr, betas, eps)
        states = [[opt.state.get(p) for p in opt.param_groups[0]["params"]] for opt in optimizers]
        filled = [all(s for s in seed) for seed in states]
        if any(filled) and not all(filled):
            raise ValueError("the seeds' optimisers must all be fresh or all have state")
        if all(filled):
            adam.steps = th.tensor([float(seed[0]["step"]) for seed in states], dtype=th.float64)
            adam.exp_avg = adam._stacked_moments(states, "exp_avg")
            adam.exp_avg_sq = adam._stacked_moments(states, "exp_avg_sq")
        return adam

    def _stacked_moments(self, states: Sequence[Sequence[dict]], key: str) -> list[th.Tensor]:
        """The seeds' moments ``key`` (each seed's per-parameter state) laid out as ``params``."""
        rows = th.stack([th.cat([state[key].reshape(-1) for state in seed]) for seed in states])
        sizes = [p[0].numel() for p in self.params]
        parts = th.split(rows.to(self.params[0].device), sizes, dim=1)
        return [part.reshape(p.shape).clone() for part, p in zip(parts, self.params, strict=True)]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @th.no_grad()
    def step(self, active: th.Tensor | None = None) -> None:
        """One Adam step on the parameters' gradients for the seeds where ``active`` (K,) is true
        (every seed if None). A parameter without a gradient is left alone; without any, no step."""
        if all(p.grad is None for p in self.params):
            return
        mask = th.ones(self.k, dtype=th.bool) if active is None else active
        steps = self.steps + mask.to(self.steps.dtype)
        taken = steps[mask]
        in_step = taken.numel() > 0 and bool((taken == taken[0]).all())
        idle = (~mask).nonzero().flatten()
        for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True):
            if p.grad is None:
                continue
            if in_step:
                self._step_in_place(p, m, v, float(taken[0]), idle)
            else:
                self._step_masked(p, m, v, mask, steps)
        self.steps = steps

    def _step_in_place(self, p: th.Tensor, m: th.Tensor, v: th.Tensor, step: float, idle: th.Tensor) -> None:
        """The active seeds have all taken ``step`` steps: one step size for them, torch Adam's own
        in-place operations on every row, and the ``idle`` rows restored."""
        beta1, beta2 = self.betas
        g = p.grad
        kept = [t[idle].clone() for t in (p, m, v)] if idle.numel() else []
        m.lerp_(g, 1.0 - beta1)
        v.mul_(beta2).addcmul_(g, g, value=1.0 - beta2)
        denom = (v.sqrt() / ((1.0 - beta2**step) ** 0.5)).add_(self.eps)
        p.addcdiv_(m, denom, value=-self.lr / (1.0 - beta1**step))
        for t, rows in zip((p, m, v), kept, strict=False):
            t[idle] = rows

    def _step_masked(self, p: th.Tensor, m: th.Tensor, v: th.Tensor, active: th.Tensor, steps: th.Tensor) -> None:
        """The active seeds' step counts differ: each seed's own step size, the update kept where
        ``active``."""
        beta1, beta2 = self.betas
        g = p.grad
        shape = (self.k, *([1] * (p.dim() - 1)))
        bias1 = 1.0 - beta1 ** steps.clamp(min=1.0)
        bias2 = 1.0 - beta2 ** steps.clamp(min=1.0)
        step_size = (self.lr / bias1).to(p.dtype).view(shape)
        bias2_sqrt = bias2.sqrt().to(p.dtype).view(shape)
        mask = active.view(shape)
        new_m = m.lerp(g, 1.0 - beta1)
        new_v = v * beta2 + (1.0 - beta2) * g * g
        denom = new_v.sqrt() / bias2_sqrt + self.eps
        new_p = p - step_size * (new_m / denom)
        m.copy_(th.where(mask, new_m, m))
        v.copy_(th.where(mask, new_v, v))
        p.copy_(th.where(mask, new_p, p))

    @th.no_grad()
    def write_seed_state(self, index: int, optimizer: th.optim.Optimizer) -> None:
        """Seed ``index``'s Adam state into ``optimizer``, a torch Adam over that seed's own
        parameters in the order of its row (what gets saved: SB3's ``policy.optimizer``, a
        baseline network's optimiser): the learning rate, and the step count and moments, or no
        state before the seed's first step (as a fresh torch Adam)."""
        params = [p for group in optimizer.param_groups for p in group["params"]]
        sizes = [p.numel() for p in params]
        exp_avg = th.cat([m[index].reshape(-1) for m in self.exp_avg])
        exp_avg_sq = th.cat([v[index].reshape(-1) for v in self.exp_avg_sq])
        if sum(sizes) != exp_avg.numel():
            raise ValueError(f"the optimizer holds {sum(sizes)} parameters, seed {index} has {exp_avg.numel()}")
        for group in optimizer.param_groups:
            group["lr"] = self.lr
        if not self.steps[index] > 0:
            for p in params:
                optimizer.state.pop(p, None)
            return
        step = float(self.steps[index])
        for p, m, v in zip(params, exp_avg.split(sizes), exp_avg_sq.split(sizes), strict=True):
            optimizer.state[p] = {"step": th.tensor(step, dtype=_scalar_dtype()),
                                  "exp_avg": m.view_as(p).to(p.device).clone(),
                                  "exp_avg_sq": v.view_as(p).to(p.device).clone()}
