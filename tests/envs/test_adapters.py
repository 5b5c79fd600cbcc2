"""The env adapter registry (envs/adapters.py): registration, entry points, the install hint, and
that make_env / make_vec / task_spec_of / check_env_id / env_config_class go through it."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest

import pgbaselines.envs.adapters as adapters_module
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs import check_env_id, env_config_class, make_env, make_vec, task_spec_of
from pgbaselines.envs.adapters import EnvAdapter, adapter_of, adapter_summaries, register_adapter
from pgbaselines.envs.task_spec import Disc, StartRegion, StateComponent, TaskSpec

FAKE_ID = "CartPole-v1"  # a gymnasium id the suite does not own, adapted here for the test


@dataclass(frozen=True)
class FakeConfig:
    max_episode_steps: int = 7  # the TimeLimit


def fake_spec(cfg: FakeConfig) -> TaskSpec:
    return TaskSpec(env_id=FAKE_ID, robot_type="car",
                    state_components=(StateComponent("x", 0, "m"), StateComponent("y", 2, "m")),
                    position_names=("x", "y"), map_bounds=((-5.0, 5.0), (-5.0, 5.0)), obstacles=(),
                    collision_margin=0.1, collision_shape="round", start=StartRegion((0.0, 0.0), (0.1, 0.1)),
                    goal=Disc((4.0, 4.0), 0.5), goal_reward=1.0, collision_reward=0.0, n_rays=0,
                    max_episode_steps=cfg.max_episode_steps, observation_size=4)


class SpecWrapper(gym.Wrapper):
    def __init__(self, env: gym.Env, spec: TaskSpec) -> None:
        super().__init__(env)
        self.task_spec = spec


def fake_build(cfg: FakeConfig) -> gym.Env:
    return SpecWrapper(gym.make(FAKE_ID, max_episode_steps=cfg.max_episode_steps), fake_spec(cfg))


FAKE = EnvAdapter(FAKE_ID, "cart-pole as an adapted env", FakeConfig, fake_build, fake_spec)


@pytest.fixture
def fake_adapter(monkeypatch: pytest.MonkeyPatch) -> EnvAdapter:
    registry = dict(adapters_module.adapters())
    monkeypatch.setattr(adapters_module, "_ADAPTERS", registry)
    register_adapter(FAKE)
    return FAKE


def test_the_suite_entry_points_go_through_a_registered_adapter(fake_adapter: EnvAdapter) -> None:
    assert adapter_of(FAKE_ID) is fake_adapter
    env = make_env(FAKE_ID, {"max_episode_steps": 3})
    assert task_spec_of(env) == fake_spec(FakeConfig(3))  # found on the wrapper, not the unwrapped env
    env.reset(seed=0)
    ends = [env.step(0)[3] for _ in range(3)]
    assert ends == [False, False, True]  # the adapter's config set the TimeLimit
    assert task_spec_of(FAKE_ID) == fake_spec(FakeConfig())
    assert env_config_class(FAKE_ID) is FakeConfig
    venv = make_vec(FAKE_ID, 2, seed=0, config={"max_episode_steps": 3})
    assert venv.reset().shape == (2, 4) and task_spec_of(venv) == fake_spec(FakeConfig(3))
    check_env_id(FAKE_ID)
    assert adapter_summaries()[FAKE_ID] == "cart-pole as an adapted env"


@pytest.mark.parametrize(("config", "kwargs", "match"), [
    ({"max_steps": 3}, {}, "max_steps"),  # unknown key, the valid ones named
    ({"max_episode_steps": "3"}, {}, "max_episode_steps"),  # wrong type
    (None, {"render_mode": "human"}, "not as keywords"),
])
def test_bad_adapter_options_are_one_line_config_errors(fake_adapter: EnvAdapter, config: dict | None,
                                                        kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        make_env(FAKE_ID, config, **kwargs)


def test_an_adapter_without_its_package_is_listed_and_refuses_with_the_install_hint(
        fake_adapter: EnvAdapter) -> None:
    missing = EnvAdapter("Missing-v0", "needs a package", FakeConfig, fake_build, fake_spec,
                         requires=("no_such_package_here",), install_hint="pip install no-such-package")
    register_adapter(missing)
    assert not missing.available
    assert "not installed: pip install no-such-package" in adapter_summaries()["Missing-v0"]
    assert task_spec_of("Missing-v0") is None
    for call in (lambda: make_env("Missing-v0"), lambda: check_env_id("Missing-v0")):
        with pytest.raises(ConfigError, match="pip install no-such-package"):
            call()


def test_an_id_is_registered_once_unless_replaced(fake_adapter: EnvAdapter) -> None:
    other = EnvAdapter(FAKE_ID, "another", FakeConfig, fake_build, fake_spec)
    with pytest.raises(ConfigError, match="already registered"):
        register_adapter(other)
    register_adapter(other, replace=True)
    assert adapter_of(FAKE_ID) is other
    with pytest.raises(TypeError):
        register_adapter("not an adapter")  # type: ignore[arg-type]


class _EntryPoint:
    def __init__(self, name: str, value: str, obj: object) -> None:
        self.name, self.value, self._obj = name, value, obj

    def load(self) -> object:
        if isinstance(self._obj, Exception):
            raise self._obj
        return self._obj


def test_entry_points_add_adapters_and_a_broken_one_only_warns(monkeypatch: pytest.MonkeyPatch) -> None:
    points = [_EntryPoint("good", "plugin:adapters", lambda: [FAKE]),
              _EntryPoint("broken", "plugin:nothing", ImportError("no module named plugin"))]
    monkeypatch.setattr(adapters_module, "_ADAPTERS", {})
    monkeypatch.setattr(adapters_module, "_LOADED", False)
    monkeypatch.setattr(adapters_module, "BUILTIN", ())
    monkeypatch.setattr(adapters_module, "entry_points",
                        lambda group: points if group == adapters_module.ENTRY_POINT_GROUP else [])
    with pytest.warns(UserWarning, match="'broken = plugin:nothing'.*no module named plugin"):
        found = adapters_module.adapters()
    assert found == {FAKE_ID: FAKE}


def test_the_suite_declares_its_pointmaze_adapters_in_the_entry_point_group() -> None:
    import tomllib
    from pathlib import Path

    doc = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    group = doc["project"]["entry-points"][adapters_module.ENTRY_POINT_GROUP]
    assert set(group.values()) == set(adapters_module.BUILTIN)
    ids = set(adapters_module.adapters())
    assert {"PointMaze_UMaze-v3", "PointMaze_Medium-v3"} <= ids
    assert np.all([adapter_of(i).requires for i in ids if i.startswith("PointMaze")])
