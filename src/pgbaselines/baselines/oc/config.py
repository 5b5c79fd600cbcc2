"""Frozen configs of the OC-baseline pipeline: problem/solver, dataset, fit, and their union.

Why the defaults (``pgbaselines perf oc`` measures their cost; ``pgbaselines oc-value --sweep``
and the acceptance figures in ``reports/voc-acceptance/`` judge the fit):

- ``horizon = 40`` OC steps of ``dt = 0.3 s`` = 12 s of motion: at CarNav's Dubins speed (1 m/s)
  enough to reach the goal from almost anywhere on the 10 m map, and the quadrotor climbs around
  QuadTrap's obstacles in 4–9 s. A longer horizon at a finer step reaches no further and solves
  slower. The OC step spans several env steps, so the label discount is a rate per second
  (``label_gamma`` per env step, or the authors' value-iteration discount by robot type) and V_oc
  is on the RL's time scale.
- ``integrator = "rk4"``: the paper's forward Euler is exact only at the env's own step; at the
  coarser OC step RK4 converges more often.
- ``initial_guess = "path"``, ``warm_start = False``: the geodesic grid path to the goal is a
  better guess than the previous (random) start's solution, and needs no chaining.
- ``retries = 0`` except where a model needs them (``SOLVER_DEFAULTS``): on the car and the
  quadrotor, retries recover few starts for the time of many fresh ones.
- ``obstacle_checks = 0`` puts keep-out checks ≤ 0.3 m apart along each step: with checks at the
  knots only, fast trajectories cut the corners of the collision zones between knots.
- Q = diag(1, 1) [1/m²], R_i = 0.1 / (half range of u_i)² (a full-scale control costs as much
  as 0.32 m of position error), W = diag(0.2, 0.2) [1/m²] (W < Q keeps the position cost convex).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from pgbaselines.core.config_tools import ConfigError, build_config, doc_field

# The label discount per robot type when ``label_gamma`` is None: (γ, its time step [s]) of the
# authors' value iteration — the car's γ = 0.93 per 0.6 s step (``value_iteration_car_3d.py``),
# the quadrotor's 0.98 per 0.3 s (``value_iteration_6d_xubo_version_1.py``). Converted to a
# step of Δt seconds as γ^(Δt / step): per 0.1 s CarNav step 0.93^(1/6) = 0.9880, per 0.05 s
# QuadTrap step 0.98^(1/6) = 0.9966, per 0.2 s HighwayNav step 0.93^(1/3) = 0.9761. A goal
# 10 s away is then worth 1000 · 0.93^(10/0.6) ≈ 298 on the car, where PPO's γ = 0.998 per
# step (≈ 819) leaves V_oc nearly flat and its fit error larger than its variation.
# The point mass (PointMaze) has no authors' value: its default is the suite's PPO γ = 0.998 per
# 0.01 s PointMaze step (0.818 per second), so V_oc's labels discount time as the RL returns do.
LABEL_DISCOUNT_BY_ROBOT: dict[str, tuple[float, float]] = {"car": (0.93, 0.6), "quadrotor": (0.98, 0.3),
                                                           "point_mass": (0.998, 0.01)}


def label_discount_per_second(robot_type: str, label_gamma: float | None, env_dt: float) -> float:
    """The label discount as a rate per second: ``label_gamma`` per env step of ``env_dt``
    seconds, or the robot type's default (``LABEL_DISCOUNT_BY_ROBOT``)."""
    if label_gamma is not None:
        return float(label_gamma) ** (1.0 / env_dt)
    if robot_type not in LABEL_DISCOUNT_BY_ROBOT:
        raise ConfigError(f"label_gamma: no default for robot type {robot_type!r} "
                          f"(defaults exist for {', '.join(LABEL_DISCOUNT_BY_ROBOT)}); set label_gamma per env step")
    gamma, step = LABEL_DISCOUNT_BY_ROBOT[robot_type]
    return gamma ** (1.0 / step)


# dt [s], horizon [OC steps] and retries per selected model when the config leaves them None.
# kinematic_car3d (HighwayNav-v1's car, a 5.6 m turning radius in a 60 m × 40 m yard) needs 20 s
# of horizon to turn around the block, and retries for the starts facing away from the goal;
# point_mass4d (PointMaze's ball, up to 5 m/s, in 1 m corridors): 0.05 s steps (5 env steps) over
# 4 s (the medium maze's corner-to-corner path is ≈ 12 m), 1 retry, and 2 keep-out checks per step
# (≤ 0.125 m apart at 5 m/s) so that a solve cannot cut a wall corner's margin between knots;
# every other model: the module docstring's 0.3 s × 40 steps, no retries.
SOLVER_DEFAULTS: dict[str, tuple[float, int, int]] = {"kinematic_car3d": (0.4, 50, 3), "point_mass4d": (0.05, 80, 1)}
DEFAULT_SOLVER: tuple[float, int, int] = (0.3, 40, 0)
OBSTACLE_CHECKS_DEFAULTS: dict[str, int] = {"point_mass4d": 2}  # when obstacle_checks = 0; else the 0.3 m rule


def resolve_solver(cfg: OCConfig, model_name: str) -> OCConfig:
    """``cfg`` with dt, horizon and retries filled from the model's defaults where None (and the
    keep-out checks where 0 and the model has a default)."""
    dt, horizon, retries = SOLVER_DEFAULTS.get(model_name, DEFAULT_SOLVER)
    checks = cfg.obstacle_checks or OBSTACLE_CHECKS_DEFAULTS.get(model_name, 0)
    return dataclasses.replace(cfg, dt=dt if cfg.dt is None else cfg.dt,
                               horizon=horizon if cfg.horizon is None else cfg.horizon,
                               retries=retries if cfg.retries is None else cfg.retries, obstacle_checks=checks)


@dataclass(frozen=True)
class OCConfig:
    """The optimal-control problem (paper eq. "mpc for car") and its IPOPT solver."""

    model: str = doc_field("auto", "\"auto\" = simplest model passing the paper's two criteria")
    model_params: tuple[tuple[str, float], ...] = doc_field((), 'e.g. (("v", 1.2),) for the Dubins speed [m/s]')
    horizon: int | None = doc_field(None, "H, number of OC steps; None = the model's default (SOLVER_DEFAULTS)")
    dt: float | None = doc_field(None, "[s] OC step; None = the model's default (SOLVER_DEFAULTS)")
    integrator: Literal["euler", "rk4"] = doc_field("rk4", "paper: forward Euler at the env step; see module doc")
    # also the MPC cost's γ^{k+1}; the robot type's default is the authors' value iteration's
    # (LABEL_DISCOUNT_BY_ROBOT)
    label_gamma: float | None = doc_field(
        None, "discount of the value labels per env step; None = the robot type's default")
    Q: tuple[float, float] = doc_field((1.0, 1.0), "diag, [1/m²] position-error weight")
    R: tuple[float, ...] = doc_field((), "diag control weight; () = 0.1 / (half range of u_i)²")
    W: tuple[float, float] = doc_field((0.2, 0.2), "diag, [1/m²] trap repulsion (quadrotor), ignored without trap")
    goal_constraint: Literal["soft", "hard", "none"] = doc_field("soft", "final position within the goal disc")
    goal_weight: float = doc_field(1000.0, "penalty per m² of terminal-set violation (soft goal)")
    goal_shrink: float = doc_field(0.8, "the terminal set is the goal disc shrunk by this factor")
    obstacle_power: int = doc_field(6, "even p of the superellipse keep-out constraint")
    obstacle_checks: int = doc_field(0, "keep-out points per OC step (knot + segment points); 0 = auto, ≤ 0.3 m apart")
    safety_margin: float = doc_field(0.03, "[m] added to every keep-out region and to the map shrink")
    control_bounds: tuple[tuple[float, float], ...] = doc_field((), "() = the model's defaults")
    state_bounds: tuple[tuple[str, float, float], ...] = doc_field((), "(name, lo, hi) overrides")
    warm_start: bool = doc_field(False, "initial guess = previous solution (within a chunk); see module doc")
    initial_guess: Literal["path", "rollout"] = doc_field("path", "cold start: geodesic path | nominal rollout")
    retries: int | None = doc_field(
        None, "retries from the other guesses (mirrored path, rollout, reversing) after a failed solve; "
        "None = the model's default (SOLVER_DEFAULTS)")
    max_iter: int = doc_field(150, "IPOPT max_iter: iterations per solve")
    tol: float = doc_field(1e-4, "IPOPT tol")
    constr_viol_tol: float = doc_field(1e-4, "IPOPT constr_viol_tol")
    print_level: int = doc_field(0, "IPOPT print_level")

    def __post_init__(self) -> None:
        if self.horizon is not None and self.horizon <= 0:
            raise ConfigError(f"horizon: must be a positive number of OC steps (or None = auto), got {self.horizon}")
        if self.dt is not None and self.dt <= 0:
            raise ConfigError(f"dt: must be positive [s] (or None = auto), got {self.dt}")
        if self.retries is not None and self.retries < 0:
            raise ConfigError(f"retries: must be ≥ 0 (or None = auto), got {self.retries}")
        if self.label_gamma is not None and not 0.0 < self.label_gamma <= 1.0:
            raise ConfigError(f"label_gamma: must be in (0, 1] (per env step) or None, got {self.label_gamma}")
        if self.obstacle_power < 2 or self.obstacle_power % 2:
            raise ConfigError(f"obstacle_power: must be an even integer ≥ 2, got {self.obstacle_power}")
        if self.obstacle_checks < 0:
            raise ConfigError(f"obstacle_checks: must be ≥ 1 (or 0 = auto), got {self.obstacle_checks}")
        if self.max_iter <= 0:
            raise ConfigError(f"max_iter: must be positive, got {self.max_iter}")
        if any(q < 0 for q in (*self.Q, *self.R, *self.W)):
            raise ConfigError("Q, R, W: weights must be non-negative")


@dataclass(frozen=True)
class DatasetConfig:
    """Starts, solving and value labelling (paper §III-C, eq. "Bellman_backup")."""

    n_starts: int = doc_field(500, "solved starts (terminal samples come on top)")
    seed: int = doc_field(0, "dataset seed (V_oc is a fixed prior, shared by all RL trial seeds)")
    keep_unconverged: bool = doc_field(False, "keep solver failures / goal-missing / colliding trajectories")
    # "crash_rollout": a failed solve whose controls, rolled out through the model, crash enters
    # with that crash's labels (the wide starts that cannot be saved: speed toward a wall);
    # "drop": failed solves are left out
    failed_labels: Literal["drop", "crash_rollout"] = doc_field("crash_rollout", "what a failed solve adds to D")
    # uniform states of the goal/collision/trap regions (collision zones include the env's margin)
    # labelled V = r(x), so that V_oc knows the obstacles (paper Fig. 4). Fitted with weight
    # ``terminal_weight`` and, with ``terminal_head``, V_oc = r(x) there exactly; a plain MLP fitted on
    # them with full weight smears the −400 jump over the start region (the "plain" candidates of
    # reports/voc-acceptance/QuadTrap-v1.md fail the start-error figure)
    terminal_samples: int = doc_field(1000, "extra terminal-region states labelled V = r(x)")
    wide_share: float = doc_field(
        0.5, "share of the starts drawn over the physical state box (module doc of dataset.py)")
    sample_bounds: tuple[tuple[str, float, float], ...] = doc_field((), "(name, lo, hi) overrides")
    chunk_size: int = doc_field(12, "starts solved in sequence (warm starts chain inside a chunk only)")
    acceptance_paths: int = doc_field(24, "extra held-out solves from the start region for the acceptance check")
    # the coverage figure (acceptance.py): episodes of the experiments' initial policy, actions
    # N(0, σ²) clipped to [−1, 1] (an untrained SB3 Gaussian policy: mean ≈ 0 from its 0.01-gain
    # output layer, σ = e^log_std_init, the experiments' ln 0.25)
    coverage_episodes: int = doc_field(20, "0 = no coverage figure")
    coverage_sigma: float = doc_field(0.25, "σ of the initial policy's actions in [−1, 1] (e^log_std_init)")
    n_workers: int = doc_field(2, "processes; not part of the cache key", repr=False)
    progress: bool = doc_field(True, "rich progress bar on a terminal", repr=False)

    def __post_init__(self) -> None:
        if self.n_starts <= 0:
            raise ConfigError(f"n_starts: must be positive, got {self.n_starts}")
        if self.n_workers <= 0:
            raise ConfigError(f"n_workers: must be positive, got {self.n_workers}")
        if self.terminal_samples < 0:
            raise ConfigError(f"terminal_samples: must be ≥ 0, got {self.terminal_samples}")
        if not 0.0 <= self.wide_share <= 1.0:
            raise ConfigError(f"wide_share: must be in [0, 1], got {self.wide_share}")
        if self.coverage_episodes < 0:
            raise ConfigError(f"coverage_episodes: must be ≥ 0 (0 = no coverage figure), got {self.coverage_episodes}")
        if not self.coverage_sigma > 0.0:
            raise ConfigError(f"coverage_sigma: must be > 0, got {self.coverage_sigma}")
        if self.acceptance_paths <= 0:
            raise ConfigError(f"acceptance_paths: must be positive, got {self.acceptance_paths}")
        if self.chunk_size <= 0:
            raise ConfigError(f"chunk_size: must be positive, got {self.chunk_size}")


@dataclass(frozen=True)
class FitConfig:
    """The V_oc regressor (a small MLP on normalised inputs and targets)."""

    inputs: Literal["oc_state", "full_observation"] = doc_field("oc_state", "paper text | authors' code")
    hidden: tuple[int, ...] = doc_field((64, 64, 64), "widths of the MLP's hidden layers")
    steps: int = doc_field(6000, "Adam steps (lr decays linearly to 10 %)")
    eval_every: int = doc_field(100, "steps between validation checks")
    patience: int = doc_field(10, "early stopping after this many checks without improvement")
    lr: float = doc_field(3e-3, "Adam learning rate at the start")
    batch_size: int = doc_field(256, "minibatch size of the fit")
    val_fraction: float = doc_field(0.15, "split by trajectory, so validation states are unseen starts")
    # loss weight of a terminal-region sample relative to a trajectory state; with terminal_head the
    # network's value there is replaced by r(x) anyway, so the weight only shapes the network next
    # to the regions; even a small weight pulls V_oc at QuadTrap-v1's start, 0.1 m from the
    # pillar's margin, below its label (reports/voc-acceptance/QuadTrap-v1.md, "head tw0.1")
    terminal_weight: float = doc_field(0.0, "loss weight of a terminal-region sample (a trajectory state: 1)")
    # loss weight of the states of a failed solve's crash rollout (``failed_labels``): lower bounds
    # of the value (a control sequence that crashes, not the optimum), so they conflict with the
    # optimal labels of nearby solved starts; 0 leaves them out of the fit and of the support
    crash_weight: float = doc_field(0.0, "loss weight of a crash-rollout state (a trajectory state: 1)")
    # V_oc = r(x) at states in a goal/collision/trap region (the TaskSpec's own reward rule,
    # ``classify``), the network elsewhere: the paper's "square concaves" exactly, without asking
    # the network to fit a −400 step next to +800 labels
    terminal_head: bool = doc_field(True, "V_oc = r(x) in goal, collision and trap regions")
    # V_oc = the crash's discounted reward γ^n r_collision at states from which the robot cannot
    # avoid the crash under its limits (``doom.py``, a reachability test that certifies doom): the
    # network, fitted on goal-reaching solutions, is optimistic there
    doom_head: bool = doc_field(True, "V_oc = the discounted crash reward at certified-doomed states")
    # inputs clipped to the per-component range of the dataset's states (the support), so that
    # beyond it V_oc stays at its value at the support's edge instead of extrapolating
    clip_to_support: bool = doc_field(True, "clip speeds and rates to the dataset's range before the network")
    fit_seed: int = doc_field(0, "seed of the initial weights, the split and the minibatches")

    def __post_init__(self) -> None:
        if not 0.0 < self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction: must be in (0, 1), got {self.val_fraction}")
        if self.terminal_weight < 0.0 or self.crash_weight < 0.0:
            raise ConfigError(f"terminal_weight, crash_weight: must be ≥ 0, got {self.terminal_weight}, "
                              f"{self.crash_weight}")
        if self.steps <= 0 or self.batch_size <= 0 or self.eval_every <= 0:
            raise ConfigError("steps, batch_size, eval_every: must be positive")


@dataclass(frozen=True)
class ValueConfig:
    """Everything that determines V_oc, plus where it is cached."""

    oc: OCConfig = doc_field(doc="the MPC problem and its solver", factory=OCConfig)
    dataset: DatasetConfig = doc_field(doc="starts, solving and value labels", factory=DatasetConfig)
    fit: FitConfig = doc_field(doc="the V_oc regressor", factory=FitConfig)
    cache_dir: str | None = doc_field(None, "None: $PGBASELINES_CACHE or ~/.cache/...", repr=False)
    use_cache: bool = doc_field(True, "load/store V_oc in the OC cache", repr=False)

    @classmethod
    def flat_keys(cls) -> dict[str, str | None]:
        """Every key of the flat form (the ``[baseline.oc]`` table, ``oc-value --set``) → the
        section it belongs to, None for the cache keys. Key names are unique across sections."""
        keys: dict[str, str | None] = {}
        for top in dataclasses.fields(cls):
            section = top.default_factory if top.default_factory is not dataclasses.MISSING else None
            if dataclasses.is_dataclass(section):
                keys.update(dict.fromkeys((f.name for f in dataclasses.fields(section)), top.name))
            else:
                keys[top.name] = None
        return keys

    @classmethod
    def from_flat(cls, values: Mapping[str, Any]) -> ValueConfig:
        """The pipeline's config from flat keys, each sent to its section (``flat_keys``): the one
        split of the flat form, for the ``oc`` baseline's config and the command line alike."""
        owners = cls.flat_keys()
        unknown = sorted(set(values) - set(owners))
        if unknown:
            raise ConfigError(f"unknown OC key {unknown[0]!r}; valid keys: {', '.join(sorted(owners))}")
        nested: dict[str, Any] = {sec: {} for sec in owners.values() if sec is not None}
        for key, value in values.items():
            if owners[key] is None:
                nested[key] = value
            else:
                nested[owners[key]][key] = value
        return build_config(cls, nested)
