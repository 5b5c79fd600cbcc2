"""What one trial depends on: ``PPOConfig``, ``EvalConfig`` and ``TrialConfig``, whose env and
baseline configs are resolved once into the env's and the baseline's typed ``Config``.

A trial is a pure function of its ``TrialConfig`` (which includes the seed). ``to_dict`` is
what ``config.json`` and the digest hold: every key resolved, defaults included, so a changed
default is a changed trial; ``from_dict`` parses it back (the one resolution of a stored
config, shared by the runner's workers, the store and the report).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from pgbaselines.core.config_tools import ConfigError, build_config, config_to_dict, doc_field
from pgbaselines.core.config_tools import check_name as check_name  # re-exported: run.config and its callers
from pgbaselines.envs.seeding import DEFAULT_SCHEME, ENV_SEEDING_SCHEMES
from pgbaselines.run.json_files import content_digest

# In [baseline.<name>], ``use = "<registered name>"`` makes <name> an alias: the same baseline with
# another config, run side by side (e.g. ``[baseline.oc-authors] use = "oc"; bootstrap = "oc"``).
ALIAS_KEY = "use"
PPO_KEY = "ppo"  # in [baseline.NAME] and [cell.ENV.NAME]: a table of PPO keys (pgbaselines.run.cells)
# How a trial is trained: "sb3" (one process per seed, stock SB3 PPO through BaselinePPO) or
# "vectorized" (every seed of a cell in one process, pgbaselines.engine).
ENGINES = ("sb3", "vectorized")
# Keys that entered the config after run folders existed, with the value those folders ran with:
# at that value a key is left out of the digest, so the older folders' digests stay valid.
_DIGEST_NEUTRAL = {"engine": "sb3", "device": "cpu"}


def without_alias(section: Mapping[str, Any]) -> dict[str, Any]:
    """A [baseline.<name>] section as the registered baseline's config (the alias key and the
    entry's own PPO keys, see pgbaselines.run.cells, removed)."""
    return {k: v for k, v in section.items() if k not in (ALIAS_KEY, PPO_KEY)}


# Upper bounds of the counts (far above the paper's settings: 1024 steps × 1 env, 10 epochs,
# 64×64 networks, 1,000 iterations, 100 evaluation episodes), so that a typo or a damaged file
# is one line here and not an allocation failure deep inside a trial.
MAX_COUNTS = {"n_steps": 2**20, "n_envs": 4096, "batch_size": 2**24, "n_epochs": 10_000, "layer width": 2**16,
              "episodes": 100_000, "iterations": 10_000_000}
MAX_ROLLOUT = 2**24  # env steps per iteration, n_steps × n_envs

# Where each PPOConfig field goes (its ``to`` metadata), so that every key takes one path into the
# model (``pgbaselines.run.trial.model_kwargs``): a keyword of SB3's ``PPO`` of the same name, a part
# of the policy's ``policy_kwargs`` (``policy_kwargs_of``), the number of env copies, or a keyword of
# ``BaselinePPO`` itself of the same name.
SB3, POLICY, ENV, HARNESS = "sb3", "policy", "env", "harness"


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters. Defaults: the settings of the paper authors' public PPO code."""

    n_steps: int = doc_field(1024, "env steps per env per iteration", to=SB3)
    n_envs: int = doc_field(1, "env copies stepped together (rollout = n_steps × n_envs)", to=ENV)
    batch_size: int = doc_field(64, "minibatch size of the PPO epochs", to=SB3)
    n_epochs: int = doc_field(10, "passes over each rollout", to=SB3)
    learning_rate: float = doc_field(3e-4, "Adam learning rate of policy and critic", to=SB3)
    gamma: float = doc_field(0.998, "discount per env step", to=SB3)
    gae_lambda: float = doc_field(0.95, "GAE λ of the critic's advantage", to=SB3)
    clip_range: float = doc_field(0.2, "PPO's ratio clip ε", to=SB3)
    ent_coef: float = doc_field(0.0, "entropy bonus coefficient", to=SB3)
    vf_coef: float = doc_field(0.5, "critic loss coefficient", to=SB3)
    max_grad_norm: float = doc_field(0.5, "gradient-norm clip", to=SB3)
    normalize_advantage: bool = doc_field(True, "standardise each minibatch's advantages (SB3)", to=SB3)
    target_kl: float | None = doc_field(
        None, "stop an iteration's epochs early past 1.5 × this KL; None = never", to=SB3)
    net_arch: tuple[int, ...] = doc_field((64, 64), "hidden widths of the policy and critic MLPs", to=POLICY)
    activation: Literal["tanh", "relu"] = doc_field("tanh", "hidden-layer activation", to=POLICY)
    # SB3's default 0 is σ = 1, the whole half range; the OC authors' PPO starts at σ = 0.25 of the
    # half range (log 0.25)
    log_std_init: float = doc_field(0.0, "initial log σ of the Gaussian policy on actions in [−1, 1]", to=POLICY)
    # inside the policy, as in the authors' PPO; baselines still read raw observations
    # (pgbaselines.harness.obs_norm)
    normalize_observations: bool = doc_field(
        False, "normalise the policy's observations by running mean/std", to=POLICY)
    obs_clip: float = doc_field(5.0, "clip of the normalised observations", to=POLICY)
    measure_pg_variance: bool = doc_field(True, "record the policy-gradient variance of the first epoch", to=HARNESS)

    def __post_init__(self) -> None:
        for name in ("n_steps", "n_envs", "batch_size", "n_epochs"):
            if not 0 < getattr(self, name) <= MAX_COUNTS[name]:
                raise ConfigError(f"ppo.{name} must lie in [1, {MAX_COUNTS[name]:,}], got {getattr(self, name)}")
        if self.n_steps * self.n_envs > MAX_ROLLOUT:
            raise ConfigError(f"ppo.n_steps × ppo.n_envs ({self.n_steps * self.n_envs:,}) exceeds {MAX_ROLLOUT:,} "
                              "env steps per iteration (the rollout buffer is held in memory)")
        if any(isinstance(w, int) and w > MAX_COUNTS["layer width"] for w in self.net_arch):
            raise ConfigError(f"ppo.net_arch: layer widths must be at most {MAX_COUNTS['layer width']:,}")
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

    every_iterations: int = doc_field(10, "also after the last iteration; 0 = only at the end")
    episodes: int = doc_field(20, "evaluation episodes (one per env copy)")
    seed_offset: int = doc_field(100_000, "evaluation seeds: trial seed + offset + episode index")
    deterministic: bool = doc_field(True, "evaluate the policy's mean action")

    def __post_init__(self) -> None:
        if self.every_iterations < 0:
            raise ConfigError(f"eval.every_iterations must be >= 0 (0 = only at the end), got {self.every_iterations}")
        if not 1 <= self.episodes <= MAX_COUNTS["episodes"]:  # one env copy each, all at once
            raise ConfigError(f"eval.episodes must lie in [1, {MAX_COUNTS['episodes']:,}], got {self.episodes}")
        if not 0 <= self.seed_offset < 2**31:
            raise ConfigError(f"eval.seed_offset must be in [0, 2^31), got {self.seed_offset}")


@dataclass(frozen=True)
class TrialConfig:
    """Everything one (env, baseline, seed) trial depends on.

    ``baseline`` is the grid's name (an alias or a registered name), ``baseline_class`` the
    registered baseline behind it; ``env_config`` and ``baseline_config`` are their typed
    ``Config`` instances (None: the defaults, or no config for a gymnasium id without one).
    Fields marked ``experiment_wide`` are set alike for every trial of an experiment, from the
    ``Experiment`` field of the same name (``Experiment.shared_trial_keys``).
    """

    experiment: str = doc_field(doc="name of the experiment the trial belongs to")
    env_id: str = doc_field(doc="gymnasium env id")
    baseline: str = doc_field(doc="the grid's baseline name (a registered name or an alias)")
    seed: int = doc_field(doc="trial seed (Python, numpy, torch, env copies, evaluation)")
    iterations: int = doc_field(doc="PPO iterations of n_steps × n_envs env steps each", experiment_wide=True)
    ppo: PPOConfig = doc_field(doc="PPO hyperparameters")
    eval: EvalConfig = doc_field(doc="periodic evaluation")
    env_config: Any = doc_field(None, "the env's typed Config; None for a gymnasium id without one")
    baseline_config: Any = doc_field(None, "the registered baseline's typed Config")
    baseline_class: str = doc_field("", 'registered baseline behind ``baseline``; "" = ``baseline`` itself')
    save_model: bool = doc_field(True, "write model.zip at the end", experiment_wide=True)
    tensorboard: bool = doc_field(False, "write TensorBoard event files (sb3 engine only)", experiment_wide=True)
    engine: str = doc_field("sb3", '"sb3" or "vectorized" (ENGINES)', experiment_wide=True)
    env_seeding: str = doc_field(DEFAULT_SCHEME, "version of the trial's random streams: env copies' seeds, "
                                 'stochastic evaluation (pgbaselines.envs.seeding)', experiment_wide=True)
    device: str = doc_field("cpu", "torch device of the vectorized engine's update (the rollout stays on the CPU)",
                            experiment_wide=True)

    def __post_init__(self) -> None:
        if not 0 < self.iterations <= MAX_COUNTS["iterations"]:
            raise ConfigError(f"iterations must lie in [1, {MAX_COUNTS['iterations']:,}], got {self.iterations}")
        if self.engine not in ENGINES:
            raise ConfigError(f"engine: {self.engine!r} is not valid; choose one of {', '.join(ENGINES)}")
        if self.env_seeding not in ENV_SEEDING_SCHEMES:
            raise ConfigError(f"env_seeding: {self.env_seeding!r} is not valid; "
                              f"choose one of {', '.join(ENV_SEEDING_SCHEMES)}")
        if not isinstance(self.device, str) or not self.device:
            raise ConfigError(f"device: {self.device!r} is not a torch device name (e.g. 'cpu', 'cuda')")
        if self.engine == "vectorized" and self.tensorboard:
            raise ConfigError("tensorboard = true needs engine = 'sb3' (the vectorized engine writes no event files)")
        if self.engine == "sb3" and self.device != "cpu":
            raise ConfigError(f"device = {self.device!r} needs engine = 'vectorized'; the sb3 engine runs on the CPU")
        if not self.baseline_class:
            object.__setattr__(self, "baseline_class", self.baseline)
        if isinstance(self.env_config, Mapping) or self.env_config is None:
            object.__setattr__(self, "env_config", typed_env_config(self.env_id, self.env_config or {}))
        if isinstance(self.baseline_config, Mapping) or self.baseline_config is None:
            object.__setattr__(self, "baseline_config",
                               typed_baseline_config(self.baseline, self.baseline_class, self.baseline_config or {}))

    @property
    def total_timesteps(self) -> int:
        return self.iterations * self.ppo.n_steps * self.ppo.n_envs

    @property
    def is_alias(self) -> bool:
        return self.baseline_class != self.baseline

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name == "baseline_class":
                continue
            value = getattr(self, f.name)
            if f.name == "env_config":
                value = {} if value is None else config_to_dict(value)
            elif f.name == "baseline_config":
                value = {**({ALIAS_KEY: self.baseline_class} if self.is_alias else {}), **config_to_dict(value)}
            else:
                value = config_to_dict(value)
            out[f.name] = value
        return out

    def digest(self) -> str:
        """Stable hash of the resolved config; a trial folder is only reused for the same one."""
        return trial_digest(self.to_dict())

    def cell_key(self) -> str:
        """The digest of everything but the seed: trials with equal keys form one grid cell that
        the vectorized engine trains in one process."""
        return trial_digest({**self.to_dict(), "seed": 0})

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrialConfig:
        data = dict(data)
        data["ppo"] = build_config(PPOConfig, data.get("ppo", {}), where="ppo")
        data["eval"] = build_config(EvalConfig, data.get("eval", {}), where="eval")
        section = dict(data.get("baseline_config") or {})
        data["baseline_class"] = str(section.pop(ALIAS_KEY, data["baseline"]))
        data["baseline_config"] = section
        data.setdefault("env_seeding", "v1")  # stored before seeding schemes had names: seed + i
        return cls(**data)


def trial_digest(trial: Mapping[str, Any]) -> str:
    """The digest of a trial config in its ``to_dict`` / config.json form. Keys at the value that
    older run folders ran with are left out (``_DIGEST_NEUTRAL``), and ``env_seeding`` stands for
    what it changes of the trial (``digest_seeding``), so those folders keep their digests."""
    data = {k: v for k, v in trial.items() if not (k in _DIGEST_NEUTRAL and v == _DIGEST_NEUTRAL[k])}
    scheme = digest_seeding(trial)
    if scheme is None:
        data.pop("env_seeding", None)
    else:
        data["env_seeding"] = scheme
    return content_digest(data)


def digest_seeding(trial: Mapping[str, Any]) -> str | None:
    """The scheme a trial's digest names, None where it computes v1's trial
    (``pgbaselines.envs.seeding``): v1; v2 with one env copy (v1's seeds, v1's evaluation noise);
    v3 with one copy and deterministic evaluation. v3 is named "v2" where it computes v2's trial:
    the vectorised engine with deterministic evaluation (that engine honoured v2's seeds)."""
    scheme = trial.get("env_seeding")
    ppo, evaluation = trial.get("ppo"), trial.get("eval")
    n_envs = ppo.get("n_envs") if isinstance(ppo, Mapping) else None
    stochastic = isinstance(evaluation, Mapping) and evaluation.get("deterministic") is False
    if scheme in (None, "v1") or (n_envs == 1 and (scheme == "v2" or not stochastic)):
        return None
    if scheme == "v3" and not stochastic and trial.get("engine") == "vectorized":
        return "v2"
    return str(scheme)


def typed_env_config(env_id: str, given: Mapping[str, Any]) -> Any:
    """A suite env's typed config (defaults filled in); None for other gymnasium ids, which take none."""
    from pgbaselines.envs import env_config_class

    config_class = env_config_class(env_id)
    if config_class is None:
        if given:
            raise ConfigError(f"[env.{env_id!r}]: only the pgbaselines envs take a config")
        return None
    return build_config(config_class, given, where=f"env.{env_id}")


def typed_baseline_config(name: str, registered: str, given: Mapping[str, Any]) -> Any:
    """The registered baseline's typed config built strictly from ``given`` (alias key removed)."""
    from pgbaselines.baselines import get_baseline_class

    config_class = get_baseline_class(registered).Config
    return build_config(config_class, without_alias(given), where=f"baseline.{name}")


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
