"""Per-iteration metrics of a trial: episode outcomes, advantage spread, gradient variance.

Definitions (all per PPO iteration = one rollout of ``n_steps × n_envs`` env steps):

- **outcome rates**: fractions of the episodes that *ended* during the rollout whose final
  ``info`` says ``is_success`` / ``is_trap`` / ``is_collision`` / ``is_timeout`` (or was cut by
  the time limit), counted by ``pgbaselines.envs.outcomes.outcome_rates`` (NaN when no episode
  ended); ``episodes`` counts them; return and length come from SB3's ``Monitor``
  ``info["episode"]``.
- **advantage spread** (paper Fig. 5): statistics of the raw advantages A_t the policy is
  updated with, *before* PPO's per-minibatch normalisation: mean, std, p5, p25, p50, p75, p95
  and the fraction > 0.
- **policy-gradient variance**: let g_i be the gradient of minibatch i's actor loss (the loss
  the baseline returns) with respect to the actor's parameters (policy MLP, action head and
  log-std; not the critic), taken in the first epoch just before minibatch i's optimiser step,
  for the M minibatches of that epoch. ``pg/variance`` = tr Cov(g) = Σ_i ‖g_i − ḡ‖² / (M − 1);
  ``pg/mean_norm_sq`` = ‖ḡ‖²; ``pg/snr`` = ‖ḡ‖² / tr Cov(g). Larger minibatches give smaller
  variance, so compare baselines at equal ``batch_size`` only.
- **value against return** (``value_gap/<label>``, label = goal, trap, collision, timeout): over
  the last ``VALUE_GAP_STEPS`` steps t of every episode that ended with that outcome during the
  rollout, the mean of V(s_t) − G_t, with V the value the baseline's advantage compares returns
  with (``Baseline.value_estimates``: V^π, or V_oc for OC) and G_t = Σ_{k≥t} γ^{k−t} r_k the
  discounted return-to-go within the episode (the env's own rewards, no bootstrap at a time
  limit: what that episode got). ``_value`` and ``_return`` are the two means, ``_episodes`` the
  count. Steps of an episode before the rollout started are not in it (at most the first
  ``VALUE_GAP_STEPS − 1`` steps of a rollout lose some). A value that knows where the episode
  ends has a gap near 0; an optimistic one before collisions a large positive gap.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import explained_variance

from pgbaselines.baselines.batch import Rollout
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, ended_as, outcome_rates

_PERCENTILES = (5, 25, 50, 75, 95)
VALUE_GAP_STEPS = 20  # the last steps of an episode the value-against-return gap averages over


def episode_label(info: dict[str, Any]) -> str:
    """The outcome label of an ended episode's final info (the first of ``EPISODE_OUTCOMES`` its
    flags say), "" when it says none."""
    flags = ended_as(info)
    return next((o.label for o in EPISODE_OUTCOMES if flags[o.name]), "")


def value_return_gaps(rollout: Rollout, values: Any, window: int = VALUE_GAP_STEPS) -> dict[str, float]:
    """``value_gap/<label>`` and its parts per outcome label (module docstring); NaN for a label
    no episode of the rollout ended with."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape != rollout.rewards.shape:
        raise ValueError(f"value estimates of shape {v.shape}, expected {rollout.rewards.shape}")
    rewards = np.asarray(rollout.rewards_at_truncation(None), dtype=np.float64)
    starts = np.asarray(rollout.episode_starts)
    gamma = float(rollout.gamma)
    acc = {o.label: [0.0, 0.0, 0, 0] for o in EPISODE_OUTCOMES}  # Σ V, Σ G, steps, episodes
    for (step, env), label in rollout.episode_ends.items():
        if label not in acc:
            continue
        part = acc[label]
        g = 0.0
        for t in range(step, max(step - window, -1), -1):
            g = rewards[t, env] + gamma * g
            part[0] += v[t, env]
            part[1] += g
            part[2] += 1
            if starts[t, env]:  # t is the episode's first step
                break
        part[3] += 1
    out: dict[str, float] = {}
    for label, (sv, sg, n, episodes) in acc.items():
        out[f"value_gap/{label}"] = (sv - sg) / n if n else float("nan")
        out[f"value_gap/{label}_value"] = sv / n if n else float("nan")
        out[f"value_gap/{label}_return"] = sg / n if n else float("nan")
        out[f"value_gap/{label}_episodes"] = float(episodes)
    return out


def advantage_spread(advantages: np.ndarray) -> dict[str, float]:
    """Spread of raw advantages: mean, std, p5..p95, fraction > 0."""
    a = np.asarray(advantages, dtype=np.float64).ravel()
    stats = {"mean": float(a.mean()), "std": float(a.std())}
    for q, v in zip(_PERCENTILES, np.percentile(a, _PERCENTILES), strict=True):
        stats[f"p{q}"] = float(v)
    stats["frac_positive"] = float(np.mean(a > 0))
    return stats


def advantage_metrics(advantages: np.ndarray, returns: np.ndarray) -> dict[str, float]:
    """The advantage spread (``advantage/<stat>``) and the explained variance of the effective
    baseline b = G^λ − A against the critic's returns G^λ (for vpi: V^π itself)."""
    metrics = {f"advantage/{k}": v for k, v in advantage_spread(advantages).items()}
    effective_baseline = (returns - advantages).flatten()
    metrics["baseline/explained_variance"] = float(explained_variance(effective_baseline, returns.flatten()))
    return metrics


def policy_gradient_variance(gradients: list[th.Tensor]) -> dict[str, float]:
    """tr Cov of minibatch gradient vectors (see the module docstring); NaN for M < 2."""
    if len(gradients) < 2:
        return {"pg/variance": float("nan"), "pg/mean_norm_sq": float("nan"), "pg/snr": float("nan")}
    g = th.stack(gradients).double()
    mean = g.mean(dim=0)
    variance = float(((g - mean) ** 2).sum(dim=1).sum() / (g.shape[0] - 1))
    mean_sq = float((mean**2).sum())
    snr = mean_sq / variance if variance else float("nan")
    return {"pg/variance": variance, "pg/mean_norm_sq": mean_sq, "pg/snr": snr}


def summarize_outcomes(infos: list[dict[str, Any]]) -> dict[str, float]:
    """Outcome rates, mean return and length of the final infos of ended episodes."""
    out: dict[str, float] = {"rollout/episodes": float(len(infos))}
    rates = outcome_rates(infos)
    for o in EPISODE_OUTCOMES:
        out[f"rollout/outcome_{o.rate_column}"] = rates[o.name]
    returns = [info["episode"]["r"] for info in infos if "episode" in info]
    lengths = [info["episode"]["l"] for info in infos if "episode" in info]
    out["rollout/episode_return"] = float(np.mean(returns)) if returns else float("nan")
    out["rollout/episode_length"] = float(np.mean(lengths)) if lengths else float("nan")
    return out


class EpisodeOutcomeCallback(BaseCallback):
    """Collects the final ``info`` of every episode that ends during a rollout, and per rollout
    the outcome label of each at its (buffer step, env) (``Rollout.episode_ends``)."""

    def __init__(self) -> None:
        super().__init__()
        self._ended: list[dict[str, Any]] = []
        self.ends: dict[tuple[int, int], str] = {}

    def _on_rollout_start(self) -> None:
        self.ends = {}

    def _on_step(self) -> bool:
        step = int(self.model.rollout_buffer.pos)  # the buffer row this step is stored in next
        for env, (done, info) in enumerate(zip(self.locals["dones"], self.locals["infos"], strict=True)):
            if done:
                self._ended.append(dict(info))  # a shallow copy, kept until the iteration's summary
                self.ends[(step, env)] = episode_label(info)
        return True

    def pop_iteration(self) -> dict[str, float]:
        summary = summarize_outcomes(self._ended)
        self._ended = []
        return summary
