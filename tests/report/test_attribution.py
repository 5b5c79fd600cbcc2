"""``pgbaselines attribute``: the attribution report on hand-made report folders."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.report.attribution import Folder, claim_paragraph, load_claims, oc_arms, write_attribution
from pgbaselines.report.compare import Side
from pgbaselines.report.load import RunData, TrialData

ENV = "pgbaselines/QuadTrap-v1"  # has a trap (its TaskSpec says so)
REPS = 1000  # enough for the tests' few seeds; the command uses compare.BOOTSTRAP_REPS


def _report(folder: Path, cells: dict[str, list[float]], gaps: dict[str, float] | None = None,
            oc_checked: tuple[str, ...] = ()) -> Path:
    """A report folder: per cell the seeds' success rates (trap takes the rest), a diagnostics.csv
    with the last window's V − G before collisions, a task_checks.csv naming the V_oc-checked arms."""
    folder.mkdir(parents=True)
    rows = [{"env": ENV, "baseline": arm, "seed": seed, "success_rate": s, "trap_rate": 1 - s, "collision_rate": 0.0,
             "timeout_rate": 0.0, "final_return": 1000 * s, "final_training_return": 900 * s, "counted": True}
            for arm, success in cells.items() for seed, s in enumerate(success)]
    pd.DataFrame(rows).to_csv(folder / "trials.csv", index=False)
    if gaps is not None:
        diag = [{"env": ENV, "baseline": arm, "window": window, "iterations": "1–3", "n_trials": 4,
                 "value_gap_collision": gap if window == "last" else 999.0, "value_gap_timeout": math.nan}
                for arm, gap in gaps.items() for window in ("first", "last")]
        pd.DataFrame(diag).to_csv(folder / "diagnostics.csv", index=False)
    if oc_checked:
        checks = [{"kind": "v_oc_acceptance", "env": ENV, "baseline": arm, "passed": True} for arm in oc_checked]
        pd.DataFrame(checks).to_csv(folder / "task_checks.csv", index=False)
    return folder


def _ceiling(folder: Path, **changes: object) -> Path:
    folder.mkdir(exist_ok=True)
    result = {"version": "cl-1", "env_id": ENV, "episodes": 30, "replan": 0.3, "replan_steps": 6,
              "counts": {"goal": 27, "trap": 3, "collision": 0, "timeout": 0},
              "rates": {"goal": 0.9, "trap": 0.1, "collision": 0.0, "timeout": 0.0},
              "intervals": {"goal": [0.744, 0.965], "trap": [0.035, 0.256], "collision": [0.0, 0.114],
                            "timeout": [0.0, 0.114]}} | changes
    (folder / "closed_loop_QuadTrap_n30_replan0.3s.json").write_text(json.dumps(result))
    return folder


def _claims(path: Path, vpi_success: float) -> str:
    path.write_text(f"""
name = "t"
envs = ["{ENV}"]
baselines = ["vpi", "oc"]
seeds = [0, 1, 2, 3]

[[claim]]
id = "vpi-success"
kind = "value"
env = "{ENV}"
baseline = "vpi"
metric = "success_rate"
value = {vpi_success}
source = "Table II"
text = "PPO: success {vpi_success}"

[[claim]]
id = "oc-success"
kind = "value"
env = "{ENV}"
baseline = "oc"
metric = "success_rate"
value = 0.9
source = "Table II"
text = "ours: success 0.9"
""")
    return str(path)


@pytest.fixture()
def folders(tmp_path: Path) -> tuple[Path, Path, Path]:
    a = _report(tmp_path / "a", {"vpi": [0.0, 0.5, 1.0, 0.5], "oc": [1.0, 1.0, 0.5, 1.0],
                                 "oc-critic": [1.0, 0.5, 1.0, 1.0], "stein": [0.0, 0.0, 0.5, 0.0]},
                gaps={"vpi": 12.5, "oc": -3.25}, oc_checked=("oc-critic",))
    b = _report(tmp_path / "b", {"oc": [0.0, 0.0, 0.0, 0.0]})  # the previous pipeline's oc, no vpi
    return a, b, _ceiling(tmp_path / "ceiling")


def _row(table: pd.DataFrame, label: str, arm: str) -> pd.Series:
    return table[(table.label == label) & (table.arm == arm)].iloc[0]


def test_rates_probability_gaps_and_ceiling(tmp_path: Path, folders) -> None:
    a, b, ceiling = folders
    path = write_attribution([a, b], tmp_path / "out", ["A", "B"], ceiling=ceiling, reps=REPS)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["attribution.csv", "attribution.md"]
    table = pd.read_csv(tmp_path / "out" / "attribution.csv")
    assert list(zip(table.label, table.arm, strict=True)) == [("A", "vpi"), ("A", "oc"), ("A", "oc-critic"),
                                                              ("A", "stein"), ("B", "oc")]  # the reference first
    vpi, oc = _row(table, "A", "vpi"), _row(table, "A", "oc")
    assert vpi["success_rate_mean"] == pytest.approx(0.5) and vpi["trap_rate_mean"] == pytest.approx(0.5)
    assert vpi["success_rate_ci_low"] <= 0.5 <= vpi["success_rate_ci_high"] and vpi["n"] == 4
    # P(oc > vpi): each of oc's three 1s beats 0, 0.5, 0.5 and ties 1 (3.5); its 0.5 beats 0, ties 0.5 twice (2)
    assert oc["poi_success"] == pytest.approx((3 * 3.5 + 2) / 16)
    assert oc["poi_success_ci_low"] <= oc["poi_success"] <= oc["poi_success_ci_high"]
    assert vpi["value_gap_collision"] == 12.5 and math.isnan(vpi["value_gap_timeout"])  # the last window's
    assert bool(oc["oc_arm"]) and bool(_row(table, "A", "oc-critic")["oc_arm"])  # by name; by its V_oc check
    assert not _row(table, "A", "stein")["oc_arm"]
    other = _row(table, "B", "oc")  # another folder: never a P against A's vpi
    assert math.isnan(other["poi_success"]) and other["poi_note"] == "—, no vpi in this folder"
    text = path.read_text()
    assert ("- MPC ceiling, re-plan every 0.3 s, 30 episodes (`closed_loop_QuadTrap_n30_replan0.3s.json`): goal "
            "0.90 [0.74, 0.96], collision 0.00 [0.00, 0.11], trap 0.10 [0.04, 0.26], timeout 0.00 [0.00, 0.11]"
            ) in text
    assert "| B | `oc` *OC* | 4 | 0.00 [0.00, 0.00] | 1.00 [1.00, 1.00] |" in text
    assert "| reference | 12.5 |  |" in text and "—, no vpi in this folder" in text
    assert "No claims to attribute" in text


def test_claim_paragraphs_decide_by_the_rules(tmp_path: Path, folders) -> None:
    a, b, _ = folders
    text = write_attribution([a, b], tmp_path / "out", ["A", "B"], claims=_claims(tmp_path / "t.toml", 0.5),
                             reps=REPS).read_text()
    paragraphs = dict(part.split("\n\n", 1) for part in text.split("### ")[1:])
    oc = paragraphs["`oc-success` — `pgbaselines/QuadTrap-v1`"]
    assert "Control: the control arm reproduces the paper's `vpi` value 0.50 (`vpi-success`, Table II)" in oc
    assert "The paper's value 0.90 lies in the CI of `A:oc`, `A:oc-critic`." in oc
    # B's oc (all zeros) against A's oc (mean 0.875): the largest move, its interval far from 0
    assert "the single change that moves `A:oc` most is `B:oc`: `B:oc` − `A:oc` = -0.88 [" in oc
    text = write_attribution([a, b], tmp_path / "out", ["A", "B"], claims=_claims(tmp_path / "t.toml", 0.95),
                             exclude=["B:oc"], reps=REPS).read_text()
    oc = dict(part.split("\n\n", 1) for part in text.split("### ")[1:])["`oc-success` — `pgbaselines/QuadTrap-v1`"]
    assert ("Control: the control arm does not reproduce the paper's `vpi` value 0.95 (`vpi-success`, Table II) in A "
            "(its CI misses it): part of the gap is the task.") in oc
    assert "Change: no single change moves `A:oc` by an interval that excludes 0 (the largest |difference|: " \
           "`A:oc-critic` − `A:oc` = 0.00 [" in oc
    assert "`B:oc`" not in text  # excluded from the table and the paragraphs


def test_twice_gives_identical_files(tmp_path: Path, folders) -> None:
    a, b, ceiling = folders
    claims = _claims(tmp_path / "t.toml", 0.5)
    for out in ("one", "two"):
        write_attribution([a, b], tmp_path / out, ["A", "B"], ceiling=ceiling, claims=claims, reps=REPS)
    for name in ("attribution.md", "attribution.csv"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()


def test_bad_input_is_one_line_and_writes_nothing(tmp_path: Path, folders) -> None:
    a, b, ceiling = folders
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "trials.csv").write_text("env,baseline,seed,success_rate,final_return\n")
    bad_json = tmp_path / "bad-json"
    bad_json.mkdir()
    (bad_json / "x.json").write_text("{not json")
    no_rates = _ceiling(tmp_path / "no-rates", rates={"goal": 2.0})
    out = tmp_path / "out"
    for args, message in [
        ([str(tmp_path / "nope")], "is not a folder"),
        ([str(empty)], "no trials that count"),
        ([str(a), str(b), "--label", "A"], "one --label per folder, got 2 folder(s) and 1 label(s)"),
        ([str(a), "--ceiling", str(bad_json)], "x.json"),
        ([str(a), "--ceiling", str(no_rates)], "not an `oc-value --closed-loop` result (rates.goal"),
        ([str(a), "--ceiling", str(tmp_path / "nowhere")], "not a folder of JSON files"),
        ([str(a), "--out", str(a / "attr")], "must not be one of the compared folders, lie inside one"),
        ([str(a), "--ceiling", str(ceiling), "--out", str(ceiling / "attr")], "lie inside one"),
        ([str(a), "--exclude", "A:ppo"], "matches no cell"),
        ([str(b), "--reference", "vpi"], "is a cell of no folder"),
        ([str(a), str(a), "--label", "x", "--label", "x"], "labels must differ"),
    ]:
        result = CliRunner().invoke(app, ["attribute", *args, *([] if "--out" in args else ["--out", str(out)])])
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], (args, result.stderr)
        assert not out.exists() and not (a / "attr").exists() and not (ceiling / "attr").exists()


def test_a_run_folder_tells_its_oc_arms_through_the_registry(tmp_path: Path) -> None:
    """An alias is an OC arm when the registered baseline behind it needs the env's TaskSpec."""
    trials = pd.DataFrame({"baseline": ["vpi", "oc-critic", "stein-x", "oc-shaping"]})
    run = SimpleNamespace(planned={(ENV, "oc-critic", 0): {"baseline_config": {"use": "oc"}},
                                   (ENV, "stein-x", 0): {"baseline_config": {"use": "stein"}},
                                   (ENV, "vpi", 0): {"baseline_config": {}}})
    assert oc_arms(tmp_path, trials, run) == {"oc-critic", "oc-shaping"}


def test_a_run_folder_gives_its_claims_and_its_series(tmp_path: Path) -> None:
    """A run folder's experiment declares the claims, and a claim on a series reads its trials' progress."""
    rising = {"id": "oc-goal-rises", "kind": "above", "env": ENV, "baseline": "oc", "of": "series",
              "metric": "rollout/outcome_success_rate", "early": 0.2, "late": 0.2, "value": 0.0, "source": "§IV-E",
              "text": "an increasing goal-reaching rate"}

    def trial(baseline: str, seed: int, rates: list[float]) -> TrialData:
        progress = pd.DataFrame({"iteration": range(1, 11), "rollout/outcome_success_rate": rates})
        return TrialData(ENV, baseline, seed, tmp_path, {}, {}, "complete", progress=progress)

    trials = ([trial("oc", k, [0.1] * 2 + [0.3] * 6 + [0.6 + 0.01 * k] * 2) for k in range(6)]
              + [trial("vpi", k, [0.3] * 10) for k in range(6)])
    document = {"name": "x", "claim": [rising]}
    run = RunData(run_dir=tmp_path, document=document, run_info={}, name="x", description="", envs=(ENV,),
                  baselines=("vpi", "oc"), seeds=tuple(range(6)), planned={}, trials=trials)
    frame = pd.DataFrame([{"env": ENV, "baseline": t.baseline, "seed": t.seed, "success_rate": 0.5} for t in trials])
    folder = Folder(Side("R", tmp_path, frame, None, {}, ("0" * 40,)), run, {}, frozenset({"oc"}))
    claims, where = load_claims([folder], None)
    assert [c.id for c in claims] == ["oc-goal-rises"] and where == "the experiment.toml of run folder `R`"
    text = " ".join(claim_paragraph(claims[0], claims, [folder], "vpi", REPS))
    assert "CIs entirely above 0.00: `R:oc`." in text and "`R:oc` 0.53 [" in text  # late − early, mean over seeds
    assert "Change: no other OC arm (with ≥ 2 seeds) to set against `R:oc`." in text
