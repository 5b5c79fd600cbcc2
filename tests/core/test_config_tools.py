"""Strict config building (core/config_tools.py): every way a table can be wrong is one
``ConfigError`` naming the key."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from pgbaselines.core.config_tools import ConfigError, build_config, check_name


@dataclass(frozen=True)
class Plan:
    name: str
    experiment: str
    seeds: tuple[int, ...] = field(default=(0,))
    episodes: int = 10


@pytest.mark.parametrize(("values", "message"), [
    ({}, "plan: missing required key(s) plan.name, plan.experiment"),
    ({"name": "x"}, "plan: missing required key(s) plan.experiment"),
    ({"name": "x", "experiment": "e", "episodez": 3}, "unknown key 'plan.episodez'; valid keys: episodes, "
                                                      "experiment, name, seeds"),
    ({"name": "x", "experiment": "e", "episodes": "many"}, "plan.episodes"),
])
def test_a_bad_table_names_its_key(values, message):
    with pytest.raises(ConfigError) as info:
        build_config(Plan, values, where="plan")
    assert message in str(info.value), str(info.value)


def test_a_complete_table_builds():
    assert build_config(Plan, {"name": "x", "experiment": "e"}) == Plan("x", "e")


@pytest.mark.parametrize("name", ["../x", "a/b", ".hidden", "", "a b", "x" * 101, 5])
def test_names_that_are_not_one_folder_name_are_refused(name):
    with pytest.raises(ConfigError, match="is not a valid name"):
        check_name(name, "baselines")
