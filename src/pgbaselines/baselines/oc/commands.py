"""The OC baseline's command-line tools, entry points of the group ``pgbaselines.commands``
(``pyproject.toml``): ``pgbaselines oc-value`` (build or load V_oc, print its stats and
acceptance check, draw its heatmap and a sample of the MPC paths; with ``--closed-loop N`` fly
the MPC in the env instead, ``closed_loop.py``) and ``pgbaselines perf oc`` (time the V_oc build).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from pgbaselines.baselines.oc.value_map import check_slice_names, parse_slice, save_value_heatmap
from pgbaselines.core.atomic_io import atomic_write_text, check_folder_target, make_folder, output_root, save_png
from pgbaselines.core.config_tools import ConfigError, comma_items, parse_assignments
from pgbaselines.envs.task_spec import TaskSpec

DEFAULT_OC_ENVS = ("pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1")
# plot-only keys among the --set overrides (not part of the V_oc config)
_PLOT_KEYS = ("slice", "n_trajectories", "resolution")
_PLOT_RANGES = {"resolution": (2, 2000), "n_trajectories": (1, 10_000)}
_LABEL_STYLE = {"goal": ("#2e8b57", "-"), "trap": ("#f29b1d", "-"), "collision": ("crimson", "-"),
                "missed": ("#777777", ":"), "failed": ("crimson", "--")}


def _task(env_id: str) -> TaskSpec:
    from pgbaselines.envs import task_spec_of

    task = task_spec_of(env_id)
    if task is None:
        raise ConfigError(f"env {env_id!r} has no TaskSpec (RL info); the OC baseline needs one")
    return task


def oc_value(
    env_id: Annotated[str, typer.Argument(help="Env id with a TaskSpec, e.g. pgbaselines/CarNav-v1.")],
    set_: Annotated[list[str] | None, typer.Option("--set", help="OC config override, e.g. horizon=40; plot keys: "
                                                   "slice=theta=0.8, n_trajectories, resolution.")] = None,
    out: Annotated[Path, typer.Option(help="Folder for the heatmap and trajectory plots.")] = Path("oc-value"),
    as_json: Annotated[bool, typer.Option("--json", help="Print the stats (with acceptance) as JSON.")] = False,
    sweep: Annotated[bool, typer.Option("--sweep", help="Fit every candidate fit setting (baselines/oc/sweep.py) on "
                                        "one dataset, write <out>/<env>.csv/.md and <out>/README.md.")] = False,
    closed_loop: Annotated[int | None, typer.Option(
        "--closed-loop", help="Fly the MPC in the env from N reset states (seeds 300000+j) instead; report its "
        "goal/collision/trap/timeout rates (the ceiling of the OC information).")] = None,
    replan: Annotated[float | None, typer.Option(
        help="With --closed-loop: seconds between re-plans, a multiple of the env's step (default: the OC step "
        "dt, 0.3 s at the defaults).")] = None,
) -> None:
    """Build (or load from cache) V_oc for an env, print its acceptance check and draw its value
    heatmap (paper Fig. 4). Exits 1 when V_oc fails the acceptance check. With ``--sweep``: the
    offline selection of the fit settings instead (no cache entry is written). With
    ``--closed-loop N``: the MPC flown as the controller (no V_oc is built)."""
    from pgbaselines.envs import check_env_id

    check_env_id(env_id)
    if replan is not None and closed_loop is None:
        raise ConfigError("--replan sets the re-plan interval of --closed-loop N; give both, or leave --replan out")
    if closed_loop is not None:
        if sweep:
            raise ConfigError("--closed-loop and --sweep are two different runs; give one of them")
        closed_loop_command(env_id, parse_assignments(set_ or []), closed_loop, replan, out, as_json)
        return
    if sweep:
        oc_sweep_command(env_id, parse_assignments(set_ or []), out)
        return
    stats = oc_value_command(env_id, parse_assignments(set_ or []), out, as_json=as_json)
    check = stats.get("acceptance") or {}
    if not check.get("passed", False):
        print(f"V_oc of {env_id} fails the acceptance check: {'; '.join(check.get('failing', ['not computed']))}",
              file=sys.stderr)
        raise typer.Exit(1)


def oc_value_command(env_id: str, overrides: dict[str, Any], out_dir: Path, as_json: bool = False) -> dict[str, Any]:
    """Build/load V_oc for ``env_id``, print its stats, write ``value_heatmap.png``,
    ``mpc_trajectories.png`` and ``stats.json`` into ``out_dir``."""
    from pgbaselines.baselines.oc.pipeline import build_or_load

    task = _task(env_id)
    overrides = dict(overrides)
    plot = {k: overrides.pop(k) for k in _PLOT_KEYS if k in overrides}
    for key, (low, high) in _PLOT_RANGES.items():  # grid points per axis and trajectories drawn
        value = plot.get(key, low)
        if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
            raise ConfigError(f"--set {key} must be an integer in [{low}, {high}], got {value!r}")
    plot["slice"] = parse_slice(plot.get("slice"))  # checked before a build of minutes, not after
    b = build_or_load(task, overrides)
    check_slice_names(b.value, task, plot["slice"])  # before --out is made: a bad name leaves no folder
    out_dir = Path(out_dir)
    make_folder(out_dir)
    with output_root(out_dir):  # no write below --out goes through a link
        return _draw(b, task, plot, out_dir, as_json)


def _draw(b: Any, task: TaskSpec, plot: dict[str, Any], out_dir: Path, as_json: bool) -> dict[str, Any]:
    slice_ = plot["slice"]
    heat = out_dir / "value_heatmap.png"
    caption = save_value_heatmap(b.value, task, heat, f"V_oc {task.env_id} ({b.choice.model.name} model)", slice_,
                                 int(plot.get("resolution", 121)))
    traj = save_trajectories(b, task, out_dir / "mpc_trajectories.png", int(plot.get("n_trajectories", 40)))
    stats = dict(b.stats, heatmap=str(heat), trajectories=str(traj), slice=slice_, slice_caption=caption)
    atomic_write_text(out_dir / "stats.json", json.dumps(stats, indent=1, default=str))
    if as_json:
        print(json.dumps(stats, indent=1, default=str))
    else:
        _print_stats(stats)
    return stats


def closed_loop_command(env_id: str, overrides: dict[str, Any], episodes: int, replan: float | None,
                        out_dir: Path, as_json: bool = False) -> dict[str, Any]:
    """``oc-value --closed-loop N``: fly the MPC (``closed_loop.fly``), print its outcome rates,
    store the result under the OC cache and in ``out_dir``."""
    from pgbaselines.baselines.oc.cache import cache_root
    from pgbaselines.baselines.oc.closed_loop import LABELS, check_episodes, fly, save_ceiling
    from pgbaselines.baselines.oc.pipeline import value_config

    check_episodes(episodes)
    task = _task(env_id)
    cfg = value_config({k: v for k, v in overrides.items() if k not in _PLOT_KEYS})
    check_folder_target(out_dir)  # the flight takes minutes: a bad --out is refused before it
    result = fly(task, cfg, episodes, replan)
    make_folder(out_dir)
    with output_root(out_dir):
        paths = save_ceiling(result, cache_root(cfg.cache_dir) if cfg.use_cache else None, out_dir)
    result = dict(result, files=[str(p) for p in paths])
    if as_json:
        print(json.dumps(result, indent=1))
        return result
    from rich.console import Console
    from rich.table import Table

    n = result["episodes"]
    table = Table(title=f"MPC closed loop on {env_id}: {n} episodes, re-plan every {result['replan']:g} s "
                        f"({result['replan_steps']} env steps), {result['model']} model")
    for col in ("outcome", "episodes", "rate", "95 % interval (Wilson)"):
        table.add_column(col)
    for lab in LABELS:
        lo, hi = result["intervals"][lab]
        table.add_row(lab, f"{result['counts'][lab]}/{n}", f"{result['rates'][lab]:.2f}", f"[{lo:.2f}, {hi:.2f}]")
    Console(stderr=True).print(table)
    print(f"mean return {result['mean_return']:.1f}, {result['solves']} solves ({result['failed_solves']} failed, "
          f"median {1e3 * result['solve_time_median']:.0f} ms), wall time {result['wall_time']:.1f} s; wrote "
          + ", ".join(result["files"]), file=sys.stderr)
    return result


def oc_sweep_command(env_id: str, overrides: dict[str, Any], out_dir: Path) -> Path:
    """``oc-value --sweep``: every candidate of ``sweep.CANDIDATES`` on one dataset of ``env_id``."""
    from pgbaselines.baselines.oc.pipeline import value_config
    from pgbaselines.baselines.oc.sweep import sweep as run_sweep
    from pgbaselines.baselines.oc.sweep import write_env_report

    task = _task(env_id)
    cfg = value_config({k: v for k, v in overrides.items() if k not in _PLOT_KEYS})
    check_folder_target(out_dir)  # the sweep takes minutes: a bad --out is refused before it
    rows, facts = run_sweep(task, cfg)
    sets = "".join(f" --set {k}={v}" for k, v in overrides.items())
    # a committed report names no machine's folders: outside the current folder, --out is OUT
    shown = Path(os.path.relpath(out_dir)) if Path(out_dir).resolve().is_relative_to(Path.cwd()) else "OUT"
    path = write_env_report(Path(out_dir), rows, facts, f"pgbaselines oc-value {env_id} --sweep{sets} --out {shown}")
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"V_oc candidates on {env_id}")
    for key in ("candidate", "passed", "start_error_ratio", "progress_rank_corr", "obstacle_contrast_min",
                "coverage_share", "beyond_support_rise"):
        table.add_column(key)
    for r in rows:
        table.add_row(*(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in (
            "candidate", "passed", "start_error_ratio", "progress_rank_corr", "obstacle_contrast_min",
            "coverage_share", "beyond_support_rise")))
    Console(stderr=True).print(table)
    print(f"wrote {path} and {path.parent / 'README.md'}", file=sys.stderr)
    return path


def save_trajectories(b: Any, task: TaskSpec, path: Path, n: int = 40) -> Path:
    """A sample of the dataset's MPC trajectories, coloured by outcome."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pgbaselines.envs.maps import draw_env_map

    ds = b.dataset
    solved = np.flatnonzero(ds.labels != "terminal")
    pick = np.random.default_rng(0).choice(solved, size=min(n, len(solved)), replace=False)
    ix, iy = b.choice.position_in_state
    fig = Figure(figsize=(7.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    draw_env_map(task, ax=ax, overlay=True)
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
    save_png(fig, path, bbox_inches="tight")  # the map legend lies right of the axes
    return path


_SHOWN = ("env_id", "model", "cache_key", "cache_hit", "wall_time", "n_starts", "horizon", "dt",
          "n_terminal_samples", "dataset_size", "solve_success_rate", "goal_reach_rate", "n_failed", "n_missed",
          "n_collision", "n_redrawn", "n_failed_crash_rollouts", "solve_time_median", "solve_time_p90",
          "fit_val_rmse", "fit_val_free_rmse", "fit_val_r2",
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
            if k == "obstacles":
                for o in v:
                    acc.add_row(f"obstacle at {tuple(o['center'])}",
                                f"centre {o['v_center']:.4g}, margin max {o['v_margin_max']:.4g}, "
                                f"ring mean {o['v_ring_mean']:.4g}, contrast {o['contrast']:.3g}")
            elif k not in ("failing", "passed", "thresholds", "advisory"):
                acc.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
        for k, v in check.get("thresholds", {}).items():
            acc.add_row(f"threshold {k}", str(v))
        for why in check.get("failing", []):
            acc.add_row("failing", why)
        for why in check.get("advisory", []):  # reported, not judged (doom_figures.py)
            acc.add_row("advisory", why)
        Console(stderr=True).print(acc)


def oc_perf_table(env_ids: list[str]) -> list[dict[str, Any]]:
    """Per env, at the default OC config: full build with 2 workers (solves + fit), the dataset
    stage with 1 vs 2 workers and with warm vs cold starts, and the cache-hit load time. Wall
    times; the solvers' CPU time and the machine's load average beside them, since other jobs on
    its cores change the wall-clock speed-up."""
    from pgbaselines.baselines.oc.dataset import build_dataset
    from pgbaselines.baselines.oc.pipeline import build_or_load, problem_and_key, value_config

    rows = []
    for env_id in env_ids:
        task = _task(env_id)
        with tempfile.TemporaryDirectory(prefix="oc-perf-") as tmp_name:  # removed with all it holds
            tmp = Path(tmp_name)
            base = {"cache_dir": str(tmp), "progress": False}
            t0 = time.perf_counter()
            full = build_or_load(task, {**base, "n_workers": 2})
            t_full = time.perf_counter() - t0
            t0 = time.perf_counter()
            hit = build_or_load(task, {**base, "n_workers": 2})
            t_hit = time.perf_counter() - t0
            assert hit.stats["cache_hit"]
            timings = {}
            for name, over in (("1w_cold", {"n_workers": 1}), ("2w_warm", {"n_workers": 2, "warm_start": True})):
                cfg = value_config({**base, **over})
                _, spec, _ = problem_and_key(task, cfg)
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
                "load avg": load,  # other jobs on the machine share its cores
            })
    return rows


def perf_oc(
    envs: Annotated[str, typer.Option(help="Comma-separated env ids.")] = ",".join(DEFAULT_OC_ENVS),
) -> list[dict[str, Any]]:
    """OC dataset build time: 1 vs 2 workers, warm vs cold starts, cache hit."""
    from rich.console import Console
    from rich.table import Table

    from pgbaselines.envs import check_env_id

    env_ids = comma_items(envs, "--envs")
    for env_id in env_ids:  # every id checked (close matches named) before any build starts
        check_env_id(env_id)
        _task(env_id)
    rows = oc_perf_table(env_ids)
    table = Table(title="OC value-function build")
    for key in rows[0] if rows else []:
        table.add_column(str(key))
    for row in rows:
        table.add_row(*(f"{v:,.3g}" if isinstance(v, float) else str(v) for v in row.values()))
    Console().print(table)
    return rows
