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
4. ``obstacle_contrast_min`` (paper Fig. 4, "square concaves correspond to obstacles"): per
   obstacle, (mean of V_oc on a ring of ``RING_POINTS`` free points at least ``RING_GAP`` m outside its
   collision zone − the largest V_oc at its centre and at the midpoints of its collision margin
   on both axes, those in the goal or trap left out) / the label spread (std of the dataset's
   trajectory labels); the smallest over the obstacles must be ≥ ``MIN_OBSTACLE_CONTRAST``. All at
   the at-rest state of ``oc_state``.
5. coverage, from the states the experiment's initial policy visits (``coverage.probe_states``):
   ``coverage_share``, the share inside the dataset's support (every clipped component within
   its range over the dataset's states), must be ≥ ``MIN_COVERAGE``; and
   ``beyond_support_rise``, the largest rise of V_oc when one speed/rate component of a probe
   state is moved beyond the support's edge (by ``BEYOND_STEPS`` × the support's width) over
   V_oc at the edge, in units of the label spread, must be ≤ ``MAX_BEYOND_RISE``: V_oc must not
   rise without bound with speed or spin outside its data. Judged on the regressor alone (the
   doom head off): the doom head's verdict is a certificate, not an extrapolation, and can change
   either way with speed (a faster robot may pass an obstacle it would have hit).
6.–9. on the states that matter (``doom_figures.py``): ``doom_gap`` (V_oc at certified-doomed
   states far below the start), ``crash_error_ratio`` (V_oc against the crash rollouts' labels
   where the crash is certain), ``return_rank_corr`` (V_oc against the initial policy's
   Monte-Carlo return-to-go) and ``speed_gap`` (a model blind to a velocity of the RL state).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.config import DatasetConfig, OCConfig
from pgbaselines.baselines.oc.coverage import Probe
from pgbaselines.baselines.oc.dataset import GOAL, discounted_values, label_trajectory, solve_starts
from pgbaselines.baselines.oc.doom import DoomTest
from pgbaselines.baselines.oc.doom_figures import THRESHOLDS, advisory_problems, doom_figures
from pgbaselines.baselines.oc.fit import ValueFunction
from pgbaselines.baselines.oc.problem import ProblemSpec
from pgbaselines.envs.task_spec import OUTCOME_COLLISION, OUTCOME_NONE, TaskSpec

MAX_START_ERROR_RATIO = 0.5
MIN_PROGRESS_RANK_CORR = 0.7
MIN_OBSTACLE_CONTRAST = 0.5  # [label spreads] ring mean − obstacle value
RING_GAP = 0.5  # [m] the ring lies this far outside the obstacle's collision zone
RING_POINTS = 16
MIN_COVERAGE = 0.9  # share of the initial policy's states inside the dataset's support
MAX_BEYOND_RISE = 0.01  # [label spreads] largest rise of V_oc beyond the support's edge
BEYOND_STEPS = (0.25, 1.0, 4.0)  # [support widths] past the edge
BEYOND_PROBE_STATES = 200  # probe states (evenly spaced over the visited ones) checked beyond the edge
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


def obstacle_points(task: TaskSpec, index: int) -> tuple[np.ndarray, np.ndarray]:
    """(inside (≤ 5, 2): centre and the four collision-margin midpoints on the axes that lie in the
    collision zone, ring (≤ 16, 2): the free ring points) of obstacle ``index``."""
    box = task.obstacles[index]
    c, h = np.asarray(box.center, dtype=np.float64), np.asarray(box.half_extents, dtype=np.float64)
    m = task.collision_margin
    mid = h + 0.5 * m
    offsets = np.array([[0.0, 0.0], [mid[0], 0.0], [-mid[0], 0.0], [0.0, mid[1]], [0.0, -mid[1]]])
    inside = c[None, :] + offsets
    # a midpoint in the goal or the trap is left out: the env pays that region's reward there (a goal
    # disc reaching into a wall's margin, PointMaze's), so it is not the obstacle's concave
    zone = task.classify(inside) == OUTCOME_COLLISION
    zone[0] = True
    inside = inside[zone]
    a = np.linspace(0.0, 2.0 * np.pi, RING_POINTS, endpoint=False)
    r = h + m + RING_GAP  # the ring: an ellipse through the gap around the inflated box's edges
    ring = c + np.stack([r[0] * np.sqrt(2.0) * np.cos(a), r[1] * np.sqrt(2.0) * np.sin(a)], axis=1)
    free = task.classify(ring) == OUTCOME_NONE
    return inside, ring[free]


def obstacle_contrast(vf: ValueFunction, task: TaskSpec, state_names: tuple[str, ...],
                      spread: float) -> list[dict[str, Any]]:
    """Figure 4 per obstacle (module doc)."""
    rows = []
    for k, box in enumerate(task.obstacles):
        inside, ring = obstacle_points(task, k)
        v_in = vf.of_states(np.stack([oc_state(task, state_names, tuple(p)) for p in inside]), task)
        row: dict[str, Any] = {"center": list(box.center), "v_center": float(v_in[0]),
                               "v_margin_max": float(v_in[1:].max()) if len(v_in) > 1 else math.nan}
        if len(ring):
            v_ring = vf.of_states(np.stack([oc_state(task, state_names, tuple(p)) for p in ring]), task)
            row["v_ring_mean"] = float(v_ring.mean())
            row["contrast"] = float((v_ring.mean() - v_in.max()) / spread) if spread > 0 else math.nan
        else:
            row.update(v_ring_mean=math.nan, contrast=math.nan)
        rows.append(row)
    return rows


@contextlib.contextmanager
def doom_head_off(vf: Any) -> Iterator[None]:
    """``vf`` without its doom head (``fit.ValueFunction.doom``) for the duration."""
    doom = getattr(vf, "doom", None)
    if doom is not None:
        vf.doom = None
    try:
        yield
    finally:
        if doom is not None:
            vf.doom = doom


def coverage(vf: ValueFunction, task: TaskSpec, probe: np.ndarray, support: tuple[np.ndarray, np.ndarray],
             spread: float) -> dict[str, Any]:
    """Figure 5 (module doc): share of ``probe`` states inside ``support`` and V_oc's largest rise
    beyond it."""
    lo, hi = support
    comps = [i for i in range(len(lo)) if np.isfinite(lo[i]) and np.isfinite(hi[i])]
    tol = 1e-9
    inside = np.all((probe[:, comps] >= lo[comps] - tol) & (probe[:, comps] <= hi[comps] + tol), axis=1)
    out: dict[str, Any] = {"coverage_states": len(probe), "coverage_share": float(inside.mean())}
    names = tuple(getattr(vf, "state_names", ())) or tuple(map(str, range(len(lo))))
    per = {}
    for i in comps:
        below, above = float(np.mean(probe[:, i] < lo[i] - tol)), float(np.mean(probe[:, i] > hi[i] + tol))
        per[names[i]] = [round(below, 4), round(above, 4)]
    out["coverage_outside"] = per  # share of the probe states below / above the support, per component
    pick = probe[np.linspace(0, len(probe) - 1, min(BEYOND_PROBE_STATES, len(probe))).astype(int)]
    rise = -math.inf
    for i in comps:
        width = max(hi[i] - lo[i], 1e-6)
        for edge, sign in ((hi[i], 1.0), (lo[i], -1.0)):
            at = pick.copy()
            at[:, i] = edge
            v_edge = vf.of_states(at, task)
            for k in BEYOND_STEPS:
                far = at.copy()
                far[:, i] = edge + sign * k * width
                rise = max(rise, float(np.max(vf.of_states(far, task) - v_edge)))
    out["beyond_support_rise"] = rise / spread if spread > 0 and comps else (0.0 if not comps else math.inf)
    return out


def acceptance(vf: ValueFunction, task: TaskSpec, state_names: tuple[str, ...],
               paths: list[tuple[np.ndarray, np.ndarray]], asked: int, label_spread: float | None = None,
               probe: np.ndarray | None = None, support: tuple[np.ndarray, np.ndarray] | None = None,
               probe_note: str = "", doom: DoomTest | None = None, episodes: Probe | None = None,
               crash: tuple[np.ndarray, np.ndarray] | None = None, return_gamma: float | None = None,
               doom_figures_on: bool = False) -> dict[str, Any]:
    """The figures, their thresholds, the failing ones and ``passed`` (``asked``: the number of
    start-region solves behind ``paths``; ``label_spread``: std of the dataset's trajectory labels,
    None = figures 4–9 not computed; ``probe``: the initial policy's OC states and
    ``support`` the dataset's (low, high) box, None = figure 5 not computed, ``probe_note`` says
    why). Figures 6–9 (``doom_figures_on``): ``doom`` the task's doom test (None: nothing is
    doomed there), ``episodes`` the initial policy's episodes, ``crash`` the dataset's crash-rollout
    (OC states, labels), ``return_gamma`` the labels' discount per env step."""
    centre = np.asarray(task.start.center)
    need = min(MIN_START_PATHS, asked)
    out: dict[str, Any] = {"thresholds": {"start_error_ratio_max": MAX_START_ERROR_RATIO,
                                          "progress_rank_corr_min": MIN_PROGRESS_RANK_CORR,
                                          "obstacle_contrast_min": MIN_OBSTACLE_CONTRAST,
                                          "coverage_share_min": MIN_COVERAGE,
                                          "beyond_support_rise_max": MAX_BEYOND_RISE, **THRESHOLDS},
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
    if label_spread is not None:
        out["label_spread"] = float(label_spread)
        rows = obstacle_contrast(vf, task, state_names, float(label_spread))
        out["obstacles"] = rows
        contrasts = [r["contrast"] for r in rows if np.isfinite(r["contrast"])]
        worst = min(contrasts) if contrasts else math.nan
        out["obstacle_contrast_min"] = worst
        if contrasts and not worst >= MIN_OBSTACLE_CONTRAST:
            k = int(np.argmin([r["contrast"] if np.isfinite(r["contrast"]) else math.inf for r in rows]))
            failing.append(f"obstacle_contrast_min {worst:.2f} < {MIN_OBSTACLE_CONTRAST} (obstacle at "
                           f"{tuple(rows[k]['center'])})")
        if probe is not None and support is not None:
            with doom_head_off(vf):  # figure 5 judges the regressor (module doc)
                cov = coverage(vf, task, probe, support, float(label_spread))
            out.update(cov)
            if not cov["coverage_share"] >= MIN_COVERAGE:
                failing.append(f"coverage_share {cov['coverage_share']:.2f} < {MIN_COVERAGE}")
            if not cov["beyond_support_rise"] <= MAX_BEYOND_RISE:
                failing.append(f"beyond_support_rise {cov['beyond_support_rise']:.3f} > {MAX_BEYOND_RISE} "
                               "(V_oc rises beyond its data)")
        else:
            out.update(coverage_share=math.nan, beyond_support_rise=math.nan,
                       coverage_note=probe_note or "no probe states")
        if doom_figures_on:
            figures, fails = doom_figures(vf, task, state_names, doom, v_start, float(label_spread), episodes,
                                          crash, return_gamma)
            out.update(figures)
            failing += fails
            out["advisory"] = advisory_problems(figures)
    out["failing"] = failing
    out["passed"] = not failing
    return out
