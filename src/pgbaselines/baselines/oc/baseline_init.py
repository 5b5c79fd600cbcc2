"""``oc-init``: PPO's critic V^π initialised to V_oc, then trained as usual (an extension, not the paper's).

Before the first iteration (at ``build``) the critic is distilled to V_oc; from then on it is
PPO's own critic: it regresses on the TD(λ) returns every epoch and the advantage is its GAE,
exactly as for ``vpi``. The OC information thus enters as the critic's starting point only, and
PPO may unlearn it where the policy's returns disagree.

The distillation:

- *states*: ``init_episodes`` episodes of the seed's initial policy (its own Gaussian, actions
  μ(s) + σ ε with ε from the seed's ``SeedSequence([seed, INIT_STREAM])``, clipped to the action
  box) in the env of the TaskSpec's id with its default config (refused if that env's TaskSpec is
  not the trial's): the states PPO's critic is asked about first;
- *inputs*: V_oc reads the raw observations (its OC components), the critic reads them through
  the policy's observation normaliser. The normaliser's running statistics first fold in the
  distillation states (as the harness folds in each rollout after its update), so the critic is
  fitted on the inputs it will see, and the first rollout's fold moves them little. With the
  suite's shared features extractor the actor sees the same statistics; its 0.01-gain output
  layer keeps the initial policy's mean near 0 either way;
- *what is trained*: the value path only — ``mlp_extractor.value_net``, ``value_net`` and a
  critic-only features extractor when the policy has one (SB3 2.x never shares MLP layers between
  actor and critic; its shared features extractor here holds statistics, not weights). The
  actor's parameters and PPO's optimiser state are not touched;
- *loss and steps*: the output bias is first moved by the mean residual, then ``init_steps``
  Adam steps (lr ``init_lr``) on the mean squared error (V^π(s) − V_oc(s))² over minibatches of
  ``init_batch_size`` states drawn from the same stream. Every fifth episode is held out
  (whole episodes, as V_oc's own validation split): its states measure how well the distilled
  critic carries to states it was not fitted on. The errors (RMSE in reward units before and
  after on the fitted states, after on the held-out ones, and both over V_oc's spread) are in the
  trial's ``result.json`` (``oc_init_*``); the per-iteration diagnostics add the critic's distance
  to V_oc on every rollout (``critic_voc_rmse``: how far PPO moves it from V_oc);
- *the defaults*: ``init_lr`` and ``init_batch_size`` are V_oc's own fit settings; 20 episodes
  and 2000 steps were set without any RL run or OC trial (no sweep was made), and the held-out
  error above is what checks them on every trial.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch as th

from pgbaselines.baselines.base import BaselineContext, Rollout
from pgbaselines.baselines.oc.baseline import VocBaseline, VocConfig
from pgbaselines.baselines.registry import register_baseline
from pgbaselines.core.config_tools import ConfigError, doc_field
from pgbaselines.envs.task_spec import TaskSpec

__all__ = ["OCInitBaseline", "OCInitConfig", "distil_critic", "initial_policy_observations"]

INIT_STREAM = 4  # SeedSequence([seed, stream]); the vectorised engine's own streams are 1–3
HOLD_OUT_EVERY = 5  # every 5th episode's states are held out to measure the distillation's error


@dataclass(frozen=True)
class OCInitConfig(VocConfig):
    """Config of ``oc-init``: the shared V_oc keys plus the distillation's. ``lazy`` does not
    defer a fresh model's V_oc: the distillation needs it at ``build``."""

    init_episodes: int = doc_field(20, "episodes of the initial policy whose states the critic is distilled on")
    init_steps: int = doc_field(2000, "Adam steps of the distillation")
    init_lr: float = doc_field(3e-3, "Adam learning rate of the distillation (V_oc's own fit lr)")
    init_batch_size: int = doc_field(256, "states per distillation step (V_oc's own fit batch)")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.init_episodes <= 0 or self.init_steps <= 0 or self.init_batch_size <= 0:
            raise ConfigError("init_episodes, init_steps, init_batch_size: must be positive, got "
                              f"{self.init_episodes}, {self.init_steps}, {self.init_batch_size}")
        if not self.init_lr > 0.0:
            raise ConfigError(f"init_lr: must be > 0, got {self.init_lr}")


def initial_policy_observations(policy: Any, task: TaskSpec, episodes: int,
                                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Observations (N, obs_dim) of ``episodes`` episodes of ``policy`` (its Gaussian sampled with
    ``rng``) in the default-config env of ``task.env_id`` (every state an action is taken in), and
    each one's episode number (N,)."""
    from pgbaselines.envs import make_env, task_spec_of

    env = make_env(task.env_id)
    try:
        if task_spec_of(env) != task:
            raise ConfigError(f"oc-init distils on episodes of {task.env_id} in its default config, whose task "
                              "differs from this trial's (an env key changes the map, start or rewards); "
                              "use the default env config or another OC arm")
        low, high = env.action_space.low, env.action_space.high
        seen, episode_of = [], []
        for j in range(episodes):
            obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)))
            done = False
            while not done:
                seen.append(np.asarray(obs, dtype=np.float32))
                episode_of.append(j)
                with th.no_grad():
                    dist = policy.get_distribution(th.as_tensor(seen[-1][None])).distribution
                    mean, std = dist.mean.numpy()[0], dist.stddev.numpy()[0]
                action = np.clip(mean + std * rng.standard_normal(mean.shape).astype(np.float32), low, high)
                obs, _, terminated, truncated, _ = env.step(action.astype(env.action_space.dtype))
                done = bool(terminated or truncated)
        return np.stack(seen), np.asarray(episode_of)
    finally:
        env.close()


def _value_path(policy: Any) -> list[th.nn.Parameter]:
    """The critic's own parameters: its MLP branch, its head, and a critic-only features extractor."""
    params = [*policy.mlp_extractor.value_net.parameters(), *policy.value_net.parameters()]
    if not getattr(policy, "share_features_extractor", True):
        params += list(policy.vf_features_extractor.parameters())
    return params


def _rmse(errors: th.Tensor) -> float:
    return float(errors.pow(2).mean().sqrt()) if errors.numel() else float("nan")


def distil_critic(policy: Any, observations: np.ndarray, targets: np.ndarray, held_out: np.ndarray, steps: int,
                  lr: float, batch_size: int, rng: np.random.Generator) -> dict[str, float]:
    """Regress ``policy``'s critic on ``targets`` (N,) at ``observations`` (N, obs_dim), the value
    path only (module doc), on the states not ``held_out`` (N,) bool; returns the error before and
    after on the fitted states and after on the held-out ones, in reward units and over V_oc's
    spread over all of them."""
    obs = th.as_tensor(np.asarray(observations, dtype=np.float32))
    y = th.as_tensor(np.asarray(targets, dtype=np.float32))
    fit = th.as_tensor(~np.asarray(held_out, dtype=bool))
    extractor = policy.vf_features_extractor
    if callable(getattr(extractor, "update", None)) and hasattr(extractor, "mean"):  # running statistics
        extractor.update(np.asarray(observations))
    params = _value_path(policy)

    def errors() -> th.Tensor:
        with th.no_grad():
            return policy.predict_values(obs).flatten() - y

    before = errors()
    with th.no_grad():
        policy.value_net.bias -= before[fit].mean()  # the mean residual first: the head starts near 0
    optimiser = th.optim.Adam(params, lr=lr)
    rows = th.nonzero(fit).flatten()
    for _ in range(steps):
        idx = rows[th.as_tensor(rng.integers(0, len(rows), size=min(batch_size, len(rows))))]
        loss = th.mean((policy.predict_values(obs[idx]).flatten() - y[idx]) ** 2)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    after = errors()
    spread = float(y.std()) if len(y) > 1 else 0.0  # V_oc's spread over every state: one scale for both
    out = {"states": float(fit.sum()), "held_out_states": float((~fit).sum()), "steps": float(steps),
           "rmse_before": _rmse(before[fit]), "rmse": _rmse(after[fit]), "val_rmse": _rmse(after[~fit])}
    out["error_ratio"] = out["rmse"] / spread if spread > 0 else float("nan")
    out["val_error_ratio"] = out["val_rmse"] / spread if spread > 0 else float("nan")
    return out


@register_baseline("oc-init")
class OCInitBaseline(VocBaseline):
    summary = "extension: V^π critic distilled to V_oc before the first iteration, then trained as PPO's critic"
    Config = OCInitConfig
    config: OCInitConfig
    diagnostics: ClassVar[Mapping[str, str]] = {
        "critic_voc_rmse": "RMSE of V^π against V_oc on the rollout",
        "init_val_rmse": "RMSE of the distilled critic against V_oc on held-out states (before iteration 1)",
    }
    extra_state: ClassVar[tuple[str, ...]] = ("distillation",)

    def __init__(self, config: Any = None) -> None:
        super().__init__(config)
        self.distillation: dict[str, float] = {}

    def build(self, ctx: BaselineContext) -> None:
        super().build(ctx)
        if self.distillation:  # restored from a saved model: its critic weights come with it
            return
        vf = self._ensure_value()
        rng = np.random.default_rng(np.random.SeedSequence([0 if ctx.seed is None else int(ctx.seed), INIT_STREAM]))
        obs, episode = initial_policy_observations(ctx.policy, ctx.task_spec, self.config.init_episodes, rng)
        held_out = episode % HOLD_OUT_EVERY == HOLD_OUT_EVERY - 1  # whole episodes, as V_oc's own validation
        self.distillation = distil_critic(ctx.policy, obs, vf(obs), held_out, self.config.init_steps,
                                          self.config.init_lr, self.config.init_batch_size, rng)

    def fit_after_update(self, rollout: Rollout) -> dict[str, float]:
        v = self._v_oc(rollout.observations)
        gap = np.asarray(rollout.values, dtype=np.float64) - v
        return {"critic_voc_rmse": float(np.sqrt(np.mean(gap**2))),
                "init_val_rmse": float(self.distillation.get("val_rmse", float("nan")))}

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "distillation": dict(self.distillation)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.distillation = {str(k): float(v) for k, v in (state.get("distillation") or {}).items()}

    def trial_info(self) -> dict[str, Any]:
        return {**super().trial_info(), **{f"oc_init_{k}": v for k, v in self.distillation.items()}}
