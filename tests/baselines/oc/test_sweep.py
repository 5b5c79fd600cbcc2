"""The offline selection report of ``oc-value --sweep``: its files and the pick rule (no solving)."""

from __future__ import annotations

import csv

from pgbaselines.baselines.oc.sweep import CANDIDATES, FIGURES, pick, write_env_report


def _rows(env: str, passing: set[str]) -> list[dict[str, object]]:
    rows = []
    for name, settings in CANDIDATES:
        row = {"env": env, "candidate": name, **{k: str(v) for k, v in settings.items()},
               **dict.fromkeys(FIGURES, 0.5), "passed": name in passing, "failing": "" if name in passing else "x"}
        rows.append(row)
    return rows


def test_the_pick_is_the_first_candidate_passing_on_every_env(tmp_path):
    names = [n for n, _ in CANDIDATES]
    facts = {"env": "pgbaselines/A-v1", "model": "m", "support": "v ∈ [0, 1]"}
    write_env_report(tmp_path, _rows("pgbaselines/A-v1", {names[1], names[3]}), facts, "cmd a")
    text = (tmp_path / "README.md").read_text()
    assert f"Pick: **{names[1]}**" in text
    write_env_report(tmp_path, _rows("pgbaselines/B-v1", {names[3], names[4]}), {**facts, "env": "pgbaselines/B-v1"},
                     "cmd b")
    text = (tmp_path / "README.md").read_text()
    assert f"Pick: **{names[3]}**" in text and "## A-v1" in text and "## B-v1" in text
    with open(tmp_path / "B-v1.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["candidate"] for r in rows] == names and "Produced by `cmd b`" in (tmp_path / "B-v1.md").read_text()
    assert pick({"A": [{"candidate": names[0], "passed": "False"}]}) is None
