"""``pgbaselines compare``: the statistics on hand-made reports, and bad inputs as one-line errors."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.envs.config_tools import ConfigError
from pgbaselines.report.compare import write_comparison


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
    write_comparison(a, b, tmp_path / "out", "sb3", "vec")
    table = pd.read_csv(tmp_path / "out" / "compare.csv")
    row = table[table.metric == "success_rate"].iloc[0]
    assert row["difference"] == pytest.approx(5 / 6 - 0.5, abs=1e-5)  # compare.csv keeps 6 digits
    assert row["ci_low"] < row["difference"] < row["ci_high"] <= 1.0
    assert row["n sb3"] == 4 and row["n vec"] == 6 and 0.0 < row["welch_p"] < 1.0
    assert (tmp_path / "out" / "figures" / "compare_E_vpi.png").is_file()
    again = tmp_path / "again"
    write_comparison(a, b, again, "sb3", "vec")
    assert (again / "compare.csv").read_bytes() == (tmp_path / "out" / "compare.csv").read_bytes()  # seeded


@pytest.mark.parametrize(("damage", "message"), [
    (lambda f: (f / "trials.csv").write_text("a,b\n1,2\n"), "lacks column(s) env, baseline, seed"),
    (lambda f: (f / "trials.csv").unlink(), "no trials.csv"),
    (lambda f: (f / "curves.csv.gz").write_bytes(b"not gzip"), "not a readable gzip CSV"),
    (lambda f: (f / "curves.csv.gz").write_bytes((f / "curves.csv.gz").read_bytes()[:20]), "not a readable gzip CSV"),
])
def test_damaged_reports_are_named(tmp_path: Path, damage, message: str) -> None:
    a = _report(tmp_path / "a", [0.0, 1.0])
    b = _report(tmp_path / "b", [1.0, 1.0])
    damage(a)
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        write_comparison(a, b, tmp_path / "out", "A", "B")
    assert not (tmp_path / "out").exists()


def test_command_line_errors_are_one_line(tmp_path: Path) -> None:
    a = _report(tmp_path / "a", [0.0, 1.0])
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "link").symlink_to(elsewhere)
    for args, message in [
        ([str(tmp_path / "nope"), str(a)], "is not a folder"),
        ([str(a), str(a), "--out", str(a)], "must not be one of the compared"),
        ([str(a), str(a), "--label-a", "x", "--label-b", "x"], "must differ"),
        ([str(a), str(a), "--out", str(tmp_path / "link")], "symbolic link"),
    ]:
        result = CliRunner().invoke(app, ["compare", *args])
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], result.stderr
    assert list(elsewhere.iterdir()) == []
