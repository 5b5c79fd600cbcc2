"""``pgbaselines run EXPERIMENT --until-decided`` end to end on a tiny experiment (two rounds),
its resume, looks.json's verification, the seed list and the refusals of bad input."""

from __future__ import annotations

import csv
import json

import pytest
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.looks import read_looks
from pgbaselines.run.until_decided import seed_plan

TINY = """name = "tiny-seq"
envs = ["pgbaselines/CarNav-v1"]
baselines = ["vpi"]
seeds = [0, 1]
iterations = 2
save_model = false
[ppo]
n_steps = 64
batch_size = 32
n_epochs = 1
n_envs = 1
[eval]
every_iterations = 0
episodes = 2
[[excluded_seeds]]
seeds = [3]
reason = "a seed some calibration chose"
[[claim]]
id = "vpi-fails"
kind = "below"
env = "pgbaselines/CarNav-v1"
baseline = "vpi"
metric = "success_rate"
value = 0.5
source = "test"
text = "an untrained policy seldom reaches the goal"
"""
runner = CliRunner()


def test_two_rounds_are_looked_at_recorded_and_resumed(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    out = tmp_path / "run"
    args = ["run", str(path), "--out", str(out), "--until-decided", "--round", "2", "--max-seeds", "4",
            "--workers", "1"]
    plain = runner.invoke(app, ["run", str(path), "--out", str(out), "--workers", "1", "--no-report"])
    assert plain.exit_code == 0, plain.output  # a plain run of the experiment's own seeds first
    refused = runner.invoke(app, args)
    assert refused.exit_code == 2 and "holds a different experiment" in refused.output
    result = runner.invoke(app, [*args, "--force"])  # taken over: its trials are the same and are kept
    assert result.exit_code == 0, result.output
    assert "2 already complete" in result.output
    record = read_looks(out)
    assert record["plan"] == [0, 1, 2, 4]  # 3 is excluded: never in the list
    looks = record["looks"]
    assert [lk["seeds"] for lk in looks] == [[["pgbaselines/CarNav-v1", "vpi", 2]],
                                              [["pgbaselines/CarNav-v1", "vpi", 4]]]
    claim = looks[-1]["items"][0]
    assert claim["id"] == "vpi-fails" and claim["n"] == 4 and looks[-1]["next"] is None
    assert claim["verdict"] == "inconclusive" and looks[-1]["capped"] == ["vpi-fails"]  # 4 zeros cannot clear ½
    lo, hi = claim["intervals"]["mean"]
    assert 0.0 <= lo < 0.5 < hi < 1.0
    assert sorted(p.name for p in (out / "CarNav-v1" / "vpi").iterdir()) == ["seed-0", "seed-1", "seed-2", "seed-4"]
    with open(out / "report" / "trials.csv", newline="") as f:
        rounds = {int(r["seed"]): r["round"] for r in csv.DictReader(f)}
    assert rounds == {0: "0", 1: "0", 2: "1", 4: "1"}
    report = (out / "report" / "report.md").read_text()
    assert "## Until decided" in report and "inconclusive (at the cap)" in report
    assert (out / "report" / "figures" / "until_decided.png").is_file()
    before = (out / "looks.json").read_bytes()
    again = runner.invoke(app, [*args, "--no-report"])  # finished: nothing to train, no new look
    assert again.exit_code == 0 and "0 trial(s) run" in again.output
    assert (out / "looks.json").read_bytes() == before
    # an interrupted round: the look is taken once the round's trials are complete
    data = json.loads(before)
    data["looks"] = data["looks"][:1]
    from pgbaselines.run.looks import write_looks

    write_looks(out, data)
    resumed = runner.invoke(app, [*args, "--no-report"])
    assert resumed.exit_code == 0 and "0 trial(s) run" in resumed.output, resumed.output
    assert json.loads((out / "looks.json").read_text())["looks"] == looks
    # a claim edited between looks, or other settings: refused, naming what changed
    path.write_text(TINY.replace("value = 0.5", "value = 0.9"))
    edited_claim = runner.invoke(app, [*args, "--no-report"])
    assert edited_claim.exit_code == 2 and "changed: claims_digest" in edited_claim.output, edited_claim.output
    path.write_text(TINY)
    other_round = runner.invoke(app, [*args[:-6], "--round", "3", "--max-seeds", "4", "--no-report"])
    assert other_round.exit_code == 2 and "changed: round" in other_round.output, other_round.output
    # an edited record is refused in one line
    edited = json.loads((out / "looks.json").read_text())
    edited["looks"][0]["items"][0]["verdict"] = "agrees"
    (out / "looks.json").write_text(json.dumps(edited))
    refused = runner.invoke(app, [*args, "--no-report"])
    assert refused.exit_code == 2 and "does not match its digest" in refused.output


@pytest.mark.parametrize(("extra", "message"), [
    (["--until-decided", "--round", "0"], "--round must be in [1, 10000]"),
    (["--until-decided", "--max-seeds", "1"], "--max-seeds must be at least the experiment's 2 seeds"),
    (["--until-decided", "--seeds", "0"], "--until-decided runs the whole grid"),
    (["--round", "3"], "--max-seeds and --round belong to --until-decided"),
    (["--until-decided", "--set", "sequential.alpha=0.9"], "alpha must lie in (0, 0.5]"),
    (["--until-decided", "--set", "sequential.band=1"], "unknown key 'sequential.band'"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, extra, message):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    out = tmp_path / "run"
    result = runner.invoke(app, ["run", str(path), "--out", str(out), *extra])
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
    assert not out.exists()


def test_the_seed_list_extends_past_the_excluded_and_tuning_seeds():
    import tomllib

    doc = tomllib.loads(TINY)
    doc["seeds"] = [5, 6, 7]
    doc["excluded_seeds"] = [{"seeds": [8, 10], "envs": ["pgbaselines/CarNav-v1"], "reason": "calibration"}]
    doc["tuned"] = {"seeds": [11]}
    exp = experiment_from_document(doc)
    assert seed_plan(exp, 6) == [5, 6, 7, 9, 12, 13]
    assert seed_plan(exp, 3) == [5, 6, 7]
