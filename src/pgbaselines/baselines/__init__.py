"""Policy-gradient baselines, one file each, behind one registry (see ``registry``).

The names below are loaded on first use (PEP 562 ``__getattr__``): the command line imports a
baseline's command-line tools (``oc.commands``) at start-up, and those need neither torch nor the
registry, which would otherwise load before every command."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pgbaselines.baselines.base import (
        Baseline,
        BaselineContext,
        MemoryRequest,
        Minibatch,
        NoConfig,
        PerSeedGroup,
        Rollout,
        SeedGroup,
        SeedPolicies,
        SeedRollouts,
        StackedMinibatch,
        compute_gae,
    )
    from pgbaselines.baselines.registry import (
        available_baselines,
        get_baseline_class,
        make_baseline,
        register_baseline,
    )

__all__ = [
    "Baseline",
    "BaselineContext",
    "MemoryRequest",
    "Minibatch",
    "NoConfig",
    "PerSeedGroup",
    "Rollout",
    "SeedGroup",
    "SeedPolicies",
    "SeedRollouts",
    "StackedMinibatch",
    "available_baselines",
    "compute_gae",
    "get_baseline_class",
    "make_baseline",
    "register_baseline",
]
_REGISTRY_NAMES = {"available_baselines", "get_baseline_class", "make_baseline", "register_baseline"}


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(f"{__name__}.{'registry' if name in _REGISTRY_NAMES else 'base'}")
    return getattr(module, name)
