"""Estimator-correctness check: every baseline's gradient estimator against a closed-form ∇J.

Problem (one step, so Â needs no bootstrapping): s ~ N(0, I₂), a ~ π_θ(·|s) = N(W s + b,
diag σ²), θ = (W, b, log σ), reward r(s, a) = −‖a − K s‖² + c(s) with a large state-dependent
part c(s) = 4 sin(2 s₀) + 2 s₁² + 3 s₀ − s₁ (so baselines matter). With E[s sᵀ] = I,

    J(θ) = −‖W − K‖²_F − ‖b‖² − Σ_j σ_j² + E c(s)
    ∇_W J = −2 (W − K),   ∇_b J = −2 b,   ∇_{log σ_j} J = −2 σ_j²,
    V(s) = E[r | s] = −‖(W − K) s + b‖² − Σ_j σ_j² + c(s).

Each variant's per-batch estimate is the θ-gradient of its surrogate at θ_old (ratio = 1, no
clipping, no normalisation): mean_i[ratio_i · A_i] + its correction term. The state baselines
(none, the true V, a fitted V̂) are the check's own; every registered baseline adds its variants
through ``Baseline.estimator_variants`` (Stein and Q-Prop: their real ``SteinControlVariate`` /
``QPropCritic``, fitting, A = Â − φ or Â − ηĀ, and the reparameterised / analytic terms the harness
puts into the actor loss), with Â = r − V̂(s) standing in for the critic's advantage.
"Separate data" networks (and V̂, least squares on quadratic features) are fitted once on an
independent sample and then frozen, so the batch estimates are i.i.d.; "same batch" networks
restart from that fit and take
``same_batch_steps`` more steps on the batch they then correct (the biased practice Tucker et
al. 2018 point out).

Per variant, over ``batches`` independent batches of ``batch_size``: the bias vector ḡ − ∇J;
its norm with a 95 % bootstrap interval over batches (biased upwards near 0, so it is shown
beside the 95 % radius that ‖ḡ − ∇J‖ stays within for an unbiased estimator of the same
covariance, ḡ − ∇J ~ N(0, Σ/batches)); per-coordinate z_j = bias_j / SE_j with SE_j the
batch-to-batch std / √batches, and the verdict *unbiased within the CI* when max_j |z_j| ≤ the
Bonferroni 95 % critical value for the P coordinates; the variance tr Cov(ĝ) and the SNR
‖ḡ‖² / tr Cov(ĝ), both also relative to no baseline.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Callable, Sequence
from statistics import NormalDist
from typing import Any

import numpy as np
import torch as th

from pgbaselines.baselines import available_baselines
from pgbaselines.baselines.estimators import (
    Estimator,
    EstimatorBatch,
    EstimatorGroup,
    EstimatorSetting,
    EstimatorVariants,
    PolicyAtTheta,
)
from pgbaselines.core.atomic_io import check_folder_target
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.store import atomic_write_text

W0 = np.array([[0.3, -0.2], [0.1, 0.4]])
B0 = np.array([0.2, -0.3])
SIGMA0 = np.array([0.5, 0.7])
K0 = np.array([[1.0, 0.5], [-0.5, 1.0]])


def state_term(s: np.ndarray) -> np.ndarray:
    """c(s) = 4 sin(2 s₀) + 2 s₁² + 3 s₀ − s₁."""
    return 4 * np.sin(2 * s[:, 0]) + 2 * s[:, 1] ** 2 + 3 * s[:, 0] - s[:, 1]


def reward(s: np.ndarray, a: np.ndarray) -> np.ndarray:
    return -((a - s @ K0.T) ** 2).sum(axis=1) + state_term(s)


def true_value(s: np.ndarray) -> np.ndarray:
    return -((s @ (W0 - K0).T + B0) ** 2).sum(axis=1) - (SIGMA0**2).sum() + state_term(s)


def true_gradient() -> np.ndarray:
    """∇J in the order (W row-major, b, log σ)."""
    return np.concatenate([(-2 * (W0 - K0)).ravel(), -2 * B0, -2 * SIGMA0**2])


def _quadratic_features(s: np.ndarray) -> np.ndarray:
    i, j = np.triu_indices(s.shape[1])
    return np.column_stack([np.ones(len(s)), s, s[:, i] * s[:, j]])


Draws = EstimatorBatch  # one batch: s, a, r, the old policy's (μ, σ), Â = r − V̂(s)
Policy = PolicyAtTheta


def _draw(rng: np.random.Generator, n: int, v_hat: Callable[[np.ndarray], np.ndarray]) -> Draws:
    s = rng.standard_normal((n, 2))
    mu = s @ W0.T + B0
    a = mu + SIGMA0 * rng.standard_normal((n, 2))
    r = reward(s, a)
    t = lambda x: th.as_tensor(np.asarray(x, dtype=np.float32))  # noqa: E731
    return Draws(t(s), t(a), t(r), t(mu), t(np.broadcast_to(SIGMA0, mu.shape)), t(r - v_hat(s)))


def _gradient(estimator: Estimator, d: Draws) -> np.ndarray:
    w = th.tensor(W0, dtype=th.float32, requires_grad=True)
    b = th.tensor(B0, dtype=th.float32, requires_grad=True)
    log_std = th.tensor(np.log(SIGMA0), dtype=th.float32, requires_grad=True)
    mu = d.s @ w.T + b
    sigma = log_std.exp().expand_as(mu)
    log_prob = th.distributions.Normal(mu, sigma).log_prob(d.a).sum(-1)
    ratio = th.exp(log_prob - log_prob.detach())
    grads = th.autograd.grad(estimator(d, Policy(mu, sigma, ratio)), [w, b, log_std])
    return th.cat([g.flatten() for g in grads]).double().numpy()


# ---- the variants ------------------------------------------------------------------------------------
STATE_VARIANTS = {"none": True, "V(s) true": True, "V(s) fitted": True}  # the check's own; unbiased in theory


def _state_head(b: Callable[[np.ndarray], np.ndarray]) -> Estimator:
    def estimator(d: Draws, p: Policy) -> th.Tensor:
        base = th.as_tensor(b(d.s.double().numpy()), dtype=th.float32)
        return (p.ratio * (d.r - base)).mean()

    return estimator


def _policy_mean(obs: th.Tensor) -> th.Tensor:
    return obs @ th.tensor(W0.T, dtype=th.float32) + th.tensor(B0, dtype=th.float32)


def baseline_variants(setting: EstimatorSetting) -> list[EstimatorVariants]:
    """Every registered baseline's variants, in registry order."""
    out: list[EstimatorVariants] = []
    for cls in available_baselines().values():
        out += cls.estimator_variants(setting)
    return out


def variant_names() -> dict[str, bool]:
    """Every variant the check knows, with its textbook verdict (unbiased in theory or not)."""
    dummy = _draw(np.random.default_rng(0), 2, lambda s: np.zeros(len(s)))
    setting = EstimatorSetting(dummy, _policy_mean, 2, 2, 0.99, 0, 0)
    names = dict(STATE_VARIANTS)
    for variants in baseline_variants(setting):
        names.update(variants.unbiased_in_theory)
    return names


# ---- statistics --------------------------------------------------------------------------------------
def summarize(name: str, unbiased_in_theory: bool, grads: np.ndarray, truth: np.ndarray, rng: np.random.Generator,
              n_boot: int = 1000) -> dict[str, Any]:
    n, p = grads.shape
    mean = grads.mean(axis=0)
    bias = mean - truth
    se = grads.std(axis=0, ddof=1) / np.sqrt(n)
    z = np.divide(bias, se, out=np.zeros_like(bias), where=se > 0)
    z_crit = NormalDist().inv_cdf(1 - 0.05 / (2 * p))
    boot = np.linalg.norm(grads[rng.integers(0, n, size=(n_boot, n))].mean(axis=1) - truth, axis=1)
    # ‖ḡ − ∇J‖ of an unbiased estimator with this covariance: ḡ − ∇J ~ N(0, Σ/n).
    cov = np.atleast_2d(np.cov(grads, rowvar=False)) / n
    null = rng.multivariate_normal(np.zeros(p), cov, size=n_boot, method="eigh")
    radius = float(np.percentile(np.linalg.norm(null, axis=1), 95))
    variance = float(grads.var(axis=0, ddof=1).sum())
    return {
        "variant": name,
        "unbiased_in_theory": unbiased_in_theory,
        "bias_norm": float(np.linalg.norm(bias)),
        "bias_ci_low": float(np.percentile(boot, 2.5)),
        "bias_ci_high": float(np.percentile(boot, 97.5)),
        "noise_radius": radius,
        "relative_bias": float(np.linalg.norm(bias) / np.linalg.norm(truth)),
        "max_abs_z": float(np.abs(z).max()),
        "z_crit": float(z_crit),
        "within_ci": bool(np.abs(z).max() <= z_crit),
        "bias": bias.tolist(),
        "z": z.tolist(),
        "variance": variance,
        "snr": float(mean @ mean / variance) if variance > 0 else float("nan"),
    }


def run_estimator_check(
    batches: int = 400,
    batch_size: int = 64,
    seed: int = 0,
    variants: Sequence[str] | None = None,
    fit_samples: int = 4096,
    fit_steps: int = 500,
    same_batch_steps: int = 50,
) -> tuple[list[dict[str, Any]], str]:
    """Rows (one dict per variant) and the markdown report. ``fit_steps``: full-batch φ steps /
    minibatch Q_w steps on the separate ``fit_samples`` draws; ``same_batch_steps``: the extra
    steps of the "same batch" variants on each batch. ``none`` is always included (the
    reference of the relative columns)."""
    known = variant_names()
    unknown = sorted(set(variants or ()) - set(known))
    if unknown:
        raise ConfigError(f"unknown estimator-check variant {unknown[0]!r}; choose from {', '.join(known)}")
    for name, value, low in (("batches", batches, 2), ("batch_size", batch_size, 2), ("fit_samples", fit_samples, 2),
                             ("fit_steps", fit_steps, 0), ("same_batch_steps", same_batch_steps, 0)):
        if not isinstance(value, int) or value < low:
            raise ConfigError(f"{name}: {value!r} is not valid; need an integer >= {low}")
    wanted = set(known if variants is None else variants) | {"none"}
    rng = np.random.default_rng(seed)
    threads = th.get_num_threads()
    th.set_num_threads(1)  # tiny tensors: more threads only add overhead (7× slower with 2 here)
    try:
        with th.random.fork_rng(devices=[]):
            th.manual_seed(seed)
            fit_rng = np.random.default_rng([seed, 1])
            v_data = _draw(fit_rng, fit_samples, lambda s: np.zeros(len(s)))
            features = _quadratic_features(v_data.s.double().numpy())
            coef, *_ = np.linalg.lstsq(features, v_data.r.double().numpy(), rcond=None)
            v_hat = lambda s: _quadratic_features(s) @ coef  # noqa: E731
            setting = EstimatorSetting(_draw(fit_rng, fit_samples, v_hat), _policy_mean, 2, 2, 0.99, fit_steps,
                                       same_batch_steps)
            state = EstimatorGroup({"none": _state_head(lambda s: np.zeros(len(s))),
                                    "V(s) true": _state_head(true_value), "V(s) fitted": _state_head(v_hat)})
            groups = [state] + [v.build() for v in baseline_variants(setting) if wanted & set(v.unbiased_in_theory)]
            names = [n for n in known if n in wanted]
            grads = {n: np.empty((batches, true_gradient().size)) for n in names}
            for k in range(batches):
                d = _draw(rng, batch_size, v_hat)
                for group in groups:
                    if group.refit is not None:
                        group.refit(d)
                    for name, estimator in group.heads.items():
                        if name in wanted:
                            grads[name][k] = _gradient(estimator, d)
    finally:
        th.set_num_threads(threads)
    truth = true_gradient()
    rows = [summarize(n, known[n], grads[n], truth, np.random.default_rng([seed, 2])) for n in names]
    ref = rows[0]
    for row in rows:
        row["variance_rel"] = row["variance"] / ref["variance"]
        row["snr_rel"] = row["snr"] / ref["snr"]
    return rows, markdown_report(rows, batches, batch_size, seed)


def markdown_report(rows: Sequence[dict[str, Any]], batches: int, batch_size: int, seed: int) -> str:
    truth = ", ".join(f"{x:.2f}" for x in true_gradient())
    lines = [
        "# Estimator check: one-step linear-Gaussian problem with a closed-form gradient",
        "",
        f"{batches} batches of {batch_size} samples, seed {seed}; ∇J = ({truth}) for (W, b, log σ).",
        "Verdict: max_j |z_j| against the Bonferroni 95 % critical value over the coordinates. The CI of",
        "‖bias‖ is a bootstrap over batches (biased upwards near 0); compare it with the radius that",
        "‖ḡ − ∇J‖ stays within 95 % of the time for an unbiased estimator of the same covariance.",
        "",
        "| variant | unbiased in theory | ‖bias‖ [95 % CI] | 95 % radius if unbiased | rel. bias "
        "| max abs z (crit) | verdict | tr Var | Var / none | SNR / none |",
        "|---|---|---|---:|---:|---|---|---:|---:|---:|",
    ]
    for r in rows:
        verdict = "unbiased within CI" if r["within_ci"] else "**biased**"
        lines.append(
            f"| {r['variant']} | {'yes' if r['unbiased_in_theory'] else 'no'} "
            f"| {r['bias_norm']:.3f} [{r['bias_ci_low']:.3f}, {r['bias_ci_high']:.3f}] | {r['noise_radius']:.3f} "
            f"| {100 * r['relative_bias']:.1f} % | {r['max_abs_z']:.2f} ({r['z_crit']:.2f}) | {verdict} "
            f"| {r['variance']:.3g} | {r['variance_rel']:.3f} | {r['snr_rel']:.2f} |"
        )
    biased = [r for r in rows if not r["within_ci"]]
    lines.append("")
    if biased:
        lines.append("Variants with detectable bias: " + "; ".join(
            f"{r['variant']} (‖bias‖ = {r['bias_norm']:.3f}, {100 * r['relative_bias']:.1f} % of ‖∇J‖)" for r in biased
        ) + ".")
    else:
        lines.append("No variant shows detectable bias at this size.")
    surprising = [r["variant"] for r in rows if r["unbiased_in_theory"] and not r["within_ci"]]
    if surprising:
        lines.append(f"Unexpected (unbiased in theory, flagged here): {', '.join(surprising)}.")
    return "\n".join(lines) + "\n"


MAX_BATCHES = 1_000_000  # batches (and samples per batch) of the check; all are held in memory at once


# The verdict's z uses each coordinate's spread over the batches: from fewer, its heavy tails
# flag unbiased estimators as biased (at 2 batches every variant, plain GAE included, was).
MIN_VERDICT_BATCHES = 30


def check_estimators(
    batches: int = 400, batch_size: int = 64, seed: int = 0, out: str | os.PathLike[str] | None = None, **kwargs: Any
) -> tuple[list[dict[str, Any]], str]:
    """Run the check; write the markdown to ``out`` when given (checked before the run, written
    atomically: a temporary file renamed into place). About 1 min on one core at the defaults."""
    for name, value, low, high in (("--batches", batches, MIN_VERDICT_BATCHES, MAX_BATCHES),
                                   ("--batch-size", batch_size, 2, MAX_BATCHES),
                                   ("--seed", seed, 0, 2**32 - 1)):
        if not low <= value <= high:
            raise ConfigError(f"{name} must lie in [{low}, {high}], got {value}")
    path = None if out is None else pathlib.Path(out)
    if path is not None and path.is_dir():
        raise ConfigError(f"--out {str(path)!r} is a folder; give the path of the markdown file to write")
    if path is not None and not path.parent.is_dir():
        what = "is a file, not a folder" if path.parent.exists() else "does not exist"
        raise ConfigError(f"--out: the folder {str(path.parent)!r} {what}; give a file in an existing folder")
    if path is not None:
        check_folder_target(path.parent, "--out")  # a read-only folder fails now, not after the check's minute
    rows, markdown = run_estimator_check(batches=batches, batch_size=batch_size, seed=seed, **kwargs)
    if path is not None:
        atomic_write_text(path, markdown)
    return rows, markdown


def check_estimators_command(
    batches: int = 400, batch_size: int = 64, seed: int = 0, out: str | os.PathLike[str] | None = None
) -> list[dict[str, Any]]:
    """``pgbaselines check-estimators``: run the check and print the markdown report."""
    rows, markdown = check_estimators(batches=batches, batch_size=batch_size, seed=seed, out=out)
    print(markdown, end="")
    if out is not None:
        print(f"\nwritten to {out}")
    return rows
