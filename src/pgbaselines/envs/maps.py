"""Figures of a task's map: walls, obstacles with their collision zone, start, goal, trap, rays.

``save_env_map`` backs the CLI command ``pgbaselines show-env ENV_ID --out FILE.png``. Drawing
uses matplotlib's object API on an Agg canvas (no pyplot state, no display needed) and reads
everything from the env's ``TaskSpec``, so the picture shows exactly the geometry the reward and
the OC baseline use.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, FancyBboxPatch, Rectangle

from pgbaselines.core.atomic_io import save_png
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.task_spec import TaskSpec

_OBSTACLE = "#505050"
_ZONE = "#f4b4b4"  # collision zone: obstacles grown by the margin, and the band along the walls
_GOAL = "#3aa655"
_TRAP = "#f29b1d"
_START = "#2a6fdb"
_RAY = "#7b3fc4"


def draw_env_map(task_spec: TaskSpec, observation: np.ndarray | None = None, ax: Axes | None = None,
                 overlay: bool = False) -> Axes:
    """Draw the map of ``task_spec`` on ``ax`` (a new figure if None) and return the axes.

    With an ``observation`` (the env's observation vector) also draws the robot's position, its
    collision footprint and its rays up to the measured distances (dots mark the ray ends).
    ``overlay=True`` draws the regions as outlines only (obstacles stay filled), to lie on top
    of a picture such as the V_oc heatmap.
    """
    if ax is None:
        ax = Figure(figsize=(9.0, 6.0), dpi=100).add_subplot()
    spec = task_spec
    (x_lo, x_hi), (y_lo, y_hi) = spec.map_bounds
    m = spec.collision_margin
    zone_fill = "none" if overlay else _ZONE
    # wall band (collision zone along the edges), then the free interior on top of it
    ax.add_patch(Rectangle((x_lo, y_lo), x_hi - x_lo, y_hi - y_lo, facecolor=zone_fill, edgecolor="black", lw=2))
    ax.add_patch(Rectangle((x_lo + m, y_lo + m), x_hi - x_lo - 2 * m, y_hi - y_lo - 2 * m,
                           facecolor="none" if overlay else "white", edgecolor="#d07070" if overlay else "none",
                           ls="--", lw=0.8))
    for box in spec.obstacles:
        (bx, by), (hx, hy) = box.lower, box.half_extents
        if spec.collision_shape == "round":  # the disc footprint's zone: a rounded rectangle
            zone = FancyBboxPatch((bx, by), 2 * hx, 2 * hy, boxstyle=f"round,pad={m}",
                                  facecolor=zone_fill, edgecolor="#d07070", lw=0.8)
        else:
            zone = Rectangle((bx - m, by - m), 2 * (hx + m), 2 * (hy + m), facecolor=zone_fill, edgecolor="#d07070",
                             lw=0.8)
        ax.add_patch(zone)
        ax.add_patch(Rectangle((bx, by), 2 * hx, 2 * hy, facecolor=_OBSTACLE, edgecolor="black", lw=0.8))
    if spec.trap is not None:
        (tx, ty), (hx, hy) = spec.trap.lower, spec.trap.half_extents
        ax.add_patch(Rectangle((tx, ty), 2 * hx, 2 * hy, facecolor="none" if overlay else _TRAP, alpha=0.75,
                               edgecolor="#a05a00", hatch="//", label=f"trap ({spec.trap_reward:+g})"))
    ax.add_patch(Circle(spec.goal.center, spec.goal.radius, facecolor="none" if overlay else _GOAL, alpha=0.45,
                        edgecolor=_GOAL, lw=2.0 if overlay else 1.5, label=f"goal ({spec.goal_reward:+g})"))
    (sx, sy), (hx, hy) = spec.start.center, spec.start.half_extents
    ax.add_patch(Rectangle((sx - hx, sy - hy), 2 * hx, 2 * hy, facecolor="none", edgecolor=_START, ls="--", lw=1.5,
                           label="start region"))
    ax.plot([], [], color=_ZONE, lw=8, label=f"collision zone ({spec.collision_reward:+g}, margin {m:g} m)")
    if observation is not None:
        obs = np.asarray(observation, dtype=np.float64)
        i, j = spec.position_indices
        p = np.array([obs[i], obs[j]])
        if spec.n_rays:  # an env without a range sensor (PointMaze) has none to draw
            dist = spec.ray_readings(obs)
            angles = spec.ray_angles(obs)
            ends = p + dist[:, None] * np.stack((np.cos(angles), np.sin(angles)), axis=-1)
            for k, end in enumerate(ends):
                ax.plot([p[0], end[0]], [p[1], end[1]], color=_RAY, lw=1.2 if k else 2.2,
                        label="rays" if k == 0 else None)
            ax.plot(ends[:, 0], ends[:, 1], "o", color=_RAY, ms=3)
        if spec.collision_shape == "round":
            ax.add_patch(Circle(p, m, facecolor="none", edgecolor="crimson", lw=1.2))
        else:
            ax.add_patch(Rectangle(p - m, 2 * m, 2 * m, facecolor="none", edgecolor="crimson", lw=1.2))
        ax.plot(*p, "o", color="crimson", ms=5, label="robot (thick ray: ray 0)" if spec.n_rays else "robot")
    ax.set_xlim(x_lo - 0.3, x_hi + 0.3)
    ax.set_ylim(y_lo - 0.3, y_hi + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{spec.position_names[0]} [m]")
    ax.set_ylabel(f"{spec.position_names[1]} [m]")
    ax.set_title(spec.env_id)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    return ax


def save_env_map(env_id: str, path: str | Path, seed: int = 0) -> Path:
    """Reset ``env_id`` with ``seed``, draw its map with the sample state's rays, save a PNG."""
    from pgbaselines.envs import make_env, task_spec_of

    env: Any = make_env(env_id)
    spec = task_spec_of(env)
    if spec is None:
        raise ConfigError(f"{env_id} has no TaskSpec (RL info) to draw; the suite's envs have one")
    obs, _ = env.reset(seed=seed)
    env.close()
    fig = Figure(figsize=(9.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    draw_env_map(spec, obs, fig.add_subplot())
    fig.tight_layout()
    return save_png(fig, Path(path))
