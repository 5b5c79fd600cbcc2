"""pgbaselines: policy-gradient baselines compared in one PPO harness on sparse-reward robot tasks.

``BaselinePPO`` is imported lazily so that ``import pgbaselines.envs`` stays light (no torch).
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["BaselinePPO", "__version__"]


def __getattr__(name: str) -> Any:
    if name == "BaselinePPO":
        from pgbaselines.harness.ppo import BaselinePPO

        return BaselinePPO
    raise AttributeError(f"module 'pgbaselines' has no attribute {name!r}")
