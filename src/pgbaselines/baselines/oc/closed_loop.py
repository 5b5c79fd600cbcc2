"""The ceiling of the OC information: the suite's own MPC flown as a closed-loop controller in
the real env (``pgbaselines oc-value ENV --closed-loop N``).

V_oc is fitted on solutions of the MPC problem of ``problem.py`` through the OC model; whether
those solutions reach the goal *in the env* (whose dynamics the model only abstracts: CarNav's
car has speed and turn-rate lags the 3-D Dubins model lacks, QuadTrap's rotors may lag) bounds
what the OC information can teach. Here the MPC is the policy:

- episode j starts from the env's own ``reset(seed=SEED_BASE + j)``, j = 0..N−1 (the start
  distribution every trial sees; seeds apart from the probes' ``coverage.PROBE_SEED + j``);
- every ``replan`` seconds (a whole number of env steps) the problem is solved from the current
  observation's OC components (``ModelChoice.obs_indices``): first warm, from the previous plan
  moved on by the elapsed OC steps (``OCSolver.shifted_last``), then cold from the config's
  guesses (variant 0 … ``retries``), as the dataset solves a start;
- between re-plans env step t applies the plan's control of the OC step that contains t
  (control k covers [k·dt_oc, (k+1)·dt_oc) after the plan's start), mapped to the env's action
  (``action_map``); when every solve of a re-plan fails, the previous plan goes on (its later
  controls), and with no plan yet the failed solve's controls, clipped to the model's bounds.

The default re-plan interval is one OC step (``OCConfig.dt``: 0.3 s at the defaults), the
receding-horizon rule "apply the first control, solve again". Outcome rates carry 95 % Wilson
score intervals (``statsmodels``' ``proportion_confint``). Results are written atomically as
small JSON files under the OC cache (``<root>/ceiling/<mpc key>/``, keyed by the TaskSpec, the
resolved OC config and ``CLOSED_LOOP_VERSION``, not by the V_oc fit), where the report finds
them (``ceiling_facts``), and into ``--out``.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.config import ValueConfig
from pgbaselines.baselines.oc.problem import ProblemSpec
from pgbaselines.baselines.oc.selection import ModelChoice
from pgbaselines.core.atomic_io import atomic_write_text
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.core.limits import load_json
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, ended_as
from pgbaselines.envs.task_spec import CarLimits, QuadrotorParams, TaskSpec

CLOSED_LOOP_VERSION = "cl-1"  # bump when the flight rule changes what a ceiling file holds
SEED_BASE = 300_000  # episode j resets with seed SEED_BASE + j
MAX_EPISODES = 1000  # --closed-loop upper limit (each episode solves up to ~200 NLPs)
DEFAULT_EPISODES = 30  # what the report suggests when no ceiling is stored
_TOLERANCE = 1e-6  # relative: a re-plan interval within this of a whole number of env steps is one
LABELS = tuple(o.label for o in EPISODE_OUTCOMES)  # goal, trap, collision, timeout


def wilson_interval(count: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a rate count / n (statsmodels); (nan, nan) for n = 0."""
    from statsmodels.stats.proportion import proportion_confint

    if n <= 0:
        return (math.nan, math.nan)
    lo, hi = proportion_confint(count, n, alpha=1.0 - confidence, method="wilson")
    return (float(lo), float(hi))


def check_episodes(episodes: Any) -> int:
    """``--closed-loop N``: a whole number in [1, MAX_EPISODES]."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or not 1 <= episodes <= MAX_EPISODES:
        raise ConfigError(f"--closed-loop must be a whole number of episodes in [1, {MAX_EPISODES}], got {episodes!r}")
    return episodes


def replan_steps(replan: float, env_dt: float, oc_dt: float, horizon: int) -> int:
    """Env steps per re-plan of ``replan`` seconds: positive, a whole multiple of the env's step
    (within ``_TOLERANCE``) and no longer than the plan (horizon · OC dt)."""
    if not (isinstance(replan, int | float) and not isinstance(replan, bool) and math.isfinite(replan) and replan > 0):
        raise ConfigError(f"--replan must be a positive number of seconds, got {replan!r}")
    steps = round(replan / env_dt)
    if steps < 1 or abs(steps * env_dt - replan) > _TOLERANCE * max(1.0, replan):
        raise ConfigError(f"--replan must be a whole multiple of the env's step {env_dt:g} s, got {replan:g} s")
    if steps * env_dt > horizon * oc_dt + _TOLERANCE:
        raise ConfigError(f"--replan {replan:g} s is longer than the MPC's plan ({horizon} steps of {oc_dt:g} s)")
    return steps


def action_map(choice: ModelChoice, task: TaskSpec) -> Callable[[np.ndarray], np.ndarray]:
    """The env action in [−1, 1] of one OC control. The suite's envs map the action box linearly
    onto the ranges their TaskSpec declares: QuadTrap's rotor thrusts onto [thrust_min,
    thrust_max] [N] (``QuadrotorParams``), CarNav's commanded speed onto [speed_min, speed_max]
    [m/s] and turn rate onto ±turn_rate_max [rad/s] (``CarLimits``; the 3-D Dubins model flies
    at its constant speed), PointMaze's force is the action itself. Other models are refused."""
    model, d = choice.model, task.dynamics

    def unit(u: np.ndarray, lo: float, hi: float) -> np.ndarray:
        return np.clip(2.0 * (np.asarray(u, dtype=float) - lo) / (hi - lo) - 1.0, -1.0, 1.0)

    if model.name == "planar_quad6d" and isinstance(d, QuadrotorParams):
        return lambda u: unit(u, d.thrust_min, d.thrust_max)
    if model.name == "dubins3d" and isinstance(d, CarLimits) and d.turn_rate_max:
        speed = float(unit(np.array(model.param("v")), d.speed_min, d.speed_max))
        w = float(d.turn_rate_max)
        return lambda u: np.array([speed, float(np.clip(u[0] / w, -1.0, 1.0))])
    if model.name == "point_mass4d":
        return lambda u: np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
    raise ConfigError(f"--closed-loop: no action map for the {model.name} model on {task.env_id} (known: "
                      "planar_quad6d with QuadrotorParams, dubins3d with CarLimits, point_mass4d)")


def mpc_key(task: TaskSpec, cfg: ValueConfig) -> str:
    """What a ceiling depends on: the flight rule's version, the TaskSpec and the resolved OC
    config (model, problem, solver); not the dataset or the fit of V_oc."""
    text = "\n".join([CLOSED_LOOP_VERSION, repr(task), repr(cfg.oc)])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def ceiling_name(episodes: int, replan: float) -> str:
    return f"n{episodes}_replan{replan:g}s.json"


def ceiling_folder(root: Path, key: str) -> Path:
    return Path(root) / "ceiling" / key


class _Flight:
    """One MPC controller flying one episode at a time."""

    def __init__(self, spec: ProblemSpec, cfg: ValueConfig, choice: ModelChoice, task: TaskSpec,
                 steps_per_plan: int) -> None:
        from pgbaselines.baselines.oc.solve import OCSolver

        self.solver = OCSolver(spec, cfg.oc)
        self.spec, self.choice, self.task = spec, choice, task
        self.to_action = action_map(choice, task)
        self.steps_per_plan = steps_per_plan
        self.bounds = np.asarray(spec.control_bounds, dtype=float) if spec.control_bounds else None
        self.solve_times: list[float] = []
        self.fallback: np.ndarray | None = None  # the last failed solve's controls

    def plan(self, x: np.ndarray, since: float | None) -> tuple[np.ndarray | None, int]:
        """(controls of a converged plan or None, failed solves): warm from the last plan moved
        on by ``since`` seconds, then the cold guesses."""
        failed = 0
        attempts: list[tuple[int, np.ndarray | None]] = []
        if since is not None and self.solver.last is not None:
            attempts.append((-1, self.solver.shifted_last(round(since / self.spec.dt))))
        attempts += [(v, None) for v in range(0, int(self.solver.cfg.retries or 0) + 1)]
        last = None
        for variant, w0 in attempts:
            sol = self.solver.solve(x, guess=max(variant, 0), w0=w0)
            self.solve_times.append(sol.solve_time)
            if sol.success:
                return sol.controls, failed
            failed += 1
            last = sol
        self.fallback = None if last is None else last.controls
        return None, failed

    def episode(self, env: Any, seed: int) -> dict[str, Any]:
        obs, _ = env.reset(seed=seed)
        self.solver.reset()
        low, high = env.action_space.low, env.action_space.high
        idx = list(self.choice.obs_indices)
        controls, plan_start, t, ret, failed, solves = None, 0, 0, 0.0, 0, 0
        info: dict[str, Any] = {}
        done = False
        while not done:
            if t % self.steps_per_plan == 0:
                since = None if controls is None else (t - plan_start) * self.task.dt
                new, n_failed = self.plan(np.asarray(obs, dtype=float)[idx], since)
                solves += n_failed + (new is not None)
                failed += n_failed
                if new is not None:
                    controls, plan_start = new, t
                elif controls is None:  # nothing converged yet: the failed solve's controls
                    controls = self.fallback if self.bounds is None else np.clip(
                        self.fallback, self.bounds[:, 0], self.bounds[:, 1])
                    plan_start = t
            k = min(int((t - plan_start) * self.task.dt / self.spec.dt + 1e-9), len(controls) - 1)
            a = self.to_action(controls[k])
            action = low + (a + 1.0) * 0.5 * (high - low)  # an action box other than [−1, 1]
            obs, reward, terminated, truncated, info = env.step(action.astype(env.action_space.dtype))
            ret += float(reward)
            t += 1
            done = bool(terminated or truncated)
        flags = ended_as(info)
        outcome = next((o.label for o in EPISODE_OUTCOMES if flags[o.name]), "none")
        return {"seed": seed, "outcome": outcome, "steps": t, "return": ret, "solves": solves, "failed_solves": failed}


def fly(task: TaskSpec, cfg: ValueConfig, episodes: int, replan: float | None = None,
        progress: Callable[[int, dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Fly the MPC of ``cfg`` in ``task.env_id``'s env (default config, whose TaskSpec must be
    ``task``) for ``episodes`` episodes; the result as a JSON-able dict (module doc)."""
    from pgbaselines.baselines.oc.pipeline import problem_and_key, resolve
    from pgbaselines.envs import make_env, task_spec_of

    check_episodes(episodes)
    cfg, _ = resolve(task, cfg)
    choice, spec, _ = problem_and_key(task, cfg)
    replan = spec.dt if replan is None else replan
    steps = replan_steps(replan, task.dt, spec.dt, spec.horizon)
    env = make_env(task.env_id)
    try:
        if task_spec_of(env) != task:
            raise ConfigError(f"--closed-loop flies {task.env_id} with its default config, whose TaskSpec is not "
                              "the one given")
        flight = _Flight(spec, cfg, choice, task, steps)
        t0 = time.perf_counter()
        rows = []
        for j in range(episodes):
            rows.append(flight.episode(env, SEED_BASE + j))
            if progress is not None:
                progress(j, rows[-1])
        wall = time.perf_counter() - t0
    finally:
        env.close()
    counts = {lab: sum(r["outcome"] == lab for r in rows) for lab in LABELS}
    times = np.asarray(flight.solve_times)
    return {
        "version": CLOSED_LOOP_VERSION, "env_id": task.env_id, "model": choice.model.name,
        "mpc_key": mpc_key(task, cfg), "episodes": episodes, "seed_base": SEED_BASE,
        "replan": float(replan), "replan_steps": steps, "env_dt": task.dt, "oc_dt": spec.dt, "horizon": spec.horizon,
        "counts": counts, "rates": {lab: counts[lab] / episodes for lab in LABELS},
        "intervals": {lab: list(wilson_interval(counts[lab], episodes)) for lab in LABELS},
        "mean_return": float(np.mean([r["return"] for r in rows])),
        "mean_steps": float(np.mean([r["steps"] for r in rows])),
        "solves": int(sum(r["solves"] for r in rows)), "failed_solves": int(sum(r["failed_solves"] for r in rows)),
        "solve_time_median": float(np.median(times)) if times.size else math.nan,
        "wall_time": wall, "per_episode": rows,
    }


def save_ceiling(result: dict[str, Any], root: Path | None, out_dir: Path | None) -> list[Path]:
    """Write ``result`` (atomically) under the OC cache root (None: not cached) and, if given,
    into ``out_dir``."""
    text = json.dumps(result, indent=1)
    name = ceiling_name(result["episodes"], result["replan"])
    paths = [] if root is None else [ceiling_folder(root, result["mpc_key"]) / name]
    if out_dir is not None:  # one folder may hold the ceilings of several envs
        slug = "".join(c if c.isalnum() or c in "-_." else "_" for c in result["env_id"])
        paths.append(Path(out_dir) / f"closed_loop_{slug}_{name}")
    for path in paths:
        atomic_write_text(path, text)
    return paths


def stored_ceilings(task: TaskSpec, cfg: ValueConfig) -> list[dict[str, Any]]:
    """Every ceiling stored for this task's MPC (any N, any re-plan interval), fewest seconds
    between re-plans last."""
    from pgbaselines.baselines.oc.cache import cache_root
    from pgbaselines.baselines.oc.pipeline import resolve

    cfg, _ = resolve(task, cfg)
    folder = ceiling_folder(cache_root(cfg.cache_dir), mpc_key(task, cfg))
    found = []
    for path in sorted(folder.glob("n*_replan*s.json")) if folder.is_dir() else []:
        try:
            data = load_json(path)
        except (OSError, ValueError, ConfigError):
            continue  # an unreadable file is left out, not trusted
        if isinstance(data, dict) and data.get("version") == CLOSED_LOOP_VERSION and isinstance(
                data.get("rates"), dict):
            found.append(data)
    return sorted(found, key=lambda d: (-float(d.get("replan", 0.0)), -int(d.get("episodes", 0))))


def describe(result: dict[str, Any]) -> str:
    """One line: each outcome's count / N, rate and 95 % interval, and the re-plan interval."""
    n = result["episodes"]
    parts = [f"{lab} {result['counts'][lab]}/{n} [{result['intervals'][lab][0]:.2f}, {result['intervals'][lab][1]:.2f}]"
             for lab in LABELS]
    return f"{', '.join(parts)} (re-plan {result['replan']:g} s)"


def ceiling_facts(task: TaskSpec | None, cfg: ValueConfig, env_id: str) -> dict[str, str]:
    """The report's text for one OC cell: the stored ceilings, or the command that computes one."""
    title = "MPC closed-loop ceiling"
    if task is None:
        return {title: f"- ({env_id} has no TaskSpec)"}
    found = stored_ceilings(task, cfg)
    if not found:
        return {title: f"not computed (`pgbaselines oc-value {env_id} --closed-loop {DEFAULT_EPISODES}`)"}
    return {title: "; ".join(describe(r) for r in found)}
