"""Shared pieces of the action-dependent baselines (``stein``, ``qprop``).

- ``StateActionMLP``: the one network architecture both papers use for φ(s, a) (Liu et al.
  2018) and Q_w(s, a) (Gu et al. 2017): s → Linear(100) → ReLU → [·, a] → Linear(100) → ReLU →
  Linear(1), the action entering at the second layer (the DDPG critic layout of Lillicrap et
  al. 2016). With ``act_dim = 0`` it is a state-only network (Stein ``state_only``).
- ``frozen_call`` / ``action_gradient``: evaluate such a network with its parameters cut from
  the graph (gradient flows to the inputs only) and take ∇_a of it.
- Diagonal-Gaussian helpers (the SB3 ``DiagGaussianDistribution`` parameters, ξ, the score
  function in closed form, KL) and the batch statistics every baseline reports.

Everything here is a pure function of its tensor arguments, used by the seed groups of
``stein`` and ``qprop`` (each the one form of its method, for K seeds).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from torch import nn
from torch.func import functional_call


class StateActionMLP(nn.Module):
    """f(s, a) = m + s_out · (w₃ᵀ ReLU(W₂ [ReLU(W₁ s + b₁), a] + b₂) + b₃), a scalar per sample.

    The output layer starts at zero, so f ≡ m = 0 before any fit: an unfitted Stein φ leaves the
    advantage untouched (the ``vpi`` estimator) and an unfitted Q_w gives Ā = 0.
    ``(m, s_out)`` = (``out_mean``, ``out_std``) is an output affine map (buffers, saved with the
    network) that ``set_output_stats`` moves without changing the function (Pop-Art, van Hasselt
    et al. 2016): the targets can be thousands (sparse +1000 rewards) while Adam moves the raw
    output by about the learning rate per step. Q_w does not use it (its targets are bootstrapped;
    ``reward_scale`` is Q-Prop's knob).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (100, 100)) -> None:
        super().__init__()
        if len(hidden_sizes) != 2:
            raise ValueError(f"hidden_sizes must be two layer widths, got {tuple(hidden_sizes)}")
        h1, h2 = (int(h) for h in hidden_sizes)
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.layer1 = nn.Linear(self.obs_dim, h1)
        self.layer2 = nn.Linear(h1 + self.act_dim, h2)
        self.out = nn.Linear(h2, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("out_mean", th.zeros(()))
        self.register_buffer("out_std", th.ones(()))

    def forward(self, obs: th.Tensor, actions: th.Tensor | None = None) -> th.Tensor:
        hidden = th.relu(self.layer1(obs))
        if self.act_dim:
            if actions is None:
                raise ValueError("this network takes the action as input")
            hidden = th.cat([hidden, actions], dim=-1)
        raw = self.out(th.relu(self.layer2(hidden))).squeeze(-1)
        return self.out_mean + self.out_std * raw

    @th.no_grad()
    def set_output_stats(self, mean: float, std: float) -> None:
        """Move (m, s_out) to (mean, std) and rescale the output layer so f is unchanged (Pop-Art).
        The first call on a fresh network (zero output layer, default (0, 1)) sets the map
        outright instead, so the fit starts from f ≡ mean rather than having to learn it."""
        std = max(float(std), 1e-6)
        old_mean, old_std = float(self.out_mean), float(self.out_std)
        fresh = old_mean == 0.0 and old_std == 1.0 and not self.out.weight.any() and not self.out.bias.any()
        if not fresh:
            self.out.weight.mul_(old_std / std)
            self.out.bias.copy_((old_std * self.out.bias + old_mean - mean) / std)
        self.out_mean.fill_(mean)
        self.out_std.fill_(std)


def make_network(obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], seed: int) -> StateActionMLP:
    """A ``StateActionMLP`` initialised from its own seed, leaving torch's global RNG untouched
    (so adding a baseline does not change the policy's action samples)."""
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        return StateActionMLP(obs_dim, act_dim, hidden_sizes)


def network_parameters(obs_dim: int, act_dim: int, hidden_sizes: Sequence[int]) -> int:
    """Weights of the ``StateActionMLP`` ``make_network`` builds for these sizes (counted on one
    built on the side, so the count is exact whatever the layout)."""
    with th.random.fork_rng(devices=[]):
        return sum(p.numel() for p in StateActionMLP(obs_dim, act_dim, hidden_sizes).parameters())


def frozen_call(net: Any, obs: th.Tensor, actions: th.Tensor | None = None) -> th.Tensor:
    """``net(obs, actions)`` with the parameters detached: gradients reach the inputs (μ_θ, σ_θ)
    but never the network, so a frozen φ / Q_w term can sit in the policy loss. A stacked
    network's ``frozen`` (not a module) is called as it is."""
    if not isinstance(net, nn.Module):
        return net(obs, actions)
    params = {name: p.detach() for name, p in net.named_parameters()}
    return functional_call(net, params, (obs, actions))


def action_gradient(
    net: Any, obs: th.Tensor, actions: th.Tensor, create_graph: bool = False
) -> tuple[th.Tensor, th.Tensor]:
    """(f(s, a), ∇_a f(s, a)) per sample (``net``: a module or a stacked network's callable).
    The samples are independent, so ∇_a Σ_i f(s_i, a_i) stacks the per-sample gradients.
    ``create_graph`` keeps the graph (minvar's objective differentiates ∇_a φ with respect to φ's
    parameters)."""
    with th.enable_grad():
        a = actions.detach().requires_grad_(True)
        values = net(obs.detach(), a)
        (grad,) = th.autograd.grad(values.sum(), a, create_graph=create_graph)
    return values, grad


# ---- layout helpers ------------------------------------------------------------------------------
def unflatten(flat: th.Tensor | np.ndarray, n_steps: int, n_envs: int) -> np.ndarray:
    """Inverse of ``Rollout.flatten`` for per-sample scalars: (n_envs·n_steps,) → (n_steps, n_envs)."""
    a = flat.detach().cpu().numpy() if isinstance(flat, th.Tensor) else np.asarray(flat)
    return np.ascontiguousarray(a.reshape(n_envs, n_steps).swapaxes(0, 1)).astype(np.float32)


# ---- diagonal Gaussian ---------------------------------------------------------------------------
def gaussian_params(distribution: Any) -> tuple[th.Tensor, th.Tensor]:
    """(μ, σ) of an SB3 ``DiagGaussianDistribution`` (its ``.distribution`` is a torch Normal;
    both keep their graph to the policy)."""
    normal = distribution.distribution
    return normal.mean, normal.stddev


def standardized_noise(actions: th.Tensor, mu: th.Tensor, sigma: th.Tensor) -> th.Tensor:
    """ξ = (a − μ)/σ, the noise that produced a = μ + σ ξ."""
    return (actions - mu) / sigma


def gaussian_score(actions: th.Tensor, mu: th.Tensor, sigma: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """Closed-form score of N(μ, diag σ²): (∂ log π/∂μ, ∂ log π/∂σ²) = (ξ/σ, (ξ² − 1)/(2σ²))."""
    xi = standardized_noise(actions, mu, sigma)
    return xi / sigma, (xi**2 - 1.0) / (2.0 * sigma**2)


def gaussian_kl(mu_old: th.Tensor, sigma_old: th.Tensor, mu: th.Tensor, sigma: th.Tensor) -> th.Tensor:
    """KL(N(μ_old, σ_old²) ‖ N(μ, σ²)) per sample, summed over action dims:
    Σ_j log(σ_j/σ_old,j) + (σ_old,j² + (μ_old,j − μ_j)²)/(2σ_j²) − ½."""
    kl = th.log(sigma / sigma_old) + (sigma_old**2 + (mu_old - mu) ** 2) / (2.0 * sigma**2) - 0.5
    return kl.sum(dim=-1)


def target_std(adv: th.Tensor, dim: int | None = None) -> th.Tensor:
    """The std of a batch's advantages (over ``dim``, all samples when None), at least 1e-6:
    the factor between Stein's φ units and Â's with ``target_scale = "batch"``."""
    std = adv.std() if dim is None else adv.std(dim=dim)
    return std.clamp(min=1e-6)


def derive_seed(seed: int | None, tag: str) -> int:
    """A seed for a baseline's own networks / noise, distinct from (but fixed by) the trial seed."""
    entropy = None if seed is None else [int(seed) & 0xFFFFFFFF, zlib.crc32(tag.encode())]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0] & 0x7FFFFFFF)


# ---- diagnostics -------------------------------------------------------------------------------------
def control_variate_stats(adv: th.Tensor, cv: th.Tensor, corrected: th.Tensor, name: str) -> dict[str, float]:
    """``cov_adv_<name>`` = Cov(Â, cv), ``corr_adv_<name>`` = corr(Â, cv) and ``var_ratio`` =
    Var(corrected)/Var(Â) over a batch (population moments; NaN when a variance is 0)."""
    a, c, k = (x.detach().double().flatten() for x in (adv, cv, corrected))
    var_a, var_c = float(a.var(unbiased=False)), float(c.var(unbiased=False))
    cov = float(((a - a.mean()) * (c - c.mean())).mean())
    denom = (var_a * var_c) ** 0.5
    return {
        f"cov_adv_{name}": cov,
        f"corr_adv_{name}": cov / denom if denom > 0 else float("nan"),
        "var_ratio": float(k.var(unbiased=False)) / var_a if var_a > 0 else float("nan"),
    }
