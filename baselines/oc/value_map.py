"""``pgbaselines oc-value`` and ``pgbaselines perf oc``: build/inspect V_oc, time its build.

``oc_value_command`` builds (or loads from the cache) the OC value function of an env, prints and
returns its stats, and writes into the output folder:

- ``value_heatmap.png``: V_oc over the plane of motion (paper Fig. 4) at a slice of the other OC
  components (default: the car heading from the start towards the goal; the quadrotor level and
  at rest), with obstacles, their collision zones, start region, goal and trap;
- ``mpc_trajectories.png``: a sample of the MPC trajectories of the dataset on the map, coloured
  by outcome;
- ``stats.json``.

Plot-only keys among the overrides (not part of the V_oc config): ``slice`` (e.g.
``"theta=0.8"`` or a mapping), ``n_trajectories`` (default 40), ``resolution`` (cells per axis,
default 121).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.envs.config_tools import ConfigError
from pgbaselines.envs.task_spec import TaskSpec

_PLOT_KEYS = ("slice", "n_trajectories", "resolution")
_LABEL_STYLE = {"goal": ("#2e8b57", "-"), "trap": ("#f29b1d", "-"), "collision": ("crimson", "-"),
                "missed": ("#777777", ":"), "failed": ("crimson", "--")}


def _task(env_id: str) -> TaskSpec:
    from pgbaselines.envs import task_spec_of

    task = task_spec_of(env_id)
    if task is None:
        raise ConfigError(f"env {env_id!r} has no TaskSpec (RL info); the OC baseline needs one")
    return task


def _parse_slice(value: Any) -> dict[str, float]:
    if value is None:
        return {}
    if isinstance(value, Mapping):
        return {str(k): float(v) for k, v in value.items()}
    out = {}
    for part in str(value).split(","):
        if "=" not in part:
            raise ConfigError(f"slice: expected name=value[,name=value], got {value!r}")
        k, v = part.split("=", 1)
        out[k.strip()] = float(v)
    return out


def default_slice(task: TaskSpec, state_names: tuple[str, ...]) -> dict[str, float]:
    """Heading from the start centre towards the goal; every other non-position component 0."""
    out = {n: 0.0 for n in state_names if n not in task.position_names}
    if "theta" in out:
        d = np.subtract(task.goal.center, task.start.center)
        out["theta"] = float(math.atan2(d[1], d[0]))
    return out


def _draw_geometry(ax: Any, task: TaskSpec, zone_color: str = "white") -> None:
    from matplotlib.patches import Circle, Rectangle

    m = task.collision_margin
    for box in task.obstacles:
        (bx, by), (hx, hy) = box.lower, box.half_extents
        ax.add_patch(Rectangle((bx - m, by - m), 2 * (hx + m), 2 * (hy + m), fill=False, ec=zone_color, ls="--",
                               lw=0.8))
        ax.add_patch(Rectangle((bx, by), 2 * hx, 2 * hy, fc="#404040", ec="black", lw=0.8))
    if task.trap is not None:
        (tx, ty), (hx, hy) = task.trap.lower, task.trap.half_extents
        ax.add_patch(Rectangle((tx, ty), 2 * hx, 2 * hy, fill=False, ec="#f29b1d", hatch="//", lw=1.5,
                               label=f"trap ({task.trap_reward:+g})"))
    ax.add_patch(Circle(task.goal.center, task.goal.radius, fill=False, ec="#2e8b57", lw=2,
                        label=f"goal ({task.goal_reward:+g})"))
    (sx, sy), (hx, hy) = task.start.center, task.start.half_extents
    ax.add_patch(Rectangle((sx - hx, sy - hy), 2 * hx, 2 * hy, fill=False, ec="#2a6fdb", ls="--", lw=1.5,
                           label="start region"))
    (x0, x1), (y0, y1) = task.map_bounds
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{task.position_names[0]} [m]")
    ax.set_ylabel(f"{task.position_names[1]} [m]")


def save_heatmap(b: Any, task: TaskSpec, path: Path, slice_: dict[str, float], resolution: int = 121) -> Path:
    """V_oc over the plane at the slice ``slice_`` (paper Fig. 4)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = b.choice.model.state_names
    (x0, x1), (y0, y1) = task.map_bounds
    xs, ys = np.linspace(x0, x1, resolution), np.linspace(y0, y1, resolution)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    states = np.zeros((resolution, resolution, len(names)))
    ix, iy = b.choice.position_in_state
    states[..., ix], states[..., iy] = gx, gy
    for n, v in slice_.items():
        if n not in names:
            raise ConfigError(f"slice: {n!r} is not a {b.choice.model.name} state; valid: {', '.join(names)}")
        states[..., names.index(n)] = v
    values = b.value.of_states(states, task)
    fig = Figure(figsize=(7.5, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    im = ax.imshow(values.T, origin="lower", extent=(x0, x1, y0, y1), cmap="RdYlBu_r", aspect="equal")
    ax.contour(gx, gy, values, levels=8, colors="k", linewidths=0.4, alpha=0.5)
    fig.colorbar(im, ax=ax, label="V_oc [reward]")
    _draw_geometry(ax, task)
    text = ", ".join(f"{k}={v:.2f}" for k, v in slice_.items() if k not in task.position_names)
    ax.set_title(f"V_oc {task.env_id} ({b.choice.model.name}; {text})", fontsize=9)
    ax.legend(loc="lower right", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path)
    return path


def save_trajectories(b: Any, task: TaskSpec, path: Path, n: int = 40) -> Path:
    """A sample of the dataset's MPC trajectories, coloured by outcome."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ds = b.dataset
    solved = np.flatnonzero(ds.labels != "terminal")
    pick = np.random.default_rng(0).choice(solved, size=min(n, len(solved)), replace=False)
    ix, iy = b.choice.position_in_state
    fig = Figure(figsize=(7.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    _draw_geometry(ax, task, zone_color="#d07070")
    seen = set()
    for j in pick:
        lab = str(ds.labels[j])
        color, ls = _LABEL_STYLE.get(lab, ("black", "-"))
        X = ds.trajectories[j]
        ax.plot(X[:, ix], X[:, iy], ls, color=color, lw=1.0, alpha=0.8, label=None if lab in seen else lab)
        ax.plot(X[0, ix], X[0, iy], "o", color=color, ms=3)
        seen.add(lab)
    st = b.stats
    ax.set_title(f"MPC trajectories {task.env_id}: {len(pick)} of {st['n_starts']} "
                 f"(converged {st['solve_success_rate']:.0%}, H={st['horizon']}, dt={st['dt']} s)", fontsize=9)
    ax.legend(loc="lower right", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path)
    return path


def oc_value_command(env_id: str, overrides: dict[str, Any], out_dir: Path, as_json: bool = False) -> dict[str, Any]:
    """Build/load V_oc for ``env_id``, print its stats, write the heatmap and trajectory plots."""
    from pgbaselines.baselines.oc.pipeline import build

    task = _task(env_id)
    overrides = dict(overrides)
    plot = {k: overrides.pop(k) for k in _PLOT_KEYS if k in overrides}
    b = build(task, overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    slice_ = {**default_slice(task, b.choice.model.state_names), **_parse_slice(plot.get("slice"))}
    heat = save_heatmap(b, task, out_dir / "value_heatmap.png", slice_, int(plot.get("resolution", 121)))
    traj = save_trajectories(b, task, out_dir / "mpc_trajectories.png", int(plot.get("n_trajectories", 40)))
    stats = dict(b.stats, heatmap=str(heat), trajectories=str(traj), slice=slice_)
    (out_dir / "stats.json").write_text(json.dumps(stats, indent=1, default=str))
    if as_json:
        print(json.dumps(stats, indent=1, default=str))
    else:
        _print_stats(stats)
    return stats


_SHOWN = ("env_id", "model", "cache_key", "cache_hit", "wall_time", "n_starts", "horizon", "dt",
          "n_terminal_samples", "dataset_size", "solve_success_rate", "goal_reach_rate", "n_failed", "n_missed",
          "n_collision", "n_redrawn", "solve_time_median", "solve_time_p90", "fit_val_rmse", "fit_val_r2",
          "heatmap", "trajectories")


def _print_stats(stats: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="OC value function", show_header=False)
    for k in _SHOWN:
        if k in stats:
            v = stats[k]
            table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    Console(stderr=True).print(table)
    check = stats.get("acceptance") or {}
    if check:
        verdict = "passed" if check.get("passed") else "FAILED"
        acc = Table(title=f"V_oc acceptance ({verdict})", show_header=False)
        for k, v in check.items():
            if k not in ("failing", "passed", "thresholds"):
                acc.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
        for k, v in check.get("thresholds", {}).items():
            acc.add_row(f"threshold {k}", str(v))
        for why in check.get("failing", []):
            acc.add_row("failing", why)
        Console(stderr=True).print(acc)


def oc_perf_table(env_ids: list[str]) -> list[dict[str, Any]]:
    """Per env, at the default OC config: full build with 2 workers (solves + fit), the dataset
    stage with 1 vs 2 workers and with warm vs cold starts, and the cache-hit load time. Wall
    times; the solvers' CPU time and the machine's load average beside them, since other jobs on
    the 2 cores change the wall-clock speed-up."""
    from pgbaselines.baselines.oc.dataset import build_dataset
    from pgbaselines.baselines.oc.pipeline import build, prepare, value_config

    rows = []
    for env_id in env_ids:
        task = _task(env_id)
        tmp = Path(tempfile.mkdtemp(prefix="oc-perf-"))
        try:
            base = {"cache_dir": str(tmp), "progress": False}
            t0 = time.perf_counter()
            full = build(task, {**base, "n_workers": 2})
            t_full = time.perf_counter() - t0
            t0 = time.perf_counter()
            hit = build(task, {**base, "n_workers": 2})
            t_hit = time.perf_counter() - t0
            assert hit.stats["cache_hit"]
            timings = {}
            for name, over in (("1w_cold", {"n_workers": 1}), ("2w_warm", {"n_workers": 2, "warm_start": True})):
                cfg = value_config({**base, **over})
                _, spec, _ = prepare(task, cfg)
                t0 = time.perf_counter()
                ds = build_dataset(task, spec, cfg.oc, cfg.dataset)
                timings[name] = (time.perf_counter() - t0, ds.stats)
            st = full.stats
            t2 = st["solve_wall_time"]
            load = os.getloadavg()[0]
            rows.append({
                "env": env_id, "starts": st["n_starts"], "horizon": st["horizon"], "dt [s]": st["dt"],
                "build 2w [s]": t_full, "dataset 2w cold [s]": t2, "dataset 1w cold [s]": timings["1w_cold"][0],
                "speed-up 2w/1w": timings["1w_cold"][0] / t2,
                "solve CPU 2w/1w [s]": f"{st['solve_cpu_total']:.1f}/{timings['1w_cold'][1]['solve_cpu_total']:.1f}",
                "dataset 2w warm [s]": timings["2w_warm"][0], "speed-up warm/cold": t2 / timings["2w_warm"][0],
                "converged cold": st["solve_success_rate"],
                "converged warm": timings["2w_warm"][1]["solve_success_rate"],
                "solve p50 [ms]": 1e3 * st["solve_time_median"], "solve p90 [ms]": 1e3 * st["solve_time_p90"],
                "fit [s]": st["fit_time"], "val RMSE": st["fit_val_rmse"], "val R²": st["fit_val_r2"],
                "cache hit [s]": t_hit,
                "load avg": load,  # other jobs on the machine share its 2 cores
            })
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return rows
