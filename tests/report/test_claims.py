"""Claims as data: the tables' validation, the three verdicts on hand-made numbers, the power of a
comparison, excluded seeds, and the paper experiment's own claims."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.report.claims import check_claim, check_claims
from pgbaselines.report.load import RunData, TrialData
from pgbaselines.report.power import _poi_of_counts, power_at, seeds_needed
from pgbaselines.report.stats import improvement_probability
from pgbaselines.run.claims import Claim, excluded_seeds, parse_claim, parse_claims
from pgbaselines.run.config import experiment_from_document, load_document, load_experiment, packaged_experiments

CAR, QUAD = "pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"
REPS = 500
ENVS, BASELINES = (CAR, QUAD), ("vpi", "oc", "stein")


def _claim(**keys: Any) -> Claim:
    table = {"id": "c", "kind": "value", "env": CAR, "baseline": "vpi", "metric": "success_rate", "value": 0.5,
             "source": "Table II", "text": "a quote", **keys}
    return parse_claim({k: v for k, v in table.items() if v is not None}, "[[claim]] #1", ENVS, BASELINES)


def _run(claims: list[dict[str, Any]] | None = None, trials: list[TrialData] | None = None,
         excluded: list[dict[str, Any]] | None = None) -> RunData:
    document = {"name": "x", "claim": claims or [], "excluded_seeds": excluded or []}
    return RunData(run_dir=Path("."), document=document, run_info={}, name="x", description="", envs=ENVS,
                   baselines=BASELINES, seeds=tuple(range(10)), planned={}, trials=trials or [],
                   excluded=excluded_seeds(document, ENVS))


def _trials(values: dict[str, list[float]], metric: str = "success_rate", env: str = CAR) -> pd.DataFrame:
    return pd.DataFrame([{"env": env, "baseline": b, "seed": i, metric: v}
                         for b, vs in values.items() for i, v in enumerate(vs)])


# ---- validation ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("keys", "message"), [
    ({"valu": 1.0}, "unknown key 'valu'"),
    ({"value": "0.13"}, "'value' must be a int/float"),
    ({"value": True}, "'value' must be a int/float"),
    ({"kind": "equal"}, "kind 'equal' is not one of value, below, above, greater, best"),
    ({"env": "pgbaselines/HighwayNav-v1"}, "env 'pgbaselines/HighwayNav-v1' is not in this experiment"),
    ({"baseline": "ppo"}, "baseline 'ppo' is not in this experiment"),
    ({"kind": "greater", "value": None}, "a 'greater' claim needs 'than'"),
    ({"kind": "greater", "value": None, "than": ["oc", "stein"]}, "compares with one baseline"),
    ({"kind": "greater", "than": "oc"}, "a relation takes no 'value'"),
    ({"than": "oc"}, "'than' belongs to greater / best claims"),
    ({"kind": "below", "value": None}, "a 'below' claim needs 'value'"),
    ({"metric": "final_return"}, "needs max_half_width"),
    ({"tolerance": -1.0}, "tolerance must be ≥ 0"),
    ({"max_half_width": 0.0}, "max_half_width must be > 0"),
    ({"of": "curves"}, "of 'curves' is not one of final, series, baseline_info"),
    ({"of": "series"}, "a series claim needs iterations"),
    ({"of": "series", "iterations": [10, 5]}, "1 ≤ first ≤ last"),
    ({"of": "series", "iterations": [1, 5], "early": 0.1}, "either iterations or early / late"),
    ({"of": "series", "early": 0.9}, "fraction of the run in (0, 0.5]"),
    ({"early": 0.1}, "belong(s) to series claims"),
    ({"metric": []}, "metric must be a name or a non-empty list of names"),
    ({"source": None}, "missing key(s) source"),
])
def test_a_bad_claim_is_a_one_line_error(keys: dict[str, Any], message: str):
    with pytest.raises(ConfigError, match=re.escape(message)) as err:
        _claim(**keys)
    assert "\n" not in str(err.value)


def test_claims_need_distinct_ids_and_excluded_seeds_a_reason():
    table = {"id": "c", "kind": "value", "env": CAR, "baseline": "vpi", "metric": "success_rate", "value": 0.5,
             "source": "s", "text": "t"}
    with pytest.raises(ConfigError, match="id 'c' is used twice"):
        parse_claims({"claim": [table, table]}, ENVS, BASELINES)
    for bad, message in (({"seeds": [1]}, "needs seeds and a reason"), ({"seeds": [-1], "reason": "r"}, "integers ≥ 0"),
                         ({"seeds": [1], "reason": "r", "envs": ["E"]}, "env 'E' is not in this experiment"),
                         ({"seeds": [1], "reason": "r", "why": 1}, "unknown key 'why'")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            excluded_seeds({"excluded_seeds": [bad]}, ENVS)


def test_the_experiment_validates_its_claims_and_the_cli_exits_2(tmp_path: Path):
    document = {"name": "t", "envs": [CAR], "claim": [{"id": "c", "kind": "value", "env": CAR, "baseline": "vpi",
                                                        "metric": "success_rate", "value": 2, "source": "s",
                                                        "text": "t", "colour": "red"}]}
    with pytest.raises(ConfigError, match="unknown key 'colour'"):
        experiment_from_document(document)
    path = tmp_path / "bad.toml"
    path.write_text('name = "t"\nenvs = ["pgbaselines/CarNav-v1"]\n[[claim]]\nid = "c"\nkind = "value"\n'
                    'env = "pgbaselines/CarNav-v1"\nbaseline = "vpi"\nmetric = "success_rate"\nvalue = "high"\n'
                    'source = "s"\ntext = "t"\n')
    result = CliRunner().invoke(app, ["run", str(path), "--out", str(tmp_path / "run")])
    assert result.exit_code == 2 and "'value' must be a int/float" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "run").exists()


# ---- verdicts ------------------------------------------------------------------------------------
def _check(claim: dict[str, Any], trials: pd.DataFrame, run: RunData | None = None) -> Any:
    run = run or _run([claim])
    (parsed,) = parse_claims({"claim": [claim]}, ENVS, BASELINES)
    return check_claim(run, trials, parsed, reps=REPS)


def _value(**keys: Any) -> dict[str, Any]:
    return {"id": "c", "kind": "value", "env": CAR, "baseline": "vpi", "metric": "success_rate", "value": 0.13,
            "source": "Table II", "text": "t", **keys}


def test_a_value_agrees_only_when_the_interval_is_narrow():
    narrow = _trials({"vpi": [0.10, 0.15, 0.12, 0.14, 0.11, 0.13, 0.16, 0.12, 0.10, 0.15]})
    assert _check(_value(), narrow).verdict == "agrees"
    wide = _trials({"vpi": [0.0, 0.6, 0.0, 0.5, 0.0, 0.0, 0.7, 0.0, 0.0, 0.0]})  # mean 0.18, CI ≈ [0.03, 0.35]
    check = _check(_value(), wide)
    assert check.verdict == "inconclusive" and "exceeds the rule's 0.10" in check.sentence
    assert int(check.decide_at) > 10  # seeds at which the width rule would hold: more than this grid has
    far = _trials({"vpi": [0.8, 0.9, 0.85, 0.9, 0.95, 0.8, 0.9, 0.85, 0.9, 0.9]})
    check = _check(_value(), far)
    assert check.verdict == "disagrees" and "lies below" in check.sentence
    # a tolerance widens the paper's side: 0.8 ± 0.1 meets a CI around 0.88
    assert _check(_value(value=0.8, tolerance=0.1), far).verdict == "agrees"
    # too few seeds: no verdict either way, however narrow
    assert _check(_value(value=0.85), _trials({"vpi": [0.85, 0.85]})).verdict == "inconclusive"


def test_bounds_and_sums_of_metrics():
    rows = pd.DataFrame([{"env": CAR, "baseline": "oc", "seed": i, "collision_rate": c, "timeout_rate": t,
                          "success_rate": 1 - c - t, "trap_rate": 0.0}
                         for i, (c, t) in enumerate([(0.6, 0.0), (0.5, 0.1), (0.7, 0.0), (0.6, 0.05), (0.55, 0.0),
                                                     (0.65, 0.0)])])
    neither = {"id": "n", "kind": "below", "env": CAR, "baseline": "oc", "metric": ["collision_rate", "timeout_rate"],
               "value": 0.11, "source": "Table II (implied)", "text": "t"}
    check = _check(neither, rows)
    assert check.verdict == "disagrees" and check.ours.startswith("0.62 [")  # mean of c + t: 0.625
    check = _check({**neither, "value": 0.9}, rows)
    assert check.verdict == "agrees" and check.decide_at == "6 ✓"
    check = _check({**neither, "value": 0.63}, rows)  # the mean 0.625 lies 0.005 from the bound
    assert check.verdict == "inconclusive" and int(check.decide_at) > 6
    above = {**neither, "kind": "above", "metric": "success_rate", "minus": "trap_rate", "value": 0.0}
    assert _check(above, rows).verdict == "agrees"  # success − trap > 0 on every seed


def test_relations_decide_on_the_probability_of_improvement_not_on_means():
    greater = {"id": "g", "kind": "greater", "env": CAR, "baseline": "oc", "than": "vpi", "metric": "success_rate",
               "source": "Fig. 7", "text": "t"}
    separated = _trials({"oc": [0.9, 1.0, 0.95, 1.0, 0.9, 1.0], "vpi": [0.1, 0.0, 0.2, 0.0, 0.1, 0.05]})
    check = _check(greater, separated)
    assert check.verdict == "agrees" and "P(oc > vpi) = 1.00 [1.00, 1.00]" in check.ours
    assert check.decide_at == "vpi: 3 ✓"  # a complete separation is decided by the smallest grid
    assert _check({**greater, "baseline": "vpi", "than": "oc"}, separated).verdict == "disagrees"
    # oc's mean is higher (0.5 vs 0.33) but P(oc > vpi) = 21/36 with a CI containing 0.5: means do not decide
    mixed = _trials({"oc": [1.0, 1.0, 1.0, 0.0, 0.0, 0.0], "vpi": [0.5, 0.5, 0.5, 0.0, 0.0, 0.5]})
    check = _check(greater, mixed)
    assert check.verdict == "inconclusive" and "P(oc > vpi) = 0.58" in check.ours
    best = {**greater, "kind": "best", "than": ["vpi", "stein"]}
    three = _trials({"oc": [0.9, 1.0, 0.95, 1.0, 0.9, 1.0], "vpi": [0.1, 0.0, 0.2, 0.0, 0.1, 0.05],
                     "stein": [0.9, 1.0, 0.95, 1.0, 0.9, 1.0]})
    assert _check(best, three).verdict == "inconclusive"  # stein ties oc
    assert _check({**best, "than": ["vpi"]}, three).verdict == "agrees"


def test_what_the_run_did_not_record_is_inconclusive():
    check = _check(_value(metric="trap_rate"), _trials({"vpi": [0.1] * 6}))
    assert check.verdict == "inconclusive" and check.ours == "not recorded" and "'trap_rate'" in check.sentence
    check = _check(_value(), _trials({"oc": [0.1] * 6}))
    assert check.verdict == "inconclusive" and "no complete vpi trials" in check.sentence
    info = {"id": "i", "kind": "above", "env": CAR, "baseline": "oc", "of": "baseline_info",
            "metric": "oc_acceptance_obstacle_contrast", "value": 0.0, "source": "Fig. 4", "text": "t"}
    trials = [TrialData(CAR, "oc", s, Path("."), {}, {"baseline_info": {"oc_cache_key": "k"}}, "complete")
              for s in range(3)]
    check = _check(info, pd.DataFrame(), _run([info], trials))
    assert check.verdict == "inconclusive" and "no figure 'oc_acceptance_obstacle_contrast'" in check.sentence
    # once recorded, one V_oc's figure shared by every trial decides (it has no spread over seeds)
    for t in trials:
        t.result = {"baseline_info": {"oc_acceptance_obstacle_contrast": 0.4}}
    check = _check(info, pd.DataFrame(), _run([info], trials))
    assert check.verdict == "agrees" and "the same in all 3 trial(s)" in check.sentence
    trials[0].result = {"baseline_info": {"oc_acceptance_obstacle_contrast": -0.2}}
    assert _check(info, pd.DataFrame(), _run([info], trials)).verdict == "inconclusive"  # 3 different values < 5


def _series_trial(seed: int, rates: list[float], baseline: str = "oc") -> TrialData:
    progress = pd.DataFrame({"iteration": range(1, len(rates) + 1), "rollout/outcome_success_rate": rates})
    return TrialData(QUAD, baseline, seed, Path("."), {}, {}, "complete", progress=progress)


def test_a_rising_rate_is_late_minus_early_per_seed():
    rising = {"id": "r", "kind": "above", "env": QUAD, "baseline": "oc", "of": "series",
              "metric": "rollout/outcome_success_rate", "early": 0.2, "late": 0.2, "value": 0.0, "source": "Table II",
              "text": "t"}
    # 10 iterations: early = iterations 1–2, late = 9–10; seed k rises by 0.5 + 0.01 k
    trials = [_series_trial(k, [0.1] * 2 + [np.nan] * 6 + [0.6 + 0.01 * k] * 2) for k in range(6)]
    check = _check(rising, pd.DataFrame(), _run([rising], trials))
    assert check.verdict == "agrees" and check.ours.startswith("0.53 [")  # mean of 0.5 … 0.55
    assert "first 2 of 10 iterations" in check.ours
    falling = [_series_trial(k, [0.6] * 5 + [0.1 + 0.01 * k] * 5) for k in range(6)]
    assert _check(rising, pd.DataFrame(), _run([rising], falling)).verdict == "disagrees"
    window = {**rising, "kind": "value", "early": None, "late": None, "iterations": [291, 300], "value": 0.5}
    window = {k: v for k, v in window.items() if v is not None}
    check = _check(window, pd.DataFrame(), _run([window], trials))
    assert check.verdict == "inconclusive" and "stops at iteration 10 < 300" in check.sentence


def test_excluded_seeds_never_enter_a_verdict():
    claim = _value(env=QUAD, kind="above", value=0.0, metric="rollout/outcome_success_rate", of="series", early=0.2,
                   late=0.2)
    trials = [_series_trial(k, [0.1] * 5 + [0.9] * 5, baseline="vpi") for k in range(10)]
    run = _run([claim], trials, excluded=[{"seeds": [0, 1, 2, 3, 4], "envs": [QUAD], "reason": "calibration"}])
    for t in trials:
        t.counted = not run.is_excluded(t.env_id, t.seed)
    (check,) = check_claims(run, pd.DataFrame(), reps=REPS)
    assert check.n == "5" and check.verdict == "agrees"
    assert [t.seed for t in run.complete_trials(QUAD, "vpi")] == [5, 6, 7, 8, 9]
    assert len(run.complete_trials(QUAD, "vpi", counted=False)) == 10
    assert not run.is_excluded(CAR, 0)  # only on the env it names
    tuned = excluded_seeds({"tuned": {"seeds": [100, 101]}}, ENVS)  # derived: a tuned experiment's tuning seeds
    assert tuned[0].seeds == (100, 101) and "tuning seeds" in tuned[0].reason


# ---- power ---------------------------------------------------------------------------------------
def test_the_rank_sum_of_counts_is_the_probability_of_improvement():
    rng = np.random.default_rng(3)
    x, y = rng.integers(0, 5, 12).astype(float), rng.integers(0, 5, 12).astype(float)  # many ties
    support = np.unique(np.concatenate([x, y]))
    cx = np.bincount(np.searchsorted(support, x), minlength=len(support)).astype(float)
    cy = np.bincount(np.searchsorted(support, y), minlength=len(support)).astype(float)
    assert float(_poi_of_counts(cx, cy, 12)) == pytest.approx(improvement_probability(x[:, None], y[:, None]))


def test_seeds_for_power():
    assert seeds_needed(np.zeros(10), np.zeros(10)) is None  # equal arms never decide
    assert seeds_needed(np.ones(10), np.zeros(10)) == 3  # separated arms: the smallest grid decides
    rng = np.random.default_rng(0)
    y = rng.normal(0.0, 1.0, 30)
    strong, weak = seeds_needed(rng.normal(1.5, 1.0, 30), y), seeds_needed(rng.normal(0.5, 1.0, 30), y)
    assert strong is not None and weak is not None and strong < weak
    assert power_at(np.ones(5), np.zeros(5), 3) == 1.0
    assert power_at(np.zeros(5), np.zeros(5), 50) == 0.0
    assert seeds_needed(np.array([np.nan]), np.zeros(3)) is None


# ---- the packaged experiments ----------------------------------------------------------------------
def test_the_paper_experiment_declares_its_claims_with_figure_numbers():
    exp = load_experiment("paper")
    claims = parse_claims(exp.raw, exp.envs, exp.baselines)
    assert len(claims) >= 15
    for c in claims:  # the paper has Figs. 1–8 and Tables I–II
        assert re.search(r"\b(Fig\. [1-8]|Table II)\b", c.source), c.source
    by_id = {c.id: c for c in claims}
    assert by_id["quad-oc-return"].source.startswith("Fig. 8")  # the quadrotor reward is Fig. 8, not Fig. 6
    assert by_id["car-oc-best-return"].source.startswith("Fig. 6")  # the comparison figure
    assert by_id["quad-oc-neither"].kind == "below" and by_id["quad-oc-neither"].value == pytest.approx(1 - 0.87 - 0.02)
    assert by_id["car-voc-obstacle-contrast"].of == "baseline_info"


def test_every_seed_a_calibration_chose_on_is_excluded_from_its_experiment():
    """Derived check of the declared exclusions: a calibration that picked among ≥ 2 candidates of
    an env chose on its control seeds there, so its experiment may not count them on that env."""
    root = Path(str(packaged_experiments()["paper"])).parent / "calibration"
    for path in root.glob("*.toml"):
        plan = tomllib.loads(path.read_text())
        picked = {c["env"] for c in plan.get("candidate", []) if "ablation_of" not in c}
        chosen_on = {env for env in picked
                     if sum(c["env"] == env and "ablation_of" not in c for c in plan["candidate"]) >= 2}
        base = plan["experiment"]
        family = [n for n in packaged_experiments() if n == base or n.startswith(base + "-")]
        for name in family:  # the experiment and its variants (paper-variants): the same tasks and seeds
            document = load_document(name)
            exp = experiment_from_document(document)
            excluded = excluded_seeds(exp.raw, exp.envs)
            for env in chosen_on & set(exp.envs):
                for seed in plan["seeds"]:
                    if seed in exp.seeds:
                        assert any(e.covers(env, seed) for e in excluded), (name, env, seed)


# ---- the report's per-cell curves ----------------------------------------------------------------
def test_cell_curves_do_not_grow_with_the_seeds():
    from pgbaselines.report.cell_curves import cell_curves

    def wide(seeds: int) -> pd.DataFrame:
        rng = np.random.default_rng(seeds)
        return pd.DataFrame([{"env": CAR, "baseline": b, "seed": s, "iteration": i, "timesteps": 64 * i,
                              "rollout/episode_return": rng.normal(), "eval/return": rng.normal() if i % 2 else np.nan}
                             for b in ("vpi", "oc") for s in range(seeds) for i in range(1, 7)])

    few, many = cell_curves(wide(3)), cell_curves(wide(30))
    assert len(few) == len(many) == 2 * (6 + 3)  # cells × (every iteration + the evaluated ones)
    assert many["n"].max() == 30 and set(many["baseline"]) == {"vpi", "oc"}
    assert many["baseline"].tolist()[:9] == ["vpi"] * 9  # grid order: the first cell first
    data = wide(30)
    cell = data[(data.baseline == "oc") & (data.iteration == 3)]["rollout/episode_return"]
    row = many[(many.baseline == "oc") & (many.iteration == 3) & (many.series == "rollout/episode_return")].iloc[0]
    assert row["mean"] == pytest.approx(cell.mean()) and row["p25"] == pytest.approx(np.quantile(cell, 0.25))
    assert row["std"] == pytest.approx(cell.std(ddof=1))
