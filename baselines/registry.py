"""The baseline registry: ``@register_baseline("name")``, built-in discovery, entry points.

Built-in baselines are the modules of this package (one file per baseline) and the
``baseline`` module of each sub-package (``oc/baseline.py``);
out-of-tree packages register through the entry-point group ``pgbaselines.baselines``: an
entry point names a module (imported for its ``@register_baseline`` side effect) or a
``Baseline`` subclass (registered under the entry point's name if it has none).
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Mapping
from importlib.metadata import entry_points
from typing import Any, TypeVar

from pgbaselines.baselines.base import Baseline
from pgbaselines.core.config_tools import ConfigError, build_config

ENTRY_POINT_GROUP = "pgbaselines.baselines"
_NOT_BASELINE_MODULES = {"base", "registry"}

_REGISTRY: dict[str, type[Baseline]] = {}
_discovered = False

B = TypeVar("B", bound=type[Baseline])


class UnknownBaselineError(ConfigError, KeyError):
    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


def register_baseline(name: str) -> Callable[[B], B]:
    """Class decorator: register a ``Baseline`` subclass under ``name`` (unique)."""

    def decorator(cls: B) -> B:
        if not (isinstance(cls, type) and issubclass(cls, Baseline)):
            raise TypeError(f"@register_baseline({name!r}) must decorate a Baseline subclass, got {cls!r}")
        existing = _REGISTRY.get(name)
        if existing is not None and existing is not cls:
            raise ValueError(
                f"baseline name {name!r} is already registered by {existing.__module__}.{existing.__qualname__}"
            )
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return decorator


def _discover() -> None:
    global _discovered
    if _discovered:
        return
    _discovered = True
    package = importlib.import_module("pgbaselines.baselines")
    for info in pkgutil.iter_modules(package.__path__):
        if info.name not in _NOT_BASELINE_MODULES and not info.name.startswith("_"):
            module = f"pgbaselines.baselines.{info.name}"
            importlib.import_module(f"{module}.baseline" if info.ispkg else module)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        obj = ep.load()
        if isinstance(obj, type) and issubclass(obj, Baseline) and obj not in _REGISTRY.values():
            register_baseline(obj.name or ep.name)(obj)


def available_baselines() -> dict[str, type[Baseline]]:
    """Every registered baseline, built-in and from entry points, by name (sorted)."""
    _discover()
    return dict(sorted(_REGISTRY.items()))


def get_baseline_class(name: str) -> type[Baseline]:
    known = available_baselines()
    if name not in known:
        raise UnknownBaselineError(f"unknown baseline {name!r}; known baselines: {', '.join(known)}")
    return known[name]


def make_baseline(name: str, config: Mapping[str, Any] | Any = None) -> Baseline:
    """Instantiate a registered baseline with ``config``: its ``Config`` instance, or a mapping
    its config is built from strictly (unknown keys are errors)."""
    cls = get_baseline_class(name)
    if isinstance(config, cls.Config):
        return cls(config)
    return cls(build_config(cls.Config, config or {}, where=f"baseline.{name}"))
