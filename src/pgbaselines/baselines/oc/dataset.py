"""The state-value dataset D = {(x_m^j, V^oc(x_m^j))} of paper §III-C.

States are drawn uniformly over the OC state space, positions over the whole map. The other
components come from two boxes: a share ``1 − wide_share`` of the draws from the near-rest box
``sample_bounds`` (the model's defaults: the states around which a solution flies), the rest
from the *physical* box, the problem's finite start bounds, which ``selection.specialise`` sets
to what the robot can reach in the task (the quadrotor: speeds, pitch up to turnover and spin,
see ``selection.quad_physical_bounds``), so that the dataset covers the states a policy visits,
not only near-rest ones. Components without a finite bound (headings) use ``sample_bounds`` in
both. Such a start is solved with the MPC's state bounds widened to contain it
(``solve.OCSolver.variable_bounds``); most fast starts cannot be saved and their solves fail:
with ``failed_labels = "crash_rollout"`` a failed solve's controls are rolled out through the
model and, when that crashes, the trajectory enters labelled by the crash (label ``failed``,
counted in ``n_failed_crash_rollouts``; the fit weighs them by ``crash_weight``).

A draw that lies in a terminal region (goal, collision zone — the obstacle inflated by the env's
collision margin, and the map's margin — or trap) is a one-state trajectory with V = r(x): the
RL episode would end there (this is what makes V_oc low inside and next to obstacles, paper
Fig. 4); ``terminal_samples`` of them are kept. A free draw inside an obstacle's keep-out
superellipse but outside its collision zone cannot be solved and is redrawn (counted).

Every other start is solved (``solve.OCSolver``); along the trajectory each state gets
(paper eq. "Bellman_backup")

    V(x_m) = Σ_{i=m}^{e} γ^{i−m} r(x_i),      γ = γ_env^(dt/dt_env) per OC step,

with r the task reward on the position (``TaskSpec.reward``/``classify``) and e the first
goal/collision/trap state (included; later states dropped), or H. The path between knots is
checked at the env's step (linear interpolation), so a corner cut between two knots counts as the
collision the RL episode would have. A trajectory is *usable* when IPOPT converged and
it ends in the goal (or the trap, a legal episode end); solver failures, trajectories that miss
the goal within H and trajectories that collide are counted and kept only with
``keep_unconverged``.

Parallelism: the solved starts are split into fixed chunks of ``chunk_size``; a chunk is solved
in sequence (warm starts chain inside it only) by one worker process with its own solver, so the
dataset is a function of (TaskSpec, config, seed) whatever ``n_workers`` is.
"""

from __future__ import annotations

import multiprocessing
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.config import DatasetConfig, OCConfig
from pgbaselines.baselines.oc.problem import ProblemSpec
from pgbaselines.baselines.oc.solve import OCSolver
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.task_spec import OUTCOME_COLLISION, OUTCOME_GOAL, OUTCOME_NONE, OUTCOME_TRAP, TaskSpec

# per-start outcome labels
TERMINAL, GOAL, TRAP, COLLISION, MISSED, FAILED = "terminal", "goal", "trap", "collision", "missed", "failed"


@dataclass
class Dataset:
    """States (N, n) in the OC state, their values (N,), trajectory id and step of each state;
    per start: the start, its label, solve time [s], IPOPT iterations, the whole trajectory."""

    states: np.ndarray
    values: np.ndarray
    traj: np.ndarray
    step: np.ndarray
    starts: np.ndarray
    labels: np.ndarray  # str per start
    solve_times: np.ndarray  # nan for terminal starts
    iterations: np.ndarray
    trajectories: np.ndarray  # (S, H+1, n), nan-padded for terminal starts
    stats: dict[str, Any] = field(default_factory=dict)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ("states", "values", "traj", "step", "starts", "labels",
                                              "solve_times", "iterations", "trajectories")}


def discounted_values(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """V_m = Σ_{i≥m} γ^{i−m} r_i (paper eq. "Bellman_backup"), by the backward recursion."""
    out = np.zeros(len(rewards))
    acc = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        acc = rewards[i] + gamma * acc
        out[i] = acc
    return out


def label_trajectory(task: TaskSpec, positions: np.ndarray, substeps: int = 1) -> tuple[str, int, float]:
    """(label, e, r_e): the first terminal outcome along the trajectory, the knot at (or right
    after) it and its reward. Between knots the path is checked at ``substeps`` points per OC
    step (linear interpolation at the env's step), as the RL episode would see it."""
    p = np.asarray(positions, dtype=float)
    n = max(1, int(substeps))
    t = np.arange(1, n + 1) / n
    dense = np.concatenate([p[:1], (p[:-1, None] + t[None, :, None] * (p[1:, None] - p[:-1, None])).reshape(-1, 2)])
    out = task.classify(dense)
    hit = np.flatnonzero(out != OUTCOME_NONE)
    if hit.size == 0:
        return MISSED, len(p) - 1, float(task.step_reward)
    d = int(hit[0])
    e = -(-d // n)  # the knot at or after dense point d
    code = int(out[d])
    label = {OUTCOME_GOAL: GOAL, OUTCOME_TRAP: TRAP, OUTCOME_COLLISION: COLLISION}[code]
    return label, e, float(task.reward_of_outcome(np.array(code)))


def sample_starts(
    task: TaskSpec, spec: ProblemSpec, cfg: DatasetConfig
) -> tuple[np.ndarray, np.ndarray, int]:
    """(solvable starts (n_starts, n), terminal states (terminal_samples, n), number of free
    draws redrawn because they violate a keep-out/state constraint), all from one seeded
    uniform stream over the OC state space."""
    model = spec.model
    bounds = {n: (lo, hi) for n, lo, hi in model.sample_bounds}
    for n, lo, hi in cfg.sample_bounds:
        if n not in model.state_names:
            valid = ", ".join(model.state_names)
            raise ConfigError(f"sample_bounds: {n!r} is not a {model.name} state; valid: {valid}")
        bounds[n] = (lo, hi)
    ix, iy = spec.position_in_state
    (x_lo, x_hi), (y_lo, y_hi) = task.map_bounds
    bounds[model.state_names[ix]], bounds[model.state_names[iy]] = (x_lo, x_hi), (y_lo, y_hi)
    lo = np.array([bounds.get(n, (0.0, 0.0))[0] for n in model.state_names])
    hi = np.array([bounds.get(n, (0.0, 0.0))[1] for n in model.state_names])
    # the physical box: the problem's finite start bounds (positions: the map)
    wide_lo, wide_hi = lo.copy(), hi.copy()
    if spec.start_bounds is not None:
        for i, (b_lo, b_hi) in enumerate(spec.start_bounds):
            if i not in (ix, iy) and np.isfinite(b_lo) and np.isfinite(b_hi):
                wide_lo[i], wide_hi[i] = b_lo, b_hi
    rng = np.random.default_rng(cfg.seed)
    solvable: list[np.ndarray] = []
    terminal: list[np.ndarray] = []
    redrawn = 0
    for _ in range(1000):
        size = (max(256, cfg.n_starts), len(lo))
        wide = rng.random(size[0]) < cfg.wide_share
        x = np.where(wide[:, None], rng.uniform(wide_lo, wide_hi, size=size), rng.uniform(lo, hi, size=size))
        out = task.classify(x[:, [ix, iy]])
        ok = spec.start_feasible(x)
        for xi, oi, fi in zip(x, out, ok, strict=True):
            if oi != OUTCOME_NONE:
                if len(terminal) < cfg.terminal_samples:
                    terminal.append(xi)
            elif not fi:
                redrawn += 1
            elif len(solvable) < cfg.n_starts:
                solvable.append(xi)
        if len(solvable) >= cfg.n_starts and len(terminal) >= cfg.terminal_samples:
            break
    if len(solvable) < cfg.n_starts:
        raise ConfigError(f"OC dataset: found only {len(solvable)} free starts in {task.env_id}'s map")
    n = model.n_states
    return np.array(solvable), np.array(terminal).reshape(-1, n), redrawn


def _nn_order(starts: np.ndarray, pos: tuple[int, int]) -> list[int]:
    """Greedy nearest-neighbour chain (in position) so that warm starts come from nearby starts."""
    p = starts[:, list(pos)]
    left, order = list(range(1, len(p))), [0]
    while left:
        d = np.linalg.norm(p[left] - p[order[-1]], axis=1)
        order.append(left.pop(int(np.argmin(d))))
    return order


# ---- worker side ---------------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _init_worker(spec: ProblemSpec, cfg: OCConfig) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's: it cancels the pool
    _WORKER["solver"] = OCSolver(spec, cfg)


def solve_chunk(chunk: np.ndarray, solver: OCSolver | None = None) -> list[dict[str, Any]]:
    """Solve the starts of one chunk in nearest-neighbour order, warm-starting inside it."""
    solver = solver or _WORKER["solver"]
    solver.reset()
    retries, warm = solver.cfg.retries, solver.cfg.warm_start
    order = _nn_order(chunk, solver.spec.position_in_state) if warm else list(range(len(chunk)))
    results: list[dict[str, Any]] = [{} for _ in chunk]
    for i in order:
        t, iters, attempts = 0.0, 0, 0
        cpu0 = time.process_time()
        sol = None
        for variant in range(-1 if warm else 0, retries + 1):
            if variant == -1 and solver.last is None:
                continue
            sol = solver.solve(chunk[i], guess=variant)
            t, iters, attempts = t + sol.solve_time, iters + max(sol.iterations, 0), attempts + 1
            if sol.success:
                break
        assert sol is not None
        results[i] = dict(success=sol.success, status=sol.status, states=sol.states, controls=sol.controls, time=t,
                          cpu=time.process_time() - cpu0, iterations=iters, attempts=attempts)
    return results


def _chunk_job(chunk: np.ndarray) -> list[dict[str, Any]]:
    return solve_chunk(chunk)


def _pool_context() -> multiprocessing.context.BaseContext:
    """forkserver (no fork of a parent that may hold torch/Ray threads), with this module
    preloaded in the server so that each worker starts without re-importing casadi/torch."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload([__name__])
        return ctx
    return multiprocessing.get_context("spawn")


def solve_starts(
    spec: ProblemSpec, oc: OCConfig, cfg: DatasetConfig, starts: np.ndarray, label: str = "OC solves"
) -> list[dict[str, Any]]:
    chunks = [starts[i : i + cfg.chunk_size] for i in range(0, len(starts), cfg.chunk_size)]
    results: list[list[dict[str, Any]] | None] = [None] * len(chunks)
    show = cfg.progress and sys.stderr.isatty()
    progress = None
    if show:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        progress = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), transient=True)
        progress.start()
        bar = progress.add_task(label, total=len(starts))
    try:
        if cfg.n_workers == 1:
            solver = OCSolver(spec, oc)
            for k, ch in enumerate(chunks):
                results[k] = solve_chunk(ch, solver)
                if progress is not None:
                    progress.advance(bar, len(ch))
        else:
            with ProcessPoolExecutor(cfg.n_workers, mp_context=_pool_context(), initializer=_init_worker,
                                     initargs=(spec, oc)) as pool:
                futures = {pool.submit(_chunk_job, ch): k for k, ch in enumerate(chunks)}
                try:
                    for fut in as_completed(futures):
                        k = futures[fut]
                        results[k] = fut.result()
                        if progress is not None:
                            progress.advance(bar, len(chunks[k]))
                except BaseException:  # interrupted or failed: the chunks not started are dropped
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
    finally:
        if progress is not None:
            progress.stop()
    return [r for chunk in results for r in (chunk or [])]


# ---- the dataset ---------------------------------------------------------------------------------
def _crash_rollout(task: TaskSpec, spec: ProblemSpec, res: dict[str, Any],
                   substeps: int) -> tuple[np.ndarray, tuple[str, int, float]]:
    """A failed solve's controls (clipped to the control bounds) rolled out through the model
    from its start, and that trajectory's label: when it crashes, the start is labelled by the
    crash (a lower bound of its value, the value of a control sequence the robot can fly)."""
    model = spec.model
    u = np.asarray(res["controls"], dtype=float)
    if spec.control_bounds is not None:
        b = np.asarray(spec.control_bounds, dtype=float)
        u = np.clip(u, b[:, 0], b[:, 1])
    X = model.simulate(res["states"][0], u, spec.dt, spec.integrator)
    if not np.all(np.isfinite(X)):
        return res["states"], (FAILED, 0, 0.0)
    ix, iy = spec.position_in_state
    return X, label_trajectory(task, X[:, [ix, iy]], substeps)


def build_dataset(task: TaskSpec, spec: ProblemSpec, oc: OCConfig, cfg: DatasetConfig) -> Dataset:
    """Sample, solve (in parallel), label; raises ``ConfigError`` if no trajectory is usable."""
    t0 = time.perf_counter()
    starts, terminal, redrawn = sample_starts(task, spec, cfg)
    results = solve_starts(spec, oc, cfg, starts)
    solve_wall = time.perf_counter() - t0
    ix, iy = spec.position_in_state
    n, H = spec.model.n_states, spec.horizon
    gamma = spec.gamma_step
    substeps = max(1, round(spec.dt / task.dt))  # env steps per OC step
    states, values, traj, step = [], [], [], []
    labels, times, iters, trajs = [], [], [], []
    usable = {GOAL, TRAP}
    for j, x0 in enumerate(terminal):  # one-state trajectories, V = r(x_0)
        states.append(x0[None])
        values.append(task.reward(x0[[ix, iy]])[None])
        traj.append(np.array([j]))
        step.append(np.array([0]))
        labels.append(TERMINAL)
        times.append(np.nan)
        iters.append(0)
        trajs.append(np.full((H + 1, n), np.nan))
    n_crash_rollouts = 0
    for k, res in enumerate(results):
        j = len(terminal) + k
        X = res["states"]
        lab, e, r_e = label_trajectory(task, X[:, [ix, iy]], substeps)
        crash = False
        if not res["success"] and cfg.failed_labels == "crash_rollout":
            X_roll, (lab_roll, e_roll, r_roll) = _crash_rollout(task, spec, res, substeps)
            if lab_roll == COLLISION:  # only a crash is kept: the rest stays as the solver left it
                X, lab, e, r_e, crash = X_roll, lab_roll, e_roll, r_roll, True
                n_crash_rollouts += 1
        lab = lab if res["success"] else FAILED
        labels.append(lab)
        times.append(res["time"])
        iters.append(res["iterations"])
        trajs.append(X)
        if lab in usable or cfg.keep_unconverged or crash:
            r = np.full(e + 1, float(task.step_reward))
            r[e] = r_e  # the episode ends here (or runs out of horizon: step reward)
            states.append(X[: e + 1])
            values.append(discounted_values(r, gamma))
            traj.append(np.full(e + 1, j))
            step.append(np.arange(e + 1))
    labels_arr = np.array(labels)
    count = {lab: int(np.sum(labels_arr == lab)) for lab in (TERMINAL, GOAL, TRAP, COLLISION, MISSED, FAILED)}
    n_solved = len(results)
    usable_solved = count[GOAL] + count[TRAP]
    if usable_solved == 0 and not (cfg.keep_unconverged and n_solved > count[FAILED]):
        raise ConfigError(
            f"OC dataset for {task.env_id}: none of the {n_solved} solved starts gave a usable trajectory "
            f"(solver failed {count[FAILED]}, missed the goal {count[MISSED]}, collided {count[COLLISION]}); "
            "try a longer horizon, a larger dt, or keep_unconverged = true"
        )
    st = np.array([r["time"] for r in results])
    stats = {
        "n_starts": n_solved,
        "n_terminal_samples": count[TERMINAL],
        "n_redrawn": redrawn,
        "n_converged": n_solved - count[FAILED],
        "solve_success_rate": (n_solved - count[FAILED]) / n_solved,
        "goal_reach_rate": count[GOAL] / n_solved,
        "n_goal": count[GOAL],
        "n_trap": count[TRAP],
        "n_failed": count[FAILED],
        "n_missed": count[MISSED],
        "n_collision": count[COLLISION],
        "n_kept_trajectories": count[TERMINAL] + (n_solved if cfg.keep_unconverged else usable_solved),
        "keep_unconverged": cfg.keep_unconverged,
        "n_retried": int(sum(r["attempts"] > 1 for r in results)),
        "n_failed_crash_rollouts": int(n_crash_rollouts),
        "dataset_size": int(sum(len(v) for v in values)),
        "solve_time_median": float(np.median(st)),
        "solve_time_p90": float(np.percentile(st, 90)),
        "solve_time_total": float(np.sum(st)),
        "solve_cpu_total": float(sum(r["cpu"] for r in results)),  # CPU time of the solving processes
        "solve_wall_time": solve_wall,
        "n_workers": cfg.n_workers,
    }
    return Dataset(
        states=np.concatenate(states), values=np.concatenate(values), traj=np.concatenate(traj),
        step=np.concatenate(step), starts=np.concatenate([terminal, starts]) if len(terminal) else starts,
        labels=labels_arr, solve_times=np.array(times, dtype=float), iterations=np.array(iters),
        trajectories=np.stack(trajs), stats=stats,
    )
