"""What one grid cell (env, baseline) runs with, beyond the experiment-wide settings.

Two layers refine the experiment's ``[ppo]``, ``[ppo_overrides.ENV]`` and ``[baseline.NAME]``:

- ``ppo = {...}`` inside ``[baseline.NAME]``: PPO keys of that baseline entry only (an alias such
  as a sweep variant ``vpi-ppo.learning_rate-0.0001`` is the baseline with another learning rate);
- ``[cell."ENV".NAME]``: baseline keys and an optional ``ppo = {...}`` for one (env, baseline)
  cell only — what ``pgbaselines tune`` writes into ``tuned.toml``, where each cell has its own
  best settings.

Precedence, later wins: PPOConfig defaults ← ``[ppo]`` ← ``[ppo_overrides.ENV]`` ← the
baseline's ``ppo`` ← the cell's ``ppo``; baseline Config defaults ← ``[baseline.NAME]`` ← the
cell's keys. This module merges plain mappings and ``config.py`` builds the configs once merged:
a layer alone is often no valid config (``PPOConfig``'s cross-field checks, such as batch_size ≤
n_steps × n_envs, hold for the merged keys only), so each layer's keys are checked against the typed
fields under the layer's own name (``check_cell_settings``) and the merge is built once.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pgbaselines.run.trial_config import ALIAS_KEY, PPO_KEY

CELL_KEY = "cell"


def cell_settings(experiment: Any, env_id: str, name: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(PPO keys, baseline section) of the cell: the merged mappings, not yet built."""
    section = dict(experiment.baseline.get(name, {}))
    cell = dict(experiment.cell.get(env_id, {}).get(name, {}))
    ppo = {**experiment.ppo, **experiment.ppo_overrides.get(env_id, {}), **section.get(PPO_KEY, {}),
           **cell.pop(PPO_KEY, {})}
    return ppo, {**section, **cell}


def check_cell_tables(cells: Mapping[str, Any], envs: tuple[str, ...], baselines: tuple[str, ...]) -> None:
    """The shape of ``[cell]``: env ids and baseline names of the grid, tables of keys."""
    from pgbaselines.core.config_tools import ConfigError

    for env_id, row in cells.items():
        if env_id not in envs:
            raise ConfigError(f"[cell.{env_id!r}] names an env not in this experiment; valid: {', '.join(envs)}")
        if not isinstance(row, dict):
            raise ConfigError(f"[cell.{env_id!r}] must be a table of baselines, got {row!r}")
        for name, keys in row.items():
            if name not in baselines:
                raise ConfigError(f"[cell.{env_id!r}.{name}] names a baseline not in this experiment; "
                                  f"valid: {', '.join(baselines)}")
            if not isinstance(keys, dict):
                raise ConfigError(f"[cell.{env_id!r}.{name}] must be a table of keys, got {keys!r}")
            if ALIAS_KEY in keys:
                raise ConfigError(f"cell.{env_id}.{name}.{ALIAS_KEY}: a cell cannot change which baseline runs; "
                                  f"give the alias in [baseline.{name}]")


def check_cell_settings(experiment: Any) -> None:
    """Build every cell's PPO and baseline config once, so that a bad key in a baseline's ``ppo``
    or in a ``[cell]`` fails at load time with its own name (not at the first trial)."""
    from pgbaselines.core.config_tools import ConfigError, build_config
    from pgbaselines.run.trial_config import PPOConfig, registered_baseline, without_alias

    for name, section in experiment.baseline.items():
        own = section.get(PPO_KEY, {})
        if not isinstance(own, dict):
            raise ConfigError(f"baseline.{name}.{PPO_KEY} must be a table of PPO keys, got {own!r}")
        if own:
            _check_keys(own, PPOConfig, f"baseline.{name}.{PPO_KEY}")
    for env_id, row in experiment.cell.items():
        for name, keys in row.items():
            own = keys.get(PPO_KEY, {})
            if not isinstance(own, dict):
                raise ConfigError(f"cell.{env_id}.{name}.{PPO_KEY} must be a table of PPO keys, got {own!r}")
            _check_keys(own, PPOConfig, f"cell.{env_id}.{name}.{PPO_KEY}")
            cls = registered_baseline(name, experiment.baseline.get(name, {}))
            _check_keys({k: v for k, v in keys.items() if k != PPO_KEY}, cls.Config, f"cell.{env_id}.{name}")
    for env_id in experiment.envs:
        for name in experiment.baselines:
            ppo, section = cell_settings(experiment, env_id, name)
            build_config(PPOConfig, ppo, where="ppo")
            cls = registered_baseline(name, section)
            build_config(cls.Config, without_alias(section), where=f"baseline.{name}")


def _check_keys(values: Mapping[str, Any], cls: type, where: str) -> None:
    """Unknown keys and bad types named with ``where`` (value ranges are checked merged)."""
    import dataclasses
    import typing

    from pgbaselines.core.config_tools import ConfigError, check_field_value

    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise ConfigError(f"unknown key '{where}.{unknown[0]}'; valid keys: {', '.join(sorted(fields)) or '(none)'}")
    hints = typing.get_type_hints(cls)
    for key, value in values.items():
        check_field_value(f"{where}.{key}", value, hints[key])
