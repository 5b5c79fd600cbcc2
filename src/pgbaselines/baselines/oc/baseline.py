"""``oc``: the optimal-control value function V_oc as the policy-gradient baseline (the paper).

b(s_t) = V_oc(x_t), x_t = the OC-state components of the observation s_t (paper §III-D).

- ``bootstrap = "oc"`` (default; the authors' public code, ``ppo1/pposgd_simple.py``: the loaded
  V_oc *is* the value inside ``add_vtarg_and_adv``, frozen by ``vf_switch=no``): GAE(γ, λ)
  computed with V_oc as the value everywhere, λ = ``gae_lambda`` (default 0.95, their
  ``ppo_params.json``; None = PPO's λ). With λ < 1 the λ-return itself bootstraps on V_oc,
  the only place a state baseline changes the expected update; λ = 1 makes V_oc a pure b(s).
- ``bootstrap = "critic"`` (the paper text's eq. "gae actor critic"): A_t = G^λ_t − V_oc(x_t),
  with G^λ_t = GAE(V^π)_t + V^π(s_t) the TD(λ) return of the critic (``rollout.returns``).

At a time-limit truncation (``bootstrap = "oc"``) the λ-return either stops
(``truncation = "terminal"``, default: the authors' env ends the episode with done = True and
no bootstrap, and CarNav-v1's timeout pays −400 like a crash) or bootstraps on γ V_oc of the
final state (``truncation = "v_oc"``); never on V^π. The critic V^π still trains (it serves
the ``critic`` form and the diagnostics) but does not enter the ``oc`` advantage.

The OC information is used four ways, each an arm of its own (issue #42): ``oc`` (this module,
the authors' code: frozen V_oc inside GAE — the paper's method); ``oc-critic``, the paper text's
form, is this baseline with ``bootstrap = "critic"`` — a packaged alias, not a registered name
(``[baseline.oc-critic] use = "oc"`` in ``paper-variants``; any experiment may define it so);
``oc-init`` (``baseline_init.py``: a V^π critic distilled to V_oc before the first iteration,
then trained as PPO's critic) and ``oc-shaping`` (``baseline_shaping.py``: potential-based
reward shaping with Φ = V_oc) are extensions, not in the paper. ``VocBaseline`` is what the
arms share.

V_oc is built (or loaded from the cache) at ``setup`` and frozen during training. The config is
flat: every key of ``OCConfig``, ``DatasetConfig`` and ``FitConfig`` (see ``config.py``), plus
``cache_dir``, ``use_cache``, ``bootstrap``, ``gae_lambda``, ``truncation``, ``require_acceptance``
(default true: refuse a V_oc failing its acceptance check) and ``lazy`` (build at the first
``advantages`` call instead of at ``setup``, so that a reloaded model whose V_oc comes from
``load_state_dict`` never solves).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from pgbaselines.baselines.base import (
    Baseline,
    BaselineContext,
    MemoryRequest,
    PerSeedGroup,
    Rollout,
    SeedGroup,
    SeedPolicies,
    SeedRollouts,
    compute_gae,
)
from pgbaselines.baselines.figures import BaselineFigure, FigureRequest
from pgbaselines.baselines.oc.config import DatasetConfig, FitConfig, OCConfig, ValueConfig
from pgbaselines.baselines.oc.fit import ValueFunction
from pgbaselines.baselines.oc.pipeline import build_or_load, build_value_function, problem_and_key
from pgbaselines.baselines.registry import register_baseline
from pgbaselines.core.config_tools import ConfigError, doc_field
from pgbaselines.envs.task_spec import TaskSpec

__all__ = ["OCBaselineConfig", "OptimalControlBaseline", "VocBaseline", "VocConfig", "build_value_function"]

@dataclass(frozen=True)
class VocConfig(FitConfig, DatasetConfig, OCConfig):
    """The keys every arm holding a V_oc shares (``oc``, ``oc-init``, ``oc-shaping``): every key of
    ``OCConfig`` (the MPC problem), ``DatasetConfig`` (the starts and labels) and ``FitConfig``
    (the MLP), flat, plus the cache and acceptance settings.

    Flat because ``[baseline.oc]`` and a trial's ``config.json`` (so its digest) hold one level
    of keys; the sections' fields are inherited with their docs, and ``value_config`` sends each
    key back to its section by name (``ValueConfig.from_flat``, as the command line does)."""

    require_acceptance: bool = doc_field(True, "refuse a V_oc that fails its acceptance check")
    cache_dir: str | None = doc_field(None, "OC cache folder (default: the user cache folder)")
    use_cache: bool = doc_field(True, "load/store V_oc in the OC cache")
    lazy: bool = doc_field(False, "build V_oc at the first advantages() call instead of at setup")

    def __post_init__(self) -> None:
        self.value_config()  # validates every section (ConfigError with the key's name)

    def value_config(self) -> ValueConfig:
        """The V_oc pipeline's config: the three sections and the cache settings, each key by name."""
        return ValueConfig.from_flat({key: getattr(self, key) for key in ValueConfig.flat_keys()})


@dataclass(frozen=True)
class OCBaselineConfig(VocConfig):
    """Config of the ``oc`` baseline: the shared V_oc keys (``VocConfig``) plus how the advantage
    uses V_oc. (A key's position does not enter a trial's digest: config.json is key-sorted.)"""

    bootstrap: Literal["oc", "critic"] = doc_field(
        "oc", "\"oc\": V_oc inside GAE (authors' code); \"critic\": G^λ(V^π) − V_oc")
    gae_lambda: float | None = doc_field(0.95, "λ of the \"oc\" form (authors' ppo_params.json); None = PPO's λ")
    truncation: Literal["terminal", "v_oc"] = doc_field(
        "terminal", "at a time-limit end: stop the λ-return, or bootstrap γ V_oc")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.gae_lambda is not None and not 0.0 <= self.gae_lambda <= 1.0:
            raise ConfigError(f"gae_lambda: must be in [0, 1] or None, got {self.gae_lambda}")


def _check_acceptance(config: Any, task_spec: Any, stats: dict[str, Any]) -> None:
    """Refuse a V_oc that fails its acceptance check (``acceptance.py``) unless the config says
    ``require_acceptance = false``."""
    check = stats.get("acceptance") or {}
    if config.require_acceptance and not check.get("passed", False):
        failing = "; ".join(check.get("failing", ["no acceptance check in the cache entry"]))
        raise ConfigError(f"V_oc of {task_spec.env_id} fails its acceptance check ({failing}); fix the OC config "
                          "or set require_acceptance = false in the baseline's table to run on it anyway")


class VocBaseline(Baseline):
    """What every arm using the OC information shares: V_oc built (or loaded from the cache) at
    ``setup`` and frozen, its acceptance check, the model note, the heatmap, persistence and the
    trial facts. Not registered itself; ``oc``, ``oc-init`` and ``oc-shaping`` are its arms and
    differ only in how V_oc enters the update. ``extra_state`` names a subclass's own state keys."""

    Config: ClassVar[type] = VocConfig
    config: VocConfig
    requires_task_spec = True
    diagnostics: ClassVar[Mapping[str, str]] = {"v_oc_mean": "V_oc mean", "v_oc_std": "V_oc std"}
    extra_state: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config: Any = None) -> None:
        super().__init__(config)
        self.value: ValueFunction | None = None
        self.cache_key: str | None = None
        self.stats: dict[str, Any] = {}
        self._diag: dict[str, float] = {}
        self._values: np.ndarray | None = None  # V_oc of the last rollout's states

    # ---- lifecycle ---------------------------------------------------------------------------
    @classmethod
    def prepare(cls, config: Any, task_spec: Any, workers: int) -> dict[str, Any]:
        """Build V_oc into the cache once, with the runner's workers, before the trials start
        (trials then load it; ``n_workers`` is not part of the cache key, so nothing changes)."""
        if not config.use_cache:
            return {}
        cfg = config.value_config()
        cfg = dataclasses.replace(cfg, dataset=dataclasses.replace(cfg.dataset, n_workers=max(1, workers)))
        b = build_or_load(task_spec, cfg)
        _check_acceptance(config, task_spec, b.stats)
        return {"model": b.choice.model.name, "cache_key": b.key, "cache_hit": b.stats.get("cache_hit"),
                "seconds": round(float(b.stats.get("wall_time", 0.0)), 1)}

    @classmethod
    def env_notes(cls, task_spec: TaskSpec | None) -> dict[str, str]:
        """The OC model the selection rule (paper §III-B) picks, and each candidate's verdict."""
        from pgbaselines.baselines.oc.selection import select_model

        title = "OC model (paper §III-B selection)"
        if task_spec is None:
            return {title: "- (no TaskSpec)"}
        try:
            choice = select_model(task_spec)
        except ConfigError as err:
            return {title: f"none — {err}"}
        why = "; ".join(f"{c.model}: {c.reason(task_spec)}" for c in choice.checks)
        return {title: f"{choice.model.name} (the simplest passing candidate) — {why}"}

    @classmethod
    def report_figures(cls, request: FigureRequest) -> list[BaselineFigure]:
        from pgbaselines.baselines.oc.value_map import report_heatmap

        return [report_heatmap(request)]

    @classmethod
    def report_facts(cls, request: FigureRequest) -> dict[str, str]:
        """The MPC's closed-loop ceiling on this env (``closed_loop.py``), read from the OC cache."""
        from pgbaselines.baselines.oc.closed_loop import ceiling_facts
        from pgbaselines.baselines.oc.value_map import task_with_config

        return ceiling_facts(task_with_config(request), request.config.value_config(), request.env_id)

    @classmethod
    def memory_per_seed(cls, config: Any, request: MemoryRequest) -> int:
        """Each seed's own V_oc (weights) and one rollout's evaluation through it (its inputs,
        at most sin and cos of every observation entry, and two arrays per hidden layer), float64."""
        n_in, hidden = 2 * request.obs_dim, tuple(config.hidden)
        widths = (n_in, *hidden, 1)
        weights = sum((a + 1) * b for a, b in itertools.pairwise(widths))
        return 8 * (weights + request.rollout_rows * (3 * n_in + 2 * sum(hidden)))

    def build(self, ctx: BaselineContext) -> None:
        cfg = self.config.value_config()
        _, _, key = problem_and_key(ctx.task_spec, cfg)  # model selection and problem checks, no solving
        if self.value is not None and self.cache_key == key:
            self.value.attach_task(ctx.task_spec)
            return  # restored by load_state_dict (a reloaded model never solves)
        self.cache_key = key
        self.value = None
        if not self.config.lazy:
            self._ensure_value()

    def _ensure_value(self) -> ValueFunction:
        if self.value is None:
            assert self.ctx is not None, "setup() first"
            b = build_or_load(self.ctx.task_spec, self.config.value_config())
            _check_acceptance(self.config, self.ctx.task_spec, b.stats)
            self.value, self.stats, self.cache_key = b.value, b.stats, b.key
        return self.value

    def _v_oc(self, observations: np.ndarray) -> np.ndarray:
        """V_oc(x_t) of observations (n_steps, n_envs, …); records its diagnostics."""
        v = self._ensure_value()(observations).astype(np.float32)
        self._diag = {"v_oc_mean": float(v.mean()), "v_oc_std": float(v.std())}
        self._values = v
        return v

    def fit_after_update(self, rollout: Rollout) -> dict[str, float]:
        return dict(self._diag)

    # ---- persistence -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        if self.value is None:
            return {"cache_key": self.cache_key}
        return {"cache_key": self.cache_key, "value": self.value.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restored at once, also before ``setup``: V_oc needs no context (``build`` then
        finds it and does not solve)."""
        unknown = sorted(set(state) - {"cache_key", "value", *self.extra_state})
        if unknown:
            raise ValueError(f"baseline {self.name!r}: unexpected state keys {unknown}")
        self.cache_key = state.get("cache_key")
        if state.get("value") is not None:
            self.value = ValueFunction.from_state_dict(state["value"])
            if self.ctx is not None and self.ctx.task_spec is not None:
                self.value.attach_task(self.ctx.task_spec)

    def trial_info(self) -> dict[str, Any]:
        keep = ("model", "dataset_size", "n_starts", "solve_success_rate", "fit_val_rmse", "fit_val_r2",
                "cache_hit", "wall_time")
        check = self.stats.get("acceptance") or {}
        figures = ("passed", "start_error_ratio", "progress_rank_corr", "v_start", "v_trap", "v_trap_approach",
                   "obstacle_contrast_min", "coverage_share", "beyond_support_rise", "doom_gap", "crash_error_ratio",
                   "return_rank_corr", "speed_gap")
        return {"oc_cache_key": self.cache_key, **{f"oc_{k}": self.stats[k] for k in keep if k in self.stats},
                **{f"oc_acceptance_{k}": check[k] for k in figures if k in check}}


@register_baseline("oc")
class OptimalControlBaseline(VocBaseline):
    summary = "optimal-control value function V_oc (casadi/IPOPT MPC dataset + MLP) as baseline"
    Config = OCBaselineConfig
    config: OCBaselineConfig

    @classmethod
    def seed_group(cls, baselines: Sequence[Baseline], policies: SeedPolicies) -> SeedGroup:
        """Each seed's own hooks, but the advantages of every alive seed in one call
        (``OCSeedGroup``)."""
        return OCSeedGroup(baselines, policies)

    def advantages(self, rollout: Rollout) -> np.ndarray:
        if self.config.bootstrap == "critic":
            v = self._v_oc(rollout.observations)
            return (np.asarray(rollout.returns, dtype=np.float32) - v).astype(np.float32)  # G^λ_t − V_oc(x_t)
        return self._gae_with_v_oc([self], [rollout])[0]

    def value_estimates(self, rollout: Rollout) -> np.ndarray:
        """V_oc of the rollout's states, what both forms compare the returns with (computed by
        ``advantages`` just before)."""
        v = self._values
        return v if v is not None and v.shape == rollout.rewards.shape else self._v_oc(rollout.observations)

    @staticmethod
    def _gae_with_v_oc(ocs: Sequence[OptimalControlBaseline], rollouts: Sequence[Rollout]) -> list[np.ndarray]:
        """The ``bootstrap = "oc"`` advantage of each seed (same config): GAE(γ, λ) with V_oc as the
        value, the reward at a time-limit end per ``truncation``; one recursion over every seed's
        columns."""
        values, lasts, rewards = [], [], []
        for b, r in zip(ocs, rollouts, strict=True):
            vf = b._ensure_value()
            values.append(b._v_oc(r.observations))
            lasts.append(vf(r.last_observations).astype(np.float32))
            rewards.append(r.rewards_at_truncation(vf if b.config.truncation == "v_oc" else None))
        first = ocs[0].config
        lam = rollouts[0].gae_lambda if first.gae_lambda is None else first.gae_lambda
        adv = compute_gae(np.concatenate(rewards, axis=1), np.concatenate(values, axis=1),
                          np.concatenate([r.episode_starts for r in rollouts], axis=1), np.concatenate(lasts),
                          np.concatenate([r.last_dones for r in rollouts]), rollouts[0].gamma, lam)
        edges = np.cumsum([0, *(r.n_envs for r in rollouts)])
        return [adv[:, edges[i]:edges[i + 1]].astype(np.float32) for i in range(len(rollouts))]


class OCSeedGroup(PerSeedGroup):
    """``oc`` over the K seeds of a cell: V_oc is evaluated seed by seed (one call on every seed's
    states stacked changes the row count of V_oc's matrix products, and MKL's blocking then
    changes a seed's values in the last bits, so a seed would depend on its cell); the GAE
    recursion, elementwise over env columns, runs once over every alive seed's columns (one
    Python loop instead of K)."""

    def advantages(self, rollouts: SeedRollouts) -> list[np.ndarray]:
        alive = self.alive()
        ocs = [self.baselines[i] for i in alive]
        parts = [rollouts[i] for i in alive]
        first = ocs[0].config if ocs else None
        same = (first is not None and all(isinstance(b, OptimalControlBaseline) and b.config == first for b in ocs)
                and len({(r.gamma, r.gae_lambda) for r in parts}) == 1)
        if first is None or not same or first.bootstrap == "critic":
            return super().advantages(rollouts)
        out: list[np.ndarray | None] = [None for _ in rollouts]
        for i, adv in zip(alive, OptimalControlBaseline._gae_with_v_oc(ocs, parts), strict=True):
            out[i] = adv
        return out  # type: ignore[return-value]
