"""Figures that need more than the CSVs: trajectories of the final policies on the env's map
(paper Figs. 2, 8), and each baseline's own figures (``Baseline.report_figures``, e.g. the OC
baseline's V_oc heatmap, paper Fig. 4).

These need the saved models, the env, its ``TaskSpec`` and the map drawing
(``pgbaselines.envs.maps.draw_env_map``), so each checks its inputs and returns a skipped
``FigureResult`` naming what is missing instead of drawing anything approximate.

Trajectories: every baseline's final policy (``model.zip`` of its lowest ``TRAJECTORY_TRIALS``
seeds) is rolled out deterministically from the same ``TRAJECTORY_STARTS`` env seeds (the first
held-out evaluation seeds, ``eval.seed_offset + j``), so all baselines start from the same states
and a difference between panels is the policies'.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.envs import make_vec, task_spec_of
from pgbaselines.envs.maps import draw_env_map
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, TIMEOUT, ended_as
from pgbaselines.report.figures import FigureResult
from pgbaselines.report.load import RunData, TrialData
from pgbaselines.report.style import OUTCOME_STYLE, new_figure, save_figure
from pgbaselines.run.store import env_slug

TRAJECTORY_TRIALS = 3  # seeds per baseline whose final policy is drawn
TRAJECTORY_STARTS = 3  # start states (env seeds) per policy
DEFAULT_SEED_OFFSET = 100_000  # EvalConfig.seed_offset's default, when a config lacks it


@dataclass(frozen=True)
class Path2D:
    """One episode's planar path [m] and how it ended."""

    points: np.ndarray  # (T, 2): x–y (car) or x–z (quadrotor)
    outcome: str  # "success" | "trap" | "collision" | "timeout"


def _outcome(info: Mapping[str, Any]) -> str:
    """The name of the outcome an episode's final ``info`` reports (timeout when none is flagged)."""
    flags = ended_as(info)
    return next((o.name for o in EPISODE_OUTCOMES if flags[o.name] and o is not TIMEOUT), TIMEOUT.name)


def _env_config(trial: TrialData) -> dict[str, Any] | None:
    return dict(trial.config.get("env_config") or {}) or None


def rollout_paths(model: Any, venv: Any, position_indices: tuple[int, int], max_steps: int = 10_000) -> list[Path2D]:
    """Run one deterministic episode in each copy of ``venv`` and return the planar paths
    (the last point is the terminal observation, before the VecEnv's automatic reset)."""
    ix, iy = position_indices
    obs = venv.reset()
    n = obs.shape[0]
    points: list[list[np.ndarray]] = [[obs[i, [ix, iy]].astype(np.float64)] for i in range(n)]
    outcomes = ["timeout"] * n
    finished = np.zeros(n, dtype=bool)
    for _ in range(max_steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, dones, infos = venv.step(action)
        for i in np.flatnonzero(~finished):
            if dones[i]:
                last = np.asarray(infos[i].get("terminal_observation", obs[i]))
                points[i].append(last[[ix, iy]].astype(np.float64))
                outcomes[i] = _outcome(infos[i])
                finished[i] = True
            else:
                points[i].append(obs[i, [ix, iy]].astype(np.float64))
        if finished.all():
            break
    return [Path2D(np.stack(p), o) for p, o in zip(points, outcomes, strict=True)]


def _policy_paths(trial: TrialData) -> tuple[list[Path2D], Any]:
    """Paths of one trial's final policy from the fixed starts; also the env's TaskSpec."""
    from pgbaselines.run.config import TrialConfig
    from pgbaselines.run.trial import load_trial_model

    offset = int((trial.config.get("eval") or {}).get("seed_offset", DEFAULT_SEED_OFFSET))
    venv = make_vec(trial.env_id, TRAJECTORY_STARTS, seed=offset, config=_env_config(trial))
    try:
        spec = task_spec_of(venv)
        if spec is None:
            raise LookupError(f"{trial.env_id} has no TaskSpec")
        model = load_trial_model(TrialConfig.from_dict(trial.config), trial.folder / "model.zip", venv)
        return rollout_paths(model, venv, spec.position_indices), spec
    finally:
        venv.close()


def _draw_paths(ax: Any, paths: list[Path2D], color: str, linestyle: str = "-") -> None:
    for p in paths:
        ax.plot(p.points[0, 0], p.points[0, 1], marker="o", color="white", markeredgecolor=color, markersize=4,
                linestyle="none", zorder=4)
        ax.plot(p.points[:, 0], p.points[:, 1], color=color, linewidth=1.3, alpha=0.85, linestyle=linestyle)
        marker, _ = OUTCOME_STYLE[p.outcome]
        ax.plot(p.points[-1, 0], p.points[-1, 1], marker=marker, color=color, markeredgecolor="black",
                markersize=9 if marker == "*" else 7, linestyle="none", zorder=5)


def trajectories(run: RunData, env: str, out_dir: Path, colors: Mapping[str, str]) -> FigureResult:
    """Final policies' paths over the env map: ``oc`` vs ``vpi`` overlaid first (paper Fig. 8),
    then one panel per baseline."""
    title = "Trajectories of the final policies"
    if task_spec_of(env) is None:
        return FigureResult("trajectories", env, title, skipped=f"{env} has no TaskSpec (no map to draw on)")
    paths: dict[str, list[Path2D]] = {}
    problems: list[str] = []
    spec = None
    for name in run.baselines:
        trials = [t for t in run.complete_trials(env, name) if (t.folder / "model.zip").is_file()][:TRAJECTORY_TRIALS]
        if not trials:
            problems.append(f"{name}: no saved model")
            continue
        for t in trials:
            try:
                found, spec = _policy_paths(t)
            except Exception as err:
                problems.append(f"{name} seed {t.seed}: {type(err).__name__}: {err}")
                continue
            paths.setdefault(name, []).extend(found)
    if not paths or spec is None:
        reason = "; ".join(problems) or "no complete trials"
        return FigureResult("trajectories", env, title, skipped=f"no policy could be rolled out ({reason})")
    pair = [n for n in ("vpi", "oc") if n in paths]
    panels = ([("oc vs vpi", pair)] if len(pair) == 2 else []) + [(n, [n]) for n in paths]
    ncols = min(3, len(panels))
    nrows = -(-len(panels) // ncols)
    fig = new_figure(max(7.0, 4.3 * ncols), 4.4 * nrows + 1.8)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    map_handles: dict[str, Any] = {}
    for ax, (label, names) in zip(axes, panels, strict=False):
        draw_env_map(spec, ax=ax)
        for handle, text in zip(*ax.get_legend_handles_labels(), strict=True):
            map_handles.setdefault(text, handle)
        if ax.get_legend() is not None:  # one figure legend instead of one per panel
            ax.get_legend().remove()
        for name in names:
            _draw_paths(ax, paths[name], colors[name], "--" if len(names) > 1 else "-")
        goals = {n: f"{sum(p.outcome == 'success' for p in paths[n])}/{len(paths[n])}" for n in names}
        if len(names) == 1:
            ax.set_title(f"{label}: {goals[label]} reached the goal", fontsize=9)
        else:
            ax.set_title(f"{label} (goal: " + ", ".join(f"{n} {g}" for n, g in goals.items()) + ")", fontsize=9)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    handles = [axes[0].plot([], [], marker="o", color="white", markeredgecolor="black", markersize=4,
                            linestyle="none", label="start")[0]]
    handles += [axes[0].plot([], [], marker=m, color="gray", markeredgecolor="black", linestyle="none", label=lbl)[0]
                for key, (m, lbl) in OUTCOME_STYLE.items() if key != "trap" or spec.trap is not None]
    handles += [axes[0].plot([], [], color=colors[n], linewidth=2, label=n)[0] for n in paths]
    handles += list(map_handles.values())
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), max(3, 2 * ncols)), fontsize=8)
    axis_names = "x–z" if spec.robot_type == "quadrotor" else "x–y"
    fig.suptitle(f"{env}: final deterministic policies ({axis_names})\n"
                 f"{TRAJECTORY_STARTS} fixed starts × up to {TRAJECTORY_TRIALS} seeds per baseline", fontsize=10)
    path = save_figure(fig, out_dir / f"trajectories_{env_slug(env)}.png")
    caption = (f"The final policies of each baseline's lowest {TRAJECTORY_TRIALS} seeds, rolled out deterministically "
               f"from the first {TRAJECTORY_STARTS} held-out evaluation seeds (the same starts for every baseline); "
               "end markers show how each episode ended.")
    if problems:
        caption += " Not drawn: " + "; ".join(problems) + "."
    return FigureResult("trajectories", env, title, path.name, caption=caption)


def baseline_request(run: RunData, env: str, name: str, out_dir: Path) -> tuple[Any, Any] | None:
    """(the class, the ``FigureRequest``) of grid baseline ``name`` on ``env``: what the report asks
    a baseline's own hooks (``report_figures``, ``report_facts``) with; None without complete
    trials or when the class is no longer installed."""
    from pgbaselines.baselines import available_baselines
    from pgbaselines.baselines.figures import FigureRequest
    from pgbaselines.run.config import TrialConfig

    trials = run.complete_trials(env, name)
    if not trials:
        return None
    trial = TrialConfig.from_dict(trials[0].config)
    cls = available_baselines().get(trial.baseline_class)
    if cls is None:
        return None
    return cls, FigureRequest(
        env_id=env, grid_name=name, config=trial.baseline_config, env_config=trial.env_config,
        trial_infos=tuple(dict((t.result or {}).get("baseline_info") or {}) for t in trials),
        out_dir=out_dir, file_slug=env_slug(env))


def baseline_figures(run: RunData, env: str, out_dir: Path) -> list[FigureResult]:
    """Each grid baseline's own figures on ``env`` (``Baseline.report_figures``, e.g. the OC
    baseline's V_oc heatmap), in grid order; a file two baselines both draw (the same V_oc) is
    shown once. A baseline that fails to draw gives a skipped figure naming the error."""
    out: list[FigureResult] = []
    seen: set[str] = set()
    for name in run.baselines:
        try:
            asked = baseline_request(run, env, name, out_dir)
            if asked is None:
                continue
            cls, request = asked
            drawn = cls.report_figures(request)
        except Exception as err:
            out.append(FigureResult(f"{name}-figures", env, f"Figures of {name}",
                                    skipped=f"drawing failed: {type(err).__name__}: {err}"))
            continue
        for fig in drawn:
            if fig.file is not None and fig.file in seen:
                continue
            seen.add(fig.file or "")
            out.append(FigureResult(fig.key, env, fig.title, fig.file, caption=fig.caption, skipped=fig.skipped or ""))
    return out
