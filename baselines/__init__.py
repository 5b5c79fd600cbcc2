"""Policy-gradient baselines, one file each, behind one registry (see ``registry``)."""

from pgbaselines.baselines.base import (
    Baseline,
    BaselineContext,
    Minibatch,
    NoConfig,
    Rollout,
    SeedGroup,
    SeedPolicies,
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
    "Minibatch",
    "NoConfig",
    "Rollout",
    "SeedGroup",
    "SeedPolicies",
    "StackedMinibatch",
    "available_baselines",
    "compute_gae",
    "get_baseline_class",
    "make_baseline",
    "register_baseline",
]
