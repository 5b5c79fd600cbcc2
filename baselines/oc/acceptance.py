"""The V_oc acceptance check: is the fitted value a usable guide on this task?

Computed once when V_oc is built and kept with it in the cache (``stats["acceptance"]``), from
held-out MPC paths: ``acceptance_paths`` extra solves from the env's start distribution (seeded
apart from the dataset, never fitted on), labelled as the dataset is. Three figures, each with a
fixed threshold:

1. ``start_error_ratio``: RMSE of V_oc against the labels at the start states of the solved
   (goal-reaching) held-out paths, over the spread (std) of the labels along those paths.
   Above 0.5 the fit error hides the variation a guide must carry (the failure of a V_oc whose
   labels are nearly flat).
2. ``progress_rank_corr``: mean Spearman rank correlation of V_oc with the step index along the
   solved held-out paths (the labels rise along them by construction). Below 0.7 V_oc does not
   say that moving along a solution is progress.
3. trap vs start (tasks with a trap): V_oc at the start centre, at the trap centre and at the
   point just outside the trap on the way from the start; both trap figures must lie below the
   start (a V_oc that rises toward the trap guides into it).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.config import DatasetConfig, OCConfig
from pgbaselines.baselines.oc.dataset import GOAL, discounted_values, label_trajectory, solve_starts
from pgbaselines.baselines.oc.fit import ValueFunction
from pgbaselines.baselines.oc.problem import ProblemSpec
from pgbaselines.envs.task_spec import TaskSpec

MAX_START_ERROR_RATIO = 0.5
MIN_PROGRESS_RANK_CORR = 0.7
MIN_START_PATHS = 5  # solved start paths needed for figures 1 and 2 (fewer when fewer are asked for)
START_SEED = 7_919  # their stream, apart from the dataset's


def _ranks(a: np.ndarray) -> np.ndarray:
    order = np.argsort(a, kind="stable")
    r = np.empty(len(a))
    r[order] = np.arange(len(a))
    return r


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = _ranks(a), _ranks(b)
    sa, sb = ra.std(), rb.std()
    return float(np.mean((ra - ra.mean()) * (rb - rb.mean())) / (sa * sb)) if sa > 0 and sb > 0 else math.nan


def oc_state(task: TaskSpec, state_names: tuple[str, ...], position: tuple[float, float]) -> np.ndarray:
    """The OC state at ``position`` with every other component at the middle of its start
    interval (level, at rest; the car facing the middle of its start headings)."""
    values = {n: 0.5 * (lo + hi) for n, lo, hi in task.start.others}
    values.update(zip(task.position_names, position, strict=True))
    return np.array([values.get(n, 0.0) for n in state_names], dtype=np.float64)


def start_paths(task: TaskSpec, spec: ProblemSpec, oc: OCConfig, dataset: DatasetConfig,
                state_names: tuple[str, ...]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(states, labels) of the goal-reaching MPC paths from ``acceptance_paths`` start-region states."""
    rng = np.random.default_rng([dataset.seed, START_SEED])
    centre, half = np.asarray(task.start.center), np.asarray(task.start.half_extents)
    others = {n: (lo, hi) for n, lo, hi in task.start.others}
    starts = []
    for _ in range(dataset.acceptance_paths):
        p = centre + rng.uniform(-half, half)
        x = oc_state(task, state_names, (float(p[0]), float(p[1])))
        for i, n in enumerate(state_names):
            if n in others and others[n][1] > others[n][0]:
                x[i] = rng.uniform(*others[n])
        starts.append(x)
    results = solve_starts(spec, oc, dataclasses.replace(dataset, progress=False), np.array(starts), "start paths")
    ix, iy = spec.position_in_state
    substeps = max(1, round(spec.dt / task.dt))
    paths = []
    for res in results:
        lab, e, r_e = label_trajectory(task, res["states"][:, [ix, iy]], substeps)
        if res["success"] and lab == GOAL:
            r = np.full(e + 1, float(task.step_reward))
            r[e] = r_e
            paths.append((res["states"][: e + 1], discounted_values(r, spec.gamma_step)))
    return paths


def acceptance(vf: ValueFunction, task: TaskSpec, state_names: tuple[str, ...],
               paths: list[tuple[np.ndarray, np.ndarray]], asked: int) -> dict[str, Any]:
    """The three figures, their thresholds, the failing ones and ``passed`` (``asked``: the
    number of start-region solves behind ``paths``)."""
    centre = np.asarray(task.start.center)
    need = min(MIN_START_PATHS, asked)
    out: dict[str, Any] = {"thresholds": {"start_error_ratio_max": MAX_START_ERROR_RATIO,
                                          "progress_rank_corr_min": MIN_PROGRESS_RANK_CORR},
                           "start_paths": asked, "start_paths_solved": len(paths)}
    failing: list[str] = []
    if len(paths) >= need and paths:
        labels = np.concatenate([v for _, v in paths])
        spread = float(np.std(labels))
        x0 = np.stack([s[0] for s, _ in paths])
        y0 = np.array([v[0] for _, v in paths])
        pred = vf.of_states(x0, task)
        rmse = float(np.sqrt(np.mean((pred - y0) ** 2)))
        ratio = rmse / spread if spread > 0 else math.inf
        out.update(start_fit_rmse=rmse, start_label_mean=float(y0.mean()), start_label_std=float(y0.std()),
                   start_value_mean=float(pred.mean()), start_value_std=float(pred.std()),
                   path_label_spread=spread, start_error_ratio=ratio)
        if not ratio <= MAX_START_ERROR_RATIO:
            failing.append(f"start_error_ratio {ratio:.2f} > {MAX_START_ERROR_RATIO}")
    else:
        out.update(start_error_ratio=math.nan)
        failing.append(f"start_error_ratio: only {len(paths)} of {asked} start-region solves reach the goal "
                       f"(need {need})")

    corrs = [_spearman(vf.of_states(s, task), np.arange(len(s), dtype=float)) for s, _ in paths if len(s) >= 3]
    corr = float(np.nanmean(corrs)) if corrs else math.nan
    out.update(progress_rank_corr=corr, progress_paths=len(corrs))
    if not corr >= MIN_PROGRESS_RANK_CORR:
        failing.append(f"progress_rank_corr {corr:.2f} < {MIN_PROGRESS_RANK_CORR}")

    v_start = float(vf.of_states(oc_state(task, state_names, task.start.center)[None], task)[0])
    out["v_start"] = v_start
    if task.trap is not None:
        trap_c = np.asarray(task.trap.center, dtype=np.float64)
        v_trap = float(vf.of_states(oc_state(task, state_names, tuple(trap_c))[None], task)[0])
        # the first point outside the trap on the segment start → trap centre
        d = trap_c - centre
        edge_t = 1.0 - min(float(np.min(np.asarray(task.trap.half_extents) / np.maximum(np.abs(d), 1e-9))), 1.0)
        edge = centre + d * max(edge_t - 0.05, 0.0)
        v_edge = float(vf.of_states(oc_state(task, state_names, tuple(edge))[None], task)[0])
        out.update(v_trap=v_trap, v_trap_approach=v_edge, trap_approach_point=edge.round(3).tolist())
        if not v_trap < v_start:
            failing.append(f"v_trap {v_trap:.0f} ≥ v_start {v_start:.0f}")
        if not v_edge < v_start:
            failing.append(f"v_trap_approach {v_edge:.0f} ≥ v_start {v_start:.0f} (V_oc rises toward the trap)")
    out["failing"] = failing
    out["passed"] = not failing
    return out
