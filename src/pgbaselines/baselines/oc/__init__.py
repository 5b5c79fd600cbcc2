"""The optimal-control (OC) baseline of the paper: RL info → robot model (Table I) → casadi/IPOPT
MPC problem → state-value dataset → fitted V_oc used as the policy-gradient baseline.

Modules: ``models`` (system models), ``selection`` (the paper's two criteria), ``problem`` and
``solve`` (the NLP), ``guess`` (initial guesses), ``dataset``, ``fit``, ``cache``, ``pipeline``
and ``baseline`` (the registered ``oc`` baseline: importing that module registers ``oc``; the
registry's discovery imports it). The names below load on first use (PEP 562), so the command
line's start-up import of ``commands`` does not pay for torch and casadi.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pgbaselines.baselines.oc.baseline import OCBaselineConfig, OptimalControlBaseline
    from pgbaselines.baselines.oc.config import DatasetConfig, FitConfig, OCConfig, ValueConfig
    from pgbaselines.baselines.oc.pipeline import build_value_function, value_config

__all__ = [
    "DatasetConfig",
    "FitConfig",
    "OCBaselineConfig",
    "OCConfig",
    "OptimalControlBaseline",
    "ValueConfig",
    "build_value_function",
    "value_config",
]
_HOMES = {"OCBaselineConfig": "baseline", "OptimalControlBaseline": "baseline", "build_value_function": "pipeline",
          "value_config": "pipeline"}


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES.get(name, 'config')}"), name)
