"""``vpi``: the on-policy value function V^π as baseline — stock PPO (Schulman et al. 2017).

b(s) = V^π(s), A = GAE(γ, λ) of the critic: every hook keeps the base class's default, so
``BaselinePPO`` with ``vpi`` reproduces stable-baselines3's PPO bit for bit.
"""

from __future__ import annotations

from typing import Any

from pgbaselines.baselines.base import Baseline, MemoryRequest
from pgbaselines.baselines.estimators import EstimatorCase, EstimatorSetting
from pgbaselines.baselines.registry import register_baseline


@register_baseline("vpi")
class ValueFunctionBaseline(Baseline):
    summary = "on-policy critic V^π as baseline (stock PPO with GAE)"

    @classmethod
    def memory_per_seed(cls, config: Any, request: MemoryRequest) -> int:
        return 0  # nothing beyond the harness's own critic

    @classmethod
    def estimator_cases(cls, setting: EstimatorSetting) -> list[EstimatorCase]:
        return [EstimatorCase("vpi", cls.Config(), True, "A = the critic's advantage, a state baseline")]
