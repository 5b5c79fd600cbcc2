"""The claims an experiment sets out to check, and the seeds that may not count: both as data.

An experiment file may declare ``[[claim]]`` tables (what a paper reports, and the rule that
decides whether a run agrees) and ``[[excluded_seeds]]`` tables (seeds used to choose something,
which therefore never enter a verdict or a headline table). The report
(``pgbaselines.report.claims``) computes the verdicts; this module only reads and validates the
tables, so a bad claim fails when the experiment loads, before any trial runs::

    [[claim]]
    id = "quad-vpi-success"           # unique; names the claim in the tables
    kind = "value"                    # value | below | above | greater | best
    env = "pgbaselines/QuadTrap-v1"
    baseline = "vpi"
    metric = "success_rate"           # a name, or a list of names that are summed
    value = 0.13                      # the paper's number (value, below, above)
    source = "Table II"
    text = "PPO w/o OC baseline: success rate 0.13"

Optional keys: ``of`` (where the metric is read: ``final`` — a column of trials.csv, the
default; ``series`` — a progress.csv / eval.csv series averaged over an iteration window;
``baseline_info`` — a figure the trial's baseline recorded in result.json, e.g. an
``oc_acceptance_*`` figure of the V_oc acceptance check), ``minus`` (names
subtracted from ``metric``), ``than`` (the other baseline(s) of ``greater`` / ``best``),
``tolerance`` (the paper's own precision, for numbers read off a curve), ``max_half_width`` (the
width rule of a ``value`` claim: default 0.1 for a rate, required otherwise), and for series
``iterations = [first, last]`` or ``early`` / ``late`` (fractions of the run; both → late − early),
and ``bounds = [low, high]`` (what one seed's value can be, for the anytime-valid intervals of
``run --until-decided`` when the metric's own bounds are not known: ``pgbaselines.report.sequential``).

A ``[sequential]`` table sets the error rate and the equivalence band of those intervals
(``SequentialConfig``)::

    [sequential]
    alpha = 0.05                      # each claim's and comparison's error rate over all looks
    equivalence_band = [0.45, 0.55]   # P(X > Y) inside it: practically equivalent

    [[excluded_seeds]]
    seeds = [0, 1, 2, 3, 4]
    envs = ["pgbaselines/QuadTrap-v1"]   # default: every env
    reason = "the calibration chose QuadTrap's open choices on these vpi seeds"
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pgbaselines.core.config_tools import ConfigError, build_config, doc_field

CLAIM_KEY = "claim"
SEQUENTIAL_KEY = "sequential"
EXCLUDED_KEY = "excluded_seeds"
KINDS = ("value", "below", "above", "greater", "best")
SOURCES = ("final", "series", "baseline_info")
RATE_HALF_WIDTH = 0.1  # default width rule of a value claim on a rate: CI half-width ≤ 0.1


@dataclass(frozen=True)
class Claim:
    """One checkable statement of the paper (see the module docstring). Each field is a key of a
    ``[[claim]]`` table; its ``toml`` metadata is the types the table may give (a name or a list
    of names for a tuple of names), and a field without a default is a required key."""

    id: str = doc_field(doc="unique; names the claim in the tables", toml=str)
    kind: str = doc_field(doc="value | below | above | greater | best (KINDS)", toml=str)
    env: str = doc_field(doc="env id of the claim", toml=str)
    baseline: str = doc_field(doc="the baseline the claim is about", toml=str)
    metric: tuple[str, ...] = doc_field(doc="a metric name, or a list of names that are summed", toml=(str, list))
    source: str = doc_field(doc="where the paper says it (e.g. a table or figure)", toml=str)
    text: str = doc_field(doc="the paper's statement", toml=str)
    of: str = doc_field("final", "where the metric is read: final | series | baseline_info (SOURCES)", toml=str)
    minus: tuple[str, ...] = doc_field((), "metric names subtracted from metric", toml=(str, list))
    than: tuple[str, ...] = doc_field((), "the other baseline(s) of a greater / best claim", toml=(str, list))
    value: float = doc_field(math.nan, "the paper's number (value, below, above claims)", toml=(int, float))
    tolerance: float = doc_field(0.0, "the paper's own precision, for numbers read off a curve (value claims)",
                                 toml=(int, float))
    max_half_width: float = doc_field(math.nan, "the CI half-width below which a value claim is decided; "
                                                f"default {RATE_HALF_WIDTH} for a rate", toml=(int, float))
    iterations: tuple[int, int] | None = doc_field(
        None, "series claims: the window [first, last] of iterations, inclusive", toml=list)
    early: float | None = doc_field(None, "series claims: a fraction of the run's iterations from the start",
                                    toml=(int, float))
    late: float | None = doc_field(None, "series claims: a fraction of the run's iterations up to the end "
                                         "(with early: late − early)", toml=(int, float))
    bounds: tuple[float, float] | None = doc_field(
        None, "[low, high] of one seed's value, for run --until-decided when the metric's bounds are not known "
              "(rates: [0, 1]; returns: from the env's TaskSpec)", toml=list)

    @property
    def is_relation(self) -> bool:
        return self.kind in ("greater", "best")

    @property
    def is_rate(self) -> bool:
        return all(m.endswith("_rate") for m in (*self.metric, *self.minus))


@dataclass(frozen=True)
class ExcludedSeeds:
    """Seeds that chose something (calibration, tuning) and so never count on ``envs``; each field
    is a key of an ``[[excluded_seeds]]`` table (``toml``: the type the table gives)."""

    seeds: tuple[int, ...] = doc_field(doc="the seeds (integers >= 0)", toml=list)
    envs: tuple[str, ...] = doc_field(doc="env ids the seeds do not count on; empty (the default): every env",
                                      toml=list)
    reason: str = doc_field(doc="why these seeds may not count", toml=str)

    def covers(self, env: str, seed: int) -> bool:
        return seed in self.seeds and (not self.envs or env in self.envs)


# the keys of a table and the TOML types each may take, from the fields
_CLAIM_KEYS = {f.name: f.metadata["toml"] for f in dataclasses.fields(Claim)}
_REQUIRED = tuple(f.name for f in dataclasses.fields(Claim) if f.default is dataclasses.MISSING)
_EXCLUDED_KEYS = {f.name: f.metadata["toml"] for f in dataclasses.fields(ExcludedSeeds)}


def excluded_seeds(document: Mapping[str, Any], envs: Sequence[str]) -> tuple[ExcludedSeeds, ...]:
    """The declared ``[[excluded_seeds]]`` and, derived, the tuning seeds a ``[tuned]`` experiment
    (written by ``pgbaselines tune``) records in ``[tuned].seeds``."""
    out = list(parse_excluded(document, envs))
    tuned = document.get("tuned", {})
    seeds = tuned.get("seeds") if isinstance(tuned, dict) else None
    if isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        out.append(ExcludedSeeds(tuple(seeds), (), "the tuning seeds of `pgbaselines tune` ([tuned].seeds)"))
    return tuple(out)


def _names(value: Any, where: str) -> tuple[str, ...]:
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not items or not all(isinstance(v, str) and v for v in items):
        raise ConfigError(f"{where} must be a name or a non-empty list of names, got {value!r}")
    return tuple(items)


def _fraction(value: Any, where: str) -> float:
    if isinstance(value, bool) or not 0 < float(value) <= 0.5:
        raise ConfigError(f"{where} must be a fraction of the run in (0, 0.5], got {value!r}")
    return float(value)


def _check_types(table: Mapping[str, Any], keys: Mapping[str, Any], where: str) -> None:
    for key, value in table.items():
        if key not in keys:
            raise ConfigError(f"{where}: unknown key {key!r}; valid keys: {', '.join(sorted(keys))}")
        expected = keys[key]
        if isinstance(value, bool) or not isinstance(value, expected):
            names = "/".join(t.__name__ for t in (expected if isinstance(expected, tuple) else (expected,)))
            raise ConfigError(f"{where}: {key!r} must be a {names}, got {value!r}")


def parse_claim(table: Any, where: str, envs: Sequence[str], baselines: Sequence[str]) -> Claim:
    """One ``[[claim]]`` table → a ``Claim``; every mistake is a one-line ``ConfigError``."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table, got {table!r}")
    _check_types(table, _CLAIM_KEYS, where)
    missing = [k for k in _REQUIRED if k not in table]
    if missing:
        raise ConfigError(f"{where}: missing key(s) {', '.join(missing)}")
    where = f"{where} ({table['id']!r})"
    kind, of = table["kind"], table.get("of", "final")
    than = _claim_names(table, kind, of, where, envs, baselines)
    _check_relation(table, kind, than, where)
    value = float(table.get("value", math.nan))
    claim_metric = _names(table["metric"], f"{where}: metric")
    minus = _names(table["minus"], f"{where}: minus") if "minus" in table else ()
    tolerance = float(table.get("tolerance", 0.0))
    if tolerance < 0 or (tolerance and kind != "value"):
        raise ConfigError(f"{where}: tolerance must be ≥ 0 and belongs to value claims only, got {tolerance}")
    window = _window(table, of, where)
    if "bounds" in table:
        window["bounds"] = _bounds(table["bounds"], f"{where}: bounds")
    half = float(table.get("max_half_width", math.nan))
    if "max_half_width" in table and (kind != "value" or not half > 0):
        raise ConfigError(f"{where}: max_half_width must be > 0 and belongs to value claims only, got {half}")
    claim = Claim(id=table["id"], kind=kind, env=table["env"], baseline=table["baseline"], metric=claim_metric,
                  source=table["source"], text=table["text"], of=of, minus=minus, than=than, value=value,
                  tolerance=tolerance, max_half_width=half, **window)
    if kind == "value" and math.isnan(half):
        if not claim.is_rate:
            raise ConfigError(f"{where}: a value claim on a metric that is not a rate needs max_half_width "
                              "(the CI half-width below which agreement means something)")
        claim = Claim(**{**claim.__dict__, "max_half_width": RATE_HALF_WIDTH})
    return claim


def _claim_names(table: Mapping[str, Any], kind: str, of: str, where: str, envs: Sequence[str],
                 baselines: Sequence[str]) -> tuple[str, ...]:
    """The claim's ``than`` baselines, its kind, source, env and every baseline it names checked first."""
    if kind not in KINDS:
        raise ConfigError(f"{where}: kind {kind!r} is not one of {', '.join(KINDS)}")
    if of not in SOURCES:
        raise ConfigError(f"{where}: of {of!r} is not one of {', '.join(SOURCES)}")
    if table["env"] not in envs:
        raise ConfigError(f"{where}: env {table['env']!r} is not in this experiment; valid: {', '.join(envs)}")
    than = _names(table["than"], f"{where}: than") if "than" in table else ()
    for name in (table["baseline"], *than):
        if name not in baselines:
            raise ConfigError(f"{where}: baseline {name!r} is not in this experiment; valid: {', '.join(baselines)}")
    return than


def _check_relation(table: Mapping[str, Any], kind: str, than: tuple[str, ...], where: str) -> None:
    """A relation (greater / best) needs ``than`` and no ``value``; any other kind the reverse."""
    relation = kind in ("greater", "best")
    if relation and not than:
        raise ConfigError(f"{where}: a {kind!r} claim needs 'than' (the other baseline(s))")
    if kind == "greater" and len(than) != 1:
        raise ConfigError(f"{where}: a 'greater' claim compares with one baseline, got than = {list(than)}")
    if not relation and than:
        raise ConfigError(f"{where}: 'than' belongs to greater / best claims, not to {kind!r}")
    if relation == ("value" in table):
        problem = "a relation takes no 'value'" if relation else f"a {kind!r} claim needs 'value'"
        raise ConfigError(f"{where}: {problem}")


def _bounds(value: Any, where: str) -> tuple[float, float]:
    numbers = [v for v in value if isinstance(v, int | float) and not isinstance(v, bool)]
    if len(value) != 2 or len(numbers) != 2 or not all(map(math.isfinite, numbers)) or not value[0] < value[1]:
        raise ConfigError(f"{where} must be [low, high], two finite numbers with low < high, got {value!r}")
    return float(value[0]), float(value[1])


@dataclass(frozen=True)
class SequentialConfig:
    """The ``[sequential]`` table: the anytime-valid intervals of ``run --until-decided``."""

    alpha: float = doc_field(0.05, "error rate of each claim's and comparison's confidence sequence, over all "
                                   "looks, in (0, 0.5]")
    equivalence_band: tuple[float, float] = doc_field(
        (0.45, 0.55), "[low, high] around 0.5: a comparison whose P(X > Y) interval lies inside is practically "
                      "equivalent")

    def __post_init__(self) -> None:
        if not 0 < self.alpha <= 0.5:
            raise ValueError(f"alpha must lie in (0, 0.5], got {self.alpha}")
        band = tuple(self.equivalence_band)
        if len(band) != 2 or not 0 <= band[0] < 0.5 < band[1] <= 1:
            raise ValueError(f"equivalence_band must be [low, high], 0 ≤ low < 0.5 < high ≤ 1, got {list(band)}")


def parse_sequential(document: Mapping[str, Any]) -> SequentialConfig:
    """The experiment's ``[sequential]`` table (defaults when absent); a bad key is one ``ConfigError`` line."""
    table = document.get(SEQUENTIAL_KEY, {})
    if not isinstance(table, dict):
        raise ConfigError(f"[{SEQUENTIAL_KEY}] must be a table, got {table!r}")
    return build_config(SequentialConfig, table, where=SEQUENTIAL_KEY)


def _window(table: Mapping[str, Any], of: str, where: str) -> dict[str, Any]:
    keys = [k for k in ("iterations", "early", "late") if k in table]
    if of != "series":
        if keys:
            raise ConfigError(f"{where}: {', '.join(keys)} belong(s) to series claims (of = \"series\")")
        return {}
    if not keys:
        raise ConfigError(f"{where}: a series claim needs iterations = [first, last] or early / late fractions")
    if "iterations" in table:
        if len(keys) > 1:
            raise ConfigError(f"{where}: give either iterations or early / late, not both")
        it = table["iterations"]
        if (len(it) != 2 or not all(isinstance(i, int) and not isinstance(i, bool) for i in it)
                or not 1 <= it[0] <= it[1]):
            raise ConfigError(f"{where}: iterations must be [first, last] with 1 ≤ first ≤ last, got {it!r}")
        return {"iterations": (it[0], it[1])}
    return {k: _fraction(table[k], f"{where}: {k}") for k in ("early", "late") if k in table}


def parse_claims(document: Mapping[str, Any], envs: Sequence[str], baselines: Sequence[str]) -> tuple[Claim, ...]:
    tables = document.get(CLAIM_KEY, [])
    if not isinstance(tables, list):
        raise ConfigError(f"{CLAIM_KEY} must be an array of tables ([[{CLAIM_KEY}]]), got {tables!r}")
    claims = tuple(parse_claim(t, f"[[{CLAIM_KEY}]] #{i + 1}", envs, baselines) for i, t in enumerate(tables))
    ids = [c.id for c in claims]
    dup = next((i for i in ids if ids.count(i) > 1), None)
    if dup is not None:
        raise ConfigError(f"[[{CLAIM_KEY}]]: id {dup!r} is used twice; each claim needs its own id")
    return claims


def parse_excluded(document: Mapping[str, Any], envs: Sequence[str]) -> tuple[ExcludedSeeds, ...]:
    tables = document.get(EXCLUDED_KEY, [])
    if not isinstance(tables, list):
        raise ConfigError(f"{EXCLUDED_KEY} must be an array of tables ([[{EXCLUDED_KEY}]]), got {tables!r}")
    out = []
    for i, table in enumerate(tables):
        where = f"[[{EXCLUDED_KEY}]] #{i + 1}"
        if not isinstance(table, dict):
            raise ConfigError(f"{where} must be a table, got {table!r}")
        _check_types(table, _EXCLUDED_KEYS, where)
        if "seeds" not in table or "reason" not in table or not table["reason"].strip():
            raise ConfigError(f"{where}: needs seeds and a reason (why these seeds may not count)")
        seeds = table["seeds"]
        if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
            raise ConfigError(f"{where}: seeds must be a non-empty list of integers ≥ 0, got {seeds!r}")
        chosen = tuple(table.get("envs", ()))
        outside = [e for e in chosen if e not in envs]
        if outside:
            raise ConfigError(f"{where}: env {outside[0]!r} is not in this experiment; valid: {', '.join(envs)}")
        out.append(ExcludedSeeds(tuple(seeds), chosen, table["reason"].strip()))
    return tuple(out)
