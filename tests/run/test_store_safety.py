"""One writer per run folder, names that cannot escape it, file modes (the run store's safety)."""

from __future__ import annotations

import json as _json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment
from pgbaselines.run.store import HOLDER_NAME, RunLock, atomic_write_text

TINY = {"name": "lock", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["vpi"], "seeds": [0], "iterations": 1,
        "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 1}, "eval": {"every_iterations": 1, "episodes": 1},
        "save_model": False}


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    run_dir = tmp_path / "run"
    with RunLock(run_dir, ["pgbaselines", "run", "first"]):
        with pytest.raises(ConfigError, match=rf"in use by pid {os.getpid()} on .* \(pgbaselines run first\)"):
            run_experiment(experiment_from_document(TINY), run_dir, workers=1)
        (tmp_path / "run" / "experiment.toml").write_text('name = "lock"\n')
        result = CliRunner().invoke(app, ["report", str(run_dir)])
        assert result.exit_code == 2 and "is in use by pid" in result.output
        assert "Traceback" not in result.output
    assert not (run_dir / HOLDER_NAME).exists()  # released: the holder file goes with the lock


def test_a_lock_of_a_killed_run_is_taken_over(tmp_path):
    run_dir = tmp_path / "run"
    code = ("import sys, time; from pathlib import Path; from pgbaselines.run.store import RunLock\n"
            f"lock = RunLock(Path({str(run_dir)!r}), ['holder']); lock.__enter__(); print('held', flush=True); "
            "time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(ConfigError, match=rf"in use by pid {proc.pid} "):
            RunLock(run_dir).__enter__()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    assert (run_dir / HOLDER_NAME).exists()  # stale holder file of the killed process
    with RunLock(run_dir, ["next"]) as lock:  # the OS released its lock: taken over at once
        assert "next" in lock.holder() and str(os.getpid()) in lock.holder()


@pytest.mark.parametrize(("change", "message"), [
    ({"baselines": ["vpi", "vpi"]}, "'vpi' is listed twice"),
    ({"envs": ["pgbaselines/CarNav-v1", "pgbaselines/CarNav-v1"]}, "listed twice"),
    ({"baselines": ["../../victim"], "baseline": {"../../victim": {"use": "vpi"}}}, "is not a valid name"),
    ({"baselines": ["/tmp/abs"], "baseline": {"/tmp/abs": {"use": "vpi"}}}, "is not a valid name"),
    ({"baselines": ["a/b"], "baseline": {"a/b": {"use": "vpi"}}}, "is not a valid name"),
    ({"baselines": [".hidden"], "baseline": {".hidden": {"use": "vpi"}}}, "is not a valid name"),
    ({"name": "/etc/pgb"}, "name: '/etc/pgb' is not a valid name"),
    ({"name": ".."}, "is not a valid name"),
    ({"baselines": [["vpi"]]}, "must be a non-empty list of strings"),
    ({"baselines": []}, "must be a non-empty list of strings"),
    ({"baselines": ["vpi"], "baseline": {"vpi": {"use": "stein"}}}, "cannot be an alias of 'stein'"),
])
def test_names_that_would_escape_or_collide_are_config_errors(change, message):
    with pytest.raises(ConfigError, match=message):
        experiment_from_document({**TINY, **change})


def test_atomic_writes_honour_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o640


def test_two_runs_at_once_on_one_folder_leave_it_consistent(tmp_path):
    """Two `pgbaselines run` processes started together: one runs, the other exits 2 at once."""
    toml = tmp_path / "lock.toml"
    toml.write_text('name = "lock"\nenvs = ["pgbaselines/CarNav-v1"]\nbaselines = ["vpi"]\nseeds = [0, 1]\n'
                    'iterations = 2\nsave_model = false\n[ppo]\nn_steps = 64\nbatch_size = 64\nn_epochs = 1\n'
                    '[eval]\nevery_iterations = 2\nepisodes = 1\n')
    cmd = [sys.executable, "-m", "pgbaselines", "run", str(toml), "--out", str(tmp_path / "run"), "--workers", "1",
           "--no-report"]
    first = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    time.sleep(0.05)
    second = subprocess.run(cmd, stderr=subprocess.PIPE, text=True, timeout=300)
    out_first = first.communicate(timeout=300)[1]
    codes = sorted([first.returncode, second.returncode])
    seen = f"first {first.returncode}: {out_first[-600:]!r}\nsecond {second.returncode}: {second.stderr[-600:]!r}"
    if codes == [0, 0]:  # the first finished before the second started: then it ran nothing new
        assert "0 trial(s) run, 2 already complete" in second.stderr + out_first, seen
    else:
        assert codes == [0, 2], seen
        loser = second.stderr if second.returncode == 2 else out_first
        assert "is in use by" in loser and "Traceback" not in loser, seen
    for progress in Path(tmp_path / "run").glob("*/*/seed-*/progress.csv"):
        lines = progress.read_text().splitlines()
        assert lines[0].startswith("iteration") and len(lines) == 3 and sum(ln.startswith("iteration")
                                                                         for ln in lines) == 1


class _Boom:
    """Unpickling this creates a marker file: proof that a loader ran code from the file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _saved_model(tmp_path: Path):
    from pgbaselines.run.config import EvalConfig, PPOConfig, TrialConfig
    from pgbaselines.run.trial import build_model

    ppo = PPOConfig(n_steps=32, batch_size=32, n_epochs=1, normalize_observations=True, log_std_init=-1.0)
    trial = TrialConfig("t", "pgbaselines/CarNav-v1", "vpi", 0, 1, ppo, EvalConfig())
    model = build_model(trial)
    model.learn(32)
    model.save(tmp_path / "model.zip")
    return trial, model


def _rewrite_zip(path: Path, entry: str, edit) -> None:
    import zipfile

    with zipfile.ZipFile(path) as src:
        items = {n: src.read(n) for n in src.namelist()}
    items[entry] = edit(items.get(entry))
    with zipfile.ZipFile(path, "w") as dst:
        for name, blob in items.items():
            dst.writestr(name, blob)


def test_a_doctored_model_file_runs_no_code_when_loaded(tmp_path):
    import base64
    import io
    import pickle

    import torch as th

    from pgbaselines.envs import make_vec
    from pgbaselines.run.trial import load_trial_model

    trial, model = _saved_model(tmp_path)
    marker = tmp_path / "ran"
    evil = base64.b64encode(pickle.dumps(_Boom(marker))).decode()

    def doctor_data(blob):
        data = _json.loads(blob)
        data["policy_kwargs"][":serialized:"] = evil  # a field the loader replaces: never unpickled
        return _json.dumps(data).encode()

    _rewrite_zip(tmp_path / "model.zip", "data", doctor_data)
    env = make_vec(trial.env_id, 1, seed=0)
    loaded = load_trial_model(trial, tmp_path / "model.zip", env)
    assert not marker.exists()
    for name, tensor in model.policy.state_dict().items():
        assert th.equal(tensor, loaded.policy.state_dict()[name]), name

    def add_unknown(blob):
        data = _json.loads(blob)
        data["surprise"] = {":type:": "x", ":serialized:": evil}
        return _json.dumps(data).encode()

    _rewrite_zip(tmp_path / "model.zip", "data", add_unknown)
    with pytest.raises(ValueError, match="surprise would need unpickling"):
        load_trial_model(trial, tmp_path / "model.zip", env)
    assert not marker.exists()

    def drop_unknown(blob):
        data = _json.loads(blob)
        del data["surprise"]
        return _json.dumps(data).encode()

    _rewrite_zip(tmp_path / "model.zip", "data", drop_unknown)
    buffer = io.BytesIO()
    pickle.dump(_Boom(marker), buffer)  # a baseline state that is a bare pickle, not weights
    _rewrite_zip(tmp_path / "model.zip", "baseline_state.pt", lambda _: buffer.getvalue())
    with pytest.warns(UserWarning, match="pickle protocol"), pytest.raises(pickle.UnpicklingError):
        load_trial_model(trial, tmp_path / "model.zip", env)
    assert not marker.exists()


def _truncate(path: Path) -> None:
    path.write_text(path.read_text()[: len(path.read_text()) // 2])


def _drop_last_row(path: Path) -> None:
    path.write_text("\n".join(path.read_text().splitlines()[:-1]) + "\n")


def _second_header(path: Path) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], lines[1], lines[0], *lines[1:]]) + "\n")


def _other_digest(path: Path) -> None:
    path.write_text(path.read_text().replace('"digest": "', '"digest": "0'))


def _set(key, value):
    def damage(path: Path) -> None:
        data = _json.loads(path.read_text())
        data[key] = value
        path.write_text(_json.dumps(data))
    return damage


def _set_trial(key, value):
    def damage(path: Path) -> None:  # the stored config edited, its digest kept
        data = _json.loads(path.read_text())
        data["trial"][key] = value
        path.write_text(_json.dumps(data))
    return damage


def _cell(column, value):
    def damage(path: Path) -> None:
        lines = path.read_text().splitlines()
        row = lines[1].split(",")
        row[lines[0].split(",").index(column)] = value
        path.write_text("\n".join([lines[0], ",".join(row), *lines[2:]]) + "\n")
    return damage


DAMAGE = [
    ("result.json", _set("success_rate", "abc"), "success_rate is 'abc', not a fraction in [0, 1]"),
    ("result.json", _set("success_rate", None), "success_rate is None"),
    ("result.json", _set("trap_rate", 7.0), "trap_rate is 7.0"),
    ("result.json", _set("return", [1, 2]), "return is [1, 2], not a finite number"),
    ("result.json", _set("seed", 5), "result.json's seed 5 is not the config's 1"),
    ("result.json", _set("baseline", "stein"), "result.json's baseline 'stein'"),
    ("result.json", _set("timesteps", "many"), "reports 'many' env steps of 64"),
    ("result.json", _set("wall_seconds", -5), "wall_seconds is -5"),
    ("result.json", _set("baseline_info", [1]), "baseline_info is not an object"),
    ("result.json", lambda p: p.write_text("[" * 100_000), "result.json unreadable (nested more than"),
    ("config.json", _set_trial("iterations", 3), "not the hash of the config it stores"),
    ("config.json", _set("trial", [1]), "not an object with a 'trial' table"),
    ("progress.csv", _cell("advantage/std", "hello"), "progress.csv line 2 holds a value that is not a number"),
    ("progress.csv", _cell("iteration", "7"), "progress.csv does not hold iterations 1..2"),
    ("eval.csv", _cell("eval/success_rate", "1.5"), "eval.csv line 2 holds a rate outside [0, 1]"),
    ("eval.csv", _cell("eval/return", "zz"), "eval.csv line 2 holds a value that is not a number"),
    ("progress.csv", _cell("time/total_timesteps", "inf"), "progress.csv line 2 holds a step count that is not"),
    ("progress.csv", _cell("time/total_timesteps", "1e30"), "progress.csv line 2 holds a step count that is not"),
    ("progress.csv", _cell("time/total_timesteps", "-64"), "progress.csv line 2 holds a step count that is not"),
    ("eval.csv", _cell("timesteps", "12.5"), "eval.csv line 2 holds a step count that is not a whole number"),
    ("result.json", _truncate, "result.json unreadable"),
    ("result.json", lambda p: p.write_text("[1, 2]"), "is not an object"),
    ("result.json", _other_digest, "belongs to another config"),
    ("config.json", _truncate, "config.json unreadable"),
    ("progress.csv", _drop_last_row, "progress.csv has 1 complete rows of 2"),
    ("progress.csv", _truncate, "progress.csv"),
    ("progress.csv", _second_header, "second header"),
    ("progress.csv", lambda p: p.write_bytes(b"\xff\xfe\x00"), "progress.csv unreadable"),
    ("eval.csv", lambda p: p.unlink(), "eval.csv unreadable"),
    ("eval.csv", _drop_last_row, "eval.csv has"),
]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("done") / "run"
    doc = {**TINY, "seeds": [0, 1], "iterations": 2, "eval": {"every_iterations": 2, "episodes": 1}}
    run_experiment(experiment_from_document(doc), run_dir, workers=1)
    return run_dir


@pytest.mark.parametrize(("name", "damage", "why"), DAMAGE)
def test_damaged_trials_are_named_and_rerun_and_the_damage_kept_aside(finished_run, tmp_path, name, damage, why):
    import shutil

    from pgbaselines.report.load import load_run
    from pgbaselines.run.store import trial_problem

    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir)
    folder = run_dir / "CarNav-v1" / "vpi" / "seed-1"
    assert trial_problem(folder) is None
    damage(folder / name)
    problem = trial_problem(folder)
    assert problem is not None and why in problem
    run = load_run(run_dir)
    status = {t.seed: t.status for t in run.trials}
    assert status == {0: "complete", 1: "damaged"} or (name == "config.json" and status == {0: "complete"})
    doc = {**TINY, "seeds": [0, 1], "iterations": 2, "eval": {"every_iterations": 2, "episodes": 1}}
    summary = run_experiment(experiment_from_document(doc), run_dir, workers=1)
    assert (len(summary.completed), summary.skipped) == (1, 1)  # exactly the damaged one again
    assert trial_problem(folder) is None
    if name != "config.json":  # moved aside (it claimed completeness), with the reason
        (aside,) = (run_dir / "damaged" / "CarNav-v1" / "vpi").iterdir()
        assert why in (aside / "WHY.txt").read_text()
    assert [t.status for t in load_run(run_dir).trials] == ["complete", "complete"]


def test_report_never_deletes_through_a_symlink(finished_run, tmp_path):
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir)
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.png").write_bytes(b"png")
    (run_dir / "report").mkdir(exist_ok=True)
    (run_dir / "report" / "figures").symlink_to(victim)
    result = CliRunner().invoke(app, ["report", str(run_dir)])
    assert result.exit_code == 2 and "symbolic link" in result.output
    assert (victim / "keep.png").read_bytes() == b"png"


def test_damaged_run_json_is_kept_aside_and_force_is_only_for_another_experiment(finished_run, tmp_path):
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir)
    (run_dir / "run.json").write_text("{broken")
    doc = {**TINY, "seeds": [0, 1], "iterations": 2, "eval": {"every_iterations": 2, "episodes": 1}}
    summary = run_experiment(experiment_from_document(doc), run_dir, workers=1)
    assert summary.skipped == 2 and (run_dir / "run.json.damaged").read_text() == "{broken"
    with pytest.raises(ConfigError, match="holds this very experiment"):
        run_experiment(experiment_from_document(doc), run_dir, workers=1, force=True)
