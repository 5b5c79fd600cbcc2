"""The batched core shared by the single gymnasium envs and the batched VecEnvs.

One ``BatchCore`` per task holds the physics and the sensors of ``N`` copies as pure functions
of a state array laid out ``(state_dim, N)`` (one contiguous row per component, so every numpy
call sees the same memory layout whatever ``N`` is). The single env (``TaskEnv``) is this core with
``N = 1``; ``pgbaselines.envs.vec.BatchedVecEnv`` is the same core with ``N`` copies. Both go
through ``transition`` and ``step_infos`` below, so rewards, terminations and infos cannot drift
apart, and every copy owns its own ``np.random.Generator`` — the batched env reproduces N single
envs seeded ``seed + i`` bit for bit.

The reward is always ``TaskSpec.classify`` applied to the new position: the RL info handed to the
OC baseline and the env's own reward rule are one piece of code.
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar

import gymnasium as gym
import numpy as np

from pgbaselines.core.config_tools import ConfigError, build_config

from .geometry import RayCaster
from .outcomes import EPISODE_OUTCOMES, OUTCOME_NONE
from .raster import ROBOT, Raster, circle
from .task_spec import Disc, StateComponent, TaskSpec

C = TypeVar("C")

# Every step's info: the outcome flags, then the reward parts (``outcomes.Outcome`` names them).
_INFO_TEMPLATE: dict[str, Any] = (dict.fromkeys((o.info_key for o in EPISODE_OUTCOMES), False)
                                  | dict.fromkeys((o.reward_key for o in EPISODE_OUTCOMES), 0.0))
INFO_KEYS = tuple(_INFO_TEMPLATE)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angle [rad] wrapped to [−π, π)."""
    return np.mod(a + math.pi, 2.0 * math.pi) - math.pi


def coerce_config(cls: type[C], config: Mapping[str, Any] | C | None) -> C:
    """A config instance from ``None`` (defaults), a mapping (strict, via ``build_config``) or an
    instance of ``cls``."""
    if config is None:
        return cls()
    if isinstance(config, cls):
        return config
    if isinstance(config, Mapping):
        return build_config(cls, config)
    raise ConfigError(f"config: expected a mapping or {cls.__name__}, got {type(config).__name__}")


def components_to_state(names: Sequence[str], values: Mapping[str, float]) -> np.ndarray:
    """Physical state (len(names),) float64 from named components (missing ones are 0)."""
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(f"unknown state component {unknown[0]!r}; valid: {', '.join(names)}")
    return np.array([float(values.get(n, 0.0)) for n in names], dtype=np.float64)


def physical_state_from_option(value: Any, names: Sequence[str], low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Physical state (k,) from ``reset(options={"state": value})`` of any suite env: a mapping of
    component names (missing ones 0) or a sequence of all k components in observation order. The
    angles (``theta``, ``psi``) are wrapped; the state must lie in the observation bounds
    ``low``/``high`` (k,)."""
    if isinstance(value, Mapping):
        state = components_to_state(names, value)
    else:
        state = np.array(value, dtype=np.float64).reshape(-1)
        if state.shape[0] != len(names):
            raise ValueError(f"state needs {len(names)} values ({', '.join(names)})")
    for name in ("theta", "psi"):
        if name in names:
            i = list(names).index(name)
            state[i] = wrap_angle(state[i])
    if np.any(state < low) or np.any(state > high):
        raise ValueError(f"state {state.tolist()} outside the observation bounds")
    return state


def common_task_spec_fields(cfg: Any, components: Sequence[tuple[str, str, str]]) -> dict[str, Any]:
    """The TaskSpec keywords every env config spells the same way: the physical state components
    ``(name, unit, description)`` in observation order (the rays follow them), the map, the goal
    disc, the reward values, the timing and the rays."""
    return dict(
        state_components=tuple(StateComponent(n, i, u, d) for i, (n, u, d) in enumerate(components)),
        map_bounds=cfg.map_bounds,
        observation_size=len(components) + cfg.n_rays,
        goal=Disc(cfg.goal_center, cfg.goal_radius),
        goal_reward=cfg.goal_reward,
        collision_reward=cfg.collision_reward,
        timeout_reward=cfg.timeout_penalty,
        dt=cfg.dt,
        max_episode_steps=cfg.max_episode_steps,
        n_rays=cfg.n_rays,
        ray_max_range=cfg.ray_max_range,
    )


def common_config_problems(cfg: Any) -> list[str]:
    """What is wrong with the fields every env config has (the rays, the time limit, the timeout
    penalty); the configs' ``__post_init__`` add their own checks."""
    problems = []
    if cfg.n_rays < 1 or cfg.max_episode_steps < 1:
        problems.append("n_rays and max_episode_steps must be ≥ 1")
    if cfg.timeout_penalty > 0.0:
        problems.append("timeout_penalty is the reward added on timeout: use a value ≤ 0, e.g. -400")
    return problems


def start_region_problems(spec: TaskSpec) -> list[str]:
    """Why the start rectangle is not entirely free (empty list if it is), computed exactly:
    rectangle-to-rectangle gaps against obstacles, the shrunk map, the trap and the goal disc."""
    c = np.asarray(spec.start.center, dtype=np.float64)
    h = np.asarray(spec.start.half_extents, dtype=np.float64)
    m = spec.collision_margin
    problems = []
    (x_lo, x_hi), (y_lo, y_hi) = spec.map_bounds
    if c[0] - h[0] < x_lo + m or c[0] + h[0] > x_hi - m or c[1] - h[1] < y_lo + m or c[1] + h[1] > y_hi - m:
        problems.append("start region reaches within the collision margin of the map edge")
    for box in spec.obstacles:
        gap = np.maximum(np.abs(c - box.center) - (h + box.half_extents), 0.0)
        hit = math.hypot(*gap) < m if spec.collision_shape == "round" else bool(np.all(gap <= m))
        if hit:
            problems.append(f"start region touches the collision zone of the obstacle at {box.center}")
    if spec.trap is not None:
        if np.all(np.abs(c - spec.trap.center) <= h + spec.trap.half_extents):
            problems.append("start region overlaps the trap")
    nearest = np.clip(np.asarray(spec.goal.center), c - h, c + h)
    if math.dist(nearest, spec.goal.center) <= spec.goal.radius:
        problems.append("start region overlaps the goal")
    return problems


@dataclass
class StepResult:
    """One transition of N copies (arrays of shape (N,) unless noted)."""

    state: np.ndarray  # (state_dim, N) float64
    reward: np.ndarray  # float64
    terminated: np.ndarray  # bool
    truncated: np.ndarray  # bool
    outcome: np.ndarray  # int64 OUTCOME_* code of the new position
    timeout: np.ndarray  # bool: truncated by the time limit and not terminated


class BatchCore(ABC, Generic[C]):
    """Physics and sensors of N copies of one task; subclasses fill in the model.

    Subclasses set ``state_names`` (the physical state, in observation order), ``hidden_defaults``
    (extra state rows that the observation does not show, with their values at a start), build
    ``spec`` (the TaskSpec) and ``obs_low``/``obs_high`` (float32-representable bounds).
    """

    state_names: ClassVar[tuple[str, ...]]
    hidden_defaults: tuple[float, ...] = ()
    noise_enabled: bool = False  # True when ``draw_noise`` draws (the batch then loops over copies)
    spec: TaskSpec
    obs_low: np.ndarray
    obs_high: np.ndarray

    def __init__(self, config: C) -> None:
        self.config = config

    # -- model hooks ----------------------------------------------------------------------------
    @abstractmethod
    def integrate(self, state: np.ndarray, actions: np.ndarray, noise: np.ndarray | None) -> np.ndarray:
        """Next state (state_dim, N) after one control period under actions (N, 2) in [−1, 1]."""

    @functools.cached_property
    def caster(self) -> RayCaster:
        """The range sensor against the TaskSpec's obstacles and walls (built once)."""
        return RayCaster(self.spec.obstacles, self.spec.map_bounds, self.spec.ray_max_range)

    def rays(self, state: np.ndarray) -> np.ndarray:
        """Sensor readings [m] (n_rays, N) (axis-first, see ``geometry``): the fan of
        ``TaskSpec.ray_angles`` from the positions, cast with ``RayCaster.cast_fan``."""
        spec = self.spec
        heading = state[spec.ray_heading_index]  # the physical state rows are in observation order
        return self.caster.cast_fan(state[self._position_row_list()], heading, spec.ray_heading_sign, spec.n_rays)

    def draw_noise(self, rngs: Sequence[np.random.Generator]) -> np.ndarray | None:
        """Process noise for one step, one draw per copy from its own generator (None = off)."""
        return None

    # -- shared machinery -----------------------------------------------------------------------
    @property
    def state_dim(self) -> int:
        return len(self.state_names) + len(self.hidden_defaults)

    def _position_row_list(self) -> list[int]:
        """State rows of the two position components, looked up once."""
        rows = self.__dict__.get("_position_rows")
        if rows is None:
            rows = [self.state_names.index(n) for n in self.spec.position_names]
            self.__dict__["_position_rows"] = rows
        return rows

    def positions(self, state: np.ndarray) -> np.ndarray:
        """Positions (N, 2) [m] (a transposed copy of the two position rows)."""
        return state[self._position_row_list()].T

    def observe(self, state: np.ndarray) -> np.ndarray:
        """Observation (N, obs_dim) float32: the physical state then the rays, clipped to the
        declared bounds (only a terminal observation after an overshoot can be clipped)."""
        k = len(self.state_names)
        obs = np.empty((state.shape[1], k + self.spec.n_rays))
        obs[:, :k] = state[:k].T
        obs[:, k:] = self.rays(state).T
        np.maximum(obs, self.obs_low, out=obs)
        return np.minimum(obs, self.obs_high, out=obs).astype(np.float32)

    def state_from_components(self, values: Mapping[str, float]) -> np.ndarray:
        """Full state (state_dim,) from named physical components (missing ones are 0)."""
        return np.concatenate((components_to_state(self.state_names, values), self.hidden_defaults))

    def state_from_option(self, value: Any) -> np.ndarray:
        """Full state from ``reset(options={"state": value})`` (``physical_state_from_option``),
        the hidden rows at their start values."""
        k = len(self.state_names)
        phys = physical_state_from_option(value, self.state_names, self.obs_low[:k], self.obs_high[:k])
        return np.concatenate((phys, self.hidden_defaults))

    def _start_sampler(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(low, range, state rows, template state) of the start distribution, built once.
        Only the components with a non-empty interval are drawn; the others are fixed."""
        cached = self.__dict__.get("_sampler")
        if cached is None:
            start = self.spec.start
            (cx, cy), (hx, hy) = start.center, start.half_extents
            intervals = [(n, lo, hi) for n, lo, hi in
                         ((self.spec.position_names[0], cx - hx, cx + hx),
                          (self.spec.position_names[1], cy - hy, cy + hy), *start.others)]
            template = self.state_from_components({n: lo for n, lo, _ in intervals})
            drawn = [(n, lo, hi) for n, lo, hi in intervals if hi > lo]
            low = np.array([lo for _, lo, _ in drawn])
            rows = np.array([self.state_names.index(n) for n, _, _ in drawn])
            cached = (low, np.array([hi for _, _, hi in drawn]) - low, rows, template)
            self.__dict__["_sampler"] = cached
        return cached

    def sample_starts(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """Start states (state_dim, n), one per generator: ``low + (high − low) · rng.random(k)``,
        the same arithmetic as ``rng.uniform(low, high)``, with the scaling done for all at once."""
        low, span, rows, template = self._start_sampler()
        u = np.stack([rng.random(low.shape[0]) for rng in rngs], axis=1)  # (k, n) in [0, 1)
        states = np.repeat(template[:, None], len(rngs), axis=1)
        states[rows] = low[:, None] + span[:, None] * u
        return states

    def initial_state(self, rng: np.random.Generator, options: Mapping[str, Any] | None) -> np.ndarray:
        """Start of an episode: ``options["state"]`` if given (no random draw), else a sample.

        The config already proved the whole start rectangle free of goal, trap and collision
        (``start_region_problems``, exact); resets re-classify the sampled start as a guard
        (the batch's auto-resets skip it, where it would cost a classify call per step)."""
        if options and "state" in options:
            return self.state_from_option(options["state"])
        state = self.sample_starts([rng])
        if self.classify(self.positions(state))[0] != OUTCOME_NONE:
            raise RuntimeError(f"sampled start {state[:, 0].tolist()} is not in the free area")
        return state[:, 0]

    def classify(self, positions: np.ndarray) -> np.ndarray:
        """``TaskSpec.classify`` of the positions (N, 2): the env's reward rule is the RL info's."""
        return self.spec.classify(positions)

    def transition(self, state: np.ndarray, actions: np.ndarray, elapsed: np.ndarray,
                   noise: np.ndarray | None) -> StepResult:
        """Integrate, classify the new position, apply the time limit (no observation: the
        batch observes terminal and reset states in one call).

        ``elapsed`` (N,) counts the steps taken including this one; the env truncates itself at
        ``config.max_episode_steps``, the same step at which gymnasium's TimeLimit (registered
        with that value) truncates.
        """
        a = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
        a = np.minimum(np.maximum(a, -1.0), 1.0)
        new = self.integrate(state, a, noise)
        outcome = self.classify(self.positions(new))
        terminated = outcome != OUTCOME_NONE
        truncated = elapsed >= self.config.max_episode_steps  # type: ignore[attr-defined]
        timeout = truncated & ~terminated
        reward = self.spec.reward_of_outcome(outcome) + self.spec.timeout_reward * timeout
        return StepResult(new, reward, terminated, truncated, outcome, timeout)


def step_infos(spec: TaskSpec, outcome: np.ndarray, timeout: np.ndarray,
               base: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """Per-copy info dicts: outcome flags and the named parts of the reward.

    Most steps end nowhere, so those infos are copies of one template (fast for big batches)."""
    template: dict[str, Any] = {**_INFO_TEMPLATE, **base} if base else _INFO_TEMPLATE
    infos = [template.copy() for _ in range(outcome.shape[0])]
    for i in np.flatnonzero((outcome != OUTCOME_NONE) | timeout).tolist():
        code, info = int(outcome[i]), infos[i]
        for o in EPISODE_OUTCOMES:
            hit = bool(timeout[i]) if o.code is None else code == o.code
            info[o.info_key] = hit
            info[o.reward_key] = spec.reward_of(o) if hit else 0.0
    return infos


def render_rgb(core: BatchCore[Any], state: np.ndarray | None, px_per_m: float = 40.0) -> np.ndarray:
    """A small top-down raster (H, W, 3) uint8 of the task (``raster.Raster.background``) and one
    copy's rays and footprint circle; for quick looks only (``envs.maps`` draws the documented figure)."""
    spec = core.spec
    raster = Raster(spec.map_bounds, px_per_m)
    img = raster.background(spec)
    if state is not None:
        col = state[:, None] if state.ndim == 1 else state[:, :1]
        p = core.positions(col)[0]
        raster.paint_rays(img, p, spec.ray_angles(col[:, 0]), core.rays(col)[:, 0])
        raster.paint(img, ROBOT, polyline=circle(p, spec.collision_margin))
    return img


class TaskEnv(gym.Env[np.ndarray, np.ndarray], Generic[C]):
    """A gymnasium env that is its task's ``BatchCore`` with N = 1 (see the module docstring).

    Subclasses set ``config_class`` and ``core_class`` and carry the user documentation.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}
    config_class: ClassVar[type]
    core_class: ClassVar[type[BatchCore[Any]]]

    def __init__(self, config: Mapping[str, Any] | C | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode {render_mode!r} is not valid; choose one of 'rgb_array' or None")
        self.render_mode = render_mode
        self.core = self.core_class(coerce_config(self.config_class, config))
        self.observation_space = gym.spaces.Box(
            self.core.obs_low.astype(np.float32), self.core.obs_high.astype(np.float32), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._state: np.ndarray | None = None  # (state_dim, 1)
        self._elapsed = np.zeros(1, dtype=np.int64)

    @property
    def config(self) -> C:
        return self.core.config

    @property
    def task_spec(self) -> TaskSpec:
        return self.core.spec

    @property
    def state(self) -> np.ndarray:
        """Physical state (float64) in observation order; raises before the first reset."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state[: len(self.core.state_names), 0].copy()

    @property
    def elapsed_steps(self) -> int:
        return int(self._elapsed[0])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._state = self.core.initial_state(self.np_random, options)[:, None].copy()
        self._elapsed[:] = 0
        return self.core.observe(self._state)[0], {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        noise = self.core.draw_noise([self.np_random])
        self._elapsed += 1
        res = self.core.transition(self._state, np.asarray(action)[None], self._elapsed, noise)
        self._state = res.state
        info = step_infos(self.core.spec, res.outcome, res.timeout)[0]
        obs = self.core.observe(res.state)[0]
        return obs, float(res.reward[0]), bool(res.terminated[0]), bool(res.truncated[0]), info

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode != "rgb_array":
            return None
        return render_rgb(self.core, self._state)
