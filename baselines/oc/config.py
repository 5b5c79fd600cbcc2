"""Frozen configs of the OC-baseline pipeline: problem/solver, dataset, fit, and their union.

Defaults and why (measured on this 2-core machine with ``pgbaselines perf oc``):

- ``horizon = 40`` OC steps of ``dt = 0.3 s`` = 12 s of motion. At CarNav's Dubins speed (1 m/s)
  that is 12 m, enough to reach the goal from almost anywhere on the 10 m map; the quadrotor
  climbs around QuadTrap's obstacles in 4–9 s. The OC step spans several env steps (CarNav 3,
  QuadTrap 6); the label discount is a rate per second (``label_gamma`` per env step, or the
  authors' value-iteration discount by robot type), so V_oc is on the RL's time scale.
  The paper's authors used ≈ 800 starts × horizon 140 at the env step; horizon 60 at dt 0.2 s
  gave the same reach but solved 1.8× (car) to 2.7× (quadrotor) slower per start.
- ``integrator = "rk4"``: the paper's forward Euler is exact for the env's own step, but at the
  coarser OC step RK4 converges more often (car: 82 % vs 75 % of random starts).
- ``initial_guess = "path"``, ``warm_start = False``: the cold guess follows the geodesic grid
  path to the goal; warm-starting from the previous solution of another (random) start made the
  dataset stage 1.7× (car) to 3.3× (quadrotor) slower at equal or +3 % convergence (the previous
  start's trajectory is a worse guess than the path, even in nearest-neighbour order).
- ``retries = 0``: retrying failed car starts from other guesses recovered 8 % more starts
  but cost as much time as 200 extra starts.
- ``n_starts = 500`` solved starts plus ``terminal_samples = 1000`` terminal-region states; the
  fit settings (``terminal_weight``, ``hidden``, ...) are the ones ``pgbaselines oc-sweep`` picks
  by the acceptance figures alone (``reports/voc-acceptance/``); a cache hit loads in < 0.01 s.
- keep-out checks: ``obstacle_checks = 0`` puts them ≤ 0.3 m apart along each step (car 1, the
  quadrotor at its 2 m/s bound 2); with knot-only checks 61 % of the quadrotor's trajectories
  cut a collision corner between knots.
- Q = diag(1, 1) [1/m²], R_i = 0.1 / (half range of u_i)² (a full-scale control costs as much
  as 0.32 m of position error), W = diag(0.2, 0.2) [1/m²] (W < Q keeps the position cost convex).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pgbaselines.envs.config_tools import ConfigError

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
# kinematic_car3d (HighwayNav-v1's car, a 5.6 m turning radius in a 60 m × 40 m yard): measured
# share of 500 uniform starts whose MPC solve converges (fit val RMSE, acceptance)
#   dt 0.4 s, H 50 (20 s), 0 retries     70.4 % (17, passed)
#   dt 0.4 s, H 50, 2 retries            87.8 % (16, passed)
#   dt 0.5 s, H 50 (25 s), 2 retries     84.4 %
#   dt 0.4 s, H 50, 3 retries            97.8 % (goal reach 89 %, 23, passed)  ← used
# Every other model: the module docstring's 0.3 s × 40 steps, no retries.
# point_mass4d (PointMaze's ball, up to 5 m/s, in 1 m corridors): dt 0.05 s (5 env steps), 80 steps
# (4 s: the medium maze's corner-to-corner path is ≈ 12 m), 1 retry. Knot-only keep-out checks
# (0.25 m apart at 5 m/s) let 5 of 12 medium-maze solves cut a wall corner's margin between knots;
# 2 checks per step (≤ 0.125 m apart) let none, at ≈ 2× the solve time (≈ 0.2 s per start).
SOLVER_DEFAULTS: dict[str, tuple[float, int, int]] = {"kinematic_car3d": (0.4, 50, 3), "point_mass4d": (0.05, 80, 1)}
DEFAULT_SOLVER: tuple[float, int, int] = (0.3, 40, 0)
OBSTACLE_CHECKS_DEFAULTS: dict[str, int] = {"point_mass4d": 2}  # when obstacle_checks = 0; else the 0.3 m rule


def resolve_solver(cfg: OCConfig, model_name: str) -> OCConfig:
    """``cfg`` with dt, horizon and retries filled from the model's defaults where None (and the
    keep-out checks where 0 and the model has a default)."""
    import dataclasses

    dt, horizon, retries = SOLVER_DEFAULTS.get(model_name, DEFAULT_SOLVER)
    checks = cfg.obstacle_checks or OBSTACLE_CHECKS_DEFAULTS.get(model_name, 0)
    return dataclasses.replace(cfg, dt=dt if cfg.dt is None else cfg.dt,
                               horizon=horizon if cfg.horizon is None else cfg.horizon,
                               retries=retries if cfg.retries is None else cfg.retries, obstacle_checks=checks)


@dataclass(frozen=True)
class OCConfig:
    """The optimal-control problem (paper eq. "mpc for car") and its IPOPT solver."""

    model: str = "auto"  # "auto" = simplest model passing the paper's two criteria
    model_params: tuple[tuple[str, float], ...] = ()  # e.g. (("v", 1.2),) for the Dubins speed [m/s]
    horizon: int | None = None  # H, number of OC steps; None = the model's default (SOLVER_DEFAULTS)
    dt: float | None = None  # [s] OC step; None = the model's default (SOLVER_DEFAULTS)
    integrator: Literal["euler", "rk4"] = "rk4"  # paper: forward Euler at the env step; see module doc
    # discount of the value labels (and of the MPC cost's γ^{k+1}) per *env* step; None = the
    # robot type's default from the authors' value iteration (LABEL_DISCOUNT_BY_ROBOT)
    label_gamma: float | None = None  # label discount per env step; None = the robot type's default
    Q: tuple[float, float] = (1.0, 1.0)  # diag, [1/m²] position-error weight
    R: tuple[float, ...] = ()  # diag control weight; () = 0.1 / (half range of u_i)²
    W: tuple[float, float] = (0.2, 0.2)  # diag, [1/m²] trap repulsion (quadrotor), ignored without trap
    goal_constraint: Literal["soft", "hard", "none"] = "soft"  # final position within the goal disc
    goal_weight: float = 1000.0  # penalty per m² of terminal-set violation (soft goal)
    goal_shrink: float = 0.8  # the terminal set is the goal disc shrunk by this factor
    obstacle_power: int = 6  # even p of the superellipse keep-out constraint
    obstacle_checks: int = 0  # keep-out points per OC step (knot + segment points); 0 = auto, ≤ 0.3 m apart
    safety_margin: float = 0.03  # [m] added to every keep-out region and to the map shrink
    control_bounds: tuple[tuple[float, float], ...] = ()  # () = the model's defaults
    state_bounds: tuple[tuple[str, float, float], ...] = ()  # (name, lo, hi) overrides
    warm_start: bool = False  # initial guess = previous solution (within a chunk); see module doc
    initial_guess: Literal["path", "rollout"] = "path"  # cold start: geodesic path | nominal rollout
    # after a failed solve, retry from the other guesses (mirrored path, rollout, reversing);
    # None = the model's default (SOLVER_DEFAULTS)
    retries: int | None = None  # retries after a failed solve; None = the model's default (SOLVER_DEFAULTS)
    max_iter: int = 150  # IPOPT
    tol: float = 1e-4  # IPOPT tol
    constr_viol_tol: float = 1e-4  # IPOPT constr_viol_tol
    print_level: int = 0  # IPOPT print_level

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

    n_starts: int = 500  # solved starts (terminal samples come on top)
    seed: int = 0  # dataset seed (V_oc is a fixed prior, shared by all RL trial seeds)
    keep_unconverged: bool = False  # keep solver failures / goal-missing / colliding trajectories
    # "crash_rollout": a failed solve whose controls, rolled out through the model, crash enters
    # with that crash's labels (the wide starts that cannot be saved: speed toward a wall);
    # "drop": failed solves are left out
    failed_labels: Literal["drop", "crash_rollout"] = "crash_rollout"  # what a failed solve adds to D
    # uniform states of the goal/collision/trap regions (collision zones include the env's margin)
    # labelled V = r(x), so that V_oc knows the obstacles (paper Fig. 4). Fitted with weight
    # ``terminal_weight`` and, with ``terminal_head``, V_oc = r(x) there exactly; a plain MLP fitted on
    # them with full weight smears the −400 jump over the start region (QuadTrap-v1, 1500 samples:
    # start-error ratio 1.64 > 0.5)
    terminal_samples: int = 1000  # extra terminal-region states labelled V = r(x)
    wide_share: float = 0.5  # share of the starts drawn over the physical state box (module doc of dataset.py)
    sample_bounds: tuple[tuple[str, float, float], ...] = ()  # (name, lo, hi) overrides
    chunk_size: int = 12  # starts solved in sequence (warm starts chain inside a chunk only)
    acceptance_paths: int = 24  # extra held-out solves from the start region for the acceptance check
    # the coverage figure (acceptance.py): episodes of the experiments' initial policy, actions
    # N(0, σ²) clipped to [−1, 1] (an untrained SB3 Gaussian policy: mean ≈ 0 from its 0.01-gain
    # output layer, σ = e^log_std_init, the experiments' ln 0.25)
    coverage_episodes: int = 20  # 0 = no coverage figure
    coverage_sigma: float = 0.25  # σ of the initial policy's actions in [−1, 1] (e^log_std_init)
    n_workers: int = field(default=2, repr=False)  # processes; not part of the cache key
    progress: bool = field(default=True, repr=False)  # rich progress bar on a terminal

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

    inputs: Literal["oc_state", "full_observation"] = "oc_state"  # paper text | authors' code
    hidden: tuple[int, ...] = (64, 64, 64)  # widths of the MLP's hidden layers
    steps: int = 6000  # Adam steps (lr decays linearly to 10 %)
    eval_every: int = 100  # steps between validation checks
    patience: int = 10  # early stopping after this many checks without improvement
    lr: float = 3e-3  # Adam learning rate at the start
    batch_size: int = 256  # minibatch size of the fit
    val_fraction: float = 0.15  # split by trajectory, so validation states are unseen starts
    # loss weight of a terminal-region sample relative to a trajectory state; with terminal_head the
    # network's value there is replaced by r(x) anyway, so the weight only shapes the network next
    # to the regions (QuadTrap-v1: weight 0.1 already pulls V_oc at the start, 0.1 m from the
    # pillar's margin, from the labels' 795 to 621; start-error ratio 2.95)
    terminal_weight: float = 0.0  # loss weight of a terminal-region sample (a trajectory state: 1)
    # loss weight of the states of a failed solve's crash rollout (``failed_labels``): lower bounds
    # of the value (a control sequence that crashes, not the optimum), so they conflict with the
    # optimal labels of nearby solved starts; 0 leaves them out of the fit and of the support
    crash_weight: float = 0.0  # loss weight of a crash-rollout state (a trajectory state: 1)
    # V_oc = r(x) at states in a goal/collision/trap region (the TaskSpec's own reward rule,
    # ``classify``), the network elsewhere: the paper's "square concaves" exactly, without asking
    # the network to fit a −400 step next to +800 labels
    terminal_head: bool = True  # V_oc = r(x) in goal, collision and trap regions
    # inputs clipped to the per-component range of the dataset's states (the support), so that
    # beyond it V_oc stays at its value at the support's edge instead of extrapolating
    clip_to_support: bool = True  # clip speeds and rates to the dataset's range before the network
    fit_seed: int = 0  # seed of the initial weights, the split and the minibatches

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

    oc: OCConfig = field(default_factory=OCConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    fit: FitConfig = field(default_factory=FitConfig)
    cache_dir: str | None = field(default=None, repr=False)  # None: $PGBASELINES_CACHE or ~/.cache/...
    use_cache: bool = field(default=True, repr=False)
