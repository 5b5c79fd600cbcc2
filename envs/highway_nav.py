"""HighwayNav-v0: highway-env's kinematic-bicycle car in a walled yard of static obstacles.

The suite's third car task runs on a simulator nobody here wrote (DESIGN.md §4, issue 7): the
vehicle, its dynamics, the road, the obstacles, the goal landmark and the collision test are all
highway-env's (``Vehicle.step``, ``Road.step``, ``RoadObject.handle_collisions``, rotated-rectangle
separating-axis tests). This module only builds the scene from highway-env's objects, maps the
normalised action onto ``Vehicle.act``, reads ``vehicle.crashed`` / ``landmark.hit`` for the sparse
reward, and computes the observation itself with numpy — highway-env's built-in observations go
through pandas data frames and cost milliseconds per step (DESIGN.md §7: its parking scene steps
200–340 times per second), while this env steps 4,000–7,000 times per second (see
``pgbaselines.perf_highway`` for the measurements and the profile).

The ``TaskSpec`` is an abstraction of highway-env's geometry for the OC baseline (see the
environment docstring, "RL info"); ``tests/envs/test_highway_nav.py`` checks that it agrees with
highway-env away from the bands where a position alone cannot decide.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np

from .base import coerce_config, start_region_problems, step_infos, wrap_angle
from .config_tools import ConfigError
from .geometry import RayCaster
from .task_spec import (
    OUTCOME_COLLISION,
    OUTCOME_GOAL,
    OUTCOME_NONE,
    Box,
    Disc,
    StartRegion,
    StateComponent,
    TaskSpec,
)

if TYPE_CHECKING:
    from highway_env.road.road import Road
    from highway_env.vehicle.kinematics import Vehicle
    from highway_env.vehicle.objects import Landmark, Obstacle, RoadObject

HIGHWAY_NAV_ID = "pgbaselines/HighwayNav-v0"
VEHICLE_LENGTH = 5.0  # [m] highway_env Vehicle.LENGTH (checked when highway-env is imported)
VEHICLE_WIDTH = 2.0  # [m] highway_env Vehicle.WIDTH
HALF_LENGTH = VEHICLE_LENGTH / 2.0  # [m] 2.5: centre to front bumper of highway-env's car
HALF_WIDTH = VEHICLE_WIDTH / 2.0  # [m] 1.0: centre to the side
HALF_DIAGONAL = math.hypot(HALF_LENGTH, HALF_WIDTH)  # [m] ≈ 2.69: centre to a corner
_POS_SLACK = 1.0  # [m] observation bounds beyond the walls (a crash stops the car before the wall)


def highway() -> SimpleNamespace:
    """highway-env's classes, imported on first use: importing highway-env costs about a second
    (it imports pandas, pygame and all its envs), which ``import pgbaselines.envs`` should not pay."""
    from highway_env.road.lane import LineType, StraightLane
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.utils import lmap
    from highway_env.vehicle.kinematics import Vehicle
    from highway_env.vehicle.objects import Landmark, Obstacle

    if (Vehicle.LENGTH, Vehicle.WIDTH) != (VEHICLE_LENGTH, VEHICLE_WIDTH):
        raise RuntimeError(f"highway-env's Vehicle is {Vehicle.LENGTH} m × {Vehicle.WIDTH} m; HighwayNav-v0 "
                           f"assumes {VEHICLE_LENGTH} m × {VEHICLE_WIDTH} m (highway-env 1.12)")
    return SimpleNamespace(LineType=LineType, StraightLane=StraightLane, Road=Road, RoadNetwork=RoadNetwork,
                           lmap=lmap, Vehicle=Vehicle, Landmark=Landmark, Obstacle=Obstacle)


@dataclass(frozen=True)
class HighwayNavConfig:
    """Every number of the highway-env yard task; build with ``build_config`` (strict keys).

    Defaults: a 60 m × 40 m yard (highway-env's parking lot is 70 m × 42 m) with a 5 m × 14 m
    block between start and goal and one 4 m pillar on each way around it; speeds of a car park;
    highway-env's ``ContinuousAction`` ranges and the parking env's frequencies.
    """

    map_bounds: tuple[tuple[float, float], tuple[float, float]] = ((-30.0, 30.0), (-20.0, 20.0))  # [m]
    obstacles: tuple[tuple[float, float, float, float], ...] = (
        (0.0, 0.0, 2.5, 7.0), (-12.0, 11.0, 2.0, 2.0), (12.0, -11.0, 2.0, 2.0),
    )  # (centre x, centre y, half length along x, half width along y) [m], axis-aligned  # fmt: skip
    wall_thickness: float = 2.0  # [m] walls are Obstacles outside map_bounds, inner face on the bound
    wall_segment: float = 10.0  # [m] longest wall piece (far pieces then fail highway-env's cheap pre-check)
    broad_phase: bool = True  # hand Road.step only the objects the car can reach this step (same results)
    goal_center: tuple[float, float] = (22.0, 0.0)  # [m]
    goal_half_size: float = 1.5  # [m] half side of the square goal Landmark (3 m × 3 m pad)
    start_center: tuple[float, float] = (-22.0, 0.0)  # [m]
    start_half_extents: tuple[float, float] = (2.0, 4.0)  # [m] start position uniform in centre ± this
    start_heading: tuple[float, float] = (-math.pi / 6.0, math.pi / 6.0)  # [rad] uniform, 0 = +x
    start_speed: tuple[float, float] = (0.0, 0.0)  # [m/s] uniform
    accel_max: float = 5.0  # [m/s²] action ±1 → ±this (ContinuousAction.ACCELERATION_RANGE)
    steering_max: float = math.pi / 4.0  # [rad] action ±1 → ±this (ContinuousAction.STEERING_RANGE)
    speed_min: float = -2.0  # [m/s] Vehicle.MIN_SPEED (highway-env limits speed softly, see docstring)
    speed_max: float = 6.0  # [m/s] Vehicle.MAX_SPEED
    policy_frequency: int = 5  # [Hz] env steps per second (dt = 0.2 s), as highway-env's parking env
    simulation_frequency: int = 15  # [Hz] highway-env integration steps per second (3 per env step)
    collision_margin: float = HALF_LENGTH  # [m] TaskSpec footprint radius, in [HALF_WIDTH, HALF_DIAGONAL]
    n_rays: int = 8
    ray_max_range: float = 20.0  # [m] half the yard's width (40 m)
    goal_reward: float = 1000.0
    collision_reward: float = -400.0
    timeout_penalty: float = 0.0  # reward added on the timeout step (≤ 0)
    max_episode_steps: int = 150  # time limit [steps] = 30 s at 5 Hz

    @property
    def dt(self) -> float:
        return 1.0 / self.policy_frequency  # [s]

    @property
    def substeps(self) -> int:
        return self.simulation_frequency // self.policy_frequency

    @property
    def goal_radius(self) -> float:
        """[m] TaskSpec goal disc: the centre distance at which a car driving straight at the
        pad touches it (pad half side + half car length)."""
        return self.goal_half_size + HALF_LENGTH

    def __post_init__(self) -> None:
        problems = []
        for name in ("wall_thickness", "wall_segment", "goal_half_size", "accel_max", "steering_max",
                     "ray_max_range"):
            if getattr(self, name) <= 0.0:
                problems.append(f"{name} must be > 0")
        if not self.speed_min <= 0.0 < self.speed_max:
            problems.append("need speed_min ≤ 0 < speed_max")
        if self.steering_max >= math.pi / 2:
            problems.append("steering_max must be < π/2")
        if (self.policy_frequency < 1 or self.simulation_frequency < self.policy_frequency
                or self.simulation_frequency % self.policy_frequency):
            problems.append("simulation_frequency must be a positive multiple of policy_frequency")
        if self.n_rays < 1 or self.max_episode_steps < 1:
            problems.append("n_rays and max_episode_steps must be ≥ 1")
        if self.timeout_penalty > 0.0:
            problems.append("timeout_penalty is the reward added on timeout: use a value ≤ 0, e.g. -400")
        if not HALF_WIDTH <= self.collision_margin <= HALF_DIAGONAL:
            problems.append(f"collision_margin must lie in [{HALF_WIDTH}, {HALF_DIAGONAL:.3f}] m (car footprint)")
        if any(h <= 0.0 for *_, hx, hy in self.obstacles for h in (hx, hy)):
            problems.append("obstacle half sizes must be > 0")
        if not self.start_heading[0] <= self.start_heading[1] or not self.start_speed[0] <= self.start_speed[1]:
            problems.append("start_heading and start_speed are (low, high) intervals")
        elif not self.speed_min <= self.start_speed[0] <= self.start_speed[1] <= self.speed_max:
            problems.append("start_speed must lie within [speed_min, speed_max]")
        if not problems:
            spec = highway_task_spec(self)
            # The whole start rectangle must be free for highway-env at any heading: check it with
            # the car's half diagonal, not the TaskSpec's margin.
            problems = start_region_problems(dataclasses.replace(spec, collision_margin=HALF_DIAGONAL))
            # No position may be both "certainly at the pad" and "certainly crashed" for highway-env.
            pad = Box(self.goal_center, (self.goal_half_size, self.goal_half_size))
            (x_lo, x_hi), (y_lo, y_hi) = self.map_bounds
            to_wall = min(pad.lower[0] - x_lo, x_hi - pad.upper[0], pad.lower[1] - y_lo, y_hi - pad.upper[1])
            if to_wall < 2.0 * HALF_DIAGONAL or any(_box_gap(pad, b) < 2.0 * HALF_DIAGONAL for b in spec.obstacles):
                problems.append("goal pad must be a car's diagonal (5.4 m) clear of every obstacle and wall")
        if problems:
            raise ConfigError(f"HighwayNavConfig: {problems[0]}")


def _box_gap(a: Box, b: Box) -> float:
    """Euclidean gap [m] between two axis-aligned boxes (0 if they overlap)."""
    d = np.abs(np.subtract(a.center, b.center)) - np.add(a.half_extents, b.half_extents)
    return float(np.linalg.norm(np.maximum(d, 0.0)))


def highway_task_spec(cfg: HighwayNavConfig, env_id: str = HIGHWAY_NAV_ID) -> TaskSpec:
    """The RL info of the yard task (paper §III-A): an abstraction of highway-env's geometry."""
    names = (("x", "m", "position of the car's centre"), ("y", "m", "position of the car's centre"),
             ("theta", "rad", "heading, wrapped to [−π, π)"), ("v", "m/s", "longitudinal speed"))
    return TaskSpec(
        env_id=env_id,
        robot_type="car",
        state_components=tuple(StateComponent(n, i, u, d) for i, (n, u, d) in enumerate(names)),
        position_names=("x", "y"),
        map_bounds=cfg.map_bounds,
        obstacles=tuple(Box((cx, cy), (hx, hy)) for cx, cy, hx, hy in cfg.obstacles),
        collision_margin=cfg.collision_margin,
        collision_shape="round",
        start=StartRegion(cfg.start_center, cfg.start_half_extents,
                          others=(("theta", *cfg.start_heading), ("v", *cfg.start_speed))),
        goal=Disc(cfg.goal_center, cfg.goal_radius),
        goal_reward=cfg.goal_reward,
        collision_reward=cfg.collision_reward,
        timeout_reward=cfg.timeout_penalty,
        dt=cfg.dt,
        max_episode_steps=cfg.max_episode_steps,
        n_rays=cfg.n_rays,
        ray_max_range=cfg.ray_max_range,
        observation_size=len(names) + cfg.n_rays,
        extra=(
            ("speed_min", cfg.speed_min), ("speed_max", cfg.speed_max), ("accel_max", cfg.accel_max),
            ("steering_max", cfg.steering_max), ("vehicle_length", VEHICLE_LENGTH),
            ("vehicle_width", VEHICLE_WIDTH),
            # |dθ/dt| ≤ this · |v| [rad/m]: highway-env's θ̇ = v sin β / (L/2), tan β = tan δ / 2
            ("turn_rate_per_speed", math.sin(math.atan(0.5 * math.tan(cfg.steering_max))) / HALF_LENGTH),
            ("ray_first_index", float(len(names))), ("ray_heading_index", 2.0), ("ray_heading_sign", 1.0),
        ),
    )  # fmt: skip


def _sized(obj: RoadObject, length: float, width: float) -> RoadObject:
    """Give a highway-env object its own footprint [m] (as highway-env's parking env does for its
    walls): LENGTH along its heading, WIDTH across, and the matching bounding-circle diagonal."""
    obj.LENGTH, obj.WIDTH = length, width
    obj.diagonal = math.hypot(length, width)
    return obj


def _wall_pieces(lo: float, hi: float, pieces: float) -> list[tuple[float, float]]:
    """(centre, length) [m] of equal pieces of at most ``pieces`` m covering [lo, hi]."""
    n = max(1, math.ceil((hi - lo) / pieces))
    step = (hi - lo) / n
    return [(lo + (k + 0.5) * step, step) for k in range(n)]


def build_road(cfg: HighwayNavConfig) -> tuple[Road, list[Obstacle], Landmark]:
    """highway-env's scene: one lane-free straight "lane" as the yard's surface (highway-env needs
    a lane to place objects on), the obstacles and wall pieces as ``Obstacle``s, the goal pad as a
    ``Landmark``. Returns the road, the obstacles (walls included) and the landmark."""
    hw = highway()
    (x_lo, x_hi), (y_lo, y_hi) = cfg.map_bounds
    net = hw.RoadNetwork()
    surface = hw.StraightLane([x_lo, 0.5 * (y_lo + y_hi)], [x_hi, 0.5 * (y_lo + y_hi)], width=y_hi - y_lo,
                              line_types=(hw.LineType.NONE, hw.LineType.NONE), speed_limit=cfg.speed_max)
    net.add_lane("yard", "yard_end", surface)
    road = hw.Road(network=net, np_random=np.random.RandomState(0), record_history=False)
    obstacles: list[Obstacle] = []
    for cx, cy, hx, hy in cfg.obstacles:
        obstacles.append(_sized(hw.Obstacle(road, [cx, cy]), 2.0 * hx, 2.0 * hy))
    t = cfg.wall_thickness
    for y in (y_lo - t / 2, y_hi + t / 2):  # bottom and top walls, corners included
        for c, length in _wall_pieces(x_lo - t, x_hi + t, cfg.wall_segment):
            obstacles.append(_sized(hw.Obstacle(road, [c, y]), length, t))
    for x in (x_lo - t / 2, x_hi + t / 2):  # left and right walls
        for c, length in _wall_pieces(y_lo, y_hi, cfg.wall_segment):
            obstacles.append(_sized(hw.Obstacle(road, [x, c], heading=math.pi / 2), length, t))
    goal = _sized(hw.Landmark(road, list(cfg.goal_center)), 2.0 * cfg.goal_half_size, 2.0 * cfg.goal_half_size)
    road.objects.extend([*obstacles, goal])
    return road, obstacles, goal


def render_raster(env: HighwayNavEnv, px_per_m: float = 10.0) -> np.ndarray:
    """A small top-down raster (H, W, 3) uint8: the RL info's regions (goal disc green, TaskSpec
    collision zone pink), obstacles grey, the pad's square yellow, the car's highway-env rectangle
    red and its rays blue. For quick looks only (``pgbaselines.maps`` draws the documented figure)."""
    spec = env.task_spec
    (x_lo, x_hi), (y_lo, y_hi) = spec.map_bounds
    xs = x_lo + (np.arange(int((x_hi - x_lo) * px_per_m)) + 0.5) / px_per_m  # [m] pixel centres
    ys = y_hi - (np.arange(int((y_hi - y_lo) * px_per_m)) + 0.5) / px_per_m  # image rows go down
    grid = np.stack(np.meshgrid(xs, ys), axis=-1)
    palette = np.array([[255, 255, 255], [120, 220, 120], [255, 205, 205], [255, 200, 90]], dtype=np.uint8)
    img = palette[spec.classify(grid)]
    for box in spec.obstacles:
        img[box.contains(grid)] = (90, 90, 90)
    pad = env.config.goal_half_size
    img[np.all(np.abs(grid - np.asarray(spec.goal.center)) <= pad, axis=-1)] = (240, 200, 40)
    if env.vehicle is not None:
        s = env.state
        for k, d in enumerate(env.rays(s)):
            a = s[2] + 2.0 * math.pi * k / spec.n_rays
            pts = s[:2] + np.linspace(0.0, d, 80)[:, None] * np.array([math.cos(a), math.sin(a)])
            cols = np.clip(((pts[:, 0] - x_lo) * px_per_m).astype(int), 0, len(xs) - 1)
            rows = np.clip(((y_hi - pts[:, 1]) * px_per_m).astype(int), 0, len(ys) - 1)
            img[rows, cols] = (40, 90, 220)
        rel = grid - s[:2]
        c, sn = math.cos(s[2]), math.sin(s[2])
        along, across = rel[..., 0] * c + rel[..., 1] * sn, -rel[..., 0] * sn + rel[..., 1] * c
        img[(np.abs(along) <= HALF_LENGTH) & (np.abs(across) <= HALF_WIDTH)] = (220, 30, 30)
    return img


class HighwayNavEnv(gym.Env[np.ndarray, np.ndarray]):
    """## Description

    highway-env's car (``highway_env.vehicle.kinematics.Vehicle``: 5 m × 2 m, kinematic bicycle
    with the centre of gravity halfway between the axles) drives from the left of a 60 m × 40 m
    walled yard to a 3 m square goal pad (a highway-env ``Landmark``) on the right. A 5 m × 14 m
    block stands in between; each way around it passes a 4 m pillar. The reward is sparse: only
    reaching the pad or crashing is rewarded — the reward scheme of CarNav and QuadTrap on a
    simulator the suite did not write.

    Each env step holds the action for ``simulation_frequency / policy_frequency`` = 3 highway-env
    integration steps of 1/15 s (``road.act(); road.step(1/15)``, as highway-env's ``_simulate``)
    and stops early once the car has crashed or touched the pad. Nothing is rendered while stepping.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: (acceleration, steering), mapped as highway-env's
    ``ContinuousAction`` does (clip to [−1, 1], ``utils.lmap``) onto ``Vehicle.act``:
    acceleration ∈ [−5, 5] m/s², front-wheel steering angle δ ∈ [−π/4, π/4] rad (both
    instantaneous: highway-env's kinematic vehicle has no actuator dynamics). Speed is limited
    softly to [−2, 6] m/s as highway-env does (``Vehicle.clip_actions`` caps the acceleration once
    the speed is beyond a limit, so it can overshoot by up to 5 m/s² × 1/15 s ≈ 0.33 m/s).

    ## Observation Space

    ``Box(low, high, (12,), float32)``, computed with numpy from the vehicle state and the scene:

    | index | observation | min | max | unit |
    |---|---|---|---|---|
    | 0 | x, car centre | −31 | 31 | m |
    | 1 | y, car centre | −21 | 21 | m |
    | 2 | θ, heading (wrapped) | −π | π | rad |
    | 3 | v, speed (negative = reversing) | −2.33 | 6.33 | m/s |
    | 4–11 | ray k at θ + k·45° from the car centre: distance to the first obstacle or wall | 0 | 20 | m |

    The rays are exact (``pgbaselines.envs.geometry``) against the obstacle boxes and the walls'
    inner faces; the pad does not block them. Not highway-env's ``LidarObservation`` /
    ``KinematicObservation``: those go through pandas data frames, and highway-env's parking env
    built on them steps ≈ 250 times/s here against ≈ 4,000–7,000 for this env
    (``pgbaselines.perf_highway``).

    Exposed state: x, y, θ, v — exactly the state of highway-env's kinematic ``Vehicle``. The
    steering angle is an input, not a state (δ acts instantaneously), and the turn rate
    ω = v sin β / 2.5 m (tan β = tan δ / 2) is a function of state and input, so neither is observed.
    The OC model selection (paper §III-B) therefore rejects the 5D extended Dubins car (needs ω) and
    the 4D bicycle (needs δ) by criterion 1 and picks the **3D Dubins car** (x, y, θ) — an
    abstraction at constant speed whose turn rate bound is ``turn_rate_per_speed`` × v (0.179 rad/m
    × v, in the TaskSpec's ``extra``), to be set with the OC baseline's ``model_params`` and
    ``control_bounds`` (see ``benchmark/experiments/highway.toml``).

    ## Rewards

    +1000 when highway-env reports the pad touched (``landmark.hit``: the car's rotated rectangle
    intersects the pad), −400 when it reports a crash (``vehicle.crashed``: against an obstacle or
    a wall — leaving the yard is a crash), 0 otherwise; optionally ``timeout_penalty`` (default 0)
    on the timeout step. A step that does both counts as the goal (``TaskSpec.classify``'s priority).
    ``info``: ``is_success``, ``is_collision``, ``is_trap`` (always false), ``is_timeout`` and the reward
    parts ``reward_goal``, ``reward_collision``, ``reward_trap``, ``reward_timeout``.

    RL info (``task_spec``, for the OC baseline): obstacles as ``Box``es, the map = the walls' inner
    faces, collision = centre closer than ``collision_margin`` = 2.5 m (half the car length, where a
    car driving straight at a face crashes) to a box or a wall (``collision_shape = "round"``), goal
    = centre within 1.5 + 2.5 = 4 m of the pad centre. highway-env decides on the car's rotated
    rectangle instead, so the two can differ where the heading matters: a collision is certain for
    both when the centre is within 1 m (half width) of a box or wall, and free for both beyond
    2.69 m (half diagonal); in between, highway-env's answer depends on the heading (side-on 1 m,
    head-on 2.5 m, corner-first up to 2.69 m), and highway-env also crashes a moving car one
    1/15 s step early (it predicts the motion at constant velocity; |v| × 1/15 s ≤ 0.42 m). Likewise
    the pad is certainly touched within 1 m of its square and certainly not beyond 2.69 m, the disc
    (radius 4 m) lying between.

    ## Starting State

    Centre uniform in (−22, 0) ± (2, 4) m, heading θ ~ U[−π/6, π/6], at rest. The whole start
    rectangle is farther than the car's half diagonal from every obstacle and wall, so no heading
    starts in a crash. ``reset(options={"state": ...})`` places the car at a given state instead: a
    mapping of component names (missing ones 0) or the 4 values (x, y, θ, v).

    ## Episode End

    Terminated on touching the pad or on a crash; truncated after 150 steps (30 s) by the
    registered ``max_episode_steps`` (the env counts its own steps and truncates at the same step,
    so ``info["is_timeout"]`` is true exactly on the truncating step).

    ## Arguments

    ``gymnasium.make("pgbaselines/HighwayNav-v0", config={"speed_max": 8.0})``: ``config`` is a
    mapping of ``HighwayNavConfig`` fields (unknown keys raise ``ConfigError`` naming the valid ones)
    or a ``HighwayNavConfig``; with plain ``gymnasium.make`` also pass ``max_episode_steps=M`` when
    the config's M > 150. ``render_mode="rgb_array"`` gives a small top-down raster of the RL info
    (not highway-env's pygame viewer).

    ## Version History

    * v0: initial version (highway-env 1.12.1 vehicle, road, objects and collision logic).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}
    state_names: ClassVar[tuple[str, ...]] = ("x", "y", "theta", "v")

    def __init__(self, config: Mapping[str, Any] | HighwayNavConfig | None = None,
                 render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode {render_mode!r} is not valid; choose one of 'rgb_array' or None")
        self.render_mode = render_mode
        self._config: HighwayNavConfig = coerce_config(HighwayNavConfig, config)
        c = self._config
        self._spec = highway_task_spec(c)
        self._hw = highway()
        self.road, self.obstacles, self.goal = build_road(c)
        self.scene_objects: tuple[RoadObject, ...] = tuple(self.road.objects)  # obstacles, walls, pad
        # Broad phase: highway-env's own pre-check skips an object when the centres are farther
        # apart than (diagonal_car + diagonal_obj)/2 + v·dt_sim. Within one env step the car moves at
        # most |v|max·dt [m] before the last sub-step's pre-check, so objects beyond that reach
        # (+ 1 m for an impact's push-back) cannot pass the pre-check in any sub-step: leaving them
        # out of road.objects changes no result (tests/envs/test_highway_nav.py checks it).
        self._obj_centers = np.array([o.position for o in self.scene_objects])  # (K, 2) [m]
        v_reach = max(-c.speed_min, c.speed_max) + c.accel_max / c.simulation_frequency  # [m/s]
        self._obj_reach = ((np.array([o.diagonal for o in self.scene_objects]) + 2.0 * HALF_DIAGONAL) / 2.0
                           + v_reach * (c.dt + 1.0 / c.simulation_frequency) + 1.0)  # (K,) [m]
        self.caster = RayCaster(self._spec.obstacles, c.map_bounds, c.ray_max_range)
        self._ray_offsets = 2.0 * math.pi * np.arange(c.n_rays) / c.n_rays  # [rad], ray 0 ahead
        (x_lo, x_hi), (y_lo, y_hi) = c.map_bounds
        dv = c.accel_max / c.simulation_frequency  # [m/s] largest soft-limit overshoot of the speed
        low = [x_lo - _POS_SLACK, y_lo - _POS_SLACK, -math.pi, c.speed_min - dv] + [0.0] * c.n_rays
        high = [x_hi + _POS_SLACK, y_hi + _POS_SLACK, math.pi, c.speed_max + dv] + [c.ray_max_range] * c.n_rays
        # float32-representable bounds, so clipping in float64 then casting stays inside the Box
        self._obs_low = np.asarray(low, dtype=np.float32).astype(np.float64)
        self._obs_high = np.asarray(high, dtype=np.float32).astype(np.float64)
        self.observation_space = gym.spaces.Box(self._obs_low.astype(np.float32), self._obs_high.astype(np.float32),
                                                dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.vehicle: Vehicle | None = None
        self._elapsed = 0

    # -- properties -------------------------------------------------------------------------------
    @property
    def config(self) -> HighwayNavConfig:
        return self._config

    @property
    def task_spec(self) -> TaskSpec:
        return self._spec

    @property
    def state(self) -> np.ndarray:
        """Physical state (x, y, θ wrapped, v) float64 of highway-env's vehicle; raises before reset."""
        if self.vehicle is None:
            raise RuntimeError("call reset() first")
        v = self.vehicle
        return np.array([v.position[0], v.position[1], wrap_angle(np.float64(v.heading)), v.speed])

    @property
    def elapsed_steps(self) -> int:
        return self._elapsed

    # -- sensing ------------------------------------------------------------------------------------
    def rays(self, state: np.ndarray) -> np.ndarray:
        """Ray readings [m] (n_rays,) of a state (x, y, θ, …)."""
        angles = state[2] + self._ray_offsets
        return self.caster.cast(np.asarray(state[:2], dtype=np.float64)[None], angles[None])[0]

    def _observe(self) -> np.ndarray:
        s = self.state
        obs = np.concatenate((s, self.rays(s)))
        return np.clip(obs, self._obs_low, self._obs_high).astype(np.float32)

    # -- gymnasium API --------------------------------------------------------------------------
    def _state_from_option(self, value: Any) -> np.ndarray:
        names = self.state_names
        if isinstance(value, Mapping):
            unknown = sorted(set(value) - set(names))
            if unknown:
                raise ValueError(f"unknown state component {unknown[0]!r}; valid: {', '.join(names)}")
            s = np.array([float(value.get(n, 0.0)) for n in names])
        else:
            s = np.asarray(value, dtype=np.float64).reshape(-1)
            if s.shape[0] != len(names):
                raise ValueError(f"state needs {len(names)} values ({', '.join(names)})")
        s[2] = wrap_angle(s[2])
        if np.any(s < self._obs_low[:4]) or np.any(s > self._obs_high[:4]):
            raise ValueError(f"state {s.tolist()} outside the observation bounds")
        return s

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        c = self._config
        if options and "state" in options:
            s = self._state_from_option(options["state"])
        else:  # one rng.uniform call over (x, y, θ, v), as the numpy envs sample their starts
            (cx, cy), (hx, hy) = c.start_center, c.start_half_extents
            low = np.array([cx - hx, cy - hy, c.start_heading[0], c.start_speed[0]])
            high = np.array([cx + hx, cy + hy, c.start_heading[1], c.start_speed[1]])
            s = self.np_random.uniform(low, high)
        vehicle = self._hw.Vehicle(self.road, s[:2], heading=float(s[2]), speed=float(s[3]))
        vehicle.MIN_SPEED, vehicle.MAX_SPEED = c.speed_min, c.speed_max  # as ContinuousAction(speed_range)
        self.road.vehicles = [vehicle]
        self.road.objects = list(self.scene_objects)
        for obj in self.road.objects:  # highway-env flags both parties of a contact
            obj.crashed = obj.hit = False
        self.vehicle = vehicle
        self._elapsed = 0
        return self._observe(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.vehicle is None:
            raise RuntimeError("call reset() before step()")
        c, vehicle = self._config, self.vehicle
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        lmap = self._hw.lmap
        vehicle.act({"acceleration": lmap(a[0], [-1.0, 1.0], [-c.accel_max, c.accel_max]),  # [m/s²]
                     "steering": lmap(a[1], [-1.0, 1.0], [-c.steering_max, c.steering_max])})  # [rad]
        sim_dt = 1.0 / c.simulation_frequency  # [s]
        if c.broad_phase:
            near = np.hypot(*(self._obj_centers - vehicle.position).T) < self._obj_reach
            self.road.objects = [o for o, k in zip(self.scene_objects, near.tolist(), strict=True) if k]
        for _ in range(c.substeps):
            self.road.act()
            self.road.step(sim_dt)
            if vehicle.crashed or self.goal.hit:
                break
        self._elapsed += 1
        outcome = OUTCOME_GOAL if self.goal.hit else OUTCOME_COLLISION if vehicle.crashed else OUTCOME_NONE
        terminated = outcome != OUTCOME_NONE
        truncated = self._elapsed >= c.max_episode_steps
        timeout = truncated and not terminated
        reward = float(self._spec.reward_of_outcome(np.array(outcome))) + (c.timeout_penalty if timeout else 0.0)
        info = step_infos(self._spec, np.array([outcome]), np.array([timeout]))[0]
        return self._observe(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode != "rgb_array":
            return None
        return render_raster(self)
