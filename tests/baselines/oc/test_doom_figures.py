"""V_oc's doom head, and acceptance figures 6–9 (``doom_figures.py``) on tiny synthetic cases."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pgbaselines.baselines.oc.coverage import Probe
from pgbaselines.baselines.oc.doom import doom_test
from pgbaselines.baselines.oc.doom_figures import (
    MAX_CRASH_ERROR_RATIO,
    advisory_problems,
    approach_states,
    doom_figures,
)
from pgbaselines.baselines.oc.fit import Features, ValueFunction
from pgbaselines.baselines.oc.selection import select_model
from pgbaselines.envs.task_spec import CarLimits

QUAD = ("x", "v_x", "z", "v_z", "psi", "omega")
SPEC = SimpleNamespace(dt=0.3, gamma_step=0.98)


def _flat_network(value: float, n_in: int, obs_size: int, doom=None) -> ValueFunction:
    """A V_oc whose network is ``value`` everywhere (zero weights, output mean ``value``)."""
    feats = Features("oc_state", tuple(range(n_in)), (False,) * n_in, obs_size)
    weights = [np.zeros((2, n_in)), np.zeros(2), np.zeros((1, 2)), np.zeros(1)]
    norm = {"x_mean": np.zeros(n_in), "x_std": np.ones(n_in), "y_mean": np.array(value), "y_std": np.array(1.0)}
    return ValueFunction(feats, (2,), weights, norm, QUAD[:n_in], terminal_head=True, doom=doom)


class _Blind:
    """A stand-in V_oc that is ``value`` at every free state (the doom-blind network)."""

    def __init__(self, value: float = 800.0):
        self.value = value

    def __call__(self, obs):
        return np.full(len(np.atleast_2d(obs)), self.value)

    def of_states(self, states, task=None):
        return np.full(len(np.atleast_2d(states)), self.value)


@pytest.fixture(scope="module")
def quad_doom(quad):
    return doom_test(quad, select_model(quad).model, SPEC)


def test_v_oc_returns_the_crash_value_at_doomed_states(quad, quad_doom):
    vf = _flat_network(800.0, 6, quad.observation_size, quad_doom)
    vf.attach_task(quad)
    ceiling = quad.map_bounds[1][1] - quad.collision_margin
    states = np.array([[-4.0, 0.0, 5.0, 0.0, 0.0, 0.0], [-4.0, 0.0, ceiling - 0.1, 3.0, 0.0, 0.0],
                       [-4.0, 0.0, 5.0, 0.0, 1.39, 10.0]])
    expected = [800.0, -400.0 * 0.98, -400.0 * 0.98]  # one env step to impact: n = 1 OC step
    np.testing.assert_allclose(vf.of_states(states), expected)
    obs = np.zeros((3, quad.observation_size))
    obs[:, :6] = states
    np.testing.assert_allclose(vf(obs), expected)  # the RL path, as PPO calls it
    again = ValueFunction.from_state_dict(vf.state_dict())  # the head survives the cache's round trip
    again.attach_task(quad)
    assert again.doom == quad_doom
    np.testing.assert_allclose(again.of_states(states), expected)
    vf.doom = None
    np.testing.assert_allclose(vf.of_states(states), 800.0)


def _doomed_crash_states(quad, doom):
    moving, _ = approach_states(quad)
    doomed, steps = doom.check(quad, {n: moving[:, i] for i, n in enumerate(quad.state_names)}, oc_state=True)
    return moving[doomed][:20], doom.value(quad, steps[doomed][:20])


def test_doomed_probe_and_crash_consistency_pass_with_the_head_and_fail_without(quad, quad_doom):
    X, y = _doomed_crash_states(quad, quad_doom)
    free_far = np.array([[-4.0, 0.0, 5.0, 0.0, 0.0, 0.0]])
    crash = (np.concatenate([X, free_far]), np.concatenate([y, [-300.0]]))  # one rollout state that can escape
    head = _flat_network(800.0, 6, quad.observation_size, quad_doom)
    head.attach_task(quad)
    good, fails = doom_figures(head, quad, QUAD, quad_doom, 800.0, 400.0, None, crash, None)
    assert not fails
    assert good["doomed_grid_states"] > 0 and good["doom_gap"] > 0.9
    assert good["crash_error_ratio"] == pytest.approx(0.0, abs=1e-9)
    assert good["crash_error_ratio_all"] == pytest.approx(1100.0 / 400.0 / math.sqrt(len(crash[1])))
    bad, fails = doom_figures(_Blind(800.0), quad, QUAD, quad_doom, 800.0, 400.0, None, crash, None)
    assert bad["doom_gap"] == pytest.approx(0.0)
    assert bad["crash_error_ratio"] > MAX_CRASH_ERROR_RATIO
    assert [f.split()[0] for f in fails] == ["doom_gap", "crash_error_ratio"]
    assert math.isnan(bad["speed_gap"])  # the quadrotor model has every velocity of the RL state


def test_return_consistency_is_advisory(quad, quad_doom):
    # two episodes of three steps: the last reward ends each; G_t with γ = 0.5
    obs = np.zeros((6, quad.observation_size))
    obs[:, 0], obs[:, 2] = -4.0, np.linspace(2.0, 4.0, 6)
    probe = Probe(obs, np.array([0.0, 0.0, -400.0, 0.0, 0.0, 1000.0]), np.array([0, 0, 0, 1, 1, 1]))
    np.testing.assert_allclose(probe.returns_to_go(0.5), [-100.0, -200.0, -400.0, 250.0, 500.0, 1000.0])

    class _Returns(_Blind):
        def __init__(self, sign):
            self.sign = sign

        def __call__(self, o):
            return self.sign * probe.returns_to_go(0.5)[: len(o)] if len(o) == 6 else np.zeros(len(o))

    for sign, rho in ((1.0, 1.0), (-1.0, -1.0)):
        figures, fails = doom_figures(_Returns(sign), quad, QUAD, quad_doom, 800.0, 400.0, probe, None, 0.5)
        assert figures["return_rank_corr"] == pytest.approx(rho)
        assert not [f for f in fails if f.startswith("return")]
        assert bool(advisory_problems(figures)) == (rho < 0)


def test_speed_sensitivity_for_a_model_blind_to_speed(car):
    task = dataclasses.replace(car, dynamics=CarLimits(-0.8, 2.0, turn_rate_max=2.0, accel_max=2.0,
                                                       turn_accel_max=4.0))
    model = select_model(task).model
    assert model.name == "dubins3d"
    doom = doom_test(task, model, SPEC)
    blind = _Blind(600.0)
    figures, fails = doom_figures(blind, task, model.state_names, doom, 400.0, 300.0, None, None, None)
    assert figures["omitted_velocities"] == ["v", "omega"]
    assert figures["speed_gap"] == 0.0 and any(f.startswith("speed_gap") for f in fails)
    vf = ValueFunction(Features("oc_state", (0, 1, 2), (False, False, True), task.observation_size), (2,),
                       [np.zeros((2, 4)), np.zeros(2), np.zeros((1, 2)), np.zeros(1)],
                       {"x_mean": np.zeros(4), "x_std": np.ones(4), "y_mean": np.array(600.0),
                        "y_std": np.array(1.0)}, model.state_names, terminal_head=True, doom=doom)
    vf.attach_task(task)
    figures, fails = doom_figures(vf, task, model.state_names, doom, 400.0, 300.0, None, None, None)
    assert not fails
    # at rest 600; moving at the wall the crash value, within a few OC steps of −400
    assert figures["speed_gap"] > (600.0 + 0.9 * 400.0) / 300.0
