"""The invocation log as a reader sees it: damaged logs give what can be read, never a crash."""

from __future__ import annotations

import json

import pytest

from pgbaselines.report.load import load_run
from pgbaselines.report.markdown import header_lines
from pgbaselines.run.invocation_log import read_invocations

GOOD = {"command": ["pgbaselines", "run", "quick"], "started": "2026-12-21T03:00:00+0000", "git_revision": "abc",
        "packages": {"torch": "2.13.0"}, "machine": {"cpus": 2}, "wall_seconds": 61.5, "trials_run": 4}


@pytest.mark.parametrize(("text", "kept", "problem"), [
    (json.dumps({"invocations": [GOOD]}), [GOOD], None),
    (None, [], "no run.json"),
    ("{not json", [], "run.json unreadable"),
    ('{"experiment": 5}', [], "run.json holds no invocation list"),
    ('[1, 2]', [], "run.json holds no invocation list"),
    (json.dumps({"invocations": [GOOD, 7, "x"]}), [GOOD], "2 entries are not objects"),
    (json.dumps({"invocations": [{**GOOD, "command": 5, "machine": "vm", "packages": [1], "wall_seconds": "abc",
                                  "trials_run": -1, "extra": 1}]}),
     [{k: v for k, v in GOOD.items() if k in ("started", "git_revision")}], "6 field(s) unknown or of the wrong type"),
    (json.dumps({"invocations": [{**GOOD, "wall_seconds": float("inf")}]}).replace("Infinity", "1e999"),
     [{k: v for k, v in GOOD.items() if k != "wall_seconds"}], "1 field(s)"),
])
def test_read_invocations(tmp_path, text, kept, problem):
    if text is not None:
        (tmp_path / "run.json").write_text(text)
    invocations, why = read_invocations(tmp_path / "run.json")
    assert invocations == kept
    assert (why is None) if problem is None else (problem in why)


def test_a_report_header_of_a_damaged_log_says_so_and_shows_what_remains(tmp_path):
    (tmp_path / "experiment.toml").write_text('name = "x"\nenvs = ["pgbaselines/CarNav-v1"]\nbaselines = ["vpi"]\n'
                                              'seeds = [0]\niterations = 1\n')
    bad = {**GOOD, "machine": "vm", "packages": {"torch": ["2"]}, "command": [1]}
    (tmp_path / "run.json").write_text(json.dumps({"invocations": [bad, None]}))
    text = "\n".join(header_lines(load_run(tmp_path), 0.0))
    assert "| invocation log | run.json: 1 entry is not an object, 3 field(s) unknown or of the wrong type" in text
    assert "`abc`" in text and "62 s over 1 invocation(s)" in text and "| machine |" not in text
    assert "(command line not recorded)    # started 2026-12-21T03:00:00+0000, ran 62 s, 4 trial(s)" in text


@pytest.mark.parametrize(("second", "row"), [
    ({"cpus": 2, "torch_cpu_capability": "AVX2"}, None),
    ({"cpus": 2, "torch_cpu_capability": "AVX512"}, "| machine changed | torch_cpu_capability AVX2 → AVX512 between"),
    ({"cpus": 4}, "cpus 2 → 4; torch_cpu_capability AVX2 → unrecorded between"),
])
def test_a_report_header_says_when_trials_come_from_different_machines(tmp_path, second, row):
    (tmp_path / "experiment.toml").write_text('name = "x"\nenvs = ["pgbaselines/CarNav-v1"]\nbaselines = ["vpi"]\n'
                                              'seeds = [0]\niterations = 1\n')
    first = {**GOOD, "machine": {"cpus": 2, "torch_cpu_capability": "AVX2"}}
    (tmp_path / "run.json").write_text(json.dumps({"invocations": [first, {**GOOD, "machine": second}]}))
    text = "\n".join(header_lines(load_run(tmp_path), 0.0))
    assert ("machine changed" not in text) if row is None else (row in text)
