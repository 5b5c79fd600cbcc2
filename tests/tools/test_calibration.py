"""Calibration plans, the random-policy probe and the pick rule, end to end at a tiny budget."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.store import git_revision
from pgbaselines.tools.calibration import (
    EnvTarget,
    calibrate,
    candidate_experiment,
    load_plan,
    precondition,
    write_calibration_report,
)
from pgbaselines.tools.calibration_stats import difference, intervals, per_seed

QUAD = "pgbaselines/QuadTrap-v1"
TINY_EXPERIMENT = """
name = "tiny"
envs = ["pgbaselines/QuadTrap-v1"]
baselines = ["vpi"]
seeds = [0]
iterations = 1
save_model = false
[ppo]
n_steps = 64
batch_size = 32
n_epochs = 1
log_std_init = -1.3862943611198906
normalize_observations = true
[eval]
every_iterations = 1
episodes = 4
"""


def _plan(tmp_path: Path, body: str, targets: str | None = None) -> Path:
    (tmp_path / "tiny.toml").write_text(TINY_EXPERIMENT)
    targets = targets or f'[[env]]\nid = "{QUAD}"\ntarget_success = 0.13\ntarget_trap = 0.65\n'
    path = tmp_path / "plan.toml"
    path.write_text(f'name = "t"\nexperiment = "{tmp_path / "tiny.toml"}"\nseeds = [0, 1]\nrandom_episodes = 30\n'
                    + targets + body)
    return path


CANDIDATES = f"""
[[candidate]]
name = "thrust-5-11"
env = "{QUAD}"
[[candidate]]
name = "thrust-7-10"
env = "{QUAD}"
config = {{ thrust_min = 7.0, thrust_max = 10.0 }}
[[candidate]]
name = "sigma-1"
env = "{QUAD}"
ablation_of = "thrust-7-10"
ppo = {{ log_std_init = 0.0 }}
"""


def test_packaged_plan_loads_and_names_every_open_choice():
    plan = load_plan("paper-tasks")
    assert plan.control == "vpi" and plan.experiment == "paper" and len(plan.seeds) >= 5
    quad = [c for c in plan.candidates if c.env == QUAD and c.ablation_of is None]
    assert {c.config["thrust_min"] for c in quad} == {5.0, 7.0}  # all three of the authors' ranges
    assert {(c.config["thrust_min"], c.config["thrust_max"]) for c in quad} == {(7.0, 10.0), (7.0, 12.0), (5.0, 11.0)}
    assert any(c.ablation_of for c in plan.candidates)
    # every candidate's control arm loads, without the paper's claims and excluded seeds (its seeds
    # are the ones the paper excludes; the claims name baselines the control arm does not run)
    for cand in plan.candidates:
        exp = candidate_experiment(plan, cand)
        assert exp.baselines == ("vpi",) and "claim" not in exp.raw and "excluded_seeds" not in exp.raw


def _all_seeds(value):
    """Every integer of a list under a key containing 'seed', at any depth of a document."""
    if isinstance(value, dict):
        return {s for k, v in value.items() for s in (_all_seeds(v) if "seed" not in k else _ints(v))}
    if isinstance(value, list):
        return {s for v in value for s in _all_seeds(v)}
    return set()


def _ints(value):
    return {v for v in value if isinstance(v, int)} if isinstance(value, list) else _all_seeds(value)


def test_packaged_plan_has_the_precision_and_seeds_the_verdicts_need():
    from pgbaselines.run.config import load_document, packaged_experiments

    plan = load_plan("paper-tasks")
    assert len(plan.seeds) >= 30 and len(set(plan.seeds)) == len(plan.seeds)
    grids = set(range(5, 305))  # the paper grid and its run-until-decided extension
    for name in packaged_experiments():
        grids |= _all_seeds(load_document(name))
    assert 5 in grids and 900 in grids and 1000 in grids  # the walk finds grid, excluded and tuning seeds
    assert not grids & set(plan.seeds)
    car = [c for c in plan.candidates if c.env == "pgbaselines/CarNav-v1" and c.ablation_of is None]
    assert 2 <= len(car) <= 4 and car[0].name == "car-v1" and not car[0].config and all(c.note for c in car)
    assert plan.candidates[:len(car)] == tuple(car)  # CarNav's candidates train first
    target = plan.target("pgbaselines/CarNav-v1")
    assert 0.0 < target.target_success < 0.5 and target.source  # "struggles", as a number with its reason
    for cand in plan.candidates:  # the control arm on the vectorised engine, on the plan's seeds
        trials = candidate_experiment(plan, cand).trials()
        assert {t.engine for t in trials} == {"vectorized"} and [t.seed for t in trials] == list(plan.seeds)


@pytest.mark.parametrize(("body", "message"), [
    ('[[candidate]]\nname = "a"\nenv = "pgbaselines/QuadTrap-v1"\ncolour = 1\n', "unknown key 'colour'"),
    ('[[candidate]]\nname = "a"\nenv = "pgbaselines/CarNav-v1"\n', "has no \\[\\[env\\]\\] target"),
    ('[[candidate]]\nname = "a/b"\nenv = "pgbaselines/QuadTrap-v1"\n', "letters, digits"),
    ('[[candidate]]\nname = "a"\nenv = "pgbaselines/QuadTrap-v1"\n' * 2, "unique"),
    ('[[candidate]]\nname = "a"\nenv = "pgbaselines/QuadTrap-v1"\nablation_of = "z"\n', "ablation_of 'z'"),
])
def test_bad_plans_are_one_line_errors(tmp_path, body, message):
    with pytest.raises(ConfigError, match=message):
        load_plan(str(_plan(tmp_path, body)))


@pytest.mark.parametrize(("rates", "ok", "why"), [
    ({"goal": 0.01, "trap": 0.02}, True, "met"),
    ({"goal": 0.004, "trap": 0.02}, False, "random goal 0.004 < 0.005"),
    ({"goal": 0.01, "trap": 0.01}, False, "random trap 0.010 ≤ goal 0.010"),
])
def test_precondition(rates, ok, why):
    target = EnvTarget(QUAD, 0.13, 0.65, min_random_goal=0.005, random_trap_above_goal=True)
    assert precondition(target, rates) == (ok, why)


def test_calibration_end_to_end_picks_by_the_rule_and_lists_every_candidate(tmp_path):
    plan = load_plan(str(_plan(tmp_path, CANDIDATES)))
    done = calibrate(plan, tmp_path / "cal", workers=1)
    rows = done.rows
    assert (done.failed, done.left) == (0, 0)
    by = {r["candidate"]: r for r in rows}
    assert set(by) == {"thrust-5-11", "thrust-7-10", "sigma-1"}
    for r in rows:
        assert r["precondition"] == "met" and r["seeds_done"] == 2
        assert r["trained_at"] == git_revision()[:7]  # the code that trained it, whatever writes the report
        assert math.isclose(sum(r[f"random_{k}"] for k in ("goal", "trap", "collision", "timeout")), 1.0)
        assert r["distance"] == pytest.approx(abs(r["success_rate"] - 0.13) + abs(r["trap_rate"] - 0.65))
    assert json.loads(by["sigma-1"]["env_config"]) == {"thrust_max": 10.0, "thrust_min": 7.0}  # from its base
    picked = [r for r in rows if r["picked"]]
    eligible = [by["thrust-5-11"], by["thrust-7-10"]]
    assert picked == [min(eligible, key=lambda r: r["distance"])] and not by["sigma-1"]["picked"]
    again = calibrate(plan, tmp_path / "cal", workers=1)  # resumes: nothing retrained, same rows
    assert again.rows == rows
    (tmp_path / "cal" / "sigma-1" / "run" / "run.json").write_text("{damaged")
    damaged = {r["candidate"]: r for r in calibrate(plan, tmp_path / "cal", 1, train=False).rows}
    assert damaged["sigma-1"]["trained_at"] == "unknown" and damaged["sigma-1"]["seeds_done"] == 2
    md = write_calibration_report(plan, rows, tmp_path / "report", "rev", "pgbaselines calibrate t")
    text = md.read_text()
    assert all(f"| {name} |" in text for name in by) and "**picked**" in text and "**Rule.**" in text
    assert (tmp_path / "report" / "candidates.csv").read_text().count("\n") == 4


def test_show_env_random_episodes_json():
    result = CliRunner().invoke(app, ["show-env", QUAD, "--random-episodes", "40", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["experiment"] == "paper" and data["episodes"] == 40.0
    assert math.isclose(sum(data[k] for k in ("goal", "trap", "collision", "timeout")), 1.0)
    again = json.loads(CliRunner().invoke(app, ["show-env", QUAD, "--random-episodes", "40", "--json"]).output)
    assert again == data  # seeded
    bad = CliRunner().invoke(app, ["show-env", QUAD, "--random-episodes", "0"])
    assert bad.exit_code == 2 and "must lie in [1, 100000], got 0" in bad.output


def test_calibrate_stop_after_trains_one_unit_then_exits_3_and_a_rerun_finishes(tmp_path):
    plan = _plan(tmp_path, CANDIDATES)
    args = ["calibrate", str(plan), "--out", str(tmp_path / "cal"), "--workers", "1"]
    stopped = CliRunner().invoke(app, [*args, "--stop-after", "0.001s"])
    assert stopped.exit_code == 3, stopped.output
    # the first candidate's first unit (one sb3 trial) ran; its second seed and both later candidates' 2 did not
    assert "with 5 trial(s) not started" in stopped.output
    summary = calibrate(load_plan(str(plan)), tmp_path / "cal", 1, train=False).rows
    rows = {r["candidate"]: r["seeds_done"] for r in summary}
    assert rows == {"thrust-5-11": 1, "thrust-7-10": 0, "sigma-1": 0}
    untrained = [r for r in summary if r["seeds_done"] == 0]
    assert untrained and all(r["trained_at"] == "" for r in untrained)
    finished = CliRunner().invoke(app, args)
    assert finished.exit_code == 0, finished.output
    assert "not started" not in finished.output and "<- picked" in finished.output
    bad = CliRunner().invoke(app, [*args, "--stop-after", "soon"])
    assert bad.exit_code == 2 and "--stop-after must be a duration" in bad.output


def _seeds(successes: int, n: int, trap: float = 0.0) -> dict:
    """Per-seed rates of n all-or-nothing seeds, ``successes`` of them reaching the goal."""
    s = np.array([1.0] * successes + [0.0] * (n - successes))
    return {"success_rate": s, "trap_rate": np.full(n, trap), "collision_rate": 1.0 - s,
            "timeout_rate": np.zeros(n)}


def test_per_seed_orders_by_seed_and_keeps_missing_figures_as_nan():
    got = per_seed([{"seed": 7, "success_rate": 1.0, "trap_rate": 0.0},
                    {"seed": 2, "success_rate": 0.25, "trap_rate": 0.5}])
    assert got["success_rate"].tolist() == [0.25, 1.0] and got["trap_rate"].tolist() == [0.5, 0.0]
    assert np.isnan(got["collision_rate"]).all()


def test_intervals_by_hand():
    flat = intervals(_seeds(30, 30, trap=0.25), (0.13, 0.65))  # no spread: the interval is the point
    assert flat["success_rate"] == flat["success_rate_lo"] == flat["success_rate_hi"] == 1.0
    assert flat["distance"] == pytest.approx(0.87 + 0.40) and flat["distance_lo"] == pytest.approx(0.87 + 0.40)
    half = intervals(_seeds(15, 30), (0.13, 0.0))
    se = math.sqrt(0.25 / 30)  # normal approximation of the bootstrap of a mean of 0/1 values
    assert half["success_rate"] == 0.5
    assert half["success_rate_lo"] == pytest.approx(0.5 - 1.96 * se, abs=0.04)
    assert half["success_rate_hi"] == pytest.approx(0.5 + 1.96 * se, abs=0.04)
    assert half["distance"] == pytest.approx(0.37)
    assert intervals(_seeds(15, 30), (0.13, 0.0)) == half  # a fixed generator: the same report twice


@pytest.mark.parametrize(("a", "b", "apart"), [
    ((1, 5), (3, 5), False),  # 0.2 against 0.6 on 5 seeds: the v1 calibration could not tell them apart
    ((7, 30), (18, 30), True),  # 0.23 against 0.6 on 30 seeds
    ((4, 30), (4, 30), False),  # the same figures
    ((0, 30), (30, 30), True),
])
def test_difference_says_when_two_candidates_can_be_told_apart(a, b, apart):
    got = difference(_seeds(*a), _seeds(*b), (0.13, 0.0))
    d_a, d_b = abs(a[0] / a[1] - 0.13), abs(b[0] / b[1] - 0.13)
    assert got["d_diff"] == pytest.approx(d_b - d_a) and got["told_apart"] is apart
    assert got["d_diff_lo"] <= got["d_diff"] <= got["d_diff_hi"]
    assert got["success_diff"] == pytest.approx(b[0] / b[1] - a[0] / a[1])


def test_report_gives_intervals_the_pick_and_what_cannot_be_told_apart(tmp_path):
    plan = load_plan(str(_plan(tmp_path, CANDIDATES)))
    base = {"env": QUAD, "role": "candidate", "env_config": "{}", "ppo": "{}", "note": "", "precondition": "met",
            "seeds_done": 2, "trained_at": "abc1234", "return": 10.0}
    rows = [{**base, "candidate": "thrust-5-11", **intervals(_seeds(1, 2), (0.13, 0.65)), "picked": True,
             "target_inside": False},
            {**base, "candidate": "thrust-7-10", **intervals(_seeds(0, 2), (0.13, 0.65)), "picked": False,
             **difference(_seeds(1, 2), _seeds(0, 2), (0.13, 0.65))},
            {**base, "candidate": "sigma-1", "role": "ablation of thrust-7-10", "seeds_done": 1, "picked": False}]
    text = write_calibration_report(plan, rows, tmp_path / "report", "rev", "cmd").read_text()
    assert "The rule picks `thrust-5-11`" in text and "cannot be told apart from `thrust-7-10`" in text
    assert "| thrust-5-11 | candidate | met | 2 | 0.50 [0.00, 1.00] |" in text
    assert "No finished candidate's intervals hold them" in text and "| **no** |" in text
    assert "Provisional" not in text  # every candidate of the env is done
    rows[1].update(seeds_done=1)
    text = write_calibration_report(plan, rows, tmp_path / "report", "rev", "cmd").read_text()
    assert "**Provisional**" in text and "seeds left to train): `thrust-7-10`" in text
    header = (tmp_path / "report" / "candidates.csv").read_text().splitlines()[0].split(",")
    assert {"success_rate_lo", "distance_hi", "told_apart", "target_inside"} <= set(header)
