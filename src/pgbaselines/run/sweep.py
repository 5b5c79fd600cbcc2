"""``[sweep]``: one-at-a-time variants of the grid's baselines, run like any baseline.

::

    [sweep]
    "baseline.oc.gae_lambda" = [1.0, 0.95, 0.85]   # a key of one baseline entry of the grid
    "ppo.learning_rate" = [1e-4, 3e-4]              # a PPO key: swept for every baseline of the grid

Each value of each key is one variant: the swept baseline with that one key changed and every
other setting as the experiment gives it (one key at a time, not the product of the keys; list
combined settings as explicit aliases for that). A variant is a named baseline alias,
``<baseline>-<key>-<value>`` (``oc-gae_lambda-0.85``, ``vpi-ppo.learning_rate-0.0001``), that
runs, resumes and is reported like any baseline, right after its base in the grid. The base
baseline stays in the grid as the point at its own setting, so a value equal to it on every env
makes no variant (no trial runs twice).

The run folder keeps the document as written (``[sweep]`` and the unexpanded baselines), and
every reader expands it with the same pure function; ``sweep_points`` tells the report which
variant belongs to which key.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pgbaselines.core.config_tools import ConfigError, build_config, check_name, doc_field
from pgbaselines.run.cells import PPO_KEY
from pgbaselines.run.trial_config import ALIAS_KEY, PPOConfig, registered_baseline, without_alias

SWEEP_KEY = "sweep"  # [sweep]: one-at-a-time variants of the grid's baselines
# An ``Experiment`` of ``pgbaselines.run.config``, which builds experiments (and calls this module
# for a document with [sweep]): passed in, never imported, so the two modules form no circle.
Experiment = Any
BuildExperiment = Callable[[Mapping[str, Any]], Any]

PPO_PREFIX = "ppo."
BASELINE_PREFIX = "baseline."


@dataclass(frozen=True)
class SweepPoint:
    """One value of one swept key for one base baseline; ``name`` is the grid entry that runs it
    (the base itself when the value is its own setting)."""

    key: str = doc_field(doc='the [sweep] key as written: "ppo.<key>" or "baseline.<name>.<key>"')
    base: str = doc_field(doc="the grid's baseline the variant is made of")
    value: Any = doc_field(doc="one value of the key's list")
    name: str = doc_field(doc="the grid entry that runs it: <base>-<key>-<value>, or the base at its own setting")

    @property
    def scope(self) -> str:
        return "ppo" if self.key.startswith(PPO_PREFIX) else "baseline"

    @property
    def field(self) -> str:
        return self.key.rsplit(".", 1)[1]


def value_text(value: Any) -> str:
    """A value as it appears in a variant name: shortest round-trip floats, true/false, lists
    joined by 'x' (``net_arch = [64, 64]`` → ``64x64``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "x".join(value_text(v) for v in value)
    return str(value)


def _canonical(value: Any) -> Any:
    """Comparable form of a setting (resolved configs hold tuples or lists, TOML gives lists)."""
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    return value


def _same(a: Any, b: Any) -> bool:
    """Equal as settings: numbers by value (1 == 1.0), booleans only to booleans, lists elementwise."""
    a, b = _canonical(a), _canonical(b)
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def _parse_key(key: str, base: Experiment) -> tuple[str, list[str]]:
    """(field, swept baselines) of a sweep key; unknown scopes, baselines and fields are errors."""
    if key.startswith(PPO_PREFIX):
        field = key[len(PPO_PREFIX):]
        valid = [f.name for f in dataclasses.fields(PPOConfig)]
        if field not in valid:
            raise ConfigError(f"sweep: unknown key {key!r}; PPO keys: {', '.join(valid)}")
        return field, list(base.baselines)
    if key.startswith(BASELINE_PREFIX) and key.count(".") >= 2:
        name, field = key[len(BASELINE_PREFIX):].rsplit(".", 1)
        if name not in base.baselines:
            raise ConfigError(f"sweep: {key!r} names baseline {name!r}, which is not in this experiment; "
                              f"baselines: {', '.join(base.baselines)}")
        cls = registered_baseline(name, base.baseline.get(name, {}))
        valid = [f.name for f in dataclasses.fields(cls.Config)]
        if field not in valid:
            raise ConfigError(f"sweep: unknown key {key!r}; keys of {name!r}: {', '.join(valid) or '(none)'}")
        return field, [name]
    raise ConfigError(f"sweep: {key!r} is not a sweep key; write \"ppo.<key>\" or \"baseline.<name>.<key>\"")


def _values(key: str, values: Any) -> list[Any]:
    if not isinstance(values, list) or not values:
        raise ConfigError(f"sweep.{key!r} must be a non-empty list of values, got {values!r}")
    for i, v in enumerate(values):
        if any(_same(v, w) for w in values[:i]):
            raise ConfigError(f"sweep.{key!r}: {v!r} is listed twice; each value must appear once")
    return values


def sweep_points(document: Mapping[str, Any], base: Experiment) -> list[SweepPoint]:
    """Every point of the document's ``[sweep]``, in key order then value order (validated).
    ``base`` is the experiment of the document without the sweep."""
    sweep = document.get(SWEEP_KEY, {})
    if not isinstance(sweep, dict):
        raise ConfigError(f"experiment key {SWEEP_KEY!r} must be a table of key = [values], got {sweep!r}")
    if not sweep:
        raise ConfigError(f"[{SWEEP_KEY}] is empty; give \"ppo.<key>\" or \"baseline.<name>.<key>\" = [values]")
    cells = {(t.env_id, t.baseline): t for t in base.trials() if t.seed == base.seeds[0]}
    points = []
    for key, values in sweep.items():
        field, names = _parse_key(key, base)
        for name in names:
            resolved = [getattr(cells[env_id, name].ppo, field) if key.startswith(PPO_PREFIX)
                        else getattr(cells[env_id, name].baseline_config, field) for env_id in base.envs]
            for value in _values(key, values):
                own = all(_same(value, r) for r in resolved)
                # the key as named in the variant: a baseline's own key, or "ppo.<key>" (OC has its own gae_lambda)
                label = field if key.startswith(BASELINE_PREFIX) else key
                variant = name if own else f"{name}-{label}-{value_text(value)}"
                if not own:
                    try:
                        check_name(variant, f"sweep.{key!r}")
                    except ConfigError:
                        raise ConfigError(f"sweep.{key!r}: value {value!r} gives the variant name {variant!r}, which "
                                          "is not a valid folder name (1–100 letters, digits, '-', '_', '.', '+'); "
                                          "give another value or an explicit alias") from None
                points.append(SweepPoint(key, name, value, variant))
    return points


def _variant_section(base: Experiment, point: SweepPoint) -> dict[str, Any]:
    section = dict(base.baseline.get(point.base, {}))
    section.setdefault(ALIAS_KEY, point.base)  # a registered name becomes the target of the alias
    if point.scope == "ppo":
        section[PPO_KEY] = {**section.get(PPO_KEY, {}), point.field: point.value}
    else:
        section[point.field] = point.value
    return section


def _check_point(base: Experiment, point: SweepPoint, section: dict[str, Any]) -> None:
    """Build the variant's configs so a bad value fails naming the sweep key and the value."""
    try:
        if point.scope == "ppo":
            for env_id in base.envs:
                build_config(PPOConfig, {**base.ppo, **base.ppo_overrides.get(env_id, {}), **section[PPO_KEY]},
                             where="ppo")
        else:
            cls = registered_baseline(point.name, section)
            build_config(cls.Config, without_alias(section), where=f"baseline.{point.base}")
    except ConfigError as err:
        raise ConfigError(f"sweep.{point.key!r} value {point.value!r}: {err}") from None


def expand_sweep(document: Mapping[str, Any], points: list[SweepPoint], base: Experiment) -> dict[str, Any]:
    """The document with the variants as aliases after their bases (and without ``[sweep]``)."""
    out = {k: v for k, v in document.items() if k != SWEEP_KEY}
    sections = {k: dict(v) for k, v in base.baseline.items()}
    grid: list[str] = []
    for name in base.baselines:
        grid.append(name)
        for point in points:
            if point.base != name or point.name == name:
                continue
            if point.name in base.baselines or point.name in grid:
                raise ConfigError(f"sweep.{point.key!r}: the variant name {point.name!r} is already a baseline of "
                                  "this experiment; rename that baseline")
            section = _variant_section(base, point)
            _check_point(base, point, section)
            sections[point.name] = section
            grid.append(point.name)
    out["baselines"] = grid
    out["baseline"] = sections
    return out


def without_sweep(document: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in document.items() if k != SWEEP_KEY}


def experiment_with_sweep(document: Mapping[str, Any], build: BuildExperiment) -> Experiment:
    """The experiment of a document with ``[sweep]`` (``build`` makes an experiment of a
    document without one): its grid expanded, its ``raw`` the document as written (resolved),
    so that the run folder re-expands to the same grid."""
    base = build(without_sweep(document))
    points = sweep_points(document, base)
    exp = build(expand_sweep(document, points, base))
    return dataclasses.replace(exp, raw={**base.raw, SWEEP_KEY: dict(document[SWEEP_KEY])})
