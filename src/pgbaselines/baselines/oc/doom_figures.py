"""The V_oc acceptance figures on the states that matter (``acceptance.py`` figures 6–9).

The other figures probe at-rest states, start paths and coverage: a V_oc optimistic on the states
the optimal controller never visits — about to crash, or parked — passes them. These four look
there (thresholds fixed by the rule given with each, before any V_oc was measured against them):

6. ``doom_gap`` (doomed probe): the mean of V_oc over the certified-doomed states (``doom.py``)
   of the wall/obstacle-approach grid (``approach_states``) and of the initial policy's probe
   episodes, as the share of the way from V_oc at the start down to the collision reward:
   (v_start − mean V_oc(doomed)) / (v_start − r_collision) ≥ ``MIN_DOOM_GAP`` = 0.5, i.e. the
   doomed states lie at least half way down to the crash (their true value is γ^n r_collision,
   within a few discount steps of it).
7. ``crash_error_ratio`` (crash consistency): RMSE of V_oc against the labels of the dataset's
   crash rollouts (failed solves whose clipped controls crash, kept at loss weight 0) at the
   rollout states the test certifies doomed, over the label spread ≤ ``MAX_CRASH_ERROR_RATIO``
   = 0.5 (the start-error rule). Only the doomed ones: a crash rollout is one control sequence
   the robot can fly, so its labels are lower bounds of the value, and at a state that can still
   escape (many rollout states hover in free space) a V_oc above them is right, not an error.
   ``crash_error_ratio_all`` (every rollout state) is reported beside it, not judged.
8. ``return_rank_corr`` (return consistency): Spearman rank correlation of V_oc with the
   Monte-Carlo return-to-go (discounted at the labels' rate per env step) over the initial
   policy's probe states, against ``MIN_RETURN_RANK_CORR`` = 0.5, the conventional "large"
   correlation (Cohen 1988). *Advisory* (listed under ``advisory``, not in ``failing``): V_oc
   estimates the optimal value V*, the return-to-go is the initial policy's V^π0; V* ≥ V^π0 at
   every state, but the two need not order states alike (near the goal V* is high where π0 still
   crashes), so a correct V_oc can fall short of any fixed correlation.
9. ``speed_gap`` (speed sensitivity, only for a model that omits a velocity of the RL state,
   CarNav-v1's Dubins car): mean of V_oc(same pose at rest) − V_oc(moving), over the approach
   states certified doomed when moving, in label spreads ≥ ``MIN_SPEED_GAP`` = 0.5 (the
   obstacle-contrast rule): V_oc must tell a robot racing at a wall from one standing there.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.coverage import Probe
from pgbaselines.baselines.oc.doom import DoomTest
from pgbaselines.envs.task_spec import OUTCOME_NONE, CarLimits, TaskSpec

MIN_DOOM_GAP = 0.5  # share of the way from v_start down to r_collision
MAX_CRASH_ERROR_RATIO = 0.5  # [label spreads] RMSE on the doomed crash-rollout states
MIN_RETURN_RANK_CORR = 0.5  # Spearman ρ of V_oc with the initial policy's return-to-go
MIN_SPEED_GAP = 0.5  # [label spreads] V_oc(at rest) − V_oc(moving at a wall)
THRESHOLDS = {"doom_gap_min": MIN_DOOM_GAP, "crash_error_ratio_max": MAX_CRASH_ERROR_RATIO,
              "return_rank_corr_min": MIN_RETURN_RANK_CORR, "speed_gap_min": MIN_SPEED_GAP}


# ---- probe states for the acceptance figures ---------------------------------------------------
APPROACH_GAPS = (0.05, 0.1, 0.2, 0.4)  # [m] outside a collision zone's edge
QUAD_APPROACH_SPEEDS = (1.0, 2.0, 3.0)  # [m/s] toward the face
CAR_APPROACH_SHARES = (0.5, 1.0)  # × the top speed, toward the face
TURNOVER_PROBES = ((1.0, 6.0), (1.2, 6.0), (1.39, 10.0))  # (|ψ| [rad], |ω| [rad/s] toward the turnover)


def approach_states(task: TaskSpec) -> tuple[np.ndarray, np.ndarray]:
    """(moving, stopped): RL states (N, n_components, in the TaskSpec's order) of the wall- and
    obstacle-approach grid — at ``APPROACH_GAPS`` outside every wall's and obstacle face's
    collision edge (three points along each), moving straight at it (the quadrotor level at
    ``QUAD_APPROACH_SPEEDS``, the car facing it at ``CAR_APPROACH_SHARES`` of its top speed),
    plus the quadrotor's ``TURNOVER_PROBES`` at the start centre — and the same states at rest.
    Only free states (no terminal region) are kept."""
    names = task.state_names
    moving = _approach_grid(task, _approach_faces(task))
    if task.robot_type == "quadrotor" and "psi" in names and "omega" in names:
        moving = np.concatenate([moving, _turnover_states(task)])
    stopped = _at_rest(task, moving)
    pos = [names.index(n) for n in task.position_names]
    free = task.classify(moving[:, pos]) == OUTCOME_NONE
    return moving[free], stopped[free]


def _approach_faces(task: TaskSpec) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """(point on the collision edge, unit normal pointing into the face): three along each wall and obstacle face."""
    (x_lo, x_hi), (y_lo, y_hi) = task.map_bounds
    m = task.collision_margin
    faces = []
    for f in (0.25, 0.5, 0.75):
        xs, ys = x_lo + f * (x_hi - x_lo), y_lo + f * (y_hi - y_lo)
        faces += [((x_lo + m, ys), (-1.0, 0.0)), ((x_hi - m, ys), (1.0, 0.0)),
                  ((xs, y_lo + m), (0.0, -1.0)), ((xs, y_hi - m), (0.0, 1.0))]
    for box in task.obstacles:
        (cx, cy), (hx, hy) = box.center, box.half_extents
        for f in (-0.5, 0.0, 0.5):
            faces += [((cx - hx - m, cy + f * hy), (1.0, 0.0)), ((cx + hx + m, cy + f * hy), (-1.0, 0.0)),
                      ((cx + f * hx, cy - hy - m), (0.0, 1.0)), ((cx + f * hx, cy + hy + m), (0.0, -1.0))]
    return faces


def _approach_grid(task: TaskSpec, faces: list[tuple[tuple[float, float], tuple[float, float]]]) -> np.ndarray:
    """RL states at every ``APPROACH_GAPS`` outside each face, moving straight at it at each approach speed."""
    rows = []
    speeds = QUAD_APPROACH_SPEEDS
    if task.robot_type == "car" and isinstance(task.dynamics, CarLimits):
        speeds = tuple(s * task.dynamics.speed_max for s in CAR_APPROACH_SHARES)
    for (px, py), (nx, ny) in faces:
        for gap in APPROACH_GAPS:
            for s in speeds:
                rows.append({task.position_names[0]: px - nx * gap, task.position_names[1]: py - ny * gap,
                             "vel": (s * nx, s * ny), "speed": s, "heading": math.atan2(ny, nx)})
    names = task.state_names
    moving = np.zeros((len(rows), len(names)))
    for i, r in enumerate(rows):
        values = {n: r[n] for n in task.position_names}
        if task.robot_type == "quadrotor":
            values.update({f"v_{task.position_names[0]}": r["vel"][0], f"v_{task.position_names[1]}": r["vel"][1]})
        else:
            values.update(theta=r["heading"], v=r["speed"])
        moving[i] = [values.get(n, 0.0) for n in names]
    return moving


def _turnover_states(task: TaskSpec) -> np.ndarray:
    """The quadrotor at the start centre, tilted and spinning toward a turnover (``TURNOVER_PROBES``, both signs)."""
    names = task.state_names
    spin = []
    for psi, om in TURNOVER_PROBES:
        for sign in (1.0, -1.0):
            x = np.zeros(len(names))
            x[names.index(task.position_names[0])], x[names.index(task.position_names[1])] = task.start.center
            x[names.index("psi")], x[names.index("omega")] = sign * psi, sign * om
            spin.append(x)
    return np.array(spin)


def _at_rest(task: TaskSpec, moving: np.ndarray) -> np.ndarray:
    """The same states with every speed and rate zero (and the quadrotor level)."""
    names = task.state_names
    stopped = moving.copy()
    for i, n in enumerate(names):
        if n.startswith("v") or n == "omega":  # every speed and rate: v, v_x, v_z, ω
            stopped[:, i] = 0.0
    if task.robot_type == "quadrotor" and "psi" in names:
        stopped[:, names.index("psi")] = 0.0
    return stopped


def _observations(task: TaskSpec, states: np.ndarray) -> np.ndarray:
    from pgbaselines.baselines.oc.fit import observations_from_states

    return observations_from_states(task, task.state_names, states)


def _comps(task: TaskSpec, observations: np.ndarray) -> dict[str, np.ndarray]:
    return {c.name: observations[:, c.index] for c in task.state_components}


def omitted_velocities(task: TaskSpec, state_names: tuple[str, ...]) -> tuple[str, ...]:
    """The RL state's speeds and rates (unit m/s or rad/s) the OC model lacks (CarNav's Dubins: v, ω)."""
    return tuple(c.name for c in task.state_components if c.unit in ("m/s", "rad/s") and c.name not in state_names)


def advisory_problems(figures: dict[str, Any]) -> list[str]:
    """The advisory figures (module doc) below their mark, one line each."""
    rho = figures.get("return_rank_corr", math.nan)
    return [f"return_rank_corr {rho:.2f} < {MIN_RETURN_RANK_CORR}"] if rho < MIN_RETURN_RANK_CORR else []


def doom_figures(vf: Any, task: TaskSpec, state_names: tuple[str, ...], doom: DoomTest | None, v_start: float,
                 spread: float, probe: Probe | None, crash: tuple[np.ndarray, np.ndarray] | None,
                 return_gamma: float | None) -> tuple[dict[str, Any], list[str]]:
    """Figures 6–9 (module doc) and their failing lines. ``vf`` is evaluated on RL observations
    (``vf(obs)``, as PPO calls it) and at OC states (``vf.of_states``, the crash rollouts)."""
    out: dict[str, Any] = {}
    failing: list[str] = []
    moving, stopped = approach_states(task)
    probe_obs = probe.observations if probe is not None else np.zeros((0, task.observation_size))
    # 6: the doomed probe
    if doom is None:
        out.update(doom_gap=math.nan, doom_note="no doomed states on this task (doom.py)")
    else:
        grid_obs = _observations(task, moving)
        grid_doomed, _ = doom.check(task, _comps(task, grid_obs))
        probe_doomed = doom.check(task, _comps(task, probe_obs))[0] if len(probe_obs) else np.zeros(0, bool)
        values = np.concatenate([vf(grid_obs[grid_doomed]), vf(probe_obs[probe_doomed])]) if (
            grid_doomed.any() or probe_doomed.any()) else np.zeros(0)
        out.update(doomed_grid_states=int(grid_doomed.sum()), grid_states=len(grid_obs),
                   doomed_probe_states=int(probe_doomed.sum()), probe_states=len(probe_obs))
        if len(values):
            gap = (v_start - float(values.mean())) / (v_start - task.collision_reward)
            out.update(v_doomed_mean=float(values.mean()), doom_gap=gap)
            if not gap >= MIN_DOOM_GAP:
                failing.append(f"doom_gap {gap:.2f} < {MIN_DOOM_GAP} (mean V_oc {values.mean():.0f} over "
                               f"{len(values)} doomed states, v_start {v_start:.0f})")
        else:
            out.update(doom_gap=math.nan, doom_note="no certified-doomed probe state")
    # 7: crash consistency
    if crash is not None and len(crash[0]) and doom is not None:
        X, y = crash
        v = vf.of_states(X, task)
        doomed, _ = doom.check(task, {n: X[:, i] for i, n in enumerate(state_names)}, oc_state=True)
        out.update(crash_states=len(X), crash_doomed_share=float(doomed.mean()),
                   crash_error_ratio_all=float(np.sqrt(np.mean((v - y) ** 2)) / spread))
        if doomed.any():
            ratio = float(np.sqrt(np.mean((v[doomed] - y[doomed]) ** 2)) / spread)
            out["crash_error_ratio"] = ratio
            if not ratio <= MAX_CRASH_ERROR_RATIO:
                failing.append(f"crash_error_ratio {ratio:.2f} > {MAX_CRASH_ERROR_RATIO} (V_oc on the "
                               f"{int(doomed.sum())} doomed crash-rollout states)")
        else:
            out["crash_error_ratio"] = math.nan
    else:
        out.update(crash_error_ratio=math.nan, crash_note="no crash rollouts in the dataset")
    # 8: return consistency
    if probe is not None and return_gamma is not None and len(probe_obs) >= 3:
        from scipy.stats import spearmanr

        v, g = vf(probe_obs), probe.returns_to_go(return_gamma)
        # a constant side (PointMaze's initial policy never scores: every return is 0) has no rank order
        rho = float(spearmanr(v, g).statistic) if np.ptp(v) > 0 and np.ptp(g) > 0 else math.nan
        out.update(return_rank_corr=rho, return_gamma=return_gamma)  # advisory (module doc)
    else:
        out.update(return_rank_corr=math.nan)
    # 9: speed sensitivity, for a model blind to a velocity of the RL state
    omitted = omitted_velocities(task, state_names)
    out["omitted_velocities"] = list(omitted)
    if omitted and doom is not None:
        grid_obs = _observations(task, moving)
        sel, _ = doom.check(task, _comps(task, grid_obs))
        if sel.any():
            gap = float(np.mean(vf(_observations(task, stopped[sel])) - vf(grid_obs[sel])) / spread)
            out.update(speed_gap=gap, speed_gap_states=int(sel.sum()))
            if not gap >= MIN_SPEED_GAP:
                failing.append(f"speed_gap {gap:.2f} < {MIN_SPEED_GAP} (V_oc blind to {', '.join(omitted)})")
        else:
            out["speed_gap"] = math.nan
    else:
        out["speed_gap"] = math.nan
    return out, failing
