"""HighwayNav-v1: highway-env's kinematic-bicycle car in a walled yard of static obstacles.

The suite's third car task runs on a simulator nobody here wrote: the vehicle, its dynamics, the
road, the obstacles, the goal landmark and the collision test are all highway-env's
(``Vehicle.step``, ``Road.step``, ``RoadObject.handle_collisions``, rotated-rectangle
separating-axis tests). ``highway_scene`` builds the scene from highway-env's objects; this module
maps the normalised action onto ``Vehicle.act``, reads ``vehicle.crashed`` / ``landmark.hit`` for
the sparse reward, and computes the observation itself with numpy — highway-env's built-in
observations go through pandas data frames, which would dominate the cost of a step
(``pgbaselines perf envs`` measures this env's speed, ``pgbaselines.tools.perf_highway`` profiles
it).

The ``TaskSpec`` is an abstraction of highway-env's geometry for the OC baseline (see the
environment docstring, "RL info"); ``tests/envs/test_highway_nav.py`` checks that it agrees with
highway-env away from the bands where a position alone cannot decide.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np

from pgbaselines.core.config_tools import ConfigError

from .base import coerce_config, physical_state_from_option, step_infos, wrap_angle
from .geometry import RayCaster
from .highway_scene import (
    HALF_DIAGONAL,
    HALF_LENGTH,
    HALF_WIDTH,
    POS_SLACK,
    HighwayNavConfig,
    build_road,
    highway,
    highway_task_spec,
)
from .outcomes import OUTCOME_COLLISION, OUTCOME_GOAL, OUTCOME_NONE
from .raster import ROBOT, Raster
from .task_spec import TaskSpec

if TYPE_CHECKING:
    from highway_env.vehicle.kinematics import Vehicle
    from highway_env.vehicle.objects import RoadObject

_PAD = (240, 200, 40)  # raster colour of the goal Landmark's square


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
    ``KinematicObservation``: those go through pandas data frames, which would dominate the cost
    of a step (``pgbaselines perf envs`` measures the env's speed).

    Exposed state: x, y, θ, v — exactly the state of highway-env's kinematic ``Vehicle``. The
    steering angle is an input, not a state (δ acts instantaneously), and the turn rate
    ω = v sin β / 2.5 m (tan β = tan δ / 2) is a function of state and input, so neither is observed.
    The OC model selection (paper §III-B) therefore rejects the 5D extended Dubins car (needs ω) and
    the 4D bicycle (needs δ) by criterion 1 and picks the **3D Dubins car** (x, y, θ) — an
    abstraction at constant speed whose turn rate bound is ``turn_rate_per_speed`` × v (0.179 rad/m
    × v, in the TaskSpec's ``extra``), to be set with the OC baseline's ``model_params`` and
    ``control_bounds`` (see ``experiments/highway.toml``).

    ## Rewards

    +1000 when highway-env reports the pad touched (``landmark.hit``: the car's rotated rectangle
    intersects the pad), −400 when it reports a crash (``vehicle.crashed``: against an obstacle or
    a wall — leaving the yard is a crash), 0 otherwise; ``timeout_penalty`` (default −400)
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

    ``gymnasium.make("pgbaselines/HighwayNav-v1", config={"speed_max": 8.0})``: ``config`` is a
    mapping of ``HighwayNavConfig`` fields (unknown keys raise ``ConfigError`` naming the valid ones)
    or a ``HighwayNavConfig``; with plain ``gymnasium.make`` also pass ``max_episode_steps=M`` when
    the config's M > 150. ``render_mode="rgb_array"`` gives a small top-down raster of the RL info
    (not highway-env's pygame viewer).

    ## Version History

    * v0: initial version (highway-env 1.12.1 vehicle, road, objects and collision logic).
    * v1: the timeout step pays −400 (``timeout_penalty``), as CarNav-v1.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}
    state_names: ClassVar[tuple[str, ...]] = ("x", "y", "theta", "v")
    config_class = HighwayNavConfig
    summary: ClassVar[str] = ("highway-env's kinematic-bicycle car to a goal pad around a block and 2 pillars; "
                              "8 rays; +1000 goal, −400 crash or timeout; 150 steps")
    spec_of_config = staticmethod(highway_task_spec)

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
        (x_lo, x_hi), (y_lo, y_hi) = c.map_bounds
        dv = c.accel_max / c.simulation_frequency  # [m/s] largest soft-limit overshoot of the speed
        low = [x_lo - POS_SLACK, y_lo - POS_SLACK, -math.pi, c.speed_min - dv] + [0.0] * c.n_rays
        high = [x_hi + POS_SLACK, y_hi + POS_SLACK, math.pi, c.speed_max + dv] + [c.ray_max_range] * c.n_rays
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
        angles = self._spec.ray_angles(state)
        return self.caster.cast(np.asarray(state[:2], dtype=np.float64)[None], angles[None])[0]

    def _observe(self) -> np.ndarray:
        s = self.state
        obs = np.concatenate((s, self.rays(s)))
        return np.clip(obs, self._obs_low, self._obs_high).astype(np.float32)

    # -- gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        c = self._config
        if options and "state" in options:
            s = physical_state_from_option(options["state"], self.state_names, self._obs_low[:4], self._obs_high[:4])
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
        """A small top-down raster (H, W, 3) uint8 at 10 px/m (600 × 400 for the 60 m × 40 m yard):
        the RL info's regions and obstacles (``raster.Raster.background``), the pad's square
        yellow, the rays, and the car's highway-env rectangle red (not the TaskSpec's disc)."""
        if self.render_mode != "rgb_array":
            return None
        spec = self._spec
        raster = Raster(spec.map_bounds, px_per_m=10.0)
        img = raster.background(spec)
        pad = np.all(np.abs(raster.grid - np.asarray(spec.goal.center)) <= self._config.goal_half_size, axis=-1)
        raster.paint(img, _PAD, mask=pad)
        if self.vehicle is not None:
            s = self.state
            raster.paint_rays(img, s[:2], spec.ray_angles(s), self.rays(s))
            raster.paint(img, ROBOT, mask=raster.rotated_box(s[:2], float(s[2]), HALF_LENGTH, HALF_WIDTH))
        return img
