"""The offline selection of V_oc's fit settings: every candidate judged by the acceptance figures alone.

``pgbaselines oc-value ENV --sweep`` builds one dataset for ENV (the OC and dataset config of
the command, defaults unless ``--set``), its held-out start paths and the initial policy's
states once, then fits every candidate of ``CANDIDATES`` on it and computes every acceptance
figure (``acceptance.py``) — supervised data only, no RL run, no OC trial. It writes
``<out>/<env>.csv`` and ``<out>/<env>.md`` (one row per candidate, every figure) and rewrites
``<out>/README.md`` from every ``<env>.csv`` in the folder.

The rule: the candidates are listed simplest first; the pick is the first one that passes every
figure on every env of the folder (one set of fit defaults serves every env); if none does,
there is no pick and the README says so. The README also says whether the pick equals the
current ``FitConfig`` defaults.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.acceptance import acceptance, start_paths
from pgbaselines.baselines.oc.config import FitConfig, ValueConfig
from pgbaselines.baselines.oc.dataset import build_dataset
from pgbaselines.baselines.oc.fit import fit_value_function, make_features, support_box
from pgbaselines.core.atomic_io import atomic_write_text, make_folder
from pgbaselines.core.limits import read_limited
from pgbaselines.envs.task_spec import TaskSpec

# (name, FitConfig settings), simplest first. "plain": the network alone, fitted on every
# terminal sample with the weight of a trajectory state (what terminal samples alone give);
# "+clip": with the support clip; "head": the terminal head and the support clip, the network's
# loss weight of terminal samples after "tw" and of failed solves' crash rollouts after "cw";
# "wide": 128-unit layers; every candidate has the doom head (``doom.py``) but "no-doom".
_BASE: dict[str, Any] = {"doom_head": True, "terminal_head": True, "terminal_weight": 0.0, "crash_weight": 0.0,
                         "clip_to_support": True, "hidden": (64, 64, 64)}
CANDIDATES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("plain", {**_BASE, "terminal_head": False, "terminal_weight": 1.0, "clip_to_support": False}),
    ("plain+clip", {**_BASE, "terminal_head": False, "terminal_weight": 1.0}),
    ("head tw0 cw0 no-doom", {**_BASE, "doom_head": False}),
    ("head tw0 cw0", _BASE),
    ("head tw0.1 cw0", {**_BASE, "terminal_weight": 0.1}),
    ("head tw0 cw0.05", {**_BASE, "crash_weight": 0.05}),
    ("head tw0 cw0 wide", {**_BASE, "hidden": (128, 128, 128)}),
)
FIGURES = ("passed", "start_error_ratio", "progress_rank_corr", "v_start", "v_trap", "v_trap_approach",
           "obstacle_contrast_min", "coverage_share", "beyond_support_rise", "doom_gap", "crash_error_ratio",
           "return_rank_corr", "speed_gap", "fit_val_rmse", "fit_val_free_rmse")
_SLUG = str.maketrans({"/": "_", " ": "_"})


Candidates = tuple[tuple[str, dict[str, Any]], ...]


def sweep(task: TaskSpec, cfg: ValueConfig,
          candidates: Candidates = CANDIDATES) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """(one row per candidate with every figure, the dataset's facts) on one dataset of ``task``."""
    from pgbaselines.baselines.oc.pipeline import acceptance_inputs, problem_and_key, resolve

    cfg, _ = resolve(task, cfg)
    choice, spec, _ = problem_and_key(task, cfg)
    t0 = time.perf_counter()
    ds = build_dataset(task, spec, cfg.oc, cfg.dataset)
    paths = start_paths(task, spec, cfg.oc, cfg.dataset, choice.model.state_names)
    facts = {"env": task.env_id, "model": choice.model.name, "dt": spec.dt, "horizon": spec.horizon,
             "retries": cfg.oc.retries, **{k: ds.stats[k] for k in (
                 "n_starts", "n_terminal_samples", "solve_success_rate", "goal_reach_rate", "n_failed",
                 "n_failed_crash_rollouts", "dataset_size", "solve_wall_time")},
             "start_paths_solved": len(paths), "build_seconds": 0.0}
    feats0 = make_features(task, choice.model.state_names, choice.model.angle_names, choice.obs_indices,
                           cfg.fit.inputs)
    # the support of the default fit (crash rollouts outside it while crash_weight is 0)
    box = support_box(ds, task, choice.model.state_names, feats0, cfg.fit)
    facts["support"] = support_text(*box, choice.model.state_names)
    rows = []
    for name, settings in candidates:
        fit = dataclasses.replace(cfg.fit, **settings)
        feats = make_features(task, choice.model.state_names, choice.model.angle_names, choice.obs_indices, fit.inputs)
        inputs = acceptance_inputs(ds, task, choice, feats, dataclasses.replace(cfg, fit=fit), spec)
        vf, stats = fit_value_function(ds, feats, task, choice.model.state_names, fit,
                                       inputs["doom"] if fit.doom_head else None)
        check = acceptance(vf, task, choice.model.state_names, paths, cfg.dataset.acceptance_paths, **inputs)
        row = {"env": task.env_id, "candidate": name, **{k: _text(v) for k, v in settings.items()},
               **{k: check.get(k, stats.get(k, math.nan)) for k in FIGURES},
               "failing": "; ".join(check["failing"])}
        rows.append(row)
    facts["build_seconds"] = time.perf_counter() - t0
    return rows, facts


def _text(v: Any) -> Any:
    return "×".join(map(str, v)) if isinstance(v, tuple) else v


def _fmt(v: Any) -> str:
    if isinstance(v, str) and v not in ("True", "False"):
        try:
            v = float(v)  # a figure read back from a CSV
        except ValueError:
            return v
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.3g}"
    return str(v)


def _csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _table(rows: list[dict[str, Any]], keys: list[str]) -> list[str]:
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(_fmt(r.get(k, "")) for k in keys) + " |" for r in rows]
    return lines


def write_env_report(out: Path, rows: list[dict[str, Any]], facts: dict[str, Any], command: str) -> Path:
    """``<out>/<env>.csv`` and ``.md`` of one env's sweep; returns the CSV's path."""
    make_folder(out)
    slug = str(facts["env"]).split("/")[-1].translate(_SLUG)
    csv_path = out / f"{slug}.csv"
    atomic_write_text(csv_path, _csv_text(rows))
    keys = [k for k in rows[0] if k not in ("env", "failing")]
    md = [f"# V_oc candidates on {facts['env']}", "", f"Produced by `{command}` (`OUT`: this folder).", "",
          "Dataset (built once, shared by every candidate): " + ", ".join(f"{k} = {_fmt(v)}" for k, v in facts.items()
                                                                          if k != "env") + ".", "",
          *_table(rows, keys), "", "Failing figures per candidate:", ""]
    md += [f"- {r['candidate']}: {r['failing'] or 'none (passed)'}" for r in rows]
    atomic_write_text(out / f"{slug}.md", "\n".join(md) + "\n")
    write_index(out)
    return csv_path


def _read_rows(path: Path) -> list[dict[str, str]]:
    """An earlier sweep's CSV (size-limited: the folder may hold anything)."""
    return list(csv.DictReader(io.StringIO(read_limited(path).decode("utf-8", errors="replace"), newline="")))


def pick(by_env: dict[str, list[dict[str, str]]]) -> str | None:
    """The first candidate (in ``CANDIDATES`` order) that passes on every env, or None."""
    for name, _ in CANDIDATES:
        if by_env and all(any(r["candidate"] == name and r["passed"] == "True" for r in rows)
                          for rows in by_env.values()):
            return name
    return None


def write_index(out: Path) -> Path:
    """``<out>/README.md``: every env's candidates (from the CSVs in ``out``) and the pick."""
    by_env = {p.stem: _read_rows(p) for p in sorted(out.glob("*.csv"))}
    chosen = pick(by_env)
    defaults = FitConfig()
    current = next((n for n, s in CANDIDATES if all(getattr(defaults, k) == v for k, v in s.items())), None)
    lines = ["# V_oc fit settings, chosen offline", "",
             "Every candidate fit of `baselines/oc/sweep.py` on each env's default dataset, judged by the acceptance "
             "figures of `baselines/oc/acceptance.py` alone (no RL run). Rule: the first candidate, simplest first, "
             "that passes every figure on every env below. Regenerate an env's rows with "
             "`pgbaselines oc-value <env> --sweep --out reports/voc-acceptance` (this file is rewritten from the "
             "CSVs).", "",
             f"Pick: **{chosen or 'none — no candidate passes on every env'}**; the current `FitConfig` defaults are "
             f"candidate {current or '(none of the list)'}"
             f"{' (= the pick)' if chosen and chosen == current else ''}.", ""]
    for env, rows in by_env.items():
        lines += [f"## {env}", "", f"Details: [{env}.md]({env}.md).", ""]
        lines += _table(rows, ["candidate", *[k for k in FIGURES]])
        lines.append("")
    atomic_write_text(out / "README.md", "\n".join(lines))
    return out / "README.md"


def support_text(lo: np.ndarray, hi: np.ndarray, names: tuple[str, ...]) -> str:
    """The clipped components' ranges, or why there are none."""
    parts = [f"{n} ∈ [{a:.2f}, {b:.2f}]" for n, a, b in zip(names, lo, hi, strict=True) if np.isfinite(a)]
    return ", ".join(parts) or "none clipped (the OC state has only positions and angles: V_oc has no speed input)"
