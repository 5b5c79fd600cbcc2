"""Experiments: a TOML file → a validated ``Experiment`` → one ``TrialConfig`` per grid cell.

An experiment file looks like this (every key optional except ``name``)::

    name = "quick"
    envs = ["pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"]
    baselines = ["vpi", "oc", "stein", "qprop"]
    seeds = [0, 1]
    iterations = 20                 # PPO iterations of n_steps × n_envs env steps each

    [ppo]                           # PPOConfig fields
    n_steps = 512
    [ppo_overrides."pgbaselines/QuadTrap-v1"]   # per-env PPO overrides
    gamma = 0.99
    [baseline.oc]                   # per-baseline config (the baseline's Config fields)
    horizon = 40
    [baseline.oc-authors]           # an alias: list "oc-authors" in `baselines` to run oc again
    use = "oc"                      # with another config, side by side
    bootstrap = "oc"
    [env."pgbaselines/CarNav-v1"]   # env config (the env's Config fields)
    timeout_penalty = -400.0
    [eval]                          # EvalConfig fields
    every_iterations = 5

A trial is a pure function of its ``TrialConfig`` (which includes the seed): the same config
gives the same numbers. Unknown keys and bad values raise ``ConfigError`` naming the key and
the valid choices.

Also: ``ppo = {...}`` in a [baseline.<name>] section and ``[cell."<env>".<name>]`` tables give one
baseline or one (env, baseline) cell its own keys (``pgbaselines.run.cells``); ``[sweep]`` adds
one-at-a-time variants of the baselines (``pgbaselines.run.sweep``); ``[tune]`` is the search
space of ``pgbaselines tune`` and ``[tuned]`` the provenance it writes into tuned.toml
(``pgbaselines.tune``).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib.resources
import json
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pgbaselines.envs.config_tools import ConfigError, build_config, config_to_dict
from pgbaselines.run.cells import CELL_KEY, PPO_KEY, cell_settings, check_cell_settings, check_cell_tables

PACKAGED_EXPERIMENTS = "pgbaselines.experiments"
# In [baseline.<name>], ``use = "<registered name>"`` makes <name> an alias: the same baseline with
# another config, run side by side (e.g. ``[baseline.oc-authors] use = "oc"; bootstrap = "oc"``).
ALIAS_KEY = "use"
# Tables read by other commands (`pgbaselines tune`, the report), kept in the run folder's document.
SWEEP_KEY = "sweep"  # [sweep]: one-at-a-time variants of the grid's baselines (pgbaselines.run.sweep)
TUNE_KEYS = ("tune", "tuned")  # the search space (pgbaselines.tune.space) and tuned.toml's provenance


def without_alias(section: Mapping[str, Any]) -> dict[str, Any]:
    """A [baseline.<name>] section as the registered baseline's config (the alias key and the
    entry's own PPO keys, see pgbaselines.run.cells, removed)."""
    return {k: v for k, v in section.items() if k not in (ALIAS_KEY, PPO_KEY)}


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters. Defaults: the paper code's settings (DESIGN.md §5 / issue 3)."""

    n_steps: int = 1024  # env steps per env per iteration
    n_envs: int = 1
    batch_size: int = 64
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.998
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantage: bool = True
    target_kl: float | None = None
    net_arch: tuple[int, ...] = (64, 64)
    activation: Literal["tanh", "relu"] = "tanh"
    # initial log σ of the Gaussian policy on actions in [−1, 1]; SB3's default 0 is σ = 1, the
    # whole half range. The OC authors' PPO starts at σ = 0.25 of the half range (log 0.25)
    log_std_init: float = 0.0
    # running mean/std observation normalisation inside the policy, clipped to ±obs_clip (the
    # authors' PPO); baselines still read raw observations (pgbaselines.harness.obs_norm)
    normalize_observations: bool = False
    obs_clip: float = 5.0
    measure_pg_variance: bool = True

    def __post_init__(self) -> None:
        for name in ("n_steps", "n_envs", "batch_size", "n_epochs"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"ppo.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ConfigError("ppo.gamma must be in (0, 1] and ppo.gae_lambda in [0, 1]")
        positive = {"learning_rate": self.learning_rate, "clip_range": self.clip_range,
                    "max_grad_norm": self.max_grad_norm}
        for name, value in positive.items():
            if not value > 0.0:
                raise ConfigError(f"ppo.{name} must be > 0, got {value}")
        if self.ent_coef < 0.0 or self.vf_coef < 0.0:
            raise ConfigError(f"ppo.ent_coef and ppo.vf_coef must be >= 0, got {self.ent_coef}, {self.vf_coef}")
        if self.target_kl is not None and not self.target_kl > 0.0:
            raise ConfigError(f"ppo.target_kl must be > 0 or absent, got {self.target_kl}")
        if not self.net_arch or any(w < 1 for w in self.net_arch):
            raise ConfigError(f"ppo.net_arch must be a non-empty list of layer widths >= 1, got {list(self.net_arch)}")
        if not self.obs_clip > 0.0:
            raise ConfigError(f"ppo.obs_clip must be > 0, got {self.obs_clip}")
        if not -20.0 <= self.log_std_init <= 2.0:
            raise ConfigError(f"ppo.log_std_init must be in [-20, 2] (σ = e^value), got {self.log_std_init}")
        if self.batch_size > self.n_steps * self.n_envs:
            raise ConfigError(
                f"ppo.batch_size ({self.batch_size}) exceeds the rollout size n_steps × n_envs "
                f"({self.n_steps * self.n_envs})"
            )


@dataclass(frozen=True)
class EvalConfig:
    """Periodic evaluation of the deterministic policy on held-out seeds."""

    every_iterations: int = 10  # also after the last iteration; 0 = only at the end
    episodes: int = 20
    seed_offset: int = 100_000  # evaluation seeds: trial seed + offset + episode index
    deterministic: bool = True

    def __post_init__(self) -> None:
        if self.every_iterations < 0:
            raise ConfigError(f"eval.every_iterations must be >= 0 (0 = only at the end), got {self.every_iterations}")
        if self.episodes < 1:
            raise ConfigError(f"eval.episodes must be >= 1, got {self.episodes}")
        if not 0 <= self.seed_offset < 2**31:
            raise ConfigError(f"eval.seed_offset must be in [0, 2^31), got {self.seed_offset}")


@dataclass(frozen=True)
class TrialConfig:
    """Everything one (env, baseline, seed) trial depends on."""

    experiment: str
    env_id: str
    baseline: str
    seed: int
    iterations: int
    ppo: PPOConfig
    eval: EvalConfig
    env_config: Mapping[str, Any] = field(default_factory=dict)
    baseline_config: Mapping[str, Any] = field(default_factory=dict)
    save_model: bool = True
    tensorboard: bool = False

    @property
    def total_timesteps(self) -> int:
        return self.iterations * self.ppo.n_steps * self.ppo.n_envs

    @property
    def baseline_class(self) -> str:
        """The registered baseline behind ``baseline`` (an alias names it with ``use``)."""
        return str(self.baseline_config.get(ALIAS_KEY, self.baseline))

    @property
    def baseline_kwargs(self) -> dict[str, Any]:
        """The config handed to the registered baseline (without the alias key)."""
        return without_alias(self.baseline_config)

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    def digest(self) -> str:
        """Stable hash of the resolved config; a trial folder is only reused for the same one."""
        blob = json.dumps(self.to_dict(), sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrialConfig:
        data = dict(data)
        data["ppo"] = build_config(PPOConfig, data.get("ppo", {}), where="ppo")
        data["eval"] = build_config(EvalConfig, data.get("eval", {}), where="eval")
        return cls(**data)


@dataclass(frozen=True)
class Experiment:
    """A validated experiment: the grid envs × baselines × seeds and what each trial gets."""

    name: str
    description: str
    envs: tuple[str, ...]
    baselines: tuple[str, ...]
    seeds: tuple[int, ...]
    iterations: int
    ppo: Mapping[str, Any]
    ppo_overrides: Mapping[str, Mapping[str, Any]]
    baseline: Mapping[str, Mapping[str, Any]]
    env: Mapping[str, Mapping[str, Any]]
    eval: Mapping[str, Any]
    save_model: bool
    tensorboard: bool
    raw: Mapping[str, Any]  # the resolved TOML document, for the run folder

    selection: Mapping[str, tuple[Any, ...]] = field(default_factory=dict)  # run only these (see load_experiment)
    cell: Mapping[str, Mapping[str, Mapping[str, Any]]] = field(default_factory=dict)  # see pgbaselines.run.cells

    def trials(self) -> list[TrialConfig]:
        """The grid (restricted to ``selection``), seed-major: every env × baseline cell of seed k
        comes before seed k + 1, so a grid stopped part-way has balanced cells. The same seeds
        serve every baseline (paired comparison)."""
        pick = {key: set(values) for key, values in self.selection.items()}
        # per (env, baseline): a baseline entry and a [cell] may add PPO and baseline keys (run.cells)
        settings = {(e, name): cell_settings(self, e, name) for e in self.envs for name in self.baselines}
        ppo = {key: build_config(PPOConfig, keys, where="ppo") for key, (keys, _) in settings.items()}
        ev = build_config(EvalConfig, self.eval, where="eval")
        # every key resolved, defaults included, so the digest and config.json hold the values
        # that make the numbers (a changed default is a changed trial)
        env_cfg = {env_id: resolved_env_config(env_id, self.env.get(env_id, {})) for env_id in self.envs}
        base_cfg = {key: resolved_baseline_config(key[1], section) for key, (_, section) in settings.items()}
        out = []
        for seed in self.seeds:
            for env_id in self.envs:
                for name in self.baselines:
                    if any(value not in pick.get(key, {value}) for key, value in
                           (("seeds", seed), ("envs", env_id), ("baselines", name))):
                        continue
                    out.append(
                        TrialConfig(
                            experiment=self.name,
                            env_id=env_id,
                            baseline=name,
                            seed=seed,
                            iterations=self.iterations,
                            ppo=ppo[env_id, name],
                            eval=ev,
                            env_config=env_cfg[env_id],
                            baseline_config=base_cfg[env_id, name],
                            save_model=self.save_model,
                            tensorboard=self.tensorboard,
                        )
                    )
        return out


_TOP_KEYS = {
    "name": str,
    "description": str,
    "envs": list,
    "baselines": list,
    "seeds": list,
    "iterations": int,
    "ppo": dict,
    "ppo_overrides": dict,
    "baseline": dict,
    "env": dict,
    "eval": dict,
    "save_model": bool,
    "tensorboard": bool,
    CELL_KEY: dict,
    SWEEP_KEY: dict,
    **dict.fromkeys(TUNE_KEYS, dict),
}


def _parse_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax (numbers, booleans, lists, quoted strings) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(document: dict[str, Any], assignments: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` assignments. Quoted segments may contain dots:
    ``env."pgbaselines/CarNav-v1".timeout_penalty=-400``."""
    doc = copy.deepcopy(document)
    for assignment in assignments:
        if "=" not in assignment:
            raise ConfigError(f"--set {assignment!r}: expected key=value, e.g. ppo.n_steps=256")
        key, value = assignment.split("=", 1)
        try:
            node: Any = tomllib.loads(f"{key.strip()} = 0")
        except tomllib.TOMLDecodeError:
            raise ConfigError(f"--set {assignment!r}: {key!r} is not a valid dotted key") from None
        parts = []
        while isinstance(node, dict):
            (k,) = node.keys()
            parts.append(k)
            node = node[k]
        target = doc
        for part in parts[:-1]:
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise ConfigError(f"--set {assignment!r}: {part!r} is not a table")
        target[parts[-1]] = _parse_value(value.strip())
    return doc


def _validate_keys(document: Mapping[str, Any]) -> None:
    for key, value in document.items():
        if key not in _TOP_KEYS:
            raise ConfigError(f"unknown experiment key {key!r}; valid keys: {', '.join(sorted(_TOP_KEYS))}")
        expected = _TOP_KEYS[key]
        if not isinstance(value, expected) or (expected is int and isinstance(value, bool)):
            raise ConfigError(f"experiment key {key!r} must be a {expected.__name__}, got {value!r}")
    for key in ("ppo_overrides", "env", "baseline"):  # tables of tables
        for sub, value in document.get(key, {}).items():
            if not isinstance(value, dict):
                raise ConfigError(f"[{key}.{sub!r}] must be a table of keys, got {value!r}")


def check_env_id(env_id: str) -> None:
    """Our envs and any registered gymnasium id are valid; anything else is a ConfigError."""
    import gymnasium

    import pgbaselines.envs  # noqa: F401 - registers pgbaselines/* ids

    if env_id not in gymnasium.registry:
        ours = sorted(k for k in gymnasium.registry if k.startswith("pgbaselines/"))
        raise ConfigError(
            f"unknown env {env_id!r}; pgbaselines envs: {', '.join(ours) or '(none)'} "
            "(any registered gymnasium id also works)"
        )


def resolved_env_config(env_id: str, given: Mapping[str, Any]) -> dict[str, Any]:
    """Every key of a suite env's config (defaults filled in); other gymnasium ids take none."""
    from pgbaselines.envs import env_config_class

    cls = env_config_class(env_id)
    if cls is None:
        if given:
            raise ConfigError(f"[env.{env_id!r}]: only the pgbaselines envs take a config")
        return {}
    return config_to_dict(build_config(cls, given, where=f"env.{env_id}"))


def resolved_baseline_config(name: str, section: Mapping[str, Any]) -> dict[str, Any]:
    """Every key of a baseline's config (defaults filled in), plus the alias key if any."""
    cls = registered_baseline(name, section)
    config_cls = getattr(cls, "Config", None)
    if config_cls is None or not dataclasses.is_dataclass(config_cls):
        return dict(section)
    full = config_to_dict(build_config(config_cls, without_alias(section), where=f"baseline.{name}"))
    return {**({ALIAS_KEY: section[ALIAS_KEY]} if ALIAS_KEY in section else {}), **full}


def registered_baseline(name: str, section: Mapping[str, Any]) -> type:
    """The registered class behind a baseline entry of an experiment (a name or an alias)."""
    from pgbaselines.baselines import available_baselines, get_baseline_class

    if ALIAS_KEY not in section:
        return get_baseline_class(name)  # raises for an unknown name, listing the known ones
    target = section[ALIAS_KEY]
    if name in available_baselines() and target != name:
        raise ConfigError(f"baseline.{name}.{ALIAS_KEY}: {name!r} is a registered baseline and cannot be an alias "
                          f"of {target!r}; give the alias its own name, e.g. '{target}-{name}'")
    if not isinstance(target, str) or target not in available_baselines():
        raise ConfigError(
            f"baseline.{name}.{ALIAS_KEY}: {target!r} is not a registered baseline; "
            f"known baselines: {', '.join(available_baselines())}"
        )
    return get_baseline_class(target)


# Experiment names and baseline aliases become folder names: one path component of these
# characters, not starting with a dot (no "..", no "/", no absolute paths, no hidden folders).
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.+")


def check_name(name: Any, key: str) -> str:
    """A name that is safe as one folder name, else ``ConfigError`` naming ``key``."""
    if not isinstance(name, str) or not name or name[0] == "." or not set(name) <= _NAME_CHARS or len(name) > 100:
        raise ConfigError(f"{key}: {name!r} is not a valid name; use 1–100 letters, digits, '-', '_', '.', '+' "
                          "(not starting with '.')")
    return name


def _names(value: Any, key: str) -> tuple[str, ...]:
    """A non-empty list of distinct strings (each one trial folder level)."""
    if not isinstance(value, list | tuple) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{key} must be a non-empty list of strings, got {value!r}")
    if len(set(value)) != len(value):
        dup = next(v for v in value if list(value).count(v) > 1)
        raise ConfigError(f"{key}: {dup!r} is listed twice; each must appear once")
    return tuple(value)


def experiment_from_document(document: Mapping[str, Any]) -> Experiment:
    """Validate a TOML document into an ``Experiment`` (every referenced name must exist)."""

    if SWEEP_KEY in document:  # expanded into extra named baseline variants (pgbaselines.run.sweep)
        from pgbaselines.run.sweep import experiment_with_sweep

        return experiment_with_sweep(document)
    _validate_keys(document)
    if "name" not in document:
        raise ConfigError("experiment needs a name (top-level key 'name')")
    check_name(document["name"], "name")
    envs = _names(document.get("envs", ["pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"]), "envs")
    for env_id in envs:
        check_env_id(env_id)
    baselines = _names(document.get("baselines", ["vpi"]), "baselines")
    for name in baselines:
        check_name(name, "baselines")
        registered_baseline(name, document.get("baseline", {}).get(name, {}))
    seeds = tuple(document.get("seeds", [0]))
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**31 for s in seeds):
        raise ConfigError(f"seeds must be a non-empty list of integers in [0, 2^31), got {list(seeds)}")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds must be distinct, got {list(seeds)}")
    iterations = document.get("iterations", 10)
    if not isinstance(iterations, int) or isinstance(iterations, bool) or iterations <= 0:
        raise ConfigError(f"iterations must be > 0, got {iterations}")
    for section, valid in (("ppo_overrides", envs), ("env", envs), ("baseline", baselines)):
        for key in document.get(section, {}):
            if key not in valid:
                raise ConfigError(
                    f"[{section}.{key!r}] names something not in this experiment; valid: {', '.join(valid)}"
                )
    check_cell_tables(document.get(CELL_KEY, {}), envs, baselines)
    exp = Experiment(
        name=document["name"],
        description=document.get("description", ""),
        envs=envs,
        baselines=baselines,
        seeds=seeds,
        iterations=iterations,
        ppo=dict(document.get("ppo", {})),
        ppo_overrides={k: dict(v) for k, v in document.get("ppo_overrides", {}).items()},
        baseline={k: dict(v) for k, v in document.get("baseline", {}).items()},
        env={k: dict(v) for k, v in document.get("env", {}).items()},
        eval=dict(document.get("eval", {})),
        save_model=document.get("save_model", True),
        tensorboard=document.get("tensorboard", False),
        raw={},
        cell={env_id: {k: dict(v) for k, v in row.items()} for env_id, row in document.get(CELL_KEY, {}).items()},
    )
    # The resolved document (defaults filled in) is what the run folder records and compares.
    resolved = {
        "name": exp.name, "description": exp.description, "envs": list(envs), "baselines": list(baselines),
        "seeds": list(seeds), "iterations": iterations, "save_model": exp.save_model, "tensorboard": exp.tensorboard,
        "ppo": exp.ppo, "ppo_overrides": exp.ppo_overrides, "baseline": exp.baseline, "env": exp.env, "eval": exp.eval,
        CELL_KEY: exp.cell, **{key: document.get(key, {}) for key in TUNE_KEYS},
    }
    exp = dataclasses.replace(exp, raw={k: v for k, v in resolved.items() if v != {}})
    if exp.tensorboard:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise ConfigError(
                "tensorboard = true needs the tensorboard package: pip install -c constraints.txt \".[tensorboard]\""
            ) from None
    # Build every sub-config once now so that a bad key fails before any trial starts.
    for env_id in envs:
        build_config(PPOConfig, {**exp.ppo, **exp.ppo_overrides.get(env_id, {})}, where="ppo")
    build_config(EvalConfig, exp.eval, where="eval")
    for name in baselines:
        section = exp.baseline.get(name, {})
        cls = registered_baseline(name, section)
        build_config(cls.Config, without_alias(section), where=f"baseline.{name}")
    check_cell_settings(exp)
    return exp


def packaged_experiments() -> dict[str, Path]:
    root = importlib.resources.files(PACKAGED_EXPERIMENTS)
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def load_document(source: str) -> dict[str, Any]:
    """A packaged experiment name (``quick``, ``paper``, …) or a path to a TOML file."""
    packaged = packaged_experiments()
    if source in packaged:
        path = packaged[source]
    else:
        path = Path(source)
        if not path.is_file():
            raise ConfigError(
                f"experiment {source!r} is neither a packaged experiment ({', '.join(sorted(packaged))}) "
                "nor an existing TOML file"
            )
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: invalid TOML: {err}") from None


def load_experiment(
    source: str,
    assignments: list[str] | None = None,
    envs: list[str] | None = None,
    baselines: list[str] | None = None,
    seeds: list[int] | None = None,
) -> Experiment:
    """Load an experiment; ``envs``/``baselines``/``seeds`` select a part of its grid to run (the
    run folder still records, and resumes, the whole experiment). To change the grid itself use
    ``--set envs=[...]`` etc."""
    exp = experiment_from_document(apply_overrides(load_document(source), assignments or []))
    selection: dict[str, tuple[Any, ...]] = {}
    for key, chosen, flag in (("envs", envs, "--envs"), ("baselines", baselines, "--baselines"),
                              ("seeds", seeds, "--seeds")):
        if not chosen:
            continue
        grid = getattr(exp, key)
        outside = [c for c in chosen if c not in grid]
        if outside:
            raise ConfigError(
                f"{flag}: {outside[0]!r} is not in experiment {exp.name!r} ({key}: {', '.join(map(str, grid))}); "
                f"use --set {key}=[...] to change the grid"
            )
        selection[key] = tuple(chosen)
    return dataclasses.replace(exp, selection=selection)
