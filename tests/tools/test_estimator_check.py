"""The estimator-correctness check: its ground truth, its verdicts at a small size, and that it
fails when a known bias is put back (the Stein batch scale, Q-Prop's clip)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch as th

from pgbaselines.baselines.qprop import QPropGroup
from pgbaselines.baselines.stein import SteinGroup
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.tools import estimator_check as ec
from pgbaselines.tools.estimator_problems import K0, PROBLEMS, W0, state_term

SMALL = dict(fit_samples=512, fit_steps=150, batch_steps=10, chunk=100)


def _pathwise(problem, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Monte Carlo ∇J (mean and SE over 20 chunks) from the pathwise gradient of
    r(s, clip(μ_θ(s) + σ_θ ξ)), and J: no closed form and no estimator involved."""
    rng = np.random.default_rng(seed)
    grads, values = [], []
    for _ in range(20):
        s = th.as_tensor(rng.standard_normal((n, 2)))
        xi = th.as_tensor(rng.standard_normal((n, 2)))
        w = th.tensor(W0, requires_grad=True)
        b = th.tensor(problem.bias, requires_grad=True)
        log_std = th.tensor(np.log(problem.sigma), requires_grad=True)
        a = s @ w.T + b + log_std.exp() * xi
        u = a.clamp(-1.0, 1.0) if problem.bounded else a
        r = -th.exp(problem.kappa * s[:, 0]) * ((u - s @ th.as_tensor(K0).T) ** 2).sum(1)
        r = r + state_term(s)
        grads.append(th.cat([g.flatten() for g in th.autograd.grad(r.mean(), [w, b, log_std])]).numpy())
        values.append(float(r.detach().mean()))
    grads = np.array(grads)
    return grads.mean(0), grads.std(0, ddof=1) / np.sqrt(len(grads)), float(np.mean(values))


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_true_gradient_and_value_match_monte_carlo(name):
    problem = PROBLEMS[name]
    mean, se, j_mc = _pathwise(problem, 50_000, seed=1)
    assert np.all(np.abs(mean - problem.true_gradient()) < 5 * se + 1e-9), (mean, problem.true_gradient(), se)
    w, b, log_std = (th.tensor(x, dtype=th.float64) for x in (W0, problem.bias, np.log(problem.sigma)))
    assert abs(float(problem.objective(w, b, log_std)) - j_mc) < 0.05 * abs(j_mc) + 0.1
    rng = np.random.default_rng(2)
    s0 = np.repeat(np.array([[0.5, -1.0]]), 200_000, axis=0)
    r0 = problem.reward(s0, problem.mean(s0) + problem.sigma * rng.standard_normal(s0.shape), rng)
    assert abs(r0.mean() - problem.value(s0[:1])[0]) < 5 * r0.std() / np.sqrt(len(r0))
    if problem.bounded:
        assert problem.outside_share()[0] >= 0.2  # clipping matters


def test_small_check_passes_and_sees_the_documented_biases(tmp_path):
    out = tmp_path / "check.md"
    rows, markdown = ec.check_estimators(
        batches=120, batch_size=32, seed=0, out=out, problems=["clipped"],
        estimators=["V(s) true", "vpi", "stein", "stein-unbiased", "qprop-ones"], **SMALL)
    by = {(r["estimator"], r["form"]): r for r in rows}
    assert set(by) == {("V(s) true", "closed form"), ("vpi", "per-seed"), *(
        (n, f) for n in ("stein", "stein-unbiased", "qprop-ones") for f in ("per-seed", "batched"))}
    assert not any(r["failed"] for r in rows), [(r["estimator"], r["form"], r["max_abs_z"]) for r in rows]
    for form in ("per-seed", "batched"):
        stein = by[("stein", form)]
        assert stein["shows_bias"] and stein["bias_pct"] > 5  # φ and its scale fitted on the batch they correct
        # the two engines' forms compute the same estimates
        assert by[("stein-unbiased", form)]["bias"] == pytest.approx(by[("stein-unbiased", "per-seed")]["bias"],
                                                                     abs=1e-4)
    assert by[("stein-unbiased", "per-seed")]["var_rel"] < 1.0
    assert out.read_text(encoding="utf-8") == markdown
    assert "Passed: no row documented unbiased shows bias." in markdown
    assert markdown.count("| stein | ") == 2 and "bias seen, as documented" in markdown


def test_putting_the_batch_scale_back_into_stein_unbiased_fails(monkeypatch):
    """The control variate s_c φ(s, a) with s_c the std of the batch being corrected (both forms:
    one group, K = 1 per seed)."""
    monkeypatch.setattr(SteinGroup, "output_scale", lambda self, b: b.scale.unsqueeze(1))
    # 16 samples a batch, where this bias is ≈ 10 % of ‖∇J‖ on ``smooth`` with a φ fitted well enough
    rows, markdown = ec.run_estimator_check(batches=1000, batch_size=16, problems=["smooth"],
                                            estimators=["stein-unbiased"], fit_samples=2048, fit_steps=500, chunk=500)
    failed = {r["form"] for r in rows if r["failed"]}
    assert failed == {"per-seed", "batched"}, [(r["form"], r["max_abs_z"], r["z_crit"]) for r in rows]
    assert "FAILED: documented unbiased but biased: stein-unbiased" in markdown


def test_q_props_analytic_term_ignoring_the_clip_fails(monkeypatch):
    """∇_θ Q_w(s, μ_θ) where the env executes clip(μ_θ): no longer the expectation of Ā's term."""

    def unclipped(self, mb):
        eta = th.take_along_dim(self._eta, mb.indices, dim=1)
        analytic = (eta * self.q(mb.observations, mb.mean, frozen=True) / self.config.reward_scale).mean(dim=1)
        return mb.clipped_surrogate - analytic

    monkeypatch.setattr(QPropGroup, "policy_loss", unclipped)
    far = dataclasses.replace(PROBLEMS["clipped"], bias=np.array([1.0, -1.0]))
    monkeypatch.setitem(ec.PROBLEMS, "clipped", far)
    rows, _ = ec.run_estimator_check(batches=150, batch_size=32, problems=["clipped"], estimators=["qprop-ones"],
                                     **SMALL)
    assert {r["form"] for r in rows if r["failed"]} == {"per-seed", "batched"}, [
        (r["form"], r["max_abs_z"], r["z_crit"]) for r in rows]


def test_bad_arguments_are_config_errors():
    with pytest.raises(ConfigError, match="unknown estimator-check estimator 'stein-biased'"):
        ec.run_estimator_check(batches=2, estimators=["stein-biased"])
    with pytest.raises(ConfigError, match="unknown estimator-check problem 'flat'"):
        ec.run_estimator_check(batches=2, problems=["flat"])
    with pytest.raises(ConfigError, match="batches: 1 is not valid"):
        ec.run_estimator_check(batches=1)
