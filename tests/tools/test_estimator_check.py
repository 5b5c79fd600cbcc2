"""The estimator-correctness check: its ground truth, and the verdicts at a small, fixed size."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.tools import estimator_check as ec

UNBIASED = [
    "V(s) true",
    "V(s) fitted",
    "stein fitq unbiased",
    "stein fitq unbiased extra_sample",
    "stein minvar unbiased",
    "stein state_only unbiased",
    "qprop ones separate Q",
]


def test_true_gradient_is_the_gradient_of_the_closed_form_objective():
    w = th.tensor(ec.W0, requires_grad=True)
    b = th.tensor(ec.B0, requires_grad=True)
    log_std = th.tensor(np.log(ec.SIGMA0), requires_grad=True)
    k = th.tensor(ec.K0)
    j = -((w - k) ** 2).sum() - (b**2).sum() - th.exp(2 * log_std).sum() + 2.0  # E c(s) = 2
    grads = th.autograd.grad(j, [w, b, log_std])
    np.testing.assert_allclose(th.cat([g.flatten() for g in grads]).numpy(), ec.true_gradient(), rtol=1e-12)
    # ... and J, V match Monte Carlo averages of the reward
    rng = np.random.default_rng(0)
    s = rng.standard_normal((200_000, 2))
    r = ec.reward(s, s @ ec.W0.T + ec.B0 + ec.SIGMA0 * rng.standard_normal(s.shape))
    assert abs(r.mean() - float(j.detach())) < 4 * r.std() / np.sqrt(len(r))
    s0 = np.repeat(np.array([[0.5, -1.0]]), 100_000, axis=0)
    r0 = ec.reward(s0, s0 @ ec.W0.T + ec.B0 + ec.SIGMA0 * rng.standard_normal(s0.shape))
    assert abs(r0.mean() - ec.true_value(s0[:1])[0]) < 4 * r0.std() / np.sqrt(len(r0))


def test_small_check_verdicts(tmp_path):
    """Seeds 0–3 at this size all give max |z| ≤ 2.3 (critical 2.73) for the unbiased variants and
    |z| > 12 for Stein fitted on the batch it corrects, so the assertions are not flaky."""
    out = tmp_path / "check.md"
    rows, markdown = ec.check_estimators(
        batches=150, batch_size=32, seed=0, out=out, variants=[*UNBIASED, "stein fitq same batch"],
        fit_samples=1024, fit_steps=200, same_batch_steps=25,
    )
    by_name = {r["variant"]: r for r in rows}
    assert set(by_name) == {"none", *UNBIASED, "stein fitq same batch"}
    for name in ["none", *UNBIASED]:
        assert by_name[name]["within_ci"], (name, by_name[name]["max_abs_z"])
        assert by_name[name]["bias_norm"] < by_name[name]["noise_radius"] * 1.5
    same_batch = by_name["stein fitq same batch"]
    assert not same_batch["within_ci"] and same_batch["max_abs_z"] > 6  # the bias Tucker et al. predict
    # baselines reduce variance; the action-dependent ones at least as much as the fitted V they build on
    assert by_name["V(s) true"]["variance_rel"] < 0.3
    assert by_name["stein fitq unbiased"]["variance"] < by_name["V(s) fitted"]["variance"]
    assert by_name["qprop ones separate Q"]["variance"] < by_name["V(s) fitted"]["variance"]
    assert out.read_text(encoding="utf-8") == markdown
    assert markdown.count("\n| ") == len(rows) + 1 and "stein fitq same batch" in markdown.split("detectable bias")[1]


def test_bad_arguments_are_config_errors():
    with pytest.raises(ConfigError, match="unknown estimator-check variant 'stein'"):
        ec.run_estimator_check(batches=2, variants=["stein"])
    with pytest.raises(ConfigError, match="batches: 1 is not valid"):
        ec.run_estimator_check(batches=1)
