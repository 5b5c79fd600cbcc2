"""The ``Baseline`` plug-in interface of the PPO harness.

The harness (``pgbaselines.BaselinePPO``) keeps stable-baselines3's rollout collection, critic
V^π and clipped surrogate. Once per PPO iteration it hands the filled rollout to the baseline,
which returns the advantage the policy is updated with (paper eq. for ∇J:
A_t = G^λ_t − b(s_t)), and for every minibatch asks the baseline for the actor loss (the
default is SB3's clipped surrogate; action-dependent control variates add their correction).

Lifecycle, in the order the harness calls it::

    setup(ctx)                      once, when the model is built (ctx: spaces, policy, TaskSpec, γ, λ)
        build(ctx)                  the subclass's own networks; then a state loaded earlier is restored
    callbacks()                     SB3 callbacks to run during rollouts (the sb3 engine only)
    per PPO iteration:
        fit_before_update(rollout)  fit own networks on the fresh batch (Stein φ, Q-Prop Q_w)
        advantages(rollout)         raw advantages (n_steps, n_envs), before PPO's normalisation
        value_estimates(rollout)    the values those advantages compare returns with (diagnostics)
        critic_returns(rollout)     the critic's regression targets; None (default) = SB3's G^λ
        policy_loss(mb)             per minibatch, every epoch: the actor loss to minimise
        fit_after_update(rollout)   fitting that must not see this batch's update (Stein `unbiased`)
    state_dict() / load_state_dict(state)   own networks, optimisers, replay buffer

When a saved model is loaded, ``load_state_dict`` runs *before* ``setup``; the base class keeps
the state and hands it to ``restore`` once ``build`` has made the networks. A baseline whose
state needs no context (OC's frozen V_oc) may override ``load_state_dict`` to restore at once.

Every ``fit_*`` returns a dict of diagnostics (floats) that land in the per-iteration metrics
under ``baseline/<key>``; the keys a baseline declares in ``diagnostics`` appear in the report.
A baseline never touches the policy optimiser; the critic it may change only through
``critic_returns`` (what V^π regresses on, e.g. shaped returns) and, once at ``build``, the
critic's initial weights through ``ctx.policy`` (``oc-init``), never the actor's.

What the suite asks a baseline *class* (so that the suite never imports a specific baseline):
``summary`` and ``Config`` for ``pgbaselines list``, ``env_notes`` (per-env facts for the same
listing), ``diagnostics``, ``report_figures`` (figures of its own for the report, e.g. OC's V_oc
heatmap), ``report_facts`` (text beside its cell in the report, e.g. OC's MPC ceiling),
``estimator_cases`` (its configs for the estimator-correctness check),
``prepare`` (work shared by all trials of a grid cell), ``seed_group`` (the K seeds of a
vectorised cell as one ``SeedGroup``; default: each seed's own hooks in turn) and ``memory_per_seed`` /
``memory_per_process`` (what it holds, so that the runner splits a vectorised cell into units
that fit in memory). Command-line tools of a baseline are entry points of the group
``pgbaselines.commands``.
"""

from __future__ import annotations

import dataclasses
from abc import ABC
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces

from pgbaselines.baselines.batch import (
    Minibatch,
    Rollout,
    SeedGroup,
    SeedPolicies,
    SeedRollouts,
    StackedMinibatch,
    TimeLimitEnd,
    compute_gae,
)
from pgbaselines.baselines.estimators import EstimatorCase, EstimatorSetting
from pgbaselines.baselines.figures import BaselineFigure, FigureRequest
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.task_spec import TaskSpec

if TYPE_CHECKING:
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.policies import ActorCriticPolicy

__all__ = ["Baseline", "BaselineContext", "MemoryRequest", "Minibatch", "NoConfig", "PerSeedGroup", "Rollout",
           "SeedGroup", "SeedPolicies", "SeedRollouts", "StackedMinibatch", "TimeLimitEnd", "checked_advantages",
           "checked_diagnostics", "compute_gae"]


@dataclass(frozen=True)
class NoConfig:
    """Config of a baseline that has no knobs."""


@dataclass
class BaselineContext:
    """What a baseline gets once, at set-up: each field is the harness model's attribute of the
    same name (``BaselinePPO`` fills every field by name, so a new one needs no copying)."""

    observation_space: spaces.Space
    action_space: spaces.Space
    # the seed's SB3 policy; under the vectorised engine a per-seed copy whose weights (and
    # observation statistics) are brought up to date before every per-iteration hook of a group
    # that reads it (``SeedGroup.reads_seed_policies``: the default group, for an own actor loss)
    policy: ActorCriticPolicy
    task_spec: TaskSpec | None  # None for an env that has no RL info (any gymnasium id)
    gamma: float
    gae_lambda: float
    n_envs: int
    n_steps: int
    seed: int | None
    device: th.device
    normalize_advantage: bool = True  # whether PPO standardises each minibatch's advantages


FLOAT32_BYTES = 4


@dataclass(frozen=True)
class MemoryRequest:
    """What a baseline's memory estimate depends on: one seed's sizes, known before it is built."""

    obs_dim: int  # flattened observation size
    obs_itemsize: int  # [bytes] per observation entry (the observation space's dtype)
    act_dim: int  # flattened action size
    n_envs: int
    n_steps: int
    iterations: int
    policy_parameters: int  # weights of the seed's policy and critic MLPs together

    @property
    def rollout_rows(self) -> int:
        """Samples of one PPO iteration (n_steps × n_envs)."""
        return self.n_steps * self.n_envs

    @property
    def env_steps(self) -> int:
        """Transitions of the whole trial (every env copy)."""
        return self.iterations * self.rollout_rows


class Baseline(ABC):  # noqa: B024 - every hook has a sensible default; subclasses override some
    """Base class of every baseline. Subclasses set ``name`` (via ``@register_baseline``),
    ``summary`` (one line for ``pgbaselines list``) and ``Config`` (a frozen dataclass)."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Config: ClassVar[type] = NoConfig
    requires_task_spec: ClassVar[bool] = False
    # True for baselines that need a continuous (Box) action space; the runner checks it before
    # any trial starts
    requires_continuous_actions: ClassVar[bool] = False
    # per-iteration keys of the fit_* diagnostics (logged as baseline/<key>) → what they mean;
    # the report's diagnostics table shows these for every grid cell of this baseline
    diagnostics: ClassVar[Mapping[str, str]] = {}

    def __init__(self, config: Any = None) -> None:
        self.config = config if config is not None else self.Config()
        if not isinstance(self.config, self.Config):
            raise TypeError(f"{type(self).__name__} expects a {self.Config.__name__}, got {type(config).__name__}")
        self.ctx: BaselineContext | None = None
        self._pending_state: dict[str, Any] | None = None  # loaded before setup: restored after build

    # ---- what the suite asks the class --------------------------------------------------------
    @classmethod
    def prepare(cls, config: Any, task_spec: TaskSpec | None, workers: int) -> dict[str, Any]:
        """Work shared by every trial of one (env, config) pair, done once by the runner in its
        own process before the trials start, with ``workers`` processes to use (e.g. the OC
        baseline builds its value function into the cache so that trials only load it). It must
        not change any trial's numbers: a trial gives the same result whether or not it ran.
        Returns facts to print (may be empty)."""
        return {}

    @classmethod
    def env_notes(cls, task_spec: TaskSpec | None) -> dict[str, str]:
        """Facts about this baseline on one env for ``pgbaselines list`` (column title → text),
        e.g. the OC model the selection rule picks. Must be cheap: no solving, no training."""
        return {}

    @classmethod
    def report_figures(cls, request: FigureRequest) -> list[BaselineFigure]:
        """Figures of this baseline's own for one env of a report (drawn, or skipped with the
        reason). Called once per grid baseline of this class; equal file names are drawn once."""
        return []

    @classmethod
    def report_facts(cls, request: FigureRequest) -> dict[str, str]:
        """Facts of this baseline's own on one env of a report (column title → text), shown
        beside its cell in the task checks (e.g. the OC baseline's MPC closed-loop ceiling).
        Must be cheap: read what is stored, never solve or train."""
        return {}

    @classmethod
    def estimator_cases(cls, setting: EstimatorSetting) -> list[EstimatorCase]:
        """Configs of this baseline for the estimator-correctness check, each with its documented
        status (``pgbaselines check-estimators`` drives the hooks on one-step problems whose ∇J
        is known; ``baselines.estimators``). Default: none."""
        return []

    @classmethod
    def memory_per_seed(cls, config: Any, request: MemoryRequest) -> int:
        """Peak bytes one seed of this baseline holds beyond what the harness holds for every
        baseline (rollout buffer, policy and critic with Adam, env copies: the runner counts
        those): its own networks, optimisers, buffers and per-iteration work arrays. Default:
        as much again as the policy and critic with their gradients and Adam moments, which
        covers a plug-in's networks of similar size; a baseline that holds more (a replay
        buffer) or nothing overrides it."""
        return 4 * FLOAT32_BYTES * request.policy_parameters

    @classmethod
    def memory_per_process(cls, config: Any, request: MemoryRequest) -> int:
        """Peak bytes held once per process whatever the number of seeds in it (e.g. a copy made
        while one seed at a time is saved). Default: none."""
        return 0

    # ---- the vectorised engine (every seed of a cell in one process) ---------------------------
    @classmethod
    def is_batched(cls) -> bool:
        """Whether the vectorised engine runs this baseline without a call per seed in its
        update: it has a group of its own (``seed_group`` overridden), or its actor loss is the
        clipped surrogate (``policy_loss`` not overridden), so every seed's loss is one stacked
        operation. Otherwise the default group calls its hooks seed by seed (correct, slower)."""
        return cls.has_own_seed_group() or cls.policy_loss is Baseline.policy_loss

    @classmethod
    def has_own_seed_group(cls) -> bool:
        """Whether this class returns a ``SeedGroup`` of its own (``seed_group`` overridden)."""
        return cls.seed_group.__func__ is not Baseline.seed_group.__func__  # type: ignore[attr-defined]

    @classmethod
    def seed_group(cls, baselines: Sequence[Baseline], policies: SeedPolicies) -> SeedGroup:
        """The K seeds' set-up instances of this class as one ``SeedGroup``, the vectorised
        engine's only way to them. Default: ``PerSeedGroup``, each seed's own hooks seed by seed.
        A class whose seeds share work returns its own (Stein and Q-Prop stack their networks;
        OC evaluates its advantages over every seed's columns at once)."""
        return PerSeedGroup(baselines, policies)

    # ---- lifecycle ---------------------------------------------------------------------------
    def setup(self, ctx: BaselineContext) -> None:
        if self.requires_task_spec and ctx.task_spec is None:
            raise ConfigError(
                f"baseline {self.name!r} needs the env's TaskSpec (RL info) and this env has none; "
                "use an env of pgbaselines (see `pgbaselines list`) or a baseline without that need"
            )
        self.ctx = ctx
        self.build(ctx)
        if self._pending_state is not None:
            state, self._pending_state = self._pending_state, None
            self.restore(state)

    def build(self, ctx: BaselineContext) -> None:  # noqa: B027 - optional hook, nothing to build by default
        """Make this baseline's own networks and buffers (``self.ctx`` is set)."""

    def callbacks(self) -> list[BaseCallback]:
        return []

    def fit_before_update(self, rollout: Rollout) -> dict[str, float]:
        return {}

    def advantages(self, rollout: Rollout) -> np.ndarray:
        """Raw advantages (n_steps, n_envs) for the policy update; default: the critic's GAE."""
        return rollout.critic_advantages

    def critic_returns(self, rollout: Rollout) -> np.ndarray | None:
        """The targets (n_steps, n_envs) the critic V^π regresses on this iteration, called after
        ``advantages``; None (the default) keeps SB3's TD(λ) returns ``rollout.returns``. A
        baseline that changes the rewards the critic learns (``oc-shaping``) returns its own."""
        return None

    def policy_loss(self, mb: Minibatch) -> th.Tensor:
        """Actor loss of one minibatch; default: SB3's clipped surrogate."""
        return mb.clipped_surrogate

    def value_estimates(self, rollout: Rollout) -> np.ndarray:
        """The state values (n_steps, n_envs) the advantage of this rollout compares its returns
        with — called after ``advantages`` of the same rollout, for the value-against-return
        diagnostics (``harness.metrics.value_return_gaps``). Default: the critic V^π the buffer
        holds (vpi, Stein, Q-Prop); the OC baseline returns V_oc."""
        return rollout.values

    def fit_after_update(self, rollout: Rollout) -> dict[str, float]:
        return {}

    # ---- persistence -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume this baseline mid-training (tensors, arrays, numbers)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore now, or (before ``setup``, the harness's load order) once ``build`` has run."""
        if self.ctx is None:
            self._pending_state = dict(state)
        else:
            self.restore(state)

    def restore(self, state: dict[str, Any]) -> None:
        """Apply a ``state_dict`` to the built networks; the default has no state."""
        if state:
            raise ValueError(f"baseline {self.name!r} has no state to load, got keys {sorted(state)}")

    def trial_info(self) -> dict[str, Any]:
        """Facts a trial records in its ``result.json`` (e.g. the OC cache key it used)."""
        return {}

    def config_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self.config)


class PerSeedGroup(SeedGroup):
    """The default ``SeedGroup``: every seed's own hooks, called seed by seed with its own
    ``Rollout`` and ``Minibatch``. A hook that raises for one seed stops that seed alone
    (``policies.faults``); a dead seed's hooks are not called (its entries are {} or None)."""

    def __init__(self, baselines: Sequence[Baseline], policies: SeedPolicies) -> None:
        self.baselines = list(baselines)
        self.faults = policies.faults
        self._own_loss = type(self.baselines[0]).policy_loss is not Baseline.policy_loss

    def has_own_loss(self) -> bool:
        return self._own_loss

    def reads_seed_policies(self) -> bool:
        """A baseline with its own actor loss is given its seed's SB3 policy (``Minibatch.policy``,
        ``ctx.policy``) up to date; one with the clipped surrogate is taken not to read it."""
        return self._own_loss

    def alive(self) -> list[int]:
        return list(range(len(self.baselines))) if self.faults is None else self.faults.alive_indices()

    def _each(self, hook: str, rollouts: SeedRollouts, missing: Any) -> list[Any]:
        """``hook(rollout)`` of each alive seed; one that raises stops its seed."""
        out = [missing for _ in rollouts]
        for i in self.alive():
            b = self.baselines[i]
            try:
                out[i] = getattr(b, hook)(rollouts[i])
            except Exception as err:
                if self.faults is None:
                    raise
                self.faults.fail_raised(i, f"baseline {b.name!r} {hook}", err)
        return out

    def fit_before_update(self, rollouts: SeedRollouts) -> list[dict[str, float]]:
        return self._each("fit_before_update", rollouts, {})

    def advantages(self, rollouts: SeedRollouts) -> list[np.ndarray]:
        return self._each("advantages", rollouts, None)

    def fit_after_update(self, rollouts: SeedRollouts) -> list[dict[str, float]]:
        return self._each("fit_after_update", rollouts, {})

    def policy_loss(self, mb: StackedMinibatch) -> th.Tensor:
        """(K,) actor losses, each seed's hook on its own ``Minibatch`` (its slice of ``mb``, the
        distribution built on the stacked forward so the gradient reaches that seed's weights);
        a dead seed's loss is 0, as is that of a seed whose hook raises (it fails)."""
        from stable_baselines3.common.distributions import DiagGaussianDistribution

        surrogate = mb.clipped_surrogate
        zero = th.zeros((), dtype=surrogate.dtype, device=surrogate.device)
        per_seed = [zero for _ in self.baselines]
        for i in self.alive():
            b = self.baselines[i]
            dist = DiagGaussianDistribution(mb.mean.shape[-1]).proba_distribution(mb.mean[i], mb.log_std[i])
            one = Minibatch(observations=mb.observations[i], actions=mb.actions[i], old_log_prob=mb.old_log_prob[i],
                            raw_advantages=mb.raw_advantages[i], advantages=mb.advantages[i],
                            indices=mb.indices[i].cpu().numpy(), log_prob=mb.log_prob[i], ratio=mb.ratio[i],
                            distribution=dist, clip_range=mb.clip_range, clipped_surrogate=surrogate[i],
                            policy=b.ctx.policy if b.ctx is not None else None, epoch=mb.epoch)
            try:
                per_seed[i] = b.policy_loss(one)
            except Exception as err:
                if self.faults is None:
                    raise
                self.faults.fail_raised(i, "its baseline's policy_loss", err)
        return th.stack(per_seed)


# ---- what a hook hands back, checked where the harness and the engine take it -------------------
def checked_advantages(name: str, raw: Any, shape: tuple[int, ...], what: str = "advantage") -> np.ndarray:
    """A baseline's ``advantages`` (or, ``what="critic return"``, its ``critic_returns``) as
    float32 of ``shape`` (n_steps, n_envs), every entry finite; else a ``ValueError`` naming the
    baseline (a plug-in's wrong shape or NaN would otherwise surface iterations later as a NaN
    policy). The values are not changed."""
    try:
        out = np.asarray(raw, dtype=np.float32)
    except (TypeError, ValueError) as err:
        raise ValueError(f"baseline {name!r} returned {what}s that are not an array of numbers "
                         f"({type(raw).__name__}: {' '.join(str(err).split())[:120]})") from None
    if out.shape != tuple(shape):
        raise ValueError(f"baseline {name!r} returned {what}s of shape {out.shape}, expected {tuple(shape)}")
    bad = int(out.size - np.count_nonzero(np.isfinite(out)))
    if bad:
        raise ValueError(f"baseline {name!r} returned {bad} non-finite {what}(s) (NaN or ±inf) of {out.size}; "
                         f"every {what} must be a finite number")
    return out


def checked_diagnostics(name: str, hook: str, values: Any) -> dict[str, float]:
    """A ``fit_*`` hook's diagnostics as ``{"baseline/<key>": float}``; NaN is kept (a quantity
    undefined in that iteration), anything that is not a real number is a ``ValueError`` naming
    the baseline, the hook and the key."""
    if values is None:
        values = {}
    if not isinstance(values, Mapping):
        raise ValueError(f"baseline {name!r}: {hook} must return a dict of diagnostics, got {type(values).__name__}")
    out = {}
    for key, value in values.items():
        try:
            if isinstance(value, complex | str | bytes) or not isinstance(key, str):
                raise TypeError
            out[f"baseline/{key}"] = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"baseline {name!r}: {hook} diagnostic {key!r} is {value!r:.60}, not a number") from None
    return out
