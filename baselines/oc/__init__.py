"""The optimal-control (OC) baseline of the paper: RL info → robot model (Table I) → casadi/IPOPT
MPC problem → state-value dataset → fitted V_oc used as the policy-gradient baseline.

Modules: ``models`` (system models), ``selection`` (the paper's two criteria), ``problem`` and
``solve`` (the NLP), ``guess`` (initial guesses), ``dataset``, ``fit``, ``cache``, ``pipeline``
and ``baseline`` (the registered ``oc`` baseline). Importing this package registers ``oc``.
"""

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
