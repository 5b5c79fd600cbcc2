"""Model selection by the paper's two criteria, and clear one-line ConfigErrors."""

from __future__ import annotations

import dataclasses

import pytest

from pgbaselines.baselines.oc.selection import select_model
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.task_spec import StateComponent


def test_default_picks(car, quad):
    assert select_model(car).model.name == "dubins3d"
    choice = select_model(quad)
    assert choice.model.name == "planar_quad6d"
    assert choice.obs_indices == tuple(quad.index_of(n) for n in ("x", "v_x", "z", "v_z", "psi", "omega"))
    assert choice.model.param("mass") == pytest.approx(1.25)  # from TaskSpec.extra
    assert select_model(car, "ext_dubins5d").model.state_names == ("x", "y", "theta", "v", "omega")


def test_criterion_1_refusal_names_components(car):
    with pytest.raises(ConfigError, match=r"criterion 1 .*delta") as err:
        select_model(car, "bicycle4d")
    assert "\n" not in str(err.value)


def test_criterion_2_refusal(quad):
    with pytest.raises(ConfigError, match=r"criterion 2 .*x, z"):
        select_model(quad, "rotation6d")


def test_unknown_model_lists_valid(car):
    with pytest.raises(ConfigError, match=r"unknown OC model 'dubins'.*dubins3d.*planar_quad6d"):
        select_model(car, "dubins")
    with pytest.raises(ConfigError, match="not a car model"):
        select_model(car, "planar_quad6d")


def test_no_candidate_passes(car):
    comps = tuple(StateComponent(n, i, "") for i, n in enumerate(("x", "y", "speed")))
    bare = dataclasses.replace(car, state_components=comps)
    with pytest.raises(ConfigError, match="no OC model passes"):
        select_model(bare)


def test_solver_defaults_follow_the_selected_model():
    from pgbaselines.baselines.oc.config import OCConfig, resolve_solver
    from pgbaselines.baselines.oc.pipeline import resolve, value_config
    from pgbaselines.envs import task_spec_of

    cfg, choice = resolve(task_spec_of("pgbaselines/HighwayNav-v1"), value_config({}))
    assert choice.model.name == "kinematic_car3d" and (cfg.oc.dt, cfg.oc.horizon, cfg.oc.retries) == (0.4, 50, 3)
    cfg, choice = resolve(task_spec_of("pgbaselines/CarNav-v1"), value_config({}))
    assert choice.model.name == "dubins3d" and (cfg.oc.dt, cfg.oc.horizon, cfg.oc.retries) == (0.3, 40, 0)
    given = resolve_solver(OCConfig(dt=0.5, retries=1), "kinematic_car3d")
    assert (given.dt, given.horizon, given.retries) == (0.5, 50, 1)  # what the config names wins
