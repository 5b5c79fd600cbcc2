"""The baseline registry: built-ins, duplicates, unknown names, entry-point plug-ins."""

from __future__ import annotations

import importlib.metadata
import sys
import textwrap

import pytest
from stable_baselines3.common.env_util import make_vec_env

from pgbaselines import BaselinePPO
from pgbaselines.baselines import Baseline, available_baselines, make_baseline, register_baseline
from pgbaselines.baselines import registry as registry_module
from pgbaselines.core.config_tools import ConfigError


def test_builtin_vpi_is_discovered():
    assert "vpi" in available_baselines()
    assert make_baseline("vpi").name == "vpi"


def test_duplicate_name_raises():
    @register_baseline("dup-test")
    class First(Baseline):
        pass

    with pytest.raises(ValueError, match="already registered"):

        @register_baseline("dup-test")
        class Second(Baseline):
            pass


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"unknown baseline 'nope'; known baselines: .*vpi"):
        make_baseline("nope")


def test_unknown_config_key_names_the_valid_ones():
    with pytest.raises(ConfigError, match=r"unknown key 'baseline.vpi.foo'"):
        make_baseline("vpi", {"foo": 1})


def test_entry_point_plugin_is_registered_and_trains(tmp_path, monkeypatch):
    """An out-of-tree package exposing a Baseline through the `pgbaselines.baselines` group."""
    module = tmp_path / "ext_baseline_pkg.py"
    module.write_text(
        textwrap.dedent(
            """
            from dataclasses import dataclass
            from pgbaselines.baselines import Baseline

            @dataclass(frozen=True)
            class HalfConfig:
                factor: float = 0.5

            class HalfAdvantage(Baseline):
                summary = "external test plug-in: scales the critic's advantage"
                Config = HalfConfig

                def advantages(self, rollout):
                    return rollout.critic_advantages * self.config.factor
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    entry = importlib.metadata.EntryPoint(
        name="half", value="ext_baseline_pkg:HalfAdvantage", group=registry_module.ENTRY_POINT_GROUP
    )
    monkeypatch.setattr(registry_module, "entry_points", lambda group: [entry] if group == entry.group else [])
    monkeypatch.setattr(registry_module, "_discovered", False)
    monkeypatch.setattr(registry_module, "_REGISTRY", dict(registry_module._REGISTRY))
    try:
        assert "half" in available_baselines()
        env = make_vec_env("Pendulum-v1", n_envs=1, seed=0)
        model = BaselinePPO("MlpPolicy", env, baseline="half", baseline_kwargs={"factor": 0.25},
                            n_steps=32, batch_size=16, n_epochs=1, device="cpu", seed=0)
        model.learn(32)
        assert model.baseline.config.factor == 0.25
        assert "advantage/mean" in model.last_iteration_metrics
    finally:
        sys.modules.pop("ext_baseline_pkg", None)
