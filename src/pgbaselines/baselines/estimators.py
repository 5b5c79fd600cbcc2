"""What the estimator-correctness check (``pgbaselines check-estimators``) hands a baseline so it
can put its own gradient estimators under test (``Baseline.estimator_variants``).

The check's problem is one step with a Gaussian policy a ~ N(μ_θ(s), diag σ²) and a closed-form
∇J. A variant is a surrogate whose θ-gradient at θ_old is its per-batch estimate: the harness's
terms (ratio · A plus the baseline's correction) with ratio = 1, no clipping, no normalisation.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch as th


@dataclass
class EstimatorBatch:
    """One batch as float32 tensors: s (N, d_s), a (N, d_a), r (N,), the old policy's μ and σ
    (N, d_a), and Â = r − V̂(s) (N,), the stand-in for the critic's advantage."""

    s: th.Tensor
    a: th.Tensor
    r: th.Tensor
    mu: th.Tensor
    sigma: th.Tensor
    adv: th.Tensor


@dataclass
class PolicyAtTheta:
    """The policy at θ, with graph: μ_θ(s), σ_θ and ratio_i = π_θ(a_i|s_i) / π_old(a_i|s_i)."""

    mu: th.Tensor
    sigma: th.Tensor
    ratio: th.Tensor


Estimator = Callable[[EstimatorBatch, PolicyAtTheta], th.Tensor]  # the surrogate to differentiate


@dataclass
class EstimatorGroup:
    """Estimators sharing one fitted network. ``refit`` (variants fitted on the batch they
    correct) runs once per batch before the heads."""

    heads: dict[str, Estimator]
    refit: Callable[[EstimatorBatch], None] | None = None


@dataclass(frozen=True)
class EstimatorSetting:
    """What a baseline may use to build its variants."""

    fit: EstimatorBatch  # an independent sample for networks fitted once, then frozen
    policy_mean: Callable[[th.Tensor], th.Tensor]  # μ_old(s) of the problem's policy
    obs_dim: int
    act_dim: int
    gamma: float  # discount for networks that bootstrap (every episode is one step long)
    fit_steps: int  # steps of the once-only fit on ``fit``
    same_batch_steps: int  # extra steps of a "same batch" variant on each batch it corrects


@dataclass(frozen=True)
class EstimatorVariants:
    """Named variants built together (lazily: the check builds only the groups it runs).
    ``unbiased_in_theory`` names every head ``build()`` returns, with the textbook verdict."""

    unbiased_in_theory: Mapping[str, bool]
    build: Callable[[], EstimatorGroup]
