"""The V_oc heatmap (paper Fig. 4): one drawing, used by ``pgbaselines oc-value`` and the report.

V_oc is evaluated on a grid of positions over the map. The other OC-state components are set by
a *slice*: a component named in the slice takes that value; every angle component not named
takes the best of ``HEADING_SAMPLES`` evenly spaced values (the value of being at that place
with the best heading); every other component (velocities, rates) is 0, i.e. at rest. The
caption states the slice of each picture.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.baselines.figures import BaselineFigure, FigureRequest
from pgbaselines.core.atomic_io import save_png
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.task_spec import TaskSpec

HEATMAP_CELLS = 160  # grid cells per map axis
HEADING_SAMPLES = 16  # angle values per cell; the cell shows the best


def _angle_names(value: Any, task: TaskSpec) -> set[str]:
    """OC-state components that are angles."""
    feats = value.features
    if feats.mode == "oc_state":
        return {n for n, a in zip(value.state_names, feats.angle_mask, strict=True) if a}
    return {c.name for c in task.state_components if c.index < len(feats.angle_mask) and feats.angle_mask[c.index]}


def parse_slice(value: Any) -> dict[str, float]:
    """A slice given as a mapping or as ``"name=value[,name=value]"``: each name once, each value
    a finite number (a NaN or infinite state would draw an empty or meaningless map)."""
    if value is None:
        return {}
    usage = "give slice=name=value[,name=value] with finite numbers, e.g. slice=v_x=0.5"
    if isinstance(value, Mapping):
        pairs = [(str(k), v) for k, v in value.items()]
    else:
        parts = [part.split("=", 1) for part in str(value).split(",")]
        if any(len(part) != 2 or not part[0].strip() for part in parts):
            raise ConfigError(f"slice: {value!r} is not name=value[,name=value]; {usage}")
        pairs = [(k.strip(), v.strip()) for k, v in parts]
    out: dict[str, float] = {}
    for name, text in pairs:
        try:
            number = float(text) if not isinstance(text, bool) else math.nan
        except (TypeError, ValueError):
            number = math.nan
        if not math.isfinite(number):
            raise ConfigError(f"slice: {name}={text!r} is not a finite number; {usage}")
        if name in out:
            raise ConfigError(f"slice: {name!r} is given twice; name each state once")
        out[name] = number
    return out


def check_slice_names(value: Any, task: TaskSpec, slice_: Mapping[str, float]) -> None:
    """Every name of the slice is a non-position state of this V_oc."""
    names = tuple(value.state_names)
    for n in slice_:
        if n not in names or n in task.position_names:
            valid = ", ".join(x for x in names if x not in task.position_names)
            raise ConfigError(f"slice: {n!r} is not a non-position state of this V_oc; valid: {valid}")


def value_grid(value: Any, task: TaskSpec, slice_: Mapping[str, float] | None = None,
               cells: int = HEATMAP_CELLS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xs, ys, V) with V[j, i] = V_oc at (xs[i], ys[j]) under the slice (module docstring)."""
    names = tuple(value.state_names)
    slice_ = dict(slice_ or {})
    check_slice_names(value, task, slice_)
    px, py = task.position_names
    (x_lo, x_hi), (y_lo, y_hi) = task.map_bounds
    xs, ys = np.linspace(x_lo, x_hi, cells), np.linspace(y_lo, y_hi, cells)
    gx, gy = np.meshgrid(xs, ys)
    free_angles = sorted(_angle_names(value, task) - set(slice_) - {px, py})
    samples = np.linspace(-np.pi, np.pi, HEADING_SAMPLES, endpoint=False) if free_angles else [0.0]
    best = np.full(gx.shape, -np.inf)
    for a in samples:
        states = np.zeros((*gx.shape, len(names)))
        states[..., names.index(px)], states[..., names.index(py)] = gx, gy
        for n, v in slice_.items():
            states[..., names.index(n)] = v
        for n in free_angles:
            states[..., names.index(n)] = a
        best = np.maximum(best, value.of_states(states, task))
    return xs, ys, best


def slice_caption(value: Any, task: TaskSpec, slice_: Mapping[str, float] | None = None) -> str:
    slice_ = dict(slice_ or {})
    others = [n for n in value.state_names if n not in task.position_names]
    free_angles = sorted(_angle_names(value, task) - set(slice_))
    parts = [f"{n} = {slice_[n]:g}" for n in others if n in slice_]
    if free_angles:
        parts.append(f"{', '.join(free_angles)} at the best of {HEADING_SAMPLES} values per cell")
    rest = [n for n in others if n not in slice_ and n not in free_angles]
    if rest:
        parts.append(f"{', '.join(rest)} = 0")
    return "; ".join(parts) if parts else "V_oc depends on the position only"


def save_value_heatmap(value: Any, task: TaskSpec, path: Path, title: str,
                       slice_: Mapping[str, float] | None = None, cells: int = HEATMAP_CELLS) -> str:
    """Draw V_oc over the map (obstacles, zones, start, goal, trap on top) into ``path``; returns
    the caption of the slice."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pgbaselines.envs.maps import draw_env_map

    xs, ys, grid = value_grid(value, task, slice_, cells)
    fig = Figure(figsize=(9.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    image = ax.imshow(grid, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), cmap="RdYlBu_r",
                      interpolation="nearest", aspect="equal", zorder=0)
    ax.contour(xs, ys, grid, levels=8, colors="k", linewidths=0.4, alpha=0.5, zorder=1)
    # pad in axes fractions: the default 0.05 puts the bar's label over the y axis label
    fig.colorbar(image, ax=ax, label="V_oc [reward]", shrink=0.85, location="left", pad=0.12)
    draw_env_map(task, ax=ax, overlay=True)
    caption = slice_caption(value, task, slice_)
    ax.set_title(f"{title}\n{caption}", fontsize=9)
    fig.tight_layout()
    save_png(fig, Path(path), bbox_inches="tight")  # the map legend lies right of the axes
    return caption


def report_heatmap(request: FigureRequest) -> BaselineFigure:
    """The report's V_oc heatmap of one OC baseline of the grid on one env, loaded from the OC
    cache with the trials' config. Never solves: a cache miss is reported, not rebuilt."""
    from pgbaselines.baselines.oc import cache as oc_cache
    from pgbaselines.baselines.oc.pipeline import problem_and_key

    title = f"V_oc heatmap ({request.grid_name})"
    key_name = f"voc-{request.grid_name}"
    task = task_with_config(request)
    if task is None:
        return BaselineFigure(key_name, title, skipped=f"{request.env_id} has no TaskSpec")
    value_cfg = request.config.value_config()
    _, _, current = problem_and_key(task, value_cfg)
    used = sorted({str(info["oc_cache_key"]) for info in request.trial_infos if info.get("oc_cache_key")})
    if len(used) > 1:
        return BaselineFigure(key_name, title, skipped=f"the trials used different V_oc ({', '.join(used)})")
    # the V_oc the trials used, by the key they recorded (the entry's checksums are verified);
    # the key the config maps to now differs when the OC pipeline or the TaskSpec changed since
    key = used[0] if used else current
    root = oc_cache.cache_root(value_cfg.cache_dir)
    loaded = oc_cache.load_value(root, key) if value_cfg.use_cache else None
    if loaded is None:
        return BaselineFigure(key_name, title, skipped=f"V_oc {key} is not in the OC cache {root} "
                                                       f"(`pgbaselines oc-value {request.env_id}` builds it)")
    value, stats = loaded
    value.attach_task(task)
    file = f"voc_{request.file_slug}_{key[:10]}.png"
    caption = save_value_heatmap(value, task, request.out_dir / file,
                                 f"{request.env_id}: V_oc ({stats.get('model', '?')} model), cache {key}")
    changed = "" if key == current else (f" The trials' V_oc {key} is shown; the config now maps to {current} "
                                         "(the OC pipeline or the TaskSpec changed since).")
    return BaselineFigure("voc", "V_oc heatmap", file, caption=(
        f"The fitted OC value function of the grid's {request.grid_name} config, loaded from the OC cache, on a "
        f"{HEATMAP_CELLS}² grid of positions ({caption}); the map's obstacles, collision zones, goal, trap and "
        f"start region on top.{changed}"))


def task_with_config(request: FigureRequest) -> TaskSpec | None:
    """The TaskSpec of the env built with the trials' config (None: the env's defaults)."""
    from pgbaselines.envs import make_env, task_spec_of

    env = make_env(request.env_id, request.env_config)
    try:
        return task_spec_of(env)
    finally:
        env.close()
