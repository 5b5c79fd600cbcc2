"""``oc-shaping``: potential-based reward shaping with Φ = V_oc (an extension, not the paper's).

Ng, Harada & Russell (1999, "Policy invariance under reward transformations") show that adding
F(s, s′) = γ Φ(s′) − Φ(s) to every reward leaves the optimal policies of an MDP unchanged, for
any potential Φ of the states, provided Φ = 0 at absorbing (terminal) states. Here Φ = V_oc, so
the OC information enters as the shaped reward the critic and the advantage see, not as a
baseline:

    r′_t = r_t + γ Φ(s_{t+1}) − Φ(s_t),     Φ(s_{t+1}) = 0 if the episode terminated at t,

and the advantage is GAE(γ, λ) of the learned critic V^π over r′ (λ = PPO's), the critic
regressing on the shaped TD(λ) returns (``critic_returns``), so it learns V^π − Φ. Episode
returns, success and outcome rates stay the env's own: the suite records them from the env's
``info`` (SB3's ``Monitor`` and the evaluation episodes), never from the rollout buffer, which is
where the shaping happens.

Ends of episodes:

- a *termination* (goal, collision, trap, turnover) is absorbing: Φ(s_T) = 0, as the theorem
  requires (V_oc's terminal head would give r(s_T) there, counting the terminal reward twice);
- a *time-limit truncation* is not an end of the task but of the episode: the suite treats it
  as such for every baseline (SB3 bootstraps γ V^π(s_T) on it), so here the shaped reward keeps
  γ Φ(s_T) of the true final state, plus SB3's γ V^π(s_T) of the critic (which estimates the
  shaped value). The shaped return then telescopes exactly as in the infinite-horizon MDP that
  bootstrapping approximates, γ (Φ(s_T) + V^π(s_T)) ≈ γ V(s_T), and the optimal policy is
  unchanged. Dropping Φ(s_T) there would instead add the state-dependent −γ Φ(s_T) to the
  time-limit step, a reward for timing out in low-V_oc states.
- the rollout's last step, when the episode goes on, uses Φ of ``last_observations``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from pgbaselines.baselines.base import Rollout, compute_gae
from pgbaselines.baselines.oc.baseline import VocBaseline, VocConfig
from pgbaselines.baselines.registry import register_baseline

__all__ = ["OCShapingBaseline", "OCShapingConfig", "shaped_rewards"]


@dataclass(frozen=True)
class OCShapingConfig(VocConfig):
    """Config of ``oc-shaping``: the shared V_oc keys only (λ and γ are PPO's)."""


def shaped_rewards(rollout: Rollout, phi: Any) -> tuple[np.ndarray, np.ndarray]:
    """(r′, F): the rollout's rewards plus F = γ Φ(s′) − Φ(s), and F itself, both (n_steps,
    n_envs) float32. ``phi`` maps observations (..., obs_dim) to potentials (...). Φ(s′) is 0
    after a termination and Φ(true final observation) after a time-limit truncation (module
    doc); SB3's γ V^π bootstrap at a truncation stays in r."""
    n_steps = rollout.n_steps
    phi_s = np.asarray(phi(rollout.observations), dtype=np.float64).reshape(rollout.rewards.shape)
    phi_next = np.zeros_like(phi_s)
    # the next state within the rollout, where the episode goes on (episode_starts[t+1] = 0)
    phi_next[:-1] = phi_s[1:] * (1.0 - np.asarray(rollout.episode_starts[1:], dtype=np.float64))
    last = np.asarray(phi(rollout.last_observations), dtype=np.float64).reshape(-1)
    phi_next[n_steps - 1] = last * (1.0 - np.asarray(rollout.last_dones, dtype=np.float64))
    if rollout.truncations:  # a time limit ended these episodes: Φ of their true final state
        keys = list(rollout.truncations)
        finals = np.stack([rollout.truncations[k].observation for k in keys])
        for (step, env), value in zip(keys, np.asarray(phi(finals), dtype=np.float64).reshape(-1), strict=True):
            phi_next[step, env] = value
    shaping = rollout.gamma * phi_next - phi_s
    return (np.asarray(rollout.rewards, dtype=np.float64) + shaping).astype(np.float32), shaping.astype(np.float32)


@register_baseline("oc-shaping")
class OCShapingBaseline(VocBaseline):
    summary = "extension: potential-based reward shaping Φ = V_oc (Ng et al. 1999), GAE on the learned critic"
    Config = OCShapingConfig
    config: OCShapingConfig
    diagnostics: ClassVar[Mapping[str, str]] = {
        "v_oc_mean": "Φ = V_oc mean", "v_oc_std": "Φ = V_oc std",
        "shaping_mean": "mean shaping term γΦ(s′) − Φ(s) per step",
    }

    def __init__(self, config: Any = None) -> None:
        super().__init__(config)
        self._targets: np.ndarray | None = None

    def advantages(self, rollout: Rollout) -> np.ndarray:
        """GAE(γ, λ) of the critic over the shaped rewards; keeps the critic's targets G^λ′ = A′ + V^π."""
        self._v_oc(rollout.observations)  # the Φ diagnostics of the rollout's states
        rewards, shaping = shaped_rewards(rollout, self._ensure_value())
        self._diag["shaping_mean"] = float(shaping.mean())
        adv = compute_gae(rewards, np.asarray(rollout.values, dtype=np.float32), rollout.episode_starts,
                          np.asarray(rollout.last_values, dtype=np.float32), rollout.last_dones, rollout.gamma,
                          rollout.gae_lambda)
        self._targets = (adv + np.asarray(rollout.values, dtype=np.float32)).astype(np.float32)
        return adv

    def critic_returns(self, rollout: Rollout) -> np.ndarray | None:
        """The shaped TD(λ) returns of this iteration's ``advantages`` call."""
        targets, self._targets = self._targets, None
        if targets is None:
            raise RuntimeError("oc-shaping: critic_returns must follow advantages of the same rollout")
        return targets
