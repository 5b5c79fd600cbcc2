"""Per env, what the task gives a baseline to work with: the initial policy's outcome rates
(the random-policy probe) and the acceptance figures of every V_oc the run's OC trials used."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pandas as pd

from pgbaselines.core.errors import one_line
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, WALL_CONTACT_KEY, WALL_CONTACT_STEPS_KEY
from pgbaselines.report.load import RunData
from pgbaselines.report.numbers import significant

PROBE_EPISODES = 1000
_ACCEPTANCE = ("passed", "start_error_ratio", "progress_rank_corr", "v_start", "v_trap", "v_trap_approach",
               "obstacle_contrast_min", "coverage_share", "beyond_support_rise")


def probe_rows(run: RunData, episodes: int = PROBE_EPISODES) -> list[dict[str, Any]]:
    """The untrained policy of the run's experiment on each env (first baseline's network)."""
    from pgbaselines.run.config import experiment_from_document
    from pgbaselines.run.probe import CONTACTS, OUTCOMES, probe_trial, random_policy_outcomes

    exp = experiment_from_document(run.document)
    rows = []
    for env in run.envs:
        try:
            rates = random_policy_outcomes(probe_trial(exp, env, baseline="vpi"), episodes)
        except Exception as err:  # an env that cannot be built or reset now (a plug-in's): the rest is reported
            rows.append({"env": env, "episodes": 0, "error": one_line(err)})
            continue
        rows.append({"env": env, "episodes": episodes, **{k: rates[k] for k in OUTCOMES}, "return": rates["return"],
                     **{k: rates[k] for k in CONTACTS if k in rates}})  # wall contacts: PointMaze only
    return rows


def cell_facts(run: RunData, env: str, baseline: str) -> dict[str, str]:
    """The facts grid baseline ``baseline`` states of its own on ``env`` (``Baseline.report_facts``,
    e.g. the OC baseline's MPC closed-loop ceiling); a hook that fails gives its error as the text."""
    from pgbaselines.report.figures_maps import baseline_request

    try:
        asked = baseline_request(run, env, baseline, Path("."))
        if asked is None:
            return {}
        cls, request = asked
        facts = cls.report_facts(request)
        return {str(k): str(v) for k, v in (facts or {}).items()}
    except Exception as err:  # a plug-in's hook: the rest of the report is still written
        return {"facts": f"could not be read: {one_line(err)}"}


def acceptance_rows(run: RunData) -> list[dict[str, Any]]:
    """One row per (env, baseline, V_oc cache key) among the complete trials that report one,
    with the cell's own facts (``cell_facts``) beside it."""
    seen: dict[tuple[str, str, str], dict[str, Any]] = {}
    facts: dict[tuple[str, str], dict[str, str]] = {}
    for t in run.complete_trials():
        info = (t.result or {}).get("baseline_info") or {}
        if "oc_acceptance_passed" not in info:
            continue
        key = (t.env_id, t.baseline, str(info.get("oc_cache_key")))
        if key not in seen:
            cell = (t.env_id, t.baseline)
            if cell not in facts:
                facts[cell] = cell_facts(run, *cell)
            seen[key] = {"env": t.env_id, "baseline": t.baseline, "cache_key": key[2],
                         **{k: info.get(f"oc_acceptance_{k}", math.nan) for k in _ACCEPTANCE}, **facts[cell]}
    return list(seen.values())


def _f(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if isinstance(v, float):
        return significant(v)
    return str(v)


def task_check_lines(run: RunData, probes: list[dict[str, Any]],
                     accepted: list[dict[str, Any]]) -> dict[str, list[str]]:
    """Markdown lines per env, for ``render(extra=…)``."""
    out: dict[str, list[str]] = {}
    for env in run.envs:
        lines: list[str] = []
        for p in (p for p in probes if p["env"] == env):
            if "error" in p:
                lines += ["### What exploration finds: the initial policy", "",
                          f"Not measured: the env could not run the probe ({p['error']}).", ""]
                continue
            lines += ["### What exploration finds: the initial policy", "",
                      f"The untrained policy of this experiment (same network, initial log σ and observation "
                      f"normalisation), stochastic, over {p['episodes']} episodes: "
                      + ", ".join(f"{o.label} {p[o.label]:.3f}" for o in EPISODE_OUTCOMES)
                      + f" (mean return {p['return']:.1f})."
                      + (f" A wall contact ends nothing on this env: {p[WALL_CONTACT_KEY]:.3f} of the episodes touched "
                         f"a wall on at least one step, {p[WALL_CONTACT_STEPS_KEY]:.1f} steps per episode on average."
                         if WALL_CONTACT_KEY in p else ""), ""]
        rows = [a for a in accepted if a["env"] == env]
        extra = list(dict.fromkeys(k for a in rows for k in a if k not in _FIXED))
        if rows:
            lines += ["### V_oc acceptance", "",
                      "Computed when V_oc was built, on held-out MPC paths from the start region: fit error at the "
                      "start over the label spread along the paths (≤ 0.5), rank correlation of V_oc with progress "
                      "(≥ 0.7), V_oc at the trap and just outside it against the start; the obstacle contrast "
                      "(ring mean − V_oc at the obstacle and in its margin, over the label spread, ≥ 0.5), the share "
                      "of the initial policy's states inside the dataset's support (≥ 0.9) and V_oc's largest rise "
                      "beyond it (≤ 0.01 label spreads).", "",
                      *_fact_note(extra),
                      "| baseline | cache key | passed | start error ratio | progress rank corr | V start | "
                      "V trap | V trap approach | obstacle contrast | coverage | rise beyond support |"
                      + "".join(f" {c} |" for c in extra),
                      "|---|---|---|---|---|---|---|---|---|---|---|" + "---|" * len(extra)]
            lines += [f"| {a['baseline']} | `{a['cache_key']}` | " + " | ".join(_f(a[k]) for k in _ACCEPTANCE) + " |"
                      + "".join(f" {a.get(c, '–')} |" for c in extra) for a in rows]
            lines.append("")
        out[env] = lines
    return out


_FIXED = {"env", "baseline", "cache_key", *_ACCEPTANCE}


def _fact_note(columns: list[str]) -> list[str]:
    """What the cells' own columns mean (the MPC ceiling's, when a cell shows one)."""
    if "MPC closed-loop ceiling" not in columns:
        return []
    return ["The MPC closed-loop ceiling: the suite's MPC (the problem V_oc's labels come from) flown as the "
            "controller in the env from the env's own reset states (seeds 300000 + j), re-planning at the interval "
            "shown; outcome "
            "counts with 95 % Wilson intervals (`pgbaselines oc-value ENV --closed-loop N`, stored in the OC cache). "
            "It bounds what the OC information can teach: a policy trained on V_oc reaching less has lost it on the "
            "way.", ""]


def task_checks_frame(probes: list[dict[str, Any]], accepted: list[dict[str, Any]]) -> pd.DataFrame:
    rows = [{"kind": "random_policy", **p} for p in probes] + [{"kind": "v_oc_acceptance", **a} for a in accepted]
    return pd.DataFrame(rows)
