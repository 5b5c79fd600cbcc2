"""Estimator-correctness check: every baseline's gradient estimator, through its real hooks,
against a ∇J computed without any estimator (``pgbaselines check-estimators``).

Problems (``estimator_problems``): one step, a linear-Gaussian policy over a 2-D action; ``smooth``
(unbounded actions, constant reward scale), ``clipped`` (actions clipped at ±1, 42 % of them
outside the box; reward scale exp(0.5 s₀)) and ``heavy-tailed`` (clipped, lognormal reward scale
exp(0.6 s₀), Student-t(3) reward noise). Â = r − V̂(s), V̂ = V plus a smooth state-dependent error,
stands in for the critic's advantage. Rows: ``none`` (A = r) and ``V(s) true`` (the closed-form V), the
check's own, then every registered baseline's ``estimator_cases`` through its per-seed hooks
and, where the class has one, its batched ``seed_group`` (``estimator_hooks``), each marked with
its documented status (unbiased / biased by design).

Statistics per row over B independent batches: the bias ḡ − ∇J, its norm as a percentage of
‖∇J‖ with a 95 % interval (parametric bootstrap ḡ + N(0, Σ/B): biased upwards near 0, so it is
shown beside the noise floor, the 95 % radius of ‖ḡ − ∇J‖ for an unbiased estimator of the same
covariance), the per-coordinate z_j = bias_j / SE_j (SE_j = batch-to-batch std / √B), tr Cov(ĝ)
relative to ``vpi``'s on the same problem, and "5σ", the bias (% of ‖∇J‖) that has expected
|z| = 5 on the row's noisiest coordinate, 5 max_j SE_j / ‖∇J‖. A row shows bias when
max_j |z_j| exceeds the Bonferroni critical value for every coordinate of every row documented
unbiased at familywise level 1 % (a clean run fails by chance at most 1 % of the time); the
check fails when a row documented unbiased shows bias.

Batch count: B is set so that "5σ" ≤ 2 % for the rows documented unbiased, that is
B ≥ (5 SE₁ / (0.02 ‖∇J‖))², SE₁ the noisiest coordinate's per-batch std, taken from a pilot run
of the default command.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Sequence
from statistics import NormalDist
from typing import Any

import numpy as np
import torch as th

from pgbaselines.baselines import Baseline, available_baselines
from pgbaselines.baselines.estimators import EstimatorCase, EstimatorSetting
from pgbaselines.core.atomic_io import check_folder_target
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.store import atomic_write_text
from pgbaselines.tools.estimator_hooks import Draws, HookDriver, draw
from pgbaselines.tools.estimator_problems import PROBLEMS, Problem, critic

DEFAULT_BATCHES = 10_000
# rows documented biased only have to show their bias, not to bound it: the first this many batches
BIASED_BATCHES = 1000
# the per-seed hooks compute what the batched group computes (the tests compare them); where a
# class has a batched form, its per-seed rows take the first this many batches (a third of the cost)
PER_SEED_BATCHES = 2000
FAMILY_LEVEL = 0.01  # familywise false-alarm level of the verdicts over the rows documented unbiased
DETECT_Z = 5.0
OWN_ROWS = {"none": "A = r, no baseline", "V(s) true": "the closed-form V(s)"}
FORMS = ("per-seed", "batched")


def registered_cases(setting: EstimatorSetting) -> list[tuple[type[Baseline], EstimatorCase]]:
    """Every registered baseline's cases, in registry order."""
    return [(cls, case) for cls in available_baselines().values() for case in cls.estimator_cases(setting)]


def case_names() -> dict[str, bool]:
    """Every row name the check knows (its own and the baselines' cases) → documented unbiased."""
    names = dict.fromkeys(OWN_ROWS, True)
    names.update({c.name: c.unbiased for _, c in registered_cases(EstimatorSetting(0, 0, 64, 64))})
    return names


def _own_gradients(problem: Problem, batches: Sequence[Draws], baseline: str) -> np.ndarray:
    """Per batch mean_i ∇_θ log π(a_i|s_i) (r_i − b(s_i)) in closed form (W, b, log σ)."""
    out = np.empty((len(batches), 8))
    for k, d in enumerate(batches):
        xi = (d.a - problem.mean(d.s)) / problem.sigma
        weight = d.r - (problem.value(d.s) if baseline == "V(s) true" else 0.0)
        score_mu = xi / problem.sigma
        g_w = np.einsum("n,na,nd->ad", weight, score_mu, d.s) / len(d.r)
        out[k] = np.concatenate([g_w.ravel(), (weight[:, None] * score_mu).mean(0),
                                 (weight[:, None] * (xi**2 - 1)).mean(0)])
    return out


def summarize(grads: np.ndarray, truth: np.ndarray, rng: np.random.Generator, n_boot: int = 2000) -> dict[str, Any]:
    n, p = grads.shape
    norm = float(np.linalg.norm(truth))
    bias = grads.mean(axis=0) - truth
    se = grads.std(axis=0, ddof=1) / np.sqrt(n)
    z = np.divide(bias, se, out=np.zeros_like(bias), where=se > 0)
    cov = np.atleast_2d(np.cov(grads, rowvar=False)) / n
    noise = rng.multivariate_normal(np.zeros(p), cov, size=n_boot, method="eigh")
    boot = np.linalg.norm(bias + noise, axis=1)
    return {
        "bias_pct": 100 * float(np.linalg.norm(bias)) / norm,
        "ci_low_pct": 100 * float(np.percentile(boot, 2.5)) / norm,
        "ci_high_pct": 100 * float(np.percentile(boot, 97.5)) / norm,
        "noise_pct": 100 * float(np.percentile(np.linalg.norm(noise, axis=1), 95)) / norm,
        "max_abs_z": float(np.abs(z).max()),
        "detect_pct": 100 * DETECT_Z * float(se.max()) / norm,
        "variance": float(grads.var(axis=0, ddof=1).sum()),
        "bias": bias.tolist(),
        "z": z.tolist(),
    }


def _problem_rows(problem: Problem, index: int, cases: Sequence[tuple[type[Baseline], EstimatorCase]],
                  own: Sequence[str], forms: Sequence[str], batches: int, batch_size: int, seed: int,
                  fit_samples: int, chunk: int, biased_batches: int, per_seed_batches: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng([seed, index])
    v_hat = critic(problem)
    fit = draw(problem, rng, fit_samples, v_hat)
    pool = draw(problem, rng, batches * batch_size, v_hat)
    split = [pool.part(k * batch_size, (k + 1) * batch_size) for k in range(batches)]
    truth = problem.true_gradient()
    stats_rng = np.random.default_rng([seed, index, 2])
    rows = []

    def add(name: str, form: str, unbiased: bool, status: str, grads: np.ndarray) -> None:
        rows.append({"problem": problem.name, "estimator": name, "form": form, "unbiased": unbiased,
                     "status": status, "batches": len(grads), **summarize(grads, truth, stats_rng)})

    for name in own:
        add(name, "closed form", True, OWN_ROWS[name], _own_gradients(problem, split, name))
    for cls, case in cases:
        driver = HookDriver(cls, case, problem, batch_size, seed)
        driver.warm_up(fit)
        mine = split if case.unbiased else split[:biased_batches]
        grads = driver.batched(mine, chunk) if "batched" in forms else None
        if "per-seed" in forms:  # the per-seed hooks on fewer batches where the batched form has them all
            add(case.name, "per-seed", case.unbiased, case.status,
                driver.per_seed(mine if grads is None else mine[:per_seed_batches]))
        if grads is not None:
            add(case.name, "batched", case.unbiased, case.status, grads)
    ref = next((r for r in rows if r["estimator"] == "vpi" and r["form"] == "per-seed"), None)
    for row in rows:
        row["var_rel"] = row["variance"] / ref["variance"] if ref else float("nan")
    return rows


def run_estimator_check(
    batches: int = DEFAULT_BATCHES,
    batch_size: int = 64,
    seed: int = 0,
    problems: Sequence[str] | None = None,
    estimators: Sequence[str] | None = None,
    forms: Sequence[str] = FORMS,
    fit_samples: int = 4096,
    fit_steps: int = 500,
    batch_steps: int = 10,
    chunk: int = 250,
    biased_batches: int = BIASED_BATCHES,
    per_seed_batches: int = PER_SEED_BATCHES,
) -> tuple[list[dict[str, Any]], str]:
    """Rows (one dict per problem × estimator × form) and the markdown report. ``fit_steps``:
    the warm-up's fitting steps on the separate ``fit_samples`` draws; ``batch_steps``: the
    fitting steps of the cases fitted on the batch they correct; ``chunk``: batches per
    batched group; ``biased_batches``: the batches of the rows documented biased;
    ``per_seed_batches``: those of the per-seed rows of a class with a batched form. ``vpi`` is
    always included (the reference of the variance column)."""
    known = case_names()
    for what, given, choices in (("problem", problems, list(PROBLEMS)), ("estimator", estimators, list(known)),
                                 ("form", forms, list(FORMS))):
        bad = sorted(set(given or ()) - set(choices))
        if bad:
            raise ConfigError(f"unknown estimator-check {what} {bad[0]!r}; choose from {', '.join(choices)}")
    for name, value, low in (("batches", batches, 2), ("batch_size", batch_size, 2), ("fit_samples", fit_samples, 2),
                             ("fit_steps", fit_steps, 0), ("batch_steps", batch_steps, 0), ("chunk", chunk, 1)):
        if not isinstance(value, int) or value < low:
            raise ConfigError(f"{name}: {value!r} is not valid; need an integer >= {low}")
    fit_samples = -(-fit_samples // batch_size) * batch_size  # whole rollout steps of batch_size envs
    wanted = set(known if estimators is None else estimators) | {"vpi"}
    setting = EstimatorSetting(fit_steps, batch_steps, fit_samples, batch_size)
    cases = [(cls, c) for cls, c in registered_cases(setting) if c.name in wanted]
    own = [n for n in OWN_ROWS if n in wanted]
    rows: list[dict[str, Any]] = []
    threads = th.get_num_threads()
    th.set_num_threads(1)  # tiny tensors: more threads only add overhead
    try:
        with th.random.fork_rng(devices=[]):
            th.manual_seed(seed)
            for index, name in enumerate(PROBLEMS):
                if problems is None or name in problems:
                    rows += _problem_rows(PROBLEMS[name], index, cases, own, forms, batches, batch_size, seed,
                                          fit_samples, chunk, min(batches, biased_batches),
                                          min(batches, per_seed_batches))
    finally:
        th.set_num_threads(threads)
    tested = sum(r["unbiased"] for r in rows) * len(rows[0]["z"])
    z_crit = NormalDist().inv_cdf(1 - FAMILY_LEVEL / (2 * max(tested, 1)))
    for row in rows:
        row["z_crit"] = z_crit
        row["shows_bias"] = row["max_abs_z"] > z_crit
        row["failed"] = row["unbiased"] and row["shows_bias"]
    return rows, markdown_report(rows, batches, batch_size, seed, z_crit)


def _verdict(row: dict[str, Any]) -> str:
    if row["unbiased"]:
        return "**FAIL: biased**" if row["shows_bias"] else "ok: no bias seen"
    return "bias seen, as documented" if row["shows_bias"] else "no bias resolved at this size"


def markdown_report(rows: Sequence[dict[str, Any]], batches: int, batch_size: int, seed: int, z_crit: float) -> str:
    lines = [
        "# Estimator check: every baseline's estimator through its hooks, against the true ∇J",
        "",
        f"Up to {batches} independent batches of {batch_size} samples per row (column B: fewer for the rows "
        "documented biased, which only have to show it, and for per-seed rows whose batched form has them all), "
        f"seed {seed}. A row shows bias when "
        f"max |z| > {z_crit:.2f} (Bonferroni over every coordinate of the rows documented unbiased, familywise "
        f"{100 * FAMILY_LEVEL:g} %); the check fails when a row documented unbiased does. Bias is "
        "‖ḡ − ∇J‖ in % of ‖∇J‖ with a 95 % interval (parametric bootstrap, biased upwards near 0: compare the "
        "noise floor, the 95 % radius for an unbiased estimator of the same covariance); 5σ: the bias on the "
        "noisiest coordinate whose expected |z| is 5; Var / vpi: tr Cov(ĝ) over vpi's (per-seed) on the problem.",
    ]
    for problem in dict.fromkeys(r["problem"] for r in rows):
        p = PROBLEMS[problem]
        truth = p.true_gradient()
        lines += [
            "", f"## {problem}: {p.summary}", "",
            f"‖∇J‖ = {np.linalg.norm(truth):.3f}; with a component outside [−1, 1]: "
            f"{100 * p.outside_share()[0]:.0f} % of the actions, {100 * p.outside_share()[1]:.0f} % of the policy "
            "means.", "",
            "| estimator | form | B | documented | bias, % of ‖∇J‖ [95 %] | noise floor | 5σ | max abs z "
            "| Var / vpi | verdict |",
            "|---|---|---:|---|---|---:|---:|---:|---:|---|",
        ]
        for r in (r for r in rows if r["problem"] == problem):
            documented = "unbiased" if r["unbiased"] else "biased by design"
            lines.append(
                f"| {r['estimator']} | {r['form']} | {r['batches']} | {documented} ({r['status']}) "
                f"| {r['bias_pct']:.1f} "
                f"[{r['ci_low_pct']:.1f}, {r['ci_high_pct']:.1f}] | {r['noise_pct']:.1f} | {r['detect_pct']:.1f} "
                f"| {r['max_abs_z']:.1f} | {r['var_rel']:.2f} | {_verdict(r)} |")
    failed = [r for r in rows if r["failed"]]
    lines.append("")
    if failed:
        lines.append("FAILED: documented unbiased but biased: " + "; ".join(
            f"{r['estimator']} ({r['form']}, {r['problem']}: {r['bias_pct']:.1f} %, |z| = {r['max_abs_z']:.1f})"
            for r in failed) + ".")
    else:
        lines.append("Passed: no row documented unbiased shows bias.")
    return "\n".join(lines) + "\n"


MAX_BATCHES = 1_000_000  # batches (and samples per batch) of the check; all are held in memory at once
# The verdict's z uses each coordinate's spread over the batches: from fewer, its heavy tails
# flag unbiased estimators as biased (at 2 batches every variant, plain GAE included, is flagged).
MIN_VERDICT_BATCHES = 30


def check_estimators(
    batches: int = DEFAULT_BATCHES, batch_size: int = 64, seed: int = 0, out: str | os.PathLike[str] | None = None,
    **kwargs: Any,
) -> tuple[list[dict[str, Any]], str]:
    """Run the check; write the markdown to ``out`` when given (checked before the run, written
    atomically: a temporary file renamed into place)."""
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
        check_folder_target(path.parent, "--out")  # a read-only folder fails now, not after the check
    rows, markdown = run_estimator_check(batches=batches, batch_size=batch_size, seed=seed, **kwargs)
    if path is not None:
        atomic_write_text(path, markdown)
    return rows, markdown


def check_estimators_command(
    batches: int = DEFAULT_BATCHES, batch_size: int = 64, seed: int = 0, out: str | os.PathLike[str] | None = None,
    problems: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """``pgbaselines check-estimators``: run the check and print the markdown report (the CLI
    exits 1 when a row documented unbiased shows bias)."""
    rows, markdown = check_estimators(batches=batches, batch_size=batch_size, seed=seed, out=out, problems=problems)
    print(markdown, end="")
    if out is not None:
        print(f"\nwritten to {out}")
    return rows
