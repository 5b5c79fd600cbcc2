"""Recorded command lines as reports show them: no machine's paths."""

from __future__ import annotations

from pathlib import Path

import pytest

from pgbaselines.run.portable import portable_command

REPO = Path(__file__).resolve().parents[2]  # this checkout (the tests run from it)
RUN = Path("/data/runs/paper")


@pytest.mark.parametrize(("command", "shown"), [
    (["pgbaselines", "run", "paper", "--out", "/data/runs/paper"], "pgbaselines run paper --out RUN"),
    (["pgbaselines", "report", "/data/runs/paper/", "--out", "/data/runs/paper/report"],
     "pgbaselines report RUN --out RUN/report"),
    (["pgbaselines", "report", "/data/runs/paper", "--out=/data/runs/paper-report"],
     "pgbaselines report RUN --out=RUN/../paper-report"),
    (["pgbaselines", "run", "/data/runs/tune/tuned.toml", "--out", "/data/runs/paper"],
     "pgbaselines run RUN/../tune/tuned.toml --out RUN"),
    (["pgbaselines", "report", "/data/runs/paper", "--out", str(REPO / "reports" / "paper")],
     "pgbaselines report RUN --out reports/paper"),
    (["/opt/venv/bin/pgbaselines", "run", "quick", "--out", "runs/quick", "--set", "seeds=[1, 2]"],
     "pgbaselines run quick --out runs/quick --set 'seeds=[1, 2]'"),  # relative arguments kept as typed
    (["pgbaselines", "run", "x", "--set", "tuned=/data/runs/tune/tuned.toml"],
     "pgbaselines run x --set tuned=RUN/../tune/tuned.toml"),
    ([], ""),
])
def test_absolute_paths_become_run_or_repository_relative(command: list[str], shown: str) -> None:
    assert portable_command(command, RUN) == shown
    assert "/data" not in portable_command(command, RUN) and "/opt" not in portable_command(command, RUN)
