"""``CellTrainer``: K seeds of one (env, baseline) cell trained together, one iteration at a time.

Each seed keeps an SB3 ``BaselinePPO`` (``models[i]``), built exactly as the sb3 engine builds
its trial's model, so seed i starts from the same initial weights and the same set-up baseline
as its sb3 trial; the model also holds the seed's baseline (whose ``ctx.policy`` is its policy)
and is what gets saved. Training itself runs on the stacked copy (``StackedActorCritic``); a
seed's weights go back into its SB3 policy before every per-iteration hook of a baseline that
reads it (``SeedGroup.reads_seed_policies``), and before saving. Every baseline reaches the
cell through one ``SeedGroup`` (``Baseline.seed_group``): each hook is called once for all seeds
with the stacked rollout (``SeedRollouts``); the default group calls each seed's own hooks, a
class with its own stacks its networks too, and its state goes back into each seed's instance
before that seed is saved.

Random streams are per seed and named (``pgbaselines.envs.seeding``): env copies by
``copy_seeds``, action noise and minibatch orders by ``stream_rng``, a stochastic evaluation's
noise by ``evaluation_rng``; no stream depends on which other seeds share the process.

One seed's fault stops that seed alone (``engine.faults``): ``iterate`` returns None for a dead
seed, and ``faults`` says why each died; a batched hook that raises is a ``GroupFault``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from stable_baselines3.common.utils import explained_variance

from pgbaselines.baselines import Baseline, PerSeedGroup, Rollout, SeedPolicies, SeedRollouts, compute_gae
from pgbaselines.baselines.base import checked_advantages, checked_diagnostics
from pgbaselines.baselines.batch import seed_major
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.engine.evaluate import evaluate_stacked
from pgbaselines.engine.faults import GroupFault, SeedFaults
from pgbaselines.engine.rollout import RolloutCollector, RolloutSettings, StackedRollout
from pgbaselines.engine.stacked import StackedActorCritic
from pgbaselines.engine.update import UpdateBatch, UpdateSettings, ppo_update
from pgbaselines.envs import make_vec
from pgbaselines.envs.seeding import EVAL_STREAM, NOISE_STREAM, ORDER_STREAM, copy_seeds, evaluation_rng, stream_rng
from pgbaselines.harness.evaluation import EvaluationEnv
from pgbaselines.harness.metrics import (
    advantage_metrics,
    policy_gradient_variance,
    summarize_outcomes,
    value_return_gaps,
)
from pgbaselines.harness.ppo import RENAMED, BaselinePPO
from pgbaselines.nn.optim import StackedAdam

if TYPE_CHECKING:
    from pgbaselines.run.trial_config import PPOConfig

class CellTrainer:
    """Trains ``models`` (one per seed, same config but the seed) together.

    :param models: the seeds' ``BaselinePPO`` models, freshly built (their baselines set up)
    :param seeds: the trial seeds, in the order of ``models``
    :param env_id, env_config: the task
    :param ppo: the PPO config the models were built with (their activation and update settings)
    :param env_seeding: the per-copy seeding scheme (``pgbaselines.envs.seeding``)
    :param device: torch device of the update (the rollout runs on the CPU)
    """

    def __init__(self, models: Sequence[BaselinePPO], seeds: Sequence[int], env_id: str, env_config: Any,
                 ppo: PPOConfig, env_seeding: str, device: str = "cpu") -> None:
        self.models, self.seeds = list(models), [int(s) for s in seeds]
        self.env_id, self.env_config = env_id, env_config
        first = self.models[0]
        # n_steps, n_envs, γ and λ from the PPO config by name; the models were built from it too
        self.rollout_settings = RolloutSettings.of(ppo)
        built = {f.name: getattr(m, f.name) for m in self.models for f in dataclasses.fields(RolloutSettings)
                 if getattr(m, f.name) != getattr(self.rollout_settings, f.name)}
        if built:
            raise ValueError(f"the models were built with other PPO settings than the cell's: {built}, "
                             f"expected {dataclasses.asdict(self.rollout_settings)}")
        self.baselines = [m.baseline for m in self.models]
        self.baseline_class = type(self.baselines[0])
        if self.baseline_class.callbacks is not Baseline.callbacks:
            raise ConfigError(f"baseline {self.baselines[0].name!r} has rollout callbacks (``callbacks``), which only "
                              "the sb3 engine runs: train it with engine = \"sb3\"")
        self.device = th.device(device)
        self.net = StackedActorCritic([m.policy for m in self.models], ppo.activation, self.device)
        self.optimizer = StackedAdam([self.net.flat], lr=first.lr_schedule(1.0), eps=1e-5)
        self.faults = SeedFaults(len(self.seeds))
        policies = SeedPolicies(self._distribution, self.device, self.faults)
        self.group = self.baseline_class.seed_group(self.baselines, policies)
        self.per_seed = PerSeedGroup(self.baselines, policies)  # each seed's own hooks (``group`` None)
        # False: the seeds' SB3 policies are kept up to date for the hooks that read them
        self.batched = not self.group.reads_seed_policies()
        copies = [s for seed in self.seeds for s in copy_seeds(seed, self.n_envs, env_seeding)]
        self.env = make_vec(env_id, len(copies), config=env_config, seeds=copies)
        self.eval_env = EvaluationEnv(env_id, env_config)
        self.iteration = 0
        self.collector = RolloutCollector(self.env, self.net, self.rollout_settings,
                                          [stream_rng(s, NOISE_STREAM) for s in self.seeds], self.faults)
        self.order_rngs = [stream_rng(s, ORDER_STREAM) for s in self.seeds]
        self.env_seeding = env_seeding
        self.eval_rngs = [stream_rng(s, EVAL_STREAM) for s in self.seeds]  # v1 and v2's evaluation noise
        self.settings = UpdateSettings.of(ppo)
        self.n_updates = np.zeros(len(self.seeds), dtype=np.int64)
        self.total_timesteps = 0  # set by ``learn``-style callers through ``plan``
        # [s] where the time goes, summed over iterations (``pgbaselines perf engine`` reads it)
        self.timings = dict.fromkeys(("rollout", "env_step", "gae", "baseline", "update", "metrics"), 0.0)

    @property
    def k(self) -> int:
        return len(self.seeds)

    @property
    def n_envs(self) -> int:
        return self.rollout_settings.n_envs

    @property
    def n_steps(self) -> int:
        return self.rollout_settings.n_steps

    @property
    def gamma(self) -> float:
        return self.rollout_settings.gamma

    @property
    def gae_lambda(self) -> float:
        return self.rollout_settings.gae_lambda

    @property
    def num_timesteps(self) -> int:
        """Env steps per seed so far."""
        return self.collector.num_timesteps

    def plan(self, iterations: int) -> None:
        """The total budget, for learning-rate schedules (SB3's progress remaining)."""
        self.total_timesteps = iterations * self.n_steps * self.n_envs

    def _distribution(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Every seed's current Gaussian policy on obs (K, N, obs_dim): (μ, σ), no graph."""
        with th.no_grad():  # the policy branch only: Q-Prop asks for μ(s′) of every replay draw
            mean, log_std = self.net.policy_features(self.net.features(obs))
            return mean, log_std.exp()

    def sync_policies(self) -> None:
        """Every alive seed's trained weights and observation statistics into its SB3 policy."""
        for i in self.faults.alive_indices():
            self._sync(i)

    def _sync(self, index: int) -> None:
        model = self.models[index]
        self.net.write_to(index, model.policy)
        model.num_timesteps = self.num_timesteps
        model._n_updates = int(self.n_updates[index])

    # ---- one iteration ---------------------------------------------------------------------------
    def _seed_rollouts(self, r: StackedRollout, advantages: np.ndarray, returns: np.ndarray) -> list[Rollout]:
        n = self.n_envs
        out = []
        for i in range(self.k):
            part = slice(i * n, (i + 1) * n)
            out.append(Rollout(
                observations=r.observations[:, part], actions=r.actions[:, part], rewards=r.rewards[:, part],
                episode_starts=r.episode_starts[:, part], values=r.values[:, part], log_probs=r.log_probs[:, part],
                returns=returns[:, part], critic_advantages=advantages[:, part].copy(),
                last_observations=r.last_observations[part], last_values=r.last_values[part],
                last_dones=r.last_dones[part], gamma=self.gamma, gae_lambda=self.gae_lambda, buffer=None,
                truncations=r.truncations[i], episode_ends=r.episode_ends[i],
                final_observations=r.final_observations[i]))
        return out

    def _stacked(self, arrays: Sequence[np.ndarray]) -> th.Tensor:
        """Per-seed (n_steps, n_envs, …) arrays → (K, N, …) in SB3's flattened sample order."""
        return th.as_tensor(np.stack([Rollout.flatten(a) for a in arrays]), device=self.device)

    def _seed_major(self, array: np.ndarray) -> th.Tensor:
        """A stacked (n_steps, K · n_envs, …) array → (K, N, …) in SB3's flattened sample order."""
        return th.as_tensor(seed_major(array, self.k), device=self.device)

    def iterate(self) -> list[dict[str, float]]:
        """Collect one rollout, update every seed; returns each seed's metrics of the iteration
        (the keys and order of the sb3 engine's ``BaselinePPO.last_iteration_metrics``)."""
        started = time.perf_counter()
        self.faults.iteration = self.iteration + 1  # a fault during the rollout is this iteration's
        rollout = self.collector.collect()
        self.timings["rollout"] += time.perf_counter() - started
        self.timings["env_step"] += self.collector.pop_env_seconds()
        return self.update(rollout, started)

    def update(self, r: StackedRollout, started: float | None = None) -> list[dict[str, float] | None]:
        """The update of one collected rollout (``iterate`` without the collection); a dead
        seed's entry is None."""
        started = time.perf_counter() if started is None else started
        self.iteration += 1
        self.faults.iteration = self.iteration
        clock = time.perf_counter()
        faults = self.faults
        critic_adv = compute_gae(r.rewards, r.values, r.episode_starts, r.last_values, r.last_dones,
                                 self.gamma, self.gae_lambda)
        returns = critic_adv + r.values
        rollouts = self._seed_rollouts(r, critic_adv, returns)
        group = self.group if self.group is not None else self.per_seed
        seeds = SeedRollouts(rollouts, self._seed_major(r.observations), self._seed_major(r.actions),
                             self._seed_major(critic_adv))
        clock = self._lap("gae", clock)
        if not self.batched:
            self.sync_policies()
        names = [b.name for b in self.baselines]
        fitted = _group_call("fit_before_update", group.fit_before_update, seeds)
        raw = _group_call("advantages", group.advantages, seeds)
        if len(fitted) != len(names) or len(raw) != len(names):
            raise ValueError(f"baseline {names[0]!r} returned {len(fitted)} diagnostics and {len(raw)} "
                             f"advantages for {len(names)} seeds")
        # the critic's regression targets, seed by seed as the sb3 harness calls it; None = SB3's G^λ
        targets = self._each_seed("critic_returns", lambda b, ro: b.critic_returns(ro), rollouts)
        metrics: list[dict[str, float]] = [{} for _ in names]
        advantages = [np.zeros(ro.rewards.shape, dtype=np.float32) for ro in rollouts]  # a dead seed's
        for i in faults.alive_indices():
            try:
                metrics[i] = checked_diagnostics(names[i], "fit_before_update", fitted[i])
                advantages[i] = checked_advantages(names[i], raw[i], rollouts[i].rewards.shape)
                if targets[i] is not None:
                    rollouts[i].returns = checked_advantages(names[i], targets[i], rollouts[i].rewards.shape,
                                                             "critic return")
            except ValueError as err:
                faults.fail(i, str(err))
                continue
            metrics[i].update(advantage_metrics(advantages[i], rollouts[i].returns))
            metrics[i].update(value_return_gaps(rollouts[i], self.baselines[i].value_estimates(rollouts[i])))
        clock = self._lap("baseline", clock)
        # SB3's progress remaining, for the learning-rate schedule
        progress = 1.0 - self.num_timesteps / max(self.total_timesteps, 1)
        self.optimizer.lr = self.models[0].lr_schedule(progress)
        batch = UpdateBatch(
            observations=seeds.observations,
            actions=seeds.actions,
            old_log_prob=self._seed_major(r.log_probs),
            advantages=self._stacked(advantages),
            returns=self._stacked([ro.returns for ro in rollouts]))
        n_samples = self.n_steps * self.n_envs

        def orders(epoch: int) -> np.ndarray:
            return np.stack([rng.permutation(n_samples) for rng in self.order_rngs])

        stacked_loss = (lambda mb: _group_call("policy_loss", group.policy_loss, mb)) if group.has_own_loss() else None
        log = ppo_update(self.net, self.optimizer, batch, self.settings, orders, stacked_loss=stacked_loss,
                         faults=faults)
        self.n_updates += log.n_updates
        # one reduction per seed: a parameter the update left NaN or ±inf stops its seed
        finite = th.isfinite(self.net.flat.detach()).all(dim=1)
        for i in (~finite & faults.alive).nonzero().flatten().tolist():
            faults.fail(int(i), "non-finite policy parameters after the PPO update")
        self.net.update_observation_statistics(batch.observations.cpu().numpy(), faults.alive_indices())
        clock = self._lap("update", clock)
        if not self.batched:
            self.sync_policies()
        std = self.net.named_views()["log_std"].detach().exp().mean(dim=1).cpu().numpy()
        seconds = time.perf_counter() - started
        after = _group_call("fit_after_update", group.fit_after_update, seeds)
        for i in faults.alive_indices():
            ro, m = rollouts[i], metrics[i]
            try:
                m.update(checked_diagnostics(self.baselines[i].name, "fit_after_update", after[i]))
            except ValueError as err:
                faults.fail(i, str(err))
                continue
            m.update(policy_gradient_variance(log.gradients[i]))
            logged = {
                "train/entropy_loss": float(np.mean(log.entropy[i])),
                "train/policy_gradient_loss": float(np.mean(log.pg[i])),
                "train/value_loss": float(np.mean(log.value[i])),
                "train/approx_kl": float(np.mean(log.kl[i])),
                "train/clip_fraction": float(np.mean(log.clip[i])),
                "train/explained_variance": float(_explained_variance(ro)),
                "train/std": float(std[i]),
            }
            m.update({RENAMED.get(k, k): v for k, v in logged.items()})
            m["train/n_updates"] = float(self.n_updates[i])
            m["train/update_seconds"] = seconds
            m.update(summarize_outcomes(r.ended[i]))
            m["time/total_timesteps"] = float(self.num_timesteps)
        for i in faults.pop_new():
            self.net.neutralise(i)  # finite actions from now on; nobody reads its rows
        self._lap("metrics", clock)
        return [m if faults.is_alive(i) else None for i, m in enumerate(metrics)]

    def _each_seed(self, hook: str, call: Any, rollouts: Sequence[Rollout]) -> list[Any]:
        """``call(baseline, rollout)`` for each alive seed; one that raises stops its seed."""
        out: list[Any] = [{} for _ in rollouts]
        for i in self.faults.alive_indices():
            try:
                out[i] = call(self.baselines[i], rollouts[i])
            except Exception as err:
                self.faults.fail_raised(i, f"baseline {self.baselines[i].name!r} {hook}", err)
        return out

    def _lap(self, name: str, since: float) -> float:
        now = time.perf_counter()
        self.timings[name] += now - since
        return now

    def evaluate(self, episodes: int, seed_offset: int, deterministic: bool,
                 iteration: int = 0) -> list[dict[str, float]]:
        """Every seed's evaluation (SB3 path: ``evaluate_policy_outcomes``) after ``iteration``,
        in one batched env."""
        rngs = [evaluation_rng(s, iteration, self.env_seeding) for s in self.seeds]
        return evaluate_stacked(self.net, self.eval_env, self.env.action_space, [s + seed_offset for s in self.seeds],
                                episodes, deterministic, self.eval_rngs if None in rngs else rngs)

    def save(self, index: int, path: Path) -> None:
        """Seed ``index``'s model as the sb3 engine saves it: SB3's zip with the seed's weights and
        Adam state (``policy.optimizer``), and the baseline's state."""
        self._sync(index)
        self.optimizer.write_seed_state(index, self.models[index].policy.optimizer)
        if self.group is not None:
            self.group.sync()
        self.models[index].save(path)

    def close(self) -> None:
        self.env.close()
        self.eval_env.close()


def _group_call(hook: str, call: Any, *args: Any) -> Any:
    """A hook of every seed at once; what it raises names no seed: ``GroupFault``."""
    try:
        return call(*args)
    except Exception as err:
        raise GroupFault(hook, err) from err


def _explained_variance(rollout: Rollout) -> float:
    """SB3's ``explained_variance(values, returns)`` over the flattened buffer."""
    return float(explained_variance(Rollout.flatten(rollout.values), Rollout.flatten(rollout.returns)))
