"""``pgbaselines compare``: the statistics on hand-made reports, and bad inputs as one-line errors."""

from __future__ import annotations

import io
import json
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.report.compare import write_comparison
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment


def _report(folder: Path, success: list[float]) -> Path:
    folder.mkdir(parents=True)
    rows = [{"env": "E", "baseline": "vpi", "seed": i, "success_rate": s, "final_return": 1000 * s}
            for i, s in enumerate(success)]
    pd.DataFrame(rows).to_csv(folder / "trials.csv", index=False)
    curves = [{"env": "E", "baseline": "vpi", "seed": i, "timesteps": t, "eval/return": 1000 * s * t / 2,
               "eval/success_rate": s * t / 2} for i, s in enumerate(success) for t in (1, 2)]
    pd.DataFrame(curves).to_csv(folder / "curves.csv.gz", index=False)
    return folder


def test_difference_interval_and_tests(tmp_path: Path) -> None:
    a = _report(tmp_path / "a", [0.0, 0.0, 1.0, 1.0])
    b = _report(tmp_path / "b", [1.0, 1.0, 1.0, 0.0, 1.0, 1.0])
    write_comparison([a, b], tmp_path / "out", ["sb3", "vec"])
    table = pd.read_csv(tmp_path / "out" / "compare.csv")
    row = table[table.metric == "success_rate"].iloc[0]
    assert row["difference"] == pytest.approx(5 / 6 - 0.5, abs=1e-5)  # compare.csv keeps 6 digits
    assert row["ci_low"] < row["difference"] < row["ci_high"] <= 1.0
    assert row["n_reference"] == 4 and row["n_side"] == 6 and 0.0 < row["welch_p"] < 1.0
    # P(vec > sb3): pairs (1 vs 0) win, (1 vs 1) tie; 5 ones and 1 zero against 2 zeros and 2 ones
    assert row["poi"] == pytest.approx((5 * 2 + 0.5 * (5 * 2 + 1 * 2)) / 24, abs=1e-5)
    assert (tmp_path / "out" / "figures" / "compare_E_vpi.png").is_file()
    text = (tmp_path / "out" / "compare.md").read_text()  # the folders as seen from the output: no machine path
    assert "- sb3: `OUT/../a` (report" in text and "- vec: `OUT/../b`" in text and str(tmp_path) not in text
    again = tmp_path / "again"
    write_comparison([a, b], again, ["sb3", "vec"])
    assert (again / "compare.csv").read_bytes() == (tmp_path / "out" / "compare.csv").read_bytes()  # seeded


def test_two_constant_sides_have_no_welch_p(tmp_path: Path) -> None:
    """Both sides constant (all-or-nothing seeds that all agree): Welch's t is infinite and scipy's
    p 0 at any n; the row says "no test" instead of "significant"."""
    a = _report(tmp_path / "a", [0.0, 0.0])
    b = _report(tmp_path / "b", [1.0, 1.0])
    write_comparison([a, b], tmp_path / "out", ["a", "b"])
    row = pd.read_csv(tmp_path / "out" / "compare.csv").query("metric == 'success_rate'").iloc[0]
    assert pd.isna(row["welch_p"]) and 0.0 < row["mannwhitney_p"] < 1.0


def _edit_cell(folder: Path, row: int, column: str, text: str) -> None:
    trials = pd.read_csv(folder / "trials.csv", dtype=str)
    trials.loc[row, column] = text
    trials.to_csv(folder / "trials.csv", index=False)


@pytest.mark.parametrize(("damage", "message"), [
    (lambda f: (f / "trials.csv").write_text("a,b\n1,2\n"), "lacks column(s) env, baseline, seed"),
    (lambda f: (f / "trials.csv").unlink(), "neither a run folder (experiment.toml) nor a report folder"),
    (lambda f: (f / "curves.csv.gz").write_bytes(b"not gzip"), "not a readable gzip CSV"),
    (lambda f: (f / "curves.csv.gz").write_bytes((f / "curves.csv.gz").read_bytes()[:20]), "not a readable gzip CSV"),
    (lambda f: _edit_cell(f, 1, "success_rate", "7"), "trials.csv line 3: success_rate 7 is not a fraction in [0, 1]"),
    (lambda f: _edit_cell(f, 0, "final_return", "-inf"), "trials.csv line 2: final_return -inf is not a finite"),
    (lambda f: _edit_cell(f, 0, "final_return", "abc"), "trials.csv line 2: final_return 'abc' is not a finite"),
    (lambda f: _edit_cell(f, 1, "seed", "x"), "trials.csv line 3: seed 'x' is not an integer in [0, 2**32)"),
    (lambda f: _edit_cell(f, 0, "seed", "1.5"), "trials.csv line 2: seed 1.5 is not an integer"),
])
def test_damaged_reports_are_named(tmp_path: Path, damage, message: str) -> None:
    a = _report(tmp_path / "a", [0.0, 1.0])
    b = _report(tmp_path / "b", [1.0, 1.0])
    damage(a)
    with pytest.raises(ConfigError, match=re.escape(message)):
        write_comparison([a, b], tmp_path / "out", ["A", "B"])
    assert not (tmp_path / "out").exists()


def test_command_line_errors_are_one_line(tmp_path: Path) -> None:
    a = _report(tmp_path / "a", [0.0, 1.0])
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "link").symlink_to(elsewhere)
    for args, message in [
        ([str(tmp_path / "nope"), str(a)], "is not a folder"),
        ([str(a), str(a), "--out", str(a)], "must not be one of the compared"),
        ([str(a), str(a), "--label-a", "x", "--label-b", "x"], "labels must differ"),
        ([str(a), str(a), "--label", "a|b", "--label", "c"], "without '|'"),
        ([str(a), str(a), "--label", "x\ny", "--label", "c"], "printable text on one line"),
        ([str(a), str(a), "--label", "x", "--label-a", "z"], "not both"),
        ([str(a)], "at least two folders"),
        ([str(a), str(a), "--paired"], "pairing needs run folders"),
        ([str(a), str(a), "--out", str(tmp_path / "link")], "symbolic link"),
    ]:
        result = CliRunner().invoke(app, ["compare", *args])
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], result.stderr
    assert list(elsewhere.iterdir()) == []


# ---- run folders ---------------------------------------------------------------------------------
TINY = {"name": "tiny", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["vpi"], "seeds": [0, 1, 2], "iterations": 2,
        "engine": "vectorized", "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 1},
        "eval": {"every_iterations": 1, "episodes": 2}}


def _run(folder: Path, **changes: object) -> Path:
    from rich.console import Console

    summary = run_experiment(experiment_from_document({**TINY, **changes}), folder, workers=1,
                             command=["pgbaselines", "run", "tiny"], console=Console(file=io.StringIO()))
    assert not summary.failed
    return folder


def _set_revision(folder: Path, revision: str) -> None:
    info = json.loads((folder / "run.json").read_text())
    for invocation in info["invocations"]:
        invocation["git_revision"] = revision
    (folder / "run.json").write_text(json.dumps(info))


def test_run_folders_side_by_side_and_paired_only_when_the_same_trials(tmp_path: Path) -> None:
    a = _run(tmp_path / "a")
    b = tmp_path / "b"
    shutil.copytree(a, b)  # the same trials, as a rerun of the same code and config would give
    for folder in (a, b):
        _set_revision(folder, "0" * 40)  # one clean revision for both (the test tree may be dirty)
    other = _run(tmp_path / "other", iterations=3)  # another config: other digests
    _set_revision(other, "0" * 40)
    path = write_comparison([a, b, other], tmp_path / "out", ["A", "B", "C"])
    table = pd.read_csv(tmp_path / "out" / "compare.csv")
    assert sorted(set(table["side"])) == ["B", "C"] and (table["n_reference"] == 3).all()
    same = table[(table.side == "B")]
    assert (same["difference"] == 0).all() and (same["poi"] == 0.5).all()
    assert "Seeds are not paired" in path.read_text()
    text = write_comparison([a, b], tmp_path / "paired", ["A", "B"], paired=True).read_text()
    assert "## The same trials, seed by seed" in text and "| CarNav-v1 | vpi | success rate | B | 3 | 3 | 0 |" in text
    with pytest.raises(ConfigError, match=r"seed 0 has config digest .* not the same trial"):
        write_comparison([a, other], tmp_path / "refused", ["A", "C"], paired=True)
    _set_revision(b, "1" * 40)
    with pytest.raises(ConfigError, match="ran different code"):
        write_comparison([a, b], tmp_path / "refused", ["A", "B"], paired=True)
    _set_revision(b, "0" * 40 + "-dirty")
    with pytest.raises(ConfigError, match="one clean revision per folder"):
        write_comparison([a, b], tmp_path / "refused", ["A", "B"], paired=True)
    assert not (tmp_path / "refused").exists()
    result = CliRunner().invoke(app, ["compare", str(a), str(other), "--paired", "--out", str(tmp_path / "cli")])
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and "not the same trial" in lines[0]
