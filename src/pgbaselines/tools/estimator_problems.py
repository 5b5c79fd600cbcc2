"""The estimator check's problems: one step, s ~ N(0, I₂), a ~ π_θ(·|s) = N(W s + b, diag σ²),
θ = (W, b, log σ), and the true ∇J computed without any estimator.

Reward, with u the action the env executes (u = a, or clip(a, −1, 1) on a bounded problem)::

    r(s, a) = g(s) · (−‖u − K s‖²) + c(s) + ε,   c(s) = 4 sin(2 s₀) + 2 s₁² + 3 s₀ − s₁,

g(s) = exp(κ s₀) the state-dependent reward scale (κ = 0: constant; lognormal for κ > 0, so the
advantages are heavy-tailed) and ε Student-t reward noise (heavy-tailed, mean 0). Per action
dimension the inner expectation m_j(s) = E_a[(u_j − k_j)²] is closed form: (μ_j − k_j)² + σ_j²
unclipped; clipped at ±1, with α = (−1 − μ)/σ, β = (1 − μ)/σ, ΔΦ = Φ(β) − Φ(α),
E[u] = −Φ(α) + 1 − Φ(β) + μ ΔΦ + σ (φ(α) − φ(β)) and
E[u²] = Φ(α) + 1 − Φ(β) + (μ² + σ²) ΔΦ + 2μσ (φ(α) − φ(β)) + σ² (α φ(α) − β φ(β)).
V(s) = −g(s) Σ_j m_j(s) + c(s), and J(θ) = E_s V(s) by Gauss–Hermite quadrature over s (80
nodes per dimension, float64); ∇J is autograd's gradient of that J. A test checks J, V and ∇J
against Monte Carlo (the pathwise gradient of r(s, clip(μ_θ(s) + σ_θ ξ)), which needs neither
the closed form nor any estimator).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch as th

W0 = np.array([[0.3, -0.2], [0.1, 0.4]])
K0 = np.array([[1.0, 0.5], [-0.5, 1.0]])
QUADRATURE_NODES = 80


@dataclass(frozen=True)
class Problem:
    """One problem of the check (module docstring)."""

    name: str
    summary: str
    bounded: bool  # the env executes clip(a, −1, 1)
    kappa: float  # g(s) = exp(κ s₀)
    noise_df: float  # Student-t degrees of freedom of ε; 0 = no noise
    bias: np.ndarray = field(default_factory=lambda: np.array([0.2, -0.3]))
    sigma: np.ndarray = field(default_factory=lambda: np.array([0.5, 0.7]))

    def scale(self, s: np.ndarray) -> np.ndarray:
        return np.exp(self.kappa * s[:, 0])

    def executed(self, a: np.ndarray) -> np.ndarray:
        return np.clip(a, -1.0, 1.0) if self.bounded else a

    def reward(self, s: np.ndarray, a: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        r = -self.scale(s) * ((self.executed(a) - s @ K0.T) ** 2).sum(axis=1) + state_term(s)
        if self.noise_df and rng is not None:
            r = r + rng.standard_t(self.noise_df, size=len(s))
        return r

    def mean(self, s: np.ndarray) -> np.ndarray:
        return s @ W0.T + self.bias

    def value(self, s: np.ndarray) -> np.ndarray:
        """V(s) = E[r | s] at θ_old, closed form."""
        with th.no_grad():
            return _value(self, th.as_tensor(s, dtype=th.float64), *_theta(self)).numpy()

    def objective(self, w: th.Tensor, b: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        """J(θ) by quadrature over s (float64, differentiable in θ)."""
        s, weights = _quadrature()
        return (weights * _value(self, s, w, b, log_std)).sum()

    def true_gradient(self) -> np.ndarray:
        """∇J at θ_old in the order (W row-major, b, log σ)."""
        params = [p.requires_grad_(True) for p in _theta(self)]
        grads = th.autograd.grad(self.objective(*params), params)
        return th.cat([g.flatten() for g in grads]).numpy()

    def outside_share(self, n: int = 200_000, seed: int = 0) -> tuple[float, float]:
        """The shares of sampled actions and of policy means μ(s) with a component outside
        [−1, 1] (0 for an unbounded problem)."""
        if not self.bounded:
            return 0.0, 0.0
        rng = np.random.default_rng(seed)
        s = rng.standard_normal((n, 2))
        mu = self.mean(s)
        a = mu + self.sigma * rng.standard_normal((n, 2))
        return float((np.abs(a) > 1.0).any(axis=1).mean()), float((np.abs(mu) > 1.0).any(axis=1).mean())


def state_term(s: np.ndarray | th.Tensor) -> np.ndarray | th.Tensor:
    """c(s) = 4 sin(2 s₀) + 2 s₁² + 3 s₀ − s₁ (E c(s) = 2)."""
    sin = th.sin if isinstance(s, th.Tensor) else np.sin
    return 4 * sin(2 * s[:, 0]) + 2 * s[:, 1] ** 2 + 3 * s[:, 0] - s[:, 1]


def _theta(problem: Problem) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    return (th.tensor(W0, dtype=th.float64), th.tensor(problem.bias, dtype=th.float64),
            th.tensor(np.log(problem.sigma), dtype=th.float64))


def _quadrature() -> tuple[th.Tensor, th.Tensor]:
    """Nodes (n², 2) and weights (n²,) of E over s ~ N(0, I₂) (probabilists' Gauss–Hermite)."""
    x, w = np.polynomial.hermite_e.hermegauss(QUADRATURE_NODES)
    w = w / w.sum()
    s = np.stack(np.meshgrid(x, x, indexing="ij"), axis=-1).reshape(-1, 2)
    return th.as_tensor(s), th.as_tensor(np.outer(w, w).reshape(-1))


def _value(problem: Problem, s: th.Tensor, w: th.Tensor, b: th.Tensor, log_std: th.Tensor) -> th.Tensor:
    mu = s @ w.T + b
    sigma = log_std.exp().expand_as(mu)
    k = s @ th.as_tensor(K0).T
    if problem.bounded:
        normal = th.distributions.Normal(0.0, 1.0)
        alpha, beta = (-1.0 - mu) / sigma, (1.0 - mu) / sigma
        cdf_a, cdf_b = normal.cdf(alpha), normal.cdf(beta)
        pdf_a, pdf_b = normal.log_prob(alpha).exp(), normal.log_prob(beta).exp()
        inside = cdf_b - cdf_a
        tails = cdf_a + 1.0 - cdf_b
        first = -cdf_a + 1.0 - cdf_b + mu * inside + sigma * (pdf_a - pdf_b)
        second = (tails + (mu**2 + sigma**2) * inside + 2 * mu * sigma * (pdf_a - pdf_b)
                  + sigma**2 * (alpha * pdf_a - beta * pdf_b))
        moments = second - 2 * k * first + k**2
    else:
        moments = (mu - k) ** 2 + sigma**2
    return -th.exp(problem.kappa * s[:, 0]) * moments.sum(dim=1) + state_term(s)


PROBLEMS: dict[str, Problem] = {p.name: p for p in (
    Problem("smooth", "unbounded actions, constant reward scale", bounded=False, kappa=0.0, noise_df=0.0),
    Problem("clipped", "actions clipped at ±1 (the policy mean too, in a fifth of the states), reward scale "
            "exp(0.5 s₀)", bounded=True, kappa=0.5, noise_df=0.0, bias=np.array([0.6, -0.5]),
            sigma=np.array([0.6, 0.8])),
    Problem("heavy-tailed", "actions clipped at ±1, lognormal reward scale exp(0.6 s₀), Student-t(3) reward noise",
            bounded=True, kappa=0.6, noise_df=3.0, bias=np.array([0.3, -0.3]), sigma=np.array([0.6, 0.8])),
)}


def critic(problem: Problem) -> Callable[[np.ndarray], np.ndarray]:
    """V̂(s) = V(s) + g(s) (sin(3 s₀) − 0.5 s₁): the critic's stand-in, with a smooth
    state-dependent error that scales with the reward (any state function leaves every
    estimator's expectation as it is; a least-squares V̂ extrapolates wildly into the tails of a
    lognormal reward scale)."""

    def v_hat(s: np.ndarray) -> np.ndarray:
        return problem.value(s) + problem.scale(s) * (np.sin(3 * s[:, 0]) - 0.5 * s[:, 1])

    return v_hat
