"""RL info → model → MPC problem → dataset → fitted V_oc, with the on-disk cache (paper §III)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pgbaselines.baselines.oc import cache
from pgbaselines.baselines.oc.acceptance import acceptance, start_paths
from pgbaselines.baselines.oc.config import ValueConfig, resolve_solver
from pgbaselines.baselines.oc.coverage import probe_episodes
from pgbaselines.baselines.oc.dataset import FAILED, TERMINAL, Dataset, build_dataset
from pgbaselines.baselines.oc.doom import doom_test
from pgbaselines.baselines.oc.fit import ValueFunction, fit_value_function, make_features, support_box
from pgbaselines.baselines.oc.problem import ProblemSpec, problem_from_task
from pgbaselines.baselines.oc.selection import ModelChoice, select_model
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.task_spec import TaskSpec


def value_config(values: Mapping[str, Any] | ValueConfig | None = None) -> ValueConfig:
    """A ``ValueConfig`` as it is, or from flat keys of any section (``{"horizon": 40}``; the
    ``[baseline.oc]`` form, ``ValueConfig.from_flat``)."""
    return values if isinstance(values, ValueConfig) else ValueConfig.from_flat(values or {})


@dataclass
class OCBuild:
    """Everything a build produced (the CLI plots from it)."""

    value: ValueFunction
    stats: dict[str, Any]
    choice: ModelChoice
    problem: ProblemSpec
    key: str
    root: Any
    _dataset: Dataset | None = None

    @property
    def dataset(self) -> Dataset:
        if self._dataset is None:
            self._dataset = cache.load_dataset(self.root, self.key)
            if self._dataset is None:
                raise FileNotFoundError(f"no cached dataset for key {self.key} in {self.root}")
        return self._dataset


def resolve(task: TaskSpec | None, cfg: ValueConfig) -> tuple[ValueConfig, ModelChoice]:
    """The config with the selected model's solver defaults filled in (``config.SOLVER_DEFAULTS``:
    dt, horizon, retries left None), and the model choice (paper §III-B)."""
    if task is None:
        raise ConfigError("the OC baseline needs the env's TaskSpec (RL info) and this env has none")
    choice = select_model(task, cfg.oc.model, dict(cfg.oc.model_params))
    return dataclasses.replace(cfg, oc=resolve_solver(cfg.oc, choice.model.name)), choice


def problem_and_key(task: TaskSpec | None, cfg: ValueConfig) -> tuple[ModelChoice, ProblemSpec, str]:
    """Validate and resolve everything that needs no solving: model, problem, cache key."""
    cfg, choice = resolve(task, cfg)
    assert task is not None
    spec = problem_from_task(choice, task, cfg.oc)
    return choice, spec, cache.cache_key(task, cfg)


def build_or_load(task: TaskSpec | None, config: Mapping[str, Any] | ValueConfig | None = None) -> OCBuild:
    """Build V_oc for ``task`` or load it from the cache."""
    t0 = time.perf_counter()
    cfg = value_config(config)
    choice, spec, key = problem_and_key(task, cfg)
    assert task is not None
    cfg, _ = resolve(task, cfg)  # the key above is of this resolved config
    root = cache.cache_root(cfg.cache_dir)
    text = cache.key_text(task, cfg)
    if cfg.use_cache:
        hit = cache.load_value(root, key, text)
        if hit is None:
            with cache.build_lock(root, key):
                hit = cache.load_value(root, key, text)  # built by another process meanwhile?
                if hit is None:
                    return _build_fresh(task, cfg, choice, spec, key, root, t0)
        vf, stats = hit
        vf.attach_task(task)
        stats = dict(stats, cache_hit=True, wall_time=time.perf_counter() - t0)
        return OCBuild(vf, stats, choice, spec, key, root)
    return _build_fresh(task, cfg, choice, spec, key, root, t0)


def crash_rollouts(ds: Dataset, task: TaskSpec) -> tuple[np.ndarray, np.ndarray]:
    """(OC states, labels) of the dataset's crash rollouts: the failed solves kept because their
    clipped controls crash (each such trajectory's last label is the collision reward)."""
    label = np.asarray(ds.labels)[ds.traj]
    failed = label == FAILED
    crashed = {int(t) for t in np.unique(ds.traj[failed])
               if ds.values[ds.traj == t][np.argmax(ds.step[ds.traj == t])] == task.collision_reward}
    keep = failed & np.isin(ds.traj, sorted(crashed))
    return ds.states[keep], ds.values[keep]


def acceptance_inputs(ds: Dataset, task: TaskSpec, choice: ModelChoice, feats: Any,
                      cfg: ValueConfig, spec: ProblemSpec) -> dict[str, Any]:
    """Figures 4–9's inputs (``acceptance.py``): the label spread (std of the dataset's
    trajectory labels), the dataset's support box, the initial policy's episodes and states, the
    task's doom test, the crash rollouts and the labels' discount per env step."""
    label = np.asarray(ds.labels)[ds.traj]
    free = label != TERMINAL  # the spread of every trajectory label, crash rollouts included
    episodes = probe_episodes(task, cfg.dataset.coverage_episodes, cfg.dataset.coverage_sigma)
    probe = None if episodes is None else episodes.observations[:, list(choice.obs_indices)]
    note = ""
    if probe is None:
        note = ("coverage_episodes = 0" if cfg.dataset.coverage_episodes == 0 else
                f"{task.env_id} is neither a registered nor an adapted env, or its default config has another "
                "TaskSpec: no probe of this task")
    return {"label_spread": float(np.std(ds.values[free])) if free.any() else 0.0, "probe": probe,
            "support": support_box(ds, task, choice.model.state_names, feats, cfg.fit), "probe_note": note,
            "doom": doom_test(task, choice.model, spec), "episodes": episodes, "crash": crash_rollouts(ds, task),
            # the labels' discount per env step: γ per OC step of dt seconds, to the env step
            "return_gamma": float(spec.gamma_step ** (task.dt / spec.dt)), "doom_figures_on": True}


def _build_fresh(task: TaskSpec, cfg: ValueConfig, choice: ModelChoice, spec: ProblemSpec, key: str,
                 root: Any, t0: float) -> OCBuild:
    ds = build_dataset(task, spec, cfg.oc, cfg.dataset)
    feats = make_features(task, choice.model.state_names, choice.model.angle_names, choice.obs_indices,
                          cfg.fit.inputs)
    inputs = acceptance_inputs(ds, task, choice, feats, cfg, spec)
    vf, fit_stats = fit_value_function(ds, feats, task, choice.model.state_names, cfg.fit,
                                       inputs["doom"] if cfg.fit.doom_head else None)
    paths = start_paths(task, spec, cfg.oc, cfg.dataset, choice.model.state_names)
    check = acceptance(vf, task, choice.model.state_names, paths, cfg.dataset.acceptance_paths, **inputs)
    stats: dict[str, Any] = {
        "env_id": task.env_id, "model": choice.model.name, "horizon": spec.horizon, "dt": spec.dt,
        "gamma_step": spec.gamma_step, "Q": list(spec.Q), "R": list(spec.R), "W": list(spec.W),
        "inputs": cfg.fit.inputs, "doom_head": vf.doom is not None, **ds.stats, **fit_stats, "cache_key": key,
        "acceptance": check,
    }
    stats["build_time"] = time.perf_counter() - t0
    if cfg.use_cache:
        cache.save_entry(root, key, vf, stats, ds, cache.key_text(task, cfg))
    stats.update(cache_hit=False, wall_time=time.perf_counter() - t0)
    return OCBuild(vf, stats, choice, spec, key, root, ds)


def build_value_function(task_spec: TaskSpec | None, config: Mapping[str, Any] | ValueConfig | None = None
                         ) -> tuple[ValueFunction, dict[str, Any]]:
    """V_oc for ``task_spec`` (built or loaded) and its stats: dataset size, starts, solve success
    rate, solve time median/p90 [s], infeasible counts, fit validation RMSE, wall time [s],
    cache key, cache hit."""
    b = build_or_load(task_spec, config)
    return b.value, b.stats
