"""The baseline registry: ``@register_baseline("name")``, built-in discovery, entry points.

Built-in baselines are the modules of this package (one file per baseline) and the
``baseline`` and ``baseline_*`` modules of each sub-package (``oc/baseline.py`` registers ``oc``,
``oc/baseline_init.py`` ``oc-init``, ``oc/baseline_shaping.py`` ``oc-shaping``);
out-of-tree packages register through the entry-point group ``pgbaselines.baselines``: an
entry point names a module (imported for its ``@register_baseline`` side effect) or a
``Baseline`` subclass (registered under the entry point's name if it has none).

An entry point is code nobody here wrote: one that fails to import, names something that is not
a ``Baseline`` subclass with a dataclass ``Config``, or takes a name already registered is left
out with a warning (the suite and the other baselines keep working), and asking for it by name
gives the one-line error with the reason it was left out.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import pkgutil
import types
import warnings
from collections.abc import Callable, Mapping
from importlib.metadata import entry_points
from typing import Any, TypeVar

from pgbaselines.baselines.base import Baseline
from pgbaselines.core.config_tools import ConfigError, build_config, check_name

ENTRY_POINT_GROUP = "pgbaselines.baselines"
_NOT_BASELINE_MODULES = {"base", "registry"}

_REGISTRY: dict[str, type[Baseline]] = {}
_REJECTED: dict[str, str] = {}  # entry-point name → why it was left out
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
        if not (isinstance(name, str) and name):
            raise TypeError(f"@register_baseline: the name must be a non-empty string, got {name!r}")
        check_name(name, "@register_baseline")  # a baseline's name is a folder of every run: "../x" never is
        if not (isinstance(cls.Config, type) and dataclasses.is_dataclass(cls.Config)):
            raise TypeError(f"baseline {name!r}: Config must be a dataclass (its keys are the experiment's "
                            f"[baseline.{name}] table), got {cls.Config!r}")
        if not isinstance(cls.summary, str):
            raise TypeError(f"baseline {name!r}: summary must be a string, got {cls.summary!r}")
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
            if not info.ispkg:
                importlib.import_module(module)
                continue
            sub = importlib.import_module(module)
            for part in sorted(m.name for m in pkgutil.iter_modules(sub.__path__)):
                if part == "baseline" or part.startswith("baseline_"):
                    importlib.import_module(f"{module}.{part}")
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
            if isinstance(obj, type) and obj not in _REGISTRY.values():
                register_baseline(getattr(obj, "name", "") or ep.name)(obj)
            elif not isinstance(obj, type | types.ModuleType):
                raise TypeError(f"names a {type(obj).__name__}, not a module or a Baseline subclass")
        except Exception as err:  # a broken plug-in loses its baseline, not the suite
            why = " ".join(str(err).split())[:200]
            _REJECTED[ep.name] = f"entry point {ep.name} = {ep.value} not loaded: {type(err).__name__}: {why}"
            warnings.warn(f"{ENTRY_POINT_GROUP}: {_REJECTED[ep.name]}", stacklevel=2)


def available_baselines() -> dict[str, type[Baseline]]:
    """Every registered baseline, built-in and from entry points, by name (sorted)."""
    _discover()
    return dict(sorted(_REGISTRY.items()))


def get_baseline_class(name: str) -> type[Baseline]:
    known = available_baselines()
    if not isinstance(name, str) or name not in known:
        close = difflib.get_close_matches(str(name), list(known), n=3)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        why = f" ({_REJECTED[name]})" if isinstance(name, str) and name in _REJECTED else ""
        raise UnknownBaselineError(f"unknown baseline {name!r}{why}; {hint}known baselines: {', '.join(known)}")
    return known[name]


def rejected_plugins() -> dict[str, str]:
    """Entry points of ``pgbaselines.baselines`` that were left out, by name, with the reason."""
    _discover()
    return dict(sorted(_REJECTED.items()))


def make_baseline(name: str, config: Mapping[str, Any] | Any = None) -> Baseline:
    """Instantiate a registered baseline with ``config``: its ``Config`` instance, or a mapping
    its config is built from strictly (unknown keys are errors)."""
    cls = get_baseline_class(name)
    if isinstance(config, cls.Config):
        return cls(config)
    return cls(build_config(cls.Config, config or {}, where=f"baseline.{name}"))
