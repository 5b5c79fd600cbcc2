"""A tuning plan: one study per (env, baseline) cell, its trial configs, and the fairness checks.

Fair means every baseline of an env gets the same number of tuning trials and the same env
steps per trial (budget parity: the same seeds, iterations and ``n_steps × n_envs``), and no
tuning run shares a seed with an evaluation run — neither a training env copy
(``copy_seeds`` / ``sb3_copy_seeds`` of the seed, by engine) nor an evaluation episode
(``seed + eval.seed_offset + j``). Everything here is checked before anything is written.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from pgbaselines.core.config_tools import ConfigError, build_config, config_to_dict
from pgbaselines.envs.seeding import copy_seeds, sb3_copy_seeds
from pgbaselines.run.config import Experiment, PPOConfig, TrialConfig
from pgbaselines.run.store import env_slug
from pgbaselines.tune.space import Param, TuneSpec, parse_tune_spec


@dataclass(frozen=True)
class StudyCell:
    """One (env, baseline) study: the experiment's own trial of the cell (its default settings,
    first seed) and the searched parameters."""

    env_id: str
    baseline: str
    base: TrialConfig
    params: tuple[Param, ...]
    study_name: str

    @property
    def label(self) -> str:
        return f"{env_slug(self.env_id)}/{self.baseline}"

    def default_values(self) -> dict[str, Any] | None:
        """The cell's own settings as a point of the space, or None when one lies outside it
        (then the study does not start from the defaults)."""
        values = {p.name: getattr(self.base.ppo if p.scope == "ppo" else self.base.baseline_config, p.key)
                  for p in self.params}
        return values if all(p.contains(values[p.name]) for p in self.params) else None


@dataclass(frozen=True)
class Budget:
    trials: int
    seeds: int
    iterations: int
    steps_per_iteration: int

    @property
    def per_trial(self) -> int:
        return self.seeds * self.iterations * self.steps_per_iteration

    @property
    def total(self) -> int:
        return self.trials * self.per_trial

    def describe(self) -> str:
        return (f"{self.trials} trials × {self.seeds} seeds × {self.iterations} iterations × "
                f"{self.steps_per_iteration:,} env steps = {self.total:,} env steps")


@dataclass(frozen=True)
class TuningPlan:
    experiment: Experiment
    spec: TuneSpec
    cells: tuple[StudyCell, ...]

    def budget(self, cell: StudyCell) -> Budget:
        trial = tuning_trial(cell, {}, self.spec.seeds[0], self.spec.iterations)
        return Budget(self.spec.trials, len(self.spec.seeds), trial.iterations, trial.ppo.n_steps * trial.ppo.n_envs)

    def parity_lines(self) -> list[str]:
        """One line per env: what every baseline gets (after ``check_parity``)."""
        out = []
        for env_id in self.experiment.envs:
            cells = [c for c in self.cells if c.env_id == env_id]
            out.append(f"budget parity on {env_id}: {', '.join(c.baseline for c in cells)} each get "
                       f"{self.budget(cells[0]).describe()}")
        return out


def tuning_trial(cell: StudyCell, values: dict[str, Any], seed: int, iterations: int) -> TrialConfig:
    """The ``TrialConfig`` of one tuning run: the cell's trial with the searched keys set to
    ``values`` (Optuna parameter names), a tuning seed, the tuning iterations, no saved model."""
    ppo_keys = {p.key: values[p.name] for p in cell.params if p.scope == "ppo" and p.name in values}
    own_keys = {p.key: values[p.name] for p in cell.params if p.scope == "baseline" and p.name in values}
    ppo = build_config(PPOConfig, {**config_to_dict(cell.base.ppo), **ppo_keys}, where="ppo")
    base_config = cell.base.baseline_config
    baseline_config = build_config(type(base_config), {**config_to_dict(base_config), **own_keys},
                                   where=f"baseline.{cell.baseline}")
    return dataclasses.replace(cell.base, seed=seed, iterations=iterations, ppo=ppo, baseline_config=baseline_config,
                               save_model=False, tensorboard=False)


def _env_seeds(seed: int, n_envs: int, trial: TrialConfig) -> set[int]:
    """Every env seed a run of ``seed`` uses: its training copies and its evaluation episodes."""
    copies = copy_seeds if trial.engine == "vectorized" else sb3_copy_seeds
    training = set(copies(seed, n_envs, trial.env_seeding))
    return training | {seed + trial.eval.seed_offset + j for j in range(trial.eval.episodes)}


def check_seeds(exp: Experiment, spec: TuneSpec, cells: list[StudyCell]) -> None:
    """Tuning seeds disjoint from the evaluation seeds (the experiment's and tuned.toml's)."""
    evaluation = sorted(set(exp.seeds) | set(spec.eval_seeds))
    shared = sorted(set(spec.seeds) & set(evaluation))
    if shared:
        raise ConfigError(f"tune.seeds: {shared[0]} is also an evaluation seed (seeds and tune.eval_seeds: "
                          f"{', '.join(map(str, evaluation))}); tuning seeds must be disjoint from evaluation seeds")
    for cell in cells:
        n_envs = cell.base.ppo.n_envs
        for s in spec.seeds:
            mine = _env_seeds(s, n_envs, cell.base)
            for e in evaluation:
                if mine & _env_seeds(e, n_envs, cell.base):
                    raise ConfigError(
                        f"tune.seeds: tuning seed {s} and evaluation seed {e} share env seeds on {cell.env_id} "
                        f"(n_envs {n_envs}, eval.episodes {cell.base.eval.episodes}, eval.seed_offset "
                        f"{cell.base.eval.seed_offset}); move the tuning seeds further from the evaluation seeds")


def check_space_values(spec: TuneSpec, cells: list[StudyCell]) -> None:
    """Every bound and choice of the space makes a valid config in every cell it applies to."""
    for cell in cells:
        for p in cell.params:
            for value in p.probe_values():
                try:
                    tuning_trial(cell, {p.name: value}, spec.seeds[0], spec.iterations)
                except ConfigError as err:
                    raise ConfigError(f"{p.where(cell.baseline)}: {value!r} is not a valid setting for "
                                      f"{cell.baseline} on {cell.env_id} ({err})") from None


def check_parity(plan: TuningPlan) -> None:
    """The same budget for every baseline of an env, else a ConfigError naming the budgets."""
    for env_id in plan.experiment.envs:
        budgets = {c.baseline: plan.budget(c) for c in plan.cells if c.env_id == env_id}
        if len({b.total for b in budgets.values()}) > 1:
            listed = "; ".join(f"{name} gets {b.describe()}" for name, b in budgets.items())
            raise ConfigError(f"budget differs between baselines on {env_id}: {listed}; every baseline must get "
                              "the same ppo.n_steps × ppo.n_envs (set them in [ppo] or [ppo_overrides], "
                              "not per baseline or per cell)")


def make_plan(exp: Experiment, trials: int | None = None) -> TuningPlan:
    """The validated plan of an experiment with a ``[tune]`` table (nothing is written)."""
    spec = parse_tune_spec(exp, trials)
    grid = dataclasses.replace(exp, selection={}).trials()
    first = {(t.env_id, t.baseline): t for t in grid if t.seed == exp.seeds[0]}
    cells = [StudyCell(env_id, name, first[env_id, name], spec.params_for(name),
                       f"{exp.name}/{env_slug(env_id)}/{name}")
             for env_id in exp.envs for name in exp.baselines]
    check_seeds(exp, spec, cells)
    check_space_values(spec, cells)
    plan = TuningPlan(exp, spec, tuple(cells))
    check_parity(plan)
    return plan
