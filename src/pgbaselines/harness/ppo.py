"""``BaselinePPO``: stable-baselines3's PPO with the baseline b(s) made a plug-in.

The paper's estimator is ∇J = E[Σ_t ∇ log π(a_t|s_t) (G^λ_t − b(s_t))] (paper eq. for ∇J,
"gae actor critic"). SB3's PPO fixes b = V^π. Here rollout collection, the critic and the
clipped surrogate stay SB3's; the advantage and the actor loss of each minibatch come from a
``Baseline`` (``pgbaselines.baselines``). SB3 is extended only through its hooks:

- ``rollout_buffer_class``: ``BaselineRolloutBuffer`` remembers the bootstrap values and yields
  minibatches that carry their sample indices;
- callbacks: the baseline's own (a plug-in's; the sb3 engine only) and an episode-outcome counter;
- one ``train()`` override (SB3's loop, with the two delegation points and the metrics).

With ``baseline="vpi"`` every delegation returns SB3's own tensor, so training is bit-identical
to stock ``PPO`` with the same seed (``tests/harness/test_ppo.py``).
"""

from __future__ import annotations

import contextvars
import dataclasses
import io
import json
import pathlib
import sys
import time
import zipfile
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.logger import HumanOutputFormat, Logger
from stable_baselines3.common.utils import explained_variance
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

from pgbaselines.baselines import Baseline, BaselineContext, Minibatch, Rollout, make_baseline
from pgbaselines.baselines.base import checked_advantages, checked_diagnostics
from pgbaselines.core.atomic_io import atomic_write_bytes
from pgbaselines.envs import reseed_copies
from pgbaselines.envs.task_spec import TaskSpec
from pgbaselines.harness.buffer import BaselineRolloutBuffer, TimeLimitRecorder, task_spec_of_vec_env
from pgbaselines.harness.metrics import (
    EpisodeOutcomeCallback,
    advantage_metrics,
    policy_gradient_variance,
    value_return_gaps,
)
from pgbaselines.harness.obs_norm import update_observation_statistics

# numpy arrays inside a baseline's state (OC's value weights, Q-Prop's replay): their reconstruct
# function, the array type and dtypes; nothing that can call arbitrary code
_NUMPY_SAFE_GLOBALS = [np._core.multiarray._reconstruct, np.ndarray, np.dtype,
                       *{type(np.dtype(c)) for c in "?bBhHiIlLqQefdgFDGUSV"}]
# progress.csv names of SB3's logged means (the rest keep SB3's names)
RENAMED = {"train/policy_gradient_loss": "train/policy_loss",
           "train/explained_variance": "train/critic_explained_variance"}
BASELINE_STATE_ENTRY = "baseline_state.pt"  # extra zip entry; SB3's loader ignores non-.pth names
# The baseline state being loaded: SB3's ``load`` builds the model (and so runs the baseline's
# ``setup``) before we can touch it, and a baseline restored first need not rebuild (OC: no solve).
_STATE_BEING_LOADED: contextvars.ContextVar[dict[str, Any] | None] = contextvars.ContextVar(
    "baseline_state_being_loaded", default=None
)


class BaselinePPO(PPO):
    """PPO whose advantage and actor loss come from a baseline plug-in.

    :param baseline: a registered baseline name (``pgbaselines list``) or a ``Baseline``
    :param baseline_kwargs: config of the named baseline (keys of its ``Config``)
    :param task_spec: RL info for baselines that need it; default: the env's ``task_spec``
    :param measure_pg_variance: compute the policy-gradient variance of the first epoch
        (one extra backward pass of the actor loss per minibatch of epoch 0)
    :param env_seeds: the seed of each env copy at the first reset, in place of the ``seed + i``
        that SB3's ``set_random_seed`` gives them (``pgbaselines.envs.seeding``)
    Everything else is SB3 ``PPO``'s.
    """

    def __init__(
        self,
        policy: str | type,
        env: Any,
        baseline: str | Baseline = "vpi",
        baseline_kwargs: dict[str, Any] | None = None,
        task_spec: TaskSpec | None = None,
        measure_pg_variance: bool = True,
        env_seeds: Sequence[int] | None = None,
        _init_setup_model: bool = True,
        **ppo_kwargs: Any,
    ) -> None:
        if isinstance(baseline, Baseline):
            if baseline_kwargs:
                raise ValueError("baseline_kwargs only apply to a baseline given by name")
            self._baseline_instance: Baseline | None = baseline
            self.baseline_name = baseline.name
            self.baseline_config = baseline.config_dict()
        else:
            self._baseline_instance = None
            self.baseline_name = baseline
            self.baseline_config = dict(baseline_kwargs or {})
        self.task_spec = task_spec
        self.measure_pg_variance = measure_pg_variance
        self.env_seeds = None if env_seeds is None else [int(s) for s in env_seeds]
        buffer_class = ppo_kwargs.pop("rollout_buffer_class", None) or BaselineRolloutBuffer
        if not issubclass(buffer_class, BaselineRolloutBuffer):
            raise TypeError("rollout_buffer_class must subclass BaselineRolloutBuffer")
        self.iteration_listeners: list[Callable[[dict[str, float]], None]] = []
        self.last_iteration_metrics: dict[str, float] = {}
        super().__init__(policy, env, rollout_buffer_class=buffer_class, _init_setup_model=False, **ppo_kwargs)
        if _init_setup_model:
            self._setup_model()

    # ---- set-up ------------------------------------------------------------------------------
    def _setup_model(self) -> None:
        super()._setup_model()
        if self.task_spec is None:
            self.task_spec = task_spec_of_vec_env(self.env)
        if self._baseline_instance is not None:
            self.baseline = self._baseline_instance
            self._baseline_instance = None
        else:
            self.baseline = make_baseline(self.baseline_name, self.baseline_config)
        restored = _STATE_BEING_LOADED.get()
        if restored is not None:
            self.baseline.load_state_dict(restored)
        # every field of the context is this model's attribute of the same name (SB3's or ours)
        context = {f.name: getattr(self, f.name) for f in dataclasses.fields(BaselineContext)}
        self.baseline.setup(BaselineContext(**context))
        self._outcomes = EpisodeOutcomeCallback()
        self._time_limits = TimeLimitRecorder()
        if self.tensorboard_log is None and not self._custom_logger:
            # SB3's default logger would make an empty SB3-<time>/ folder in the system temp
            # folder for every model; without TensorBoard nothing is logged to files at all
            self.set_logger(Logger(folder=None, output_formats=[HumanOutputFormat(sys.stdout)] if self.verbose else []))
        # The actor's parameters: everything the actor loss can reach (not the critic head).
        critic_prefixes = ("value_net.", "mlp_extractor.value_net.", "vf_features_extractor.")
        self._actor_params = [
            p for n, p in self.policy.named_parameters() if p.requires_grad and not n.startswith(critic_prefixes)
        ]

    def set_random_seed(self, seed: int | None = None) -> None:
        super().set_random_seed(seed)  # Python, numpy, torch, and the env copies to seed + i
        if self.env_seeds is not None and self.env is not None:
            reseed_copies(self.env, self.env_seeds)

    def _init_callback(self, callback: Any, progress_bar: bool = False) -> BaseCallback:
        # The callback hook: the outcome counter and the baseline's own callbacks run with the user's.
        if isinstance(callback, list):
            callback = CallbackList(callback)
        elif callback is not None and not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        extra: list[BaseCallback] = [self._outcomes, self._time_limits, *self.baseline.callbacks()]
        merged = CallbackList(extra + ([callback] if callback is not None else []))
        return super()._init_callback(merged, progress_bar)

    # ---- the one override --------------------------------------------------------------------
    def _rollout_view(self) -> Rollout:
        buf = self.rollout_buffer
        assert isinstance(buf, BaselineRolloutBuffer)
        return Rollout(
            observations=buf.observations,
            actions=buf.actions,
            rewards=buf.rewards,
            episode_starts=buf.episode_starts,
            values=buf.values,
            log_probs=buf.log_probs,
            returns=buf.returns,
            critic_advantages=buf.advantages.copy(),
            last_observations=np.asarray(self._last_obs),
            last_values=buf.last_values,
            last_dones=buf.last_dones,
            gamma=self.gamma,
            gae_lambda=self.gae_lambda,
            buffer=buf,
            truncations=dict(self._time_limits.ends),
            episode_ends=dict(self._outcomes.ends),
            final_observations=dict(self._time_limits.finals),
        )

    def _baseline_advantages(self, rollout: Rollout) -> dict[str, float]:
        """The baseline fits on the fresh rollout and its advantages replace the buffer's."""
        name = self.baseline.name
        metrics = checked_diagnostics(name, "fit_before_update", self.baseline.fit_before_update(rollout))
        shape = self.rollout_buffer.advantages.shape
        advantages_raw = checked_advantages(name, self.baseline.advantages(rollout), shape)
        if advantages_raw is not self.rollout_buffer.advantages:
            self.rollout_buffer.advantages[...] = advantages_raw
        targets = self.baseline.critic_returns(rollout)
        if targets is not None:  # the critic regresses on the baseline's targets (e.g. shaped returns)
            self.rollout_buffer.returns[...] = checked_advantages(name, targets, shape, "critic return")
        metrics.update(advantage_metrics(self.rollout_buffer.advantages, self.rollout_buffer.returns))
        metrics.update(value_return_gaps(rollout, self.baseline.value_estimates(rollout)))
        return metrics

    def train(self) -> None:
        """SB3's ``PPO.train`` with the advantage and the actor loss delegated to the baseline."""
        started = time.perf_counter()
        rollout = self._rollout_view()
        metrics = self._baseline_advantages(rollout)

        # ---- SB3's PPO.train from here, unchanged except where marked ----
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]

        entropy_losses = []
        pg_losses, value_losses = [], []
        clip_fractions = []
        first_epoch_gradients: list[th.Tensor] = []  # marked: for the policy-gradient variance

        continue_training = True
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for rollout_data in self.rollout_buffer.get(self.batch_size):
                actions = rollout_data.actions
                if isinstance(self.action_space, spaces.Discrete):
                    actions = rollout_data.actions.long().flatten()

                values, log_prob, entropy = self.policy.evaluate_actions(rollout_data.observations, actions)
                values = values.flatten()
                advantages = rollout_data.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

                ratio = th.exp(log_prob - rollout_data.old_log_prob)

                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()
                # marked: the baseline's actor loss (default: the clipped surrogate above, unchanged).
                # evaluate_actions leaves the current distribution in policy.action_dist.
                policy_loss = self.baseline.policy_loss(
                    Minibatch(
                        observations=rollout_data.observations,
                        actions=rollout_data.actions,
                        old_log_prob=rollout_data.old_log_prob,
                        raw_advantages=rollout_data.advantages,
                        advantages=advantages,
                        indices=rollout_data.indices,
                        log_prob=log_prob,
                        ratio=ratio,
                        distribution=self.policy.action_dist,
                        clip_range=float(clip_range),
                        clipped_surrogate=policy_loss,
                        policy=self.policy,
                        epoch=epoch,
                    )
                )
                if epoch == 0 and self.measure_pg_variance:
                    first_epoch_gradients.append(self._actor_gradient(policy_loss))

                pg_losses.append(policy_loss.item())
                clip_fraction = th.mean((th.abs(ratio - 1) > clip_range).float()).item()
                clip_fractions.append(clip_fraction)

                if self.clip_range_vf is None:
                    values_pred = values
                else:
                    values_pred = rollout_data.old_values + th.clamp(
                        values - rollout_data.old_values, -clip_range_vf, clip_range_vf
                    )
                value_loss = F.mse_loss(rollout_data.returns, values_pred)
                value_losses.append(value_loss.item())

                if entropy is None:
                    entropy_loss = -th.mean(-log_prob)
                else:
                    entropy_loss = -th.mean(entropy)
                entropy_losses.append(entropy_loss.item())

                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss

                with th.no_grad():
                    log_ratio = log_prob - rollout_data.old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    approx_kl_divs.append(approx_kl_div)

                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div:.2f}")
                    break

                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()

            self._n_updates += 1
            if not continue_training:
                break

        explained_var = explained_variance(self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten())
        # marked: SB3's logged means, computed once; they also go into the iteration's metrics
        logged = {
            "train/entropy_loss": float(np.mean(entropy_losses)),
            "train/policy_gradient_loss": float(np.mean(pg_losses)),
            "train/value_loss": float(np.mean(value_losses)),
            "train/approx_kl": float(np.mean(approx_kl_divs)),
            "train/clip_fraction": float(np.mean(clip_fractions)),
            "train/loss": loss.item(),
            "train/explained_variance": float(explained_var),
        }
        if hasattr(self.policy, "log_std"):
            logged["train/std"] = th.exp(self.policy.log_std).mean().item()
        for key, value in logged.items():
            self.logger.record(key, value)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if self.clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)
        # ---- end of SB3's loop ----
        self._finish_iteration(rollout, metrics, logged, first_epoch_gradients, started)

    def _actor_gradient(self, policy_loss: th.Tensor) -> th.Tensor:
        """The actor loss's gradient over the actor's parameters, flattened (zeros for a parameter it misses)."""
        grads = th.autograd.grad(policy_loss, self._actor_params, retain_graph=True, allow_unused=True)
        return th.cat([
            (g if g is not None else th.zeros_like(p)).flatten()
            for g, p in zip(grads, self._actor_params, strict=True)
        ]).detach()

    def _finish_iteration(self, rollout: Rollout, metrics: dict[str, float], logged: dict[str, float],
                          first_epoch_gradients: list[th.Tensor], started: float) -> None:
        """After the epochs: the observation statistics and the baseline's post-update fit move, then
        the iteration's metrics are logged and handed to the listeners."""
        # Observation statistics move after the epochs, so the epochs' ratios start at 1 against
        # the log-probabilities the rollout stored; the next rollout uses the new statistics.
        update_observation_statistics(self.policy, self.rollout_buffer.observations)
        after = self.baseline.fit_after_update(rollout)
        metrics.update(checked_diagnostics(self.baseline.name, "fit_after_update", after))
        metrics.update(policy_gradient_variance(first_epoch_gradients))
        metrics.update({RENAMED.get(k, k): v for k, v in logged.items() if k != "train/loss"})
        metrics["train/n_updates"] = float(self._n_updates)
        metrics["train/update_seconds"] = time.perf_counter() - started
        metrics.update(self._outcomes.pop_iteration())
        metrics["time/total_timesteps"] = float(self.num_timesteps)
        for key, value in metrics.items():
            if key.startswith(("advantage/", "baseline/", "pg/", "rollout/outcome_")):
                self.logger.record(key, value)
        self.last_iteration_metrics = metrics
        for listener in self.iteration_listeners:
            listener(metrics)

    # ---- persistence: the baseline's own state travels inside SB3's zip ---------------------
    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "baseline",
            "_baseline_instance",
            "_outcomes",
            "_time_limits",
            "_actor_params",
            "iteration_listeners",
            "last_iteration_metrics",
            "env_seeds",  # of the env it trained on; a loaded model's env is the caller's
        ]

    def save(self, path: str | pathlib.Path | io.BufferedIOBase, exclude: Any = None, include: Any = None) -> None:
        if isinstance(path, io.BufferedIOBase):
            raise TypeError("BaselinePPO.save needs a file path (the baseline's state is added to the zip)")
        path = pathlib.Path(path)
        if path.suffix != ".zip":
            path = path.with_suffix(".zip")
        archive_bytes = io.BytesIO()  # built in memory, written atomically: never half a model.zip
        super().save(archive_bytes, exclude=exclude, include=include)
        buffer = io.BytesIO()
        th.save(self.baseline.state_dict(), buffer)
        with zipfile.ZipFile(archive_bytes, mode="a") as archive:
            archive.writestr(BASELINE_STATE_ENTRY, buffer.getvalue())
        atomic_write_bytes(path, archive_bytes.getvalue())

    @classmethod
    def load_without_pickles(cls, path: str | pathlib.Path, env: VecEnv, policy_kwargs: dict[str, Any],
                             clip_range: float) -> BaselinePPO:
        """Load a saved model for inference without unpickling anything it holds: every
        serialized field of SB3's ``data`` is replaced from what the caller knows (the env's
        spaces and TaskSpec, the trial's policy kwargs and clip range), weights load with
        ``weights_only=True``. A file with any other serialized field is refused (ValueError)."""
        with zipfile.ZipFile(pathlib.Path(path)) as archive:
            data = json.loads(archive.read("data"))
        known = {
            "policy_class": cls.policy_aliases["MlpPolicy"], "policy_kwargs": policy_kwargs,
            "observation_space": env.observation_space, "action_space": env.action_space,
            "task_spec": task_spec_of_vec_env(env), "rollout_buffer_class": BaselineRolloutBuffer,
            "clip_range": clip_range, "lr_schedule": None, "_last_obs": None, "_last_episode_starts": None,
            "ep_info_buffer": None, "ep_success_buffer": None,
        }
        serialized = sorted(k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v)
        unknown = [k for k in serialized if k not in known]
        if unknown:
            raise ValueError(f"{path}: serialized field(s) {', '.join(unknown)} would need unpickling; not loaded")
        model = cls.load(path, env=env, device="cpu", custom_objects={k: known[k] for k in serialized})
        return model

    @classmethod
    def load(cls, path: str | pathlib.Path, env: Any = None, device: str = "auto", **kwargs: Any) -> BaselinePPO:  # type: ignore[override]
        path = pathlib.Path(path)
        if path.suffix != ".zip" and not path.exists():
            path = path.with_suffix(".zip")
        with zipfile.ZipFile(path) as archive:
            state = None
            if BASELINE_STATE_ENTRY in archive.namelist():
                # tensors, plain containers and numpy arrays only: nothing executable
                with th.serialization.safe_globals(_NUMPY_SAFE_GLOBALS):
                    state = th.load(io.BytesIO(archive.read(BASELINE_STATE_ENTRY)), weights_only=True)
        token = _STATE_BEING_LOADED.set(state)
        try:
            model = super().load(path, env=env, device=device, **kwargs)
        finally:
            _STATE_BEING_LOADED.reset(token)
        return model
