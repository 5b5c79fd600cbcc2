"""The report: statistics on hand-made arrays, and a report of a real two-trial run folder."""

from __future__ import annotations

import io
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rich.console import Console
from rliable import metrics as rly_metrics

from pgbaselines.report import stats
from pgbaselines.report.build import write_report
from pgbaselines.report.diagnostics import BASE_COLUMNS, DIAGNOSTIC_METRICS, VALUE_GAP_METRICS
from pgbaselines.report.style import BASELINE_COLORS, EXTRA_COLORS, palette
from pgbaselines.report.summary import print_summary
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment

REPS = 200  # bootstrap replicates in tests (publication: 50,000)
ENV = "pgbaselines/CarNav-v1"

TRIALS_COLUMNS = [
    "env", "baseline", "seed", "iterations", "timesteps", "success_rate", "trap_rate", "collision_rate",
    "timeout_rate", "final_return", "final_length", "final_training_return", "mean_training_return",
    "steps_to_80pct_success", "wall_seconds", "counted",
]
CELL_CURVES_COLUMNS = ["env", "baseline", "iteration", "timesteps", "series", "n", "mean", "std",
                       "p5", "p25", "p50", "p75", "p95"]
_METRICS = ["success_rate", "trap_rate", "collision_rate", "timeout_rate", "final_return", "final_training_return"]
SUMMARY_COLUMNS = [
    "env", "baseline", "n_trials", "n_planned",
    *[f"{m}_{s}" for m in _METRICS for s in ("mean", "ci_low", "ci_high", "iqm", "iqm_ci_low", "iqm_ci_high")],
    "n_reached_80pct", "median_steps_to_80pct",
    "poi_success_vs_vpi", "poi_success_vs_vpi_ci_low", "poi_success_vs_vpi_ci_high",
    "poi_success_vs_vpi_seeds_for_power",
    "poi_return_vs_vpi", "poi_return_vs_vpi_ci_low", "poi_return_vs_vpi_ci_high", "poi_return_vs_vpi_seeds_for_power",
]


# ---- statistics ----------------------------------------------------------------------------------
def test_iqm_of_a_known_array():
    assert stats.iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert stats.iqm(np.array([0.0, 1.0, 1.0, 1.0, 100.0])) == pytest.approx(1.0)  # the outlier is cut


def test_fast_statistics_reproduce_rliable():
    rng = np.random.default_rng(0)
    for n in range(1, 12):
        a = rng.random((n, 3))
        for j in range(3):
            assert stats.iqm_columns(a)[j] == rly_metrics.aggregate_iqm(a[:, j])
        x = rng.integers(0, 3, (n, 2)).astype(float)
        y = rng.integers(0, 3, (n + 2, 2)).astype(float)
        assert stats.improvement_probability(x, y) == pytest.approx(rly_metrics.probability_of_improvement(x, y))


def test_bootstrap_interval_covers_the_truth_at_about_the_stated_rate():
    rng = np.random.default_rng(123)
    truth, hits, trials = 0.3, 0, 100
    for _ in range(trials):
        sample = rng.normal(truth, 1.0, size=(12, 1))
        mean, _ = stats.column_estimates(sample, reps=REPS, seed=0)
        hits += mean[0].contains(truth)
    # 95 % nominal; the percentile bootstrap undercovers a little at n = 12.
    assert 0.85 <= hits / trials <= 1.0


def test_intervals_are_seeded_and_leave_the_global_rng_alone():
    scores = np.random.default_rng(1).random((8, 2))
    np.random.seed(42)
    before = np.random.random()
    np.random.seed(42)
    a = stats.column_estimates(scores, reps=REPS, seed=7)
    after = np.random.random()
    b = stats.column_estimates(scores, reps=REPS, seed=7)
    assert a == b
    assert after == before  # the caller's RNG stream is untouched
    poi = stats.probability_of_improvement(scores[:, 0] + 1.0, scores[:, 1], reps=REPS)
    assert poi.value == 1.0 and poi.low == 1.0


def test_palette_is_fixed_for_known_names_and_deterministic_for_unknown():
    colors = palette(["zeta", "oc", "alpha", "vpi"])
    assert colors["oc"] == BASELINE_COLORS["oc"] and colors["vpi"] == BASELINE_COLORS["vpi"]
    assert colors["alpha"] == EXTRA_COLORS[0] and colors["zeta"] == EXTRA_COLORS[1]
    assert palette(["vpi", "alpha", "zeta"]) == {k: colors[k] for k in ("vpi", "alpha", "zeta")}


# ---- a real run folder -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two real vpi trials (seeds 0, 1) of a tiny budget on CarNav."""
    doc = {
        "name": "tiny", "description": "two-trial report test", "envs": [ENV], "baselines": ["vpi"],
        "seeds": [0, 1], "iterations": 2, "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
        "eval": {"every_iterations": 1, "episodes": 2},
    }
    folder = tmp_path_factory.mktemp("run") / "tiny"
    summary = run_experiment(experiment_from_document(doc), folder, workers=1, command=["pgbaselines", "run", "t"],
                             console=Console(file=io.StringIO()))
    assert not summary.failed and len(summary.completed) == 2
    return folder


@pytest.fixture(scope="module")
def report(run_dir: Path) -> Path:
    return write_report(run_dir, reps=REPS)


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_csv_schemas(report: Path, run_dir: Path):
    trials = pd.read_csv(report.parent / "trials.csv")
    assert list(trials.columns) == TRIALS_COLUMNS
    keys = list(zip(trials["env"], trials["baseline"], trials["seed"], strict=True))
    assert keys == [(ENV, "vpi", 0), (ENV, "vpi", 1)]
    assert (trials["iterations"] == 2).all() and (trials["timesteps"] == 128).all()
    assert trials["counted"].all()
    assert not (report.parent / "curves.csv.gz").exists()  # every trial's series stay in the run folder
    cells = pd.read_csv(report.parent / "cell_curves.csv.gz")  # one row per cell × iteration × series
    assert list(cells.columns) == CELL_CURVES_COLUMNS
    assert {"advantage/p5", "advantage/p95", "pg/variance", "eval/success_rate", "eval/return"} <= set(cells["series"])
    evals = cells[cells["series"] == "eval/return"]
    assert evals["iteration"].tolist() == [1, 2] and evals["timesteps"].tolist() == [64, 128]
    assert (evals["n"] == 2).all()  # both seeds
    per_seed = [pd.read_csv(run_dir / "CarNav-v1" / "vpi" / f"seed-{s}" / "eval.csv")["eval/return"].to_numpy()
                for s in (0, 1)]
    assert evals["mean"].to_numpy() == pytest.approx(np.mean(per_seed, axis=0), rel=1e-3)  # 4 digits
    assert evals["p50"].to_numpy() == pytest.approx(np.median(per_seed, axis=0), rel=1e-3)
    summary = pd.read_csv(report.parent / "summary.csv")
    assert list(summary.columns) == SUMMARY_COLUMNS
    assert summary[["n_trials", "n_planned"]].values.tolist() == [[2, 2]]
    assert summary["success_rate_ci_low"].iloc[0] <= summary["success_rate_mean"].iloc[0]
    diagnostics = pd.read_csv(report.parent / "diagnostics.csv")
    # vpi declares no diagnostics of its own: the common columns and the value against the return only
    assert list(diagnostics.columns) == [*BASE_COLUMNS, *(column for _, column, _ in DIAGNOSTIC_METRICS),
                                         *(column for _, column in VALUE_GAP_METRICS)]
    assert diagnostics[["baseline", "window", "iterations"]].values.tolist() == [["vpi", "first", "1–1"],
                                                                                 ["vpi", "last", "2–2"]]


def test_diagnostics_are_window_means_then_seed_means(report: Path, run_dir: Path):
    """Two iterations → each window is one iteration; the value is the mean of the two seeds' rows."""
    diagnostics = pd.read_csv(report.parent / "diagnostics.csv").set_index("window")
    for window, row in (("first", 0), ("last", -1)):
        per_seed = [pd.read_csv(run_dir / "CarNav-v1" / "vpi" / f"seed-{s}" / "progress.csv")["advantage/std"].iloc[row]
                    for s in (0, 1)]
        assert diagnostics.loc[window, "advantage_std"] == pytest.approx(np.mean(per_seed), rel=1e-12)
    assert "### Baseline diagnostics" in report.read_text()


def test_report_contents(report: Path, run_dir: Path):
    text = report.read_text()
    assert report == run_dir / "report" / "report.md"
    assert text.startswith("# Report: `tiny`") and "two-trial report test" in text
    assert "PARTIAL" not in text
    for needle in ("pgbaselines run t", "git revision", "| seeds | 0, 1 |",
                   "2 iterations × 64 n_steps × 1 n_envs = 128 env steps per trial", "stable-baselines3",
                   "| `pgbaselines/CarNav-v1` | 2/2 |", "95 % stratified-bootstrap CI", "200 replicates"):
        assert needle in text, needle
    links = [line.split("](")[1].rstrip(")") for line in text.splitlines() if line.startswith("![")]
    assert links, "no figure embedded"
    for link in links:
        assert not Path(link).is_absolute() and (report.parent / link).is_file()
    assert "figures/curves_CarNav-v1.png" in links and "figures/advantage_CarNav-v1.png" in links
    # Only the grid's baselines add figures of their own: no OC baseline here, so no V_oc heatmap.
    assert "V_oc heatmap" not in text
    # Figures whose inputs are missing are named with the reason, never drawn.
    assert "Not computed: no baseline other than `vpi`" in text


def test_report_is_byte_identical_when_regenerated(report: Path, run_dir: Path, tmp_path: Path):
    first = _files(report.parent)
    write_report(run_dir, reps=REPS)
    assert _files(report.parent) == first
    again = write_report(run_dir, tmp_path / "elsewhere", reps=REPS)
    assert _files(again.parent) == first


def test_partial_run_is_reported_as_partial(run_dir: Path, tmp_path: Path):
    partial = tmp_path / "partial"
    shutil.copytree(run_dir, partial, ignore=shutil.ignore_patterns("report"))
    (partial / "CarNav-v1" / "vpi" / "seed-1" / "result.json").unlink()
    text = write_report(partial, reps=REPS).read_text()
    assert "**PARTIAL** — 1 of 2 planned trials are complete" in text
    assert "| `pgbaselines/CarNav-v1` | 1/2 |" in text
    assert "`CarNav-v1/vpi/seed-1`" in text  # the incomplete folder is named
    trials = pd.read_csv(partial / "report" / "trials.csv")
    assert trials["seed"].tolist() == [0]
    summary = pd.read_csv(partial / "report" / "summary.csv")
    assert summary[["n_trials", "n_planned"]].values.tolist() == [[1, 2]]


def test_console_summary(run_dir: Path):
    buffer = io.StringIO()
    print_summary(run_dir, Console(file=buffer, width=160))
    out = buffer.getvalue()
    assert "CarNav-v1" in out and "vpi" in out and "success" in out


# ---- a run with the OC baseline ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def oc_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """vpi and oc (a tiny V_oc: 24 solved starts, cached in a temp folder), one seed, on CarNav."""
    cache = tmp_path_factory.mktemp("oc-cache")
    doc = {
        "name": "paper", "envs": [ENV], "baselines": ["vpi", "oc"], "seeds": [0], "iterations": 2,
        "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1}, "eval": {"every_iterations": 1, "episodes": 2},
        "baseline": {"oc": {"n_starts": 24, "steps": 200, "cache_dir": str(cache), "n_workers": 1, "progress": False,
                            "acceptance_paths": 4, "require_acceptance": False}},
    }
    folder = tmp_path_factory.mktemp("oc-run") / "paper"
    summary = run_experiment(experiment_from_document(doc), folder, workers=1, command=["pgbaselines", "run", "paper"],
                             console=Console(file=io.StringIO()))
    assert not summary.failed, summary.failed
    return folder, cache


def test_oc_cells_show_the_mpc_ceiling_and_the_value_against_return(oc_run: tuple[Path, Path]):
    from pgbaselines.baselines.oc.closed_loop import fly, save_ceiling
    from pgbaselines.baselines.oc.pipeline import value_config
    from pgbaselines.envs import task_spec_of

    folder, cache = oc_run
    text = write_report(folder, reps=REPS, maps=False).read_text()
    assert f"| not computed (`pgbaselines oc-value {ENV} --closed-loop 30`) |" in text
    # the value the advantage used against the return before each outcome: in diagnostics.csv and a table
    diagnostics = pd.read_csv(folder / "report" / "diagnostics.csv")
    assert {f"value_gap_{lab}{part}" for lab in ("goal", "trap", "collision", "timeout")
            for part in ("", "_value", "_return", "_episodes")} <= set(diagnostics.columns)
    assert (diagnostics["value_gap_goal_episodes"] >= 0).all()
    assert "### Value against return before each outcome" in text  # the figure, or why it is not drawn
    # a ceiling flown with the grid's OC config is read from the OC cache and shown beside the cell
    result = fly(task_spec_of(ENV), value_config({"cache_dir": str(cache)}), 1)
    save_ceiling(result, cache, None)
    text = write_report(folder, reps=REPS, maps=False).read_text()
    assert "MPC closed-loop ceiling |" in text and f"goal {result['counts']['goal']}/1 [" in text
    assert "(re-plan 0.3 s) |" in text and "seeds 300000 + j" in text


def test_oc_run_draws_the_value_heatmap(oc_run: tuple[Path, Path]):
    folder, cache = oc_run
    report = write_report(folder, reps=REPS)
    text = report.read_text()
    (voc,) = [p.name for p in (report.parent / "figures").glob("voc_CarNav-v1_*.png")]  # named by its V_oc
    for name in (voc, "trajectories_CarNav-v1.png", "outcomes_CarNav-v1.png"):
        assert f"](figures/{name})" in text and (report.parent / "figures" / name).is_file()
    assert "at the best of 16 values per cell" in text  # the heatmap's slice is stated
    assert "## The paper's" not in text  # the experiment declares no claims
    assert "P(X > vpi)" in text
    # The OC baseline's own diagnostics (declared by its class) get their columns and table.
    diagnostics = pd.read_csv(report.parent / "diagnostics.csv").set_index("baseline")
    assert diagnostics.loc["oc", "v_oc_mean"].notna().all() and diagnostics.loc["vpi", "v_oc_mean"].isna().all()
    assert "Own diagnostics of **oc**" in text and "| V_oc mean | V_oc std |" in text
    # Without the cache entry the heatmap is skipped with the reason (the report never solves).
    shutil.rmtree(cache)
    text = write_report(folder, reps=REPS).read_text()
    assert "Not drawn: V_oc" in text and "is not in the OC cache" in text


def test_wall_time_counts_interrupted_invocations_up_to_their_last_trial():
    from pgbaselines.report.markdown import _invocation_timing, wall_time

    finished = {"wall_seconds": 600.0, "trials_run": 4}
    interrupted = {"wall_seconds_so_far": 300.0, "trials_done": 2}
    untimed: dict[str, float] = {}
    assert wall_time([finished]) == "10.0 min over 1 invocation(s)"
    assert wall_time([interrupted, finished]) == (
        "15.0 min over 2 invocation(s) (1 interrupted, counted up to its last finished trial)")
    assert wall_time([untimed, finished]) == "10.0 min over 2 invocation(s) (1 interrupted and not timed, not counted)"
    assert _invocation_timing(finished) == "ran 10.0 min, 4 trial(s)"
    assert _invocation_timing(interrupted) == "interrupted after 5.0 min, 2 trial(s) finished"
    assert _invocation_timing(untimed) == "interrupted, not timed"
    stopped = {"wall_seconds": 60.0, "trials_run": 1, "trials_left": 3}
    assert _invocation_timing(stopped) == "ran 60 s, 1 trial(s), stopped by --stop-after with 3 not started"


# ---- claims and excluded seeds in a real run folder ---------------------------------------------------
def _with_tables(source: Path, target: Path, tables: dict[str, list[dict]]) -> Path:
    """A copy of a run folder whose experiment.toml also declares ``tables`` (claims and excluded
    seeds change no trial's digest, so every trial stays complete)."""
    import tomllib

    import tomli_w

    shutil.copytree(source, target, ignore=shutil.ignore_patterns("report"))
    document = tomllib.loads((target / "experiment.toml").read_text())
    (target / "experiment.toml").write_text(tomli_w.dumps({**document, **tables}))
    return target


def test_excluded_seeds_are_listed_and_never_counted(run_dir: Path, tmp_path: Path):
    claim = {"id": "vpi-fails", "kind": "value", "env": ENV, "baseline": "vpi", "metric": "success_rate",
             "value": 0.0, "source": "Fig. 7", "text": "PPO struggles"}
    folder = _with_tables(run_dir, tmp_path / "excluded", {
        "claim": [claim], "excluded_seeds": [{"seeds": [1], "reason": "it chose the task"}]})
    text = write_report(folder, reps=REPS, maps=False).read_text()
    trials = pd.read_csv(folder / "report" / "trials.csv")
    assert trials["seed"].tolist() == [0, 1] and trials["counted"].tolist() == [True, False]
    summary = pd.read_csv(folder / "report" / "summary.csv")
    assert summary[["n_trials", "n_planned"]].values.tolist() == [[1, 1]]
    assert "| 1 | every env | it chose the task | 1 |" in text  # seeds, envs, why, trials set aside
    assert "| `pgbaselines/CarNav-v1` | 1/1 |" in text
    assert "## The paper's claims beside ours" in text
    assert "| vpi-fails |" in text and "Inconclusive: 1 seed(s) < 5" in text
    cells = pd.read_csv(folder / "report" / "cell_curves.csv.gz")
    assert (cells["n"] == 1).all()  # seed 1 is in no curve either


def test_a_claim_reads_a_figure_the_oc_trials_recorded(oc_run: tuple[Path, Path], tmp_path: Path):
    folder, _ = oc_run
    claim = {"id": "v-start", "kind": "above", "env": ENV, "baseline": "oc", "of": "baseline_info",
             "metric": "oc_acceptance_v_start", "value": -1e9, "source": "Fig. 4", "text": "a value map"}
    copy = _with_tables(folder, tmp_path / "claims", {"claim": [claim]})
    text = write_report(copy, reps=REPS, maps=False).read_text()
    assert "1 agrees, 0 disagrees, 0 inconclusive" in text and "the same in all 1 trial(s)" in text


def test_report_names_no_machine_path_in_its_command_lines(run_dir: Path, tmp_path: Path):
    import json

    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns("report"))
    info = json.loads((copy / "run.json").read_text())
    info["invocations"][0]["command"] = ["/usr/local/bin/pgbaselines", "run", "tiny", "--out", str(copy), "--set",
                                         f"tuned={copy.parent / 'tune' / 'tuned.toml'}"]
    (copy / "run.json").write_text(json.dumps(info))
    text = write_report(copy, reps=REPS).read_text()
    assert "pgbaselines run tiny --out RUN --set tuned=RUN/../tune/tuned.toml    # started" in text
    assert str(tmp_path) not in text and "/usr/local" not in text


def test_a_cell_whose_outcome_rates_do_not_add_up_to_one_gets_a_note():
    from types import SimpleNamespace

    from pgbaselines.report.markdown import _unflagged_lines

    def cell(baseline: str, *rates: float) -> SimpleNamespace:
        names = ("success_rate", "trap_rate", "collision_rate", "timeout_rate")
        return SimpleNamespace(baseline=baseline, n_trials=3,
                               mean={m: SimpleNamespace(value=r) for m, r in zip(names, rates, strict=True)})

    flagged = [cell("vpi", 0.25, 0.0, 0.25, 0.5), cell("oc", 0.5, 0.0, 0.0, 0.5 - 1e-9)]
    assert _unflagged_lines(flagged) == []  # rounding is not a missing flag
    lines = _unflagged_lines([*flagged, cell("zero", 0.0, 0.0, 0.0, 0.38)])
    assert len(lines) == 2 and "no outcome flag" in lines[0] and "**zero** 0.62" in lines[0] and "vpi" not in lines[0]
