"""Tiny tuning experiments on Pendulum-v1 (no TaskSpec needed, a run takes well under a second)."""

from __future__ import annotations

import copy
from typing import Any

import pytest

TINY: dict[str, Any] = {
    "name": "tiny-tune",
    "envs": ["Pendulum-v1"],
    "baselines": ["vpi", "stein"],
    "seeds": [0, 1],
    "iterations": 2,
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "baseline": {"stein": {"phi_steps": 2}},
    "eval": {"every_iterations": 1, "episodes": 2},
    "tune": {
        "trials": 3,
        "seeds": [1000, 1001],
        "iterations": 2,
        "metric": "return_auc",
        "space": {
            "ppo": {"learning_rate": {"low": 1e-4, "high": 1e-3, "log": True}},
            "baseline": {"stein": {"phi_lr": {"low": 1e-4, "high": 1e-2, "log": True}}},
        },
    },
}


@pytest.fixture
def tiny() -> dict[str, Any]:
    """A fresh copy of the tiny tuning experiment, to change per test."""
    return copy.deepcopy(TINY)
