"""CarNav: a differential-drive car (TurtleBot-like) navigating to a goal among box obstacles.

The paper's first task (paper §IV-A), simulated in numpy instead of Gazebo. The physics
and the lidar live in ``CarNavCore`` (N copies at once); ``CarNavEnv`` is that core with N = 1,
and ``pgbaselines.envs.vec.BatchedVecEnv`` runs it with N copies. ``CarNavV2Env`` is the same
task with the calibrated defaults of ``CarNavV2Config`` (``reports/calibration/``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from pgbaselines.core.config_tools import ConfigError, doc_field

from .base import BatchCore, TaskEnv, common_config_problems, common_task_spec_fields, start_region_problems, wrap_angle
from .task_spec import Box, CarLimits, StartRegion, TaskSpec

CAR_NAV_ID = "pgbaselines/CarNav-v1"
CAR_NAV_V2_ID = "pgbaselines/CarNav-v2"
_POS_SLACK = 1.0  # [m] observation bounds beyond the map: room for the overshoot of a collision step


@dataclass(frozen=True)
class CarNavConfig:
    """Every number of the car task (units and sources in the field docs, the differences from
    the paper in ``CarNavEnv``'s docstring); build with ``build_config`` (strict keys)."""

    env_id: ClassVar[str] = CAR_NAV_ID  # the registered id whose defaults these are

    map_bounds: tuple[tuple[float, float], tuple[float, float]] = doc_field(
        ((-5.0, 5.0), (-5.0, 5.0)), "[m] (x range, y range) of the map")
    obstacle_centers: tuple[tuple[float, float], ...] = doc_field((
        (0.0, 0.0), (3.0, -1.0), (2.0, 1.0), (-2.0, -2.0), (0.0, 4.0), (-3.0, 2.0),
    ), "[m] centres of the six square obstacles (0.7 m boxes)")  # fmt: skip
    obstacle_half_size: float = doc_field(0.35, "[m] half the 0.7 m side")
    start_center: tuple[float, float] = doc_field((-0.222, -3.273), "[m] centre of the start region (x, y)")
    start_half_extent: float = doc_field(0.5, "[m] start position uniform in centre ± this, per axis")
    start_theta: tuple[float, float] = doc_field((0.0, math.pi), "[rad] heading uniform in this interval")
    goal_center: tuple[float, float] = doc_field((3.5, 3.5), "[m] centre of the goal disc (x, y)")
    goal_radius: float = doc_field(1.0, "[m] radius of the goal disc")
    collision_radius: float = doc_field(0.3, "[m] footprint radius; also the paper's \"lidar < 0.3 m\" threshold")
    n_rays: int = doc_field(8, "lidar rays, evenly spaced, ray 0 along the heading")
    ray_max_range: float = doc_field(5.0, "[m] a short-range lidar: half the map width")
    v_min: float = doc_field(-0.8, "[m/s] commanded speed at action −1")
    v_max: float = doc_field(2.0, "[m/s] commanded speed at action +1")
    omega_max: float = doc_field(2.0, "[rad/s] commanded turn rate at action ±1")
    accel_max: float = doc_field(2.0, "[m/s²] |dv/dt| limit: 0 → 2 m/s takes 1 s")
    alpha_max: float = doc_field(4.0, "[rad/s²] |dω/dt| limit: 0 → 2 rad/s takes 0.5 s")
    dt: float = doc_field(0.1, "[s] control period (10 Hz, a TurtleBot's usual command rate)")
    goal_reward: float = doc_field(1000.0, "reward of reaching the goal (ends the episode)")
    collision_reward: float = doc_field(-400.0, "reward of a collision (ends the episode)")
    # reward added on the timeout step (≤ 0): −400 as in both DubinsCarEnv versions of the
    # authors' code; with 0, standing still (0) beats exploring (risk −400) and PPO learns to wait
    timeout_penalty: float = doc_field(-400.0, "reward added on the timeout step (≤ 0)")
    max_episode_steps: int = doc_field(300, "time limit [steps] = 30 s")

    def __post_init__(self) -> None:
        problems = []
        if not self.v_min < 0.0 < self.v_max:
            problems.append("need v_min < 0 < v_max")
        for name in ("omega_max", "accel_max", "alpha_max", "dt", "goal_radius", "collision_radius",
                     "ray_max_range", "obstacle_half_size", "start_half_extent"):
            if getattr(self, name) <= 0.0:
                problems.append(f"{name} must be > 0")
        problems += common_config_problems(self)
        if not problems:
            problems = start_region_problems(car_task_spec(self))
        if problems:
            raise ConfigError(f"CarNavConfig: {problems[0]}")


def car_task_spec(cfg: CarNavConfig, env_id: str | None = None) -> TaskSpec:
    """The RL info of the car task (paper §III-A) for a config; ``env_id`` defaults to the id
    whose config class ``cfg`` is."""
    names = (("x", "m", "position"), ("y", "m", "position"), ("theta", "rad", "heading, wrapped to [−π, π)"),
             ("v", "m/s", "forward speed"), ("omega", "rad/s", "turn rate"))
    h = cfg.obstacle_half_size
    return TaskSpec(
        env_id=type(cfg).env_id if env_id is None else env_id,
        robot_type="car",
        position_names=("x", "y"),
        obstacles=tuple(Box(c, (h, h)) for c in cfg.obstacle_centers),
        collision_margin=cfg.collision_radius,
        collision_shape="round",
        start=StartRegion(cfg.start_center, (cfg.start_half_extent, cfg.start_half_extent),
                          others=(("theta", *cfg.start_theta), ("v", 0.0, 0.0), ("omega", 0.0, 0.0))),
        **common_task_spec_fields(cfg, names),
        dynamics=CarLimits(speed_min=cfg.v_min, speed_max=cfg.v_max, turn_rate_max=cfg.omega_max,
                           accel_max=cfg.accel_max, turn_accel_max=cfg.alpha_max),
        ray_heading_index=2,  # centre-mounted lidar, ray k at θ + 2πk/R (ray 0 straight ahead)
    )


class CarNavCore(BatchCore[CarNavConfig]):
    """Unicycle with acceleration-limited speed and turn rate, and a centre-mounted lidar.

    State rows: x, y [m], θ [rad], v [m/s], ω [rad/s]. One step (semi-implicit Euler): the
    commanded (v*, ω*) from the action, v and ω move towards them by at most accel_max·dt and
    alpha_max·dt, then x += v cos θ dt, y += v sin θ dt, θ += ω dt (new v, ω; θ wrapped).
    """

    state_names = ("x", "y", "theta", "v", "omega")

    def __init__(self, config: CarNavConfig) -> None:
        super().__init__(config)
        self.spec = car_task_spec(config)
        (x_lo, x_hi), (y_lo, y_hi) = config.map_bounds
        s = _POS_SLACK
        r = config.n_rays
        low = [x_lo - s, y_lo - s, -math.pi, config.v_min, -config.omega_max] + [0.0] * r
        high = [x_hi + s, y_hi + s, math.pi, config.v_max, config.omega_max] + [config.ray_max_range] * r
        # float32-representable bounds, so clipping in float64 then casting stays inside the Box
        self.obs_low = np.asarray(low, dtype=np.float32).astype(np.float64)
        self.obs_high = np.asarray(high, dtype=np.float32).astype(np.float64)

    def integrate(self, state: np.ndarray, actions: np.ndarray, noise: np.ndarray | None) -> np.ndarray:
        c = self.config
        x, y, theta, v, omega = state
        out = np.empty_like(state)
        # commanded speed [m/s] and turn rate [rad/s], then the acceleration-limited change
        v_cmd = (actions[:, 0] + 1.0) * (0.5 * (c.v_max - c.v_min)) + c.v_min
        w_cmd = actions[:, 1] * c.omega_max
        dv = c.accel_max * c.dt  # [m/s] largest speed change in one step
        dw = c.alpha_max * c.dt  # [rad/s]
        v_new = np.add(v, np.minimum(np.maximum(v_cmd - v, -dv), dv), out=out[3])
        w_new = np.add(omega, np.minimum(np.maximum(w_cmd - omega, -dw), dw), out=out[4])
        step = v_new * c.dt  # [m] distance driven this step
        np.add(x, step * np.cos(theta), out=out[0])
        np.add(y, step * np.sin(theta), out=out[1])
        out[2] = wrap_angle(theta + w_new * c.dt)
        return out


class CarNavEnv(TaskEnv[CarNavConfig]):
    """## Description

    A differential-drive car (TurtleBot-like) drives from a start area at the bottom of a
    10 m × 10 m walled room to a goal disc in the top-right corner, among six 0.7 m square
    boxes. The reward is sparse: only reaching the goal or crashing is rewarded. This is the car
    navigation task of the OC-baseline paper, with Gazebo replaced by numpy.

    True dynamics: a unicycle whose speed ``v`` and turn rate ``ω`` follow the commanded values
    through acceleration limits (semi-implicit Euler, ``dt`` = 0.1 s), so ``v`` and ``ω`` are real
    states and the 3D Dubins model used by the OC baseline is an abstraction of it.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: normalised commands, mapped linearly to the commanded speed
    ``v* ∈ [v_min, v_max] = [−0.8, 2.0]`` m/s and turn rate ``ω* ∈ [−2, 2]`` rad/s. The actual
    ``v`` and ``ω`` move towards them by at most 2 m/s² and 4 rad/s² (``accel_max``, ``alpha_max``).

    ## Observation Space

    ``Box(low, high, (13,), float32)``:

    | index | observation | min | max | unit |
    |---|---|---|---|---|
    | 0 | x | −6 | 6 | m |
    | 1 | y | −6 | 6 | m |
    | 2 | θ (heading, wrapped) | −π | π | rad |
    | 3 | v | −0.8 | 2.0 | m/s |
    | 4 | ω | −2 | 2 | rad/s |
    | 5–12 | lidar ray k at θ + k·45°, distance to the first box or wall | 0 | 5 | m |

    Position bounds leave 1 m beyond the walls for the overshoot of a collision step. The lidar sits
    at the robot's centre; its maximum range is 5 m (a short-range lidar, half the room).

    ## Rewards

    On the new position after the step: +1000 inside the goal disc (centre (3.5, 3.5), radius 1 m),
    −400 on collision, 0 elsewhere; ``timeout_penalty`` (default −400, as the authors' public
    code) on the timeout step. The reward is ``task_spec.classify`` of the position.

    Collision is exact geometry: the robot centre is closer than 0.3 m (``collision_radius``) to a
    box or to a wall — exactly ``TaskSpec.collides`` with ``collision_shape = "round"``. This is the
    exact version of the paper's rule "a lidar ray < 0.3 m": 8 rays 45° apart can miss a box corner
    between two rays, so the ray rule lets the car clip corners; whenever a ray reads < 0.3 m the
    exact rule fires too.

    ## Starting State

    Position uniform in (−0.222, −3.273) ± 0.5 m per axis, heading θ ~ U[0, π], at rest
    (v = ω = 0). ``reset(options={"state": ...})`` places the robot at a given state instead: a
    mapping of component names (missing ones 0) or the 5 values (x, y, θ, v, ω).

    ## Episode End

    Terminated on reaching the goal or on collision; truncated after 300 steps (30 s) by the
    registered ``max_episode_steps`` (the env counts its own steps and truncates at the same step,
    so ``info["is_timeout"]`` is true exactly on the truncating step).

    ``info``: ``is_success``, ``is_collision``, ``is_trap`` (always false here), ``is_timeout``, and
    the reward parts ``reward_goal``, ``reward_collision``, ``reward_trap``, ``reward_timeout``.

    ## Arguments

    ``gymnasium.make("pgbaselines/CarNav-v1", config={"goal_radius": 0.5})``: ``config`` is a
    mapping of ``CarNavConfig`` fields (unknown keys raise ``ConfigError`` naming the valid ones) or
    a ``CarNavConfig``. To change the time limit set ``config={"max_episode_steps": M}``; with plain
    ``gymnasium.make`` also pass ``max_episode_steps=M`` when M > 300 (``pgbaselines.envs.make_vec``
    does it for you). ``render_mode="rgb_array"`` gives a small top-down raster.

    ## Version History

    * v0: initial version (numpy re-implementation of the paper's Gazebo task).
    * v1: the timeout step pays −400 (``timeout_penalty``), as the authors' code does.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}  # 1/dt
    config_class = CarNavConfig
    core_class = CarNavCore
    summary: ClassVar[str] = ("differential-drive car to a goal among 6 boxes; 8-ray lidar; "
                              "+1000 goal, −400 crash or timeout; 300 steps")
    spec_of_config = staticmethod(car_task_spec)


@dataclass(frozen=True)
class CarNavV2Config(CarNavConfig):
    """CarNav-v2's defaults: v1's, with the control period that ``pgbaselines calibrate
    paper-tasks`` picked against plain PPO (``reports/calibration/``, candidate ``car-20hz``)."""

    env_id: ClassVar[str] = CAR_NAV_V2_ID
    dt: float = doc_field(0.05, "[s] control period (20 Hz: the authors' step is paced by 40 Hz lidar scans)")
    max_episode_steps: int = doc_field(300, "time limit [steps] = 15 s")


class CarNavV2Env(CarNavEnv):
    """CarNav-v2: ``CarNavEnv`` with ``CarNavV2Config``'s defaults: 0.05 s steps, so the 300-step
    episode lasts 15 s (the speed and turn-rate limits, and everything else, as v1).

    ## Version History

    * v2: the control period 0.05 s (v1: 0.1 s), picked by the calibration of the task's open
      choices against plain PPO (paper §IV-D: PPO "struggles"; ``reports/calibration/``).
    * v1, v0: see ``CarNavEnv``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}  # 1/dt
    config_class = CarNavV2Config
    summary: ClassVar[str] = ("CarNav-v1 at 0.05 s steps (calibrated): car to a goal among 6 boxes; 8-ray lidar; "
                              "+1000 goal, −400 crash or timeout; 300 steps")
