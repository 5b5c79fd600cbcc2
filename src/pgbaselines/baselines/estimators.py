"""What the estimator-correctness check (``pgbaselines check-estimators``) asks a baseline class
so it can put its gradient estimators under test (``Baseline.estimator_cases``).

The check's problems are one step long with a linear-Gaussian policy a ~ N(W s + b, diag σ²)
and a ∇J independent of every estimator. A case is a config of the baseline; the check builds
the baseline with it and drives its real hooks, per seed (``setup``, ``callbacks``,
``fit_before_update``, ``advantages``, ``policy_loss``; Stein's and Q-Prop's run their group
with K = 1) and, where the class has a group of its own, through it as the vectorised engine
calls it (``seed_group``), with PPO's ratio at 1 and no advantage normalisation: the
estimate of a batch is −∇_θ ``policy_loss`` at θ_old. Each case is first warmed up on a
separate sample (``warm_config``: its fits there), and every batch then starts from that state,
so the batches' estimates are i.i.d.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class EstimatorSetting:
    """The check's sizes, for a baseline to build its cases from."""

    fit_steps: int  # fitting steps of the warm-up on the separate sample (φ full-batch / Q_w TD steps)
    batch_steps: int  # steps of a "same batch" case on each batch it corrects
    fit_samples: int  # size of the separate sample (a replay buffer must hold it and one batch)
    batch_size: int  # samples per batch


@dataclass(frozen=True)
class EstimatorCase:
    """One config of a baseline under test. ``unbiased`` is its documented status (the check
    fails when a case documented unbiased shows bias); ``status`` says why in a phrase;
    ``warm_config`` is the config of the warm-up fits on the separate sample (None: ``config``);
    ``fits_on_batch``: its ``fit_before_update`` changes its state (a "same batch" fit), so every
    batch restarts from the warm-up state (otherwise the state is loaded once)."""

    name: str
    config: Any
    unbiased: bool
    status: str
    warm_config: Any = None
    fits_on_batch: bool = False
