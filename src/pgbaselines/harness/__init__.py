"""The PPO harness: stable-baselines3's PPO with the baseline as a plug-in (``ppo``), the
per-iteration metrics it records (``metrics``) and observation normalisation (``obs_norm``).

``BaselinePPO`` is imported lazily so that importing a light submodule does not load SB3.
"""

from __future__ import annotations

from typing import Any

__all__ = ["BaselinePPO"]


def __getattr__(name: str) -> Any:
    if name == "BaselinePPO":
        from pgbaselines.harness.ppo import BaselinePPO

        return BaselinePPO
    raise AttributeError(f"module 'pgbaselines.harness' has no attribute {name!r}")
