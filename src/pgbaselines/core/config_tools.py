"""Strict construction of frozen config dataclasses, shared by every layer of the suite.

This lives in ``core``, the floor below ``envs``: every layer imports it, it imports nothing of
ours. Unknown keys and values of the wrong type are errors that name the
key and the valid choices, so that a typo in an experiment file never runs silently.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, TypeVar, get_args, get_origin

from pgbaselines.core.errors import ConfigError as ConfigError

T = TypeVar("T")


def check_field_value(name: str, value: Any, annotation: Any) -> Any:
    """``value`` of field ``name`` checked against (and converted to) its ``annotation``, or ConfigError."""
    origin = get_origin(annotation)
    if annotation is Any:
        return value
    if origin is typing.Literal:
        choices = get_args(annotation)
        if value not in choices:
            raise ConfigError(f"{name}: {value!r} is not valid; choose one of {', '.join(map(repr, choices))}")
        return value
    if origin in (typing.Union, types.UnionType):
        return _check_union(name, value, annotation)
    if origin is tuple:
        return _check_tuple(name, value, annotation)
    for scalar, check in _SCALAR_CHECKS:
        if annotation is scalar:
            return check(name, value)
    if dataclasses.is_dataclass(annotation) and isinstance(value, Mapping):
        return build_config(annotation, value, where=name)
    return value


def _check_union(name: str, value: Any, annotation: Any) -> Any:
    """The first member of the union that takes ``value``, else the first member's error."""
    errors = []
    for arg in get_args(annotation):
        if arg is type(None):
            if value is None:
                return None
            continue
        try:
            return check_field_value(name, value, arg)
        except ConfigError as err:
            errors.append(str(err))
    raise ConfigError(errors[0] if errors else f"{name}: {value!r} is not valid")


def _check_tuple(name: str, value: Any, annotation: Any) -> tuple[Any, ...]:
    """A list as a tuple, each element checked (``tuple[T, ...]``) or of the given length and types."""
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{name}: expected a list, got {value!r}")
    args = get_args(annotation)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(check_field_value(f"{name}[{i}]", v, args[0]) for i, v in enumerate(value))
    if args and len(args) != len(value):
        raise ConfigError(f"{name}: expected {len(args)} values, got {len(value)}")
    return tuple(check_field_value(f"{name}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args, strict=False)))


def _check_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name}: expected a number, got {value!r}")
    if not math.isfinite(float(value)):  # NaN and ±inf are never a setting
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def _check_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name}: expected an integer, got {value!r}")
    return value


def _check_bool(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{name}: expected true or false, got {value!r}")
    return value


def _check_str(name: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{name}: expected a string, got {value!r}")
    return value


# matched by identity: the annotation is the type itself
_SCALAR_CHECKS: tuple[tuple[type, Callable[[str, Any], Any]], ...] = (
    (float, _check_float), (int, _check_int), (bool, _check_bool), (str, _check_str))


def build_config(cls: type[T], values: Mapping[str, Any] | None = None, where: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``values``; unknown keys and bad types raise
    ``ConfigError`` naming the key (prefixed with ``where``) and the valid keys."""
    values = dict(values or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    prefix = f"{where}." if where else ""
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown key {prefix + unknown[0]!r}; valid keys: {', '.join(sorted(fields)) or '(none)'}"
        )
    required = [name for name, f in fields.items() if f.init and f.default is dataclasses.MISSING
                and f.default_factory is dataclasses.MISSING and name not in values]
    if required:  # not Python's "__init__() missing 2 required positional arguments"
        raise ConfigError(f"{where or cls.__name__}: missing required key(s) {', '.join(prefix + k for k in required)}")
    checked = {k: check_field_value(f"{prefix}{k}", v, hints[k]) for k, v in values.items()}
    try:
        return cls(**checked)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where or cls.__name__}: {err}") from None


def config_to_dict(config: Any) -> dict[str, Any]:
    """JSON-friendly dict of a (nested) config dataclass; tuples become lists. A field whose
    ``omit_if`` (``doc_field``) holds for the config and that is at its default is left out."""

    def convert(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: convert(getattr(v, f.name)) for f in dataclasses.fields(v) if not _omitted(v, f)}
        if isinstance(v, tuple | list):
            return [convert(x) for x in v]
        return v

    return convert(config)


def _omitted(config: Any, f: dataclasses.Field) -> bool:
    omit_if = f.metadata.get("omit_if")
    return omit_if is not None and getattr(config, f.name) == f.default and bool(omit_if(config))


def doc_field(default: Any = dataclasses.MISSING, doc: str = "", *, factory: Any = dataclasses.MISSING,
              repr: bool = True, **metadata: Any) -> Any:
    """A dataclass field whose meaning ``doc`` ("meaning [unit]") is kept in its metadata, the one
    place a config key is explained: ``pgbaselines list`` shows it (``describe_fields``). Metadata
    is not part of a config's value, so ``config_to_dict`` and every digest ignore it.
    ``omit_if`` (a predicate on the config): at its default the key is left out of
    ``config_to_dict`` (so of a trial's config.json and digest) whenever the predicate holds — for
    a key added after run folders existed, in the configs whose numbers it cannot change, so
    those folders keep their digests (building the config without the key gives it back)."""
    if not doc.strip():
        raise TypeError("doc_field needs a doc: the key's meaning, with its unit")
    return dataclasses.field(default=default, default_factory=factory, repr=repr,  # type: ignore[call-overload]
                             metadata={"doc": doc.strip(), **metadata})


def describe_fields(cls: type) -> list[tuple[str, str, Any, str]]:
    """(name, type, default, meaning) of each field, for ``pgbaselines list``; the meaning is the
    field's ``metadata["doc"]`` (``doc_field``), "" when it has none."""
    hints = typing.get_type_hints(cls)
    rows = []
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None
        )
        hint = hints[f.name]
        rows.append((f.name, getattr(hint, "__name__", str(hint)), default, str(f.metadata.get("doc", ""))))
    return rows


def parse_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax (numbers, booleans, lists, quoted strings) or a bare string."""
    import tomllib

    from pgbaselines.core.limits import check_value

    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except (ValueError, RecursionError):  # an integer of thousands of digits, nesting thousands deep
        raise ConfigError(f"--set value {text[:40]!r}{'…' if len(text) > 40 else ''} is beyond the size limits; "
                          "give a number, boolean, string or short list") from None
    return check_value(value, f"--set value {text[:40]!r}")


def parse_assignments(assignments: list[str]) -> dict[str, Any]:
    """Flat ``key=value`` assignments (``--set`` of a single config) as a dict."""
    out = {}
    for item in assignments:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value")
        key, value = item.split("=", 1)
        out[key.strip()] = parse_value(value.strip())
    return out



def comma_items(text: str, flag: str) -> list[str]:
    """The items of a comma-separated command-line value (``--seeds 0,1,2``), stripped. An empty
    item (``0,,2``, a trailing comma) is an error rather than skipped: it is a typo or an unset
    shell variable, and silently running fewer cells than were typed hides it."""
    items = [s.strip() for s in text.split(",")]
    if not any(items):
        raise ConfigError(f"{flag}: {text!r} names nothing; give comma-separated values or leave the flag out")
    if "" in items:
        raise ConfigError(f"{flag}: {text!r} has an empty item (item {items.index('') + 1}); "
                          "give comma-separated values with none empty")
    return items


# Experiment names, baseline names and aliases become folder names: one path component of these
# characters, not starting with a dot (no "..", no "/", no absolute paths, no hidden folders).
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.+")


def check_name(name: Any, key: str) -> str:
    """A name that is safe as one folder name, else ``ConfigError`` naming ``key``."""
    if not isinstance(name, str) or not name or name[0] == "." or not set(name) <= _NAME_CHARS or len(name) > 100:
        raise ConfigError(f"{key}: {name!r} is not a valid name; use 1–100 letters, digits, '-', '_', '.', '+' "
                          "(not starting with '.')")
    return name
