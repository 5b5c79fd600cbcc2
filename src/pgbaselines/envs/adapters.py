"""Env adapters: how the suite runs a gymnasium env it does not own.

An ``EnvAdapter`` tells the suite everything it needs about a third-party env id without any
change to that env: the options the suite may set (a frozen config dataclass, strict: unknown keys
are errors, and recorded in each trial's config), how to build the env from them (``gymnasium.make``
plus standard wrappers: a flattened observation, the suite's outcome flags in ``info``), and the
env's ``TaskSpec`` (the RL info the OC baseline reads). ``make_env``, ``make_vec``, ``task_spec_of``
and ``check_env_id`` of ``pgbaselines.envs`` consult this registry before gymnasium's.

Adapters come from two places, both read once on first use:

- the suite's own (``BUILTIN``: PointMaze from gymnasium-robotics, ``envs/pointmaze.py``);
- the entry-point group ``pgbaselines.env_adapters`` of any installed package. Each entry point
  names an ``EnvAdapter``, an iterable of them, or a callable returning either, e.g. in a
  plug-in's ``pyproject.toml``::

      [project.entry-points."pgbaselines.env_adapters"]
      my_maze = "my_package.suite:adapters"

``register_adapter`` adds one at run time (tests, notebooks). An adapter whose package is not
installed (``requires``) is still listed, with how to install it, and refuses to build.
"""

from __future__ import annotations

import importlib
import importlib.util
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

import gymnasium as gym

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.core.errors import one_line

from .base import coerce_config
from .task_spec import TaskSpec

ENTRY_POINT_GROUP = "pgbaselines.env_adapters"
SUITE_NAMESPACE = "pgbaselines"  # gymnasium namespace of the suite's own envs (envs/__init__.py)
BUILTIN: tuple[str, ...] = ("pgbaselines.envs.pointmaze:ADAPTERS",)


@dataclass(frozen=True)
class EnvAdapter:
    """One third-party env id as the suite runs it.

    ``build(config)`` returns the ready env (observation a flat ``Box``; ``info`` carrying the
    outcome flags of ``pgbaselines.envs.outcomes``); ``spec_of_config(config)`` its TaskSpec, equal
    to the built env's ``task_spec``. ``requires`` lists the import names the env needs (an optional
    extra, installed with ``install_hint``)."""

    env_id: str
    summary: str
    config_class: type
    build: Callable[[Any], gym.Env]
    spec_of_config: Callable[[Any], TaskSpec]
    requires: tuple[str, ...] = ()
    install_hint: str = ""

    @property
    def available(self) -> bool:
        return all(importlib.util.find_spec(name) is not None for name in self.requires)

    def check_available(self) -> None:
        """Raise ``ConfigError`` with the install hint when a required package is missing."""
        if not self.available:
            raise ConfigError(f"{self.env_id} needs {', '.join(self.requires)}, which is not installed; "
                              f"install it with: {self.install_hint or 'pip install ' + ' '.join(self.requires)}")

    def config(self, given: Mapping[str, Any] | Any | None = None) -> Any:
        """The typed config (defaults filled in; unknown keys raise ``ConfigError``)."""
        return coerce_config(self.config_class, given)

    def make(self, config: Mapping[str, Any] | Any | None = None, **kwargs: Any) -> gym.Env:
        if kwargs:
            raise ConfigError(f"{self.env_id}: options go in the config ({', '.join(_field_names(self))}), "
                              f"not as keywords ({', '.join(sorted(kwargs))})")
        self.check_available()
        return self.build(self.config(config))

    def task_spec(self, config: Mapping[str, Any] | Any | None = None) -> TaskSpec:
        """``spec_of_config`` of the typed config; a plug-in's that raises or returns something
        else is one ``ConfigError`` naming the adapter."""
        self.check_available()
        typed = self.config(config)
        try:
            spec = self.spec_of_config(typed)
        except ConfigError:
            raise
        except Exception as err:
            raise ConfigError(f"env adapter {self.env_id!r}: spec_of_config failed: {one_line(err)}") from None
        if not isinstance(spec, TaskSpec):
            raise ConfigError(f"env adapter {self.env_id!r}: spec_of_config must return a TaskSpec, "
                              f"got {type(spec).__name__}")
        return spec


def _field_names(adapter: EnvAdapter) -> list[str]:
    import dataclasses

    return [f.name for f in dataclasses.fields(adapter.config_class)]


_ADAPTERS: dict[str, EnvAdapter] = {}
_LOADED = False


def register_adapter(adapter: EnvAdapter, replace: bool = False) -> None:
    """Add ``adapter``; an id the suite already has (its own env or another adapter) is refused
    unless ``replace``."""
    if not isinstance(adapter, EnvAdapter):
        raise TypeError(f"register_adapter: expected an EnvAdapter, got {type(adapter).__name__}")
    if adapter.env_id.startswith(f"{SUITE_NAMESPACE}/"):  # the suite's own envs are not adapted
        raise ConfigError(f"env adapter {adapter.env_id!r}: the {SUITE_NAMESPACE}/ ids are the suite's own envs; "
                          "give the adapter its own id")
    known = _ADAPTERS.get(adapter.env_id)
    if known is not None and known is not adapter and not replace:
        raise ConfigError(f"env adapter {adapter.env_id!r} is already registered")
    _ADAPTERS[adapter.env_id] = adapter


def _adapters_of(obj: Any) -> Iterable[EnvAdapter]:
    if callable(obj) and not isinstance(obj, EnvAdapter):
        obj = obj()
    if isinstance(obj, EnvAdapter):
        return (obj,)
    items = tuple(obj)
    if not all(isinstance(a, EnvAdapter) for a in items):
        raise TypeError("an entry point must give EnvAdapter objects")
    return items


def _load(target: str) -> Any:
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def _ensure_loaded() -> None:
    global _LOADED
    if _LOADED:
        return
    _LOADED = True
    sources: list[tuple[str, Callable[[], Any]]] = [(t, lambda t=t: _load(t)) for t in BUILTIN]
    sources += [(f"{ep.name} = {ep.value}", ep.load) for ep in entry_points(group=ENTRY_POINT_GROUP)]
    for name, load in sources:
        try:
            found = _adapters_of(load())
        except Exception as err:  # a broken plug-in must not take the suite down
            warnings.warn(f"env adapter entry point {name!r} ({ENTRY_POINT_GROUP}) could not be loaded: "
                          f"{one_line(err)}", stacklevel=2)
            continue
        for adapter in found:  # one refused adapter (an id the suite owns) does not cost the others
            if adapter.env_id in _ADAPTERS and _ADAPTERS[adapter.env_id] == adapter:
                continue  # the suite's own adapters may also be declared as entry points
            try:
                register_adapter(adapter)
            except Exception as err:
                warnings.warn(f"env adapter {adapter.env_id!r} of entry point {name!r} ({ENTRY_POINT_GROUP}) "
                              f"not registered: {one_line(err)}", stacklevel=2)


def adapters() -> dict[str, EnvAdapter]:
    """{env id: adapter} of every registered adapter."""
    _ensure_loaded()
    return dict(_ADAPTERS)


def adapter_of(env_id: str) -> EnvAdapter | None:
    _ensure_loaded()
    return _ADAPTERS.get(env_id)


def adapter_summaries() -> dict[str, str]:
    """{env id: one-line summary} of the adapted envs, for ``pgbaselines list`` (with the install
    hint where the env's package is missing)."""
    return {env_id: a.summary if a.available else f"{a.summary} [not installed: {a.install_hint}]"
            for env_id, a in adapters().items()}
