"""The ``[tuned]`` table of an experiment (the provenance ``pgbaselines tune`` writes into
tuned.toml), checked when the experiment loads: a hand-edited or damaged table is one line
naming the key and the type it needs, not a traceback when the report formats it."""

from __future__ import annotations

import math
from typing import Any

from pgbaselines.core.config_tools import ConfigError

_TEXT = ("source", "tune_dir", "storage", "metric", "pruner")
_COUNTS = ("trials", "iterations")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return (_is_int(value) or isinstance(value, float)) and math.isfinite(value)


def _table(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{where} must be a table, got {type(value).__name__}")
    return value


def check_tuned_table(tuned: Any) -> None:
    """ConfigError naming the first key of ``[tuned]`` that is unknown or of the wrong type."""
    tuned = _table(tuned, "[tuned]")
    known = {*_TEXT, *_COUNTS, "seeds", "pairs", "best", "env_steps_per_study"}
    unknown = sorted(set(tuned) - known)
    if unknown:
        raise ConfigError(f"[tuned]: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(known))}")
    _check_scalars(tuned)
    _check_pairs_and_steps(tuned)
    for env, per_env in _table(tuned.get("best", {}), "[tuned].best").items():
        for baseline, best in _table(per_env, f"[tuned].best.{env!r}").items():
            _check_best(best, f"[tuned].best.{env!r}.{baseline}")


def _check_scalars(tuned: dict[str, Any]) -> None:
    """The text keys, the counts and the seeds of ``[tuned]``."""
    for key in _TEXT:
        if key in tuned and not isinstance(tuned[key], str):
            raise ConfigError(f"[tuned].{key} must be a string, got {tuned[key]!r}")
    for key in _COUNTS:
        if key in tuned and not (_is_int(tuned[key]) and tuned[key] >= 1):
            raise ConfigError(f"[tuned].{key} must be an integer >= 1, got {tuned[key]!r}")
    seeds = tuned.get("seeds", [])
    if not isinstance(seeds, list) or not all(_is_int(s) and s >= 0 for s in seeds):
        raise ConfigError(f"[tuned].seeds must be a list of non-negative integers, got {seeds!r}")


def _check_pairs_and_steps(tuned: dict[str, Any]) -> None:
    """``[tuned].pairs`` (env → baseline name) and ``[tuned].env_steps_per_study`` (env → steps)."""
    for key, value in _table(tuned.get("pairs", {}), "[tuned].pairs").items():
        if not isinstance(value, str):
            raise ConfigError(f"[tuned].pairs.{key} must name a baseline (a string), got {value!r}")
    for env, steps in _table(tuned.get("env_steps_per_study", {}), "[tuned].env_steps_per_study").items():
        if not (_is_int(steps) and steps >= 0):
            raise ConfigError(f"[tuned].env_steps_per_study.{env!r} must be an integer >= 0, got {steps!r}")


def _check_best(best: Any, where: str) -> None:
    """One ``[tuned].best.ENV.BASELINE`` table: its study, trial and values."""
    best = _table(best, where)
    extra = sorted(set(best) - {"study", "trial", "value", "defaults_value"})
    if extra:
        raise ConfigError(f"{where}: unknown key {extra[0]!r}; valid: study, trial, value, defaults_value")
    if not isinstance(best.get("study", ""), str) or not (_is_int(best.get("trial", 0))
                                                          and best.get("trial", 0) >= 0):
        raise ConfigError(f"{where}: study must be a string and trial an integer >= 0")
    for key in ("value", "defaults_value"):
        if key in best and not _is_number(best[key]):
            raise ConfigError(f"{where}.{key} must be a finite number, got {best[key]!r}")
