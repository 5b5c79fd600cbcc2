"""``oc-value --closed-loop N``: the MPC flown in the env, its bad inputs, the action map, the
Wilson intervals, the stored result and the report's reading of it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from pgbaselines.baselines.oc.closed_loop import (
    LABELS,
    action_map,
    ceiling_facts,
    check_episodes,
    fly,
    replan_steps,
    stored_ceilings,
    wilson_interval,
)
from pgbaselines.baselines.oc.pipeline import resolve, value_config
from pgbaselines.cli import app
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs import task_spec_of

CAR, QUAD = "pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"
runner = CliRunner()


@pytest.mark.parametrize(("replan", "env_dt", "expected"), [(0.3, 0.1, 3), (0.1, 0.1, 1), (0.3, 0.05, 6),
                                                            (0.1, 0.05, 2), (12.0, 0.1, 120)])
def test_replan_interval_in_env_steps(replan, env_dt, expected):
    assert replan_steps(replan, env_dt, oc_dt=0.3, horizon=40) == expected


@pytest.mark.parametrize(("replan", "message"), [
    (0.15, "whole multiple of the env's step 0.1 s"), (0.0, "positive number"), (-0.3, "positive number"),
    (math.nan, "positive number"), (math.inf, "positive number"), (0.04, "whole multiple"),
    (12.1, "longer than the MPC's plan (40 steps of 0.3 s)"), (True, "positive number")])
def test_bad_replan_intervals_are_refused(replan, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        replan_steps(replan, 0.1, oc_dt=0.3, horizon=40)


@pytest.mark.parametrize("n", [0, -1, 1001, 2.5, True, "3"])
def test_bad_episode_counts_are_refused(n):
    with pytest.raises(ConfigError, match=r"--closed-loop must be a whole number of episodes in \[1, 1000\]"):
        check_episodes(n)


def test_wilson_interval_by_hand():
    # p̂ = 27/30, z = 1.959964: centre (p̂ + z²/2n)/(1 + z²/n), half-width z/(1 + z²/n)·√(p̂(1−p̂)/n + z²/4n²)
    n, p, z = 30, 0.9, 1.959963984540054
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert wilson_interval(27, 30) == pytest.approx((centre - half, centre + half), abs=1e-12)
    assert wilson_interval(30, 30)[1] == pytest.approx(1.0) and wilson_interval(0, 30)[0] == pytest.approx(0.0)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_action_map_inverts_the_envs_linear_action_maps():
    quad = task_spec_of(QUAD)
    _, choice = resolve(quad, value_config({}))
    to_action = action_map(choice, quad)
    d = quad.dynamics
    np.testing.assert_allclose(to_action(np.array([d.thrust_min, d.thrust_max])), [-1.0, 1.0])
    np.testing.assert_allclose(to_action(np.array([8.0, 8.0])), [0.0, 0.0])  # mid of [5, 11] N
    car = task_spec_of(CAR)
    _, choice = resolve(car, value_config({}))
    lim = car.dynamics
    a = action_map(choice, car)(np.array([0.5 * lim.turn_rate_max]))
    v = choice.model.param("v")  # the Dubins speed: the env's commanded speed (a + 1)/2 (v_max − v_min) + v_min
    assert (a[0] + 1.0) * 0.5 * (lim.speed_max - lim.speed_min) + lim.speed_min == pytest.approx(v)
    assert a[1] == pytest.approx(0.5)


def test_flight_reaches_the_goal_and_the_report_reads_the_stored_result(tmp_path):
    cache = tmp_path / "cache"
    result = runner.invoke(app, ["oc-value", CAR, "--closed-loop", "2", "--set", f"cache_dir={cache}",
                                 "--out", str(tmp_path / "out"), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["episodes"] == 2 and data["replan"] == pytest.approx(0.3) and data["replan_steps"] == 3
    assert sum(data["counts"].values()) == 2 and set(data["counts"]) == set(LABELS)
    assert [r["seed"] for r in data["per_episode"]] == [300_000, 300_001]
    assert data["counts"]["goal"] == 2  # the MPC reaches CarNav's goal from its reset states
    assert data["files"][1].endswith("out/closed_loop_pgbaselines_CarNav-v1_n2_replan0.3s.json")
    for path in data["files"]:
        assert json.loads(open(path).read())["rates"] == data["rates"]
    cfg = value_config({"cache_dir": str(cache)})
    assert [d["episodes"] for d in stored_ceilings(task_spec_of(CAR), cfg)] == [2]
    facts = ceiling_facts(task_spec_of(CAR), cfg, CAR)
    assert facts == {"MPC closed-loop ceiling": "goal 2/2 [0.34, 1.00], trap 0/2 [0.00, 0.66], collision 0/2 "
                                                "[0.00, 0.66], timeout 0/2 [0.00, 0.66] (re-plan 0.3 s)"}
    other = ceiling_facts(task_spec_of(CAR), value_config({"cache_dir": str(tmp_path / "empty")}), CAR)
    assert other == {"MPC closed-loop ceiling": f"not computed (`pgbaselines oc-value {CAR} --closed-loop 30`)"}


def test_a_flight_is_a_function_of_its_seeds():
    task = task_spec_of(CAR)
    cfg = value_config({"use_cache": False})
    a, b = (fly(task, cfg, 1, replan=0.6)["per_episode"] for _ in range(2))
    assert a == b and a[0]["steps"] > 0


@pytest.mark.parametrize(("args", "message"), [
    (["--closed-loop", "0"], "--closed-loop must be a whole number of episodes in [1, 1000], got 0"),
    (["--closed-loop", "1001"], "got 1001"),
    (["--closed-loop", "2", "--replan", "0.15"], "--replan must be a whole multiple of the env's step 0.1 s"),
    (["--closed-loop", "2", "--replan", "-1"], "--replan must be a positive number of seconds"),
    (["--closed-loop", "2", "--replan", "nan"], "--replan must be a positive number of seconds"),
    (["--closed-loop", "2", "--replan", "100"], "longer than the MPC's plan"),
    (["--replan", "0.3"], "--replan sets the re-plan interval of --closed-loop N"),
    (["--closed-loop", "2", "--sweep"], "--closed-loop and --sweep are two different runs"),
    (["--closed-loop", "two"], "Invalid value for '--closed-loop'"),
])
def test_bad_closed_loop_input_is_one_line_and_exit_code_2(args, message, tmp_path):
    result = runner.invoke(app, ["oc-value", CAR, *args, "--set", f"cache_dir={tmp_path / 'cache'}",
                                 "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert not any(tmp_path.iterdir())  # nothing written
