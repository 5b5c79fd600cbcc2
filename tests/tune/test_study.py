"""Optuna studies: resume after kill -9, stale trials of a shared database, storage errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import tomli_w
from optuna.trial import TrialState

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import experiment_from_document
from pgbaselines.tune import study as studies
from pgbaselines.tune.plan import make_plan


def _slow(tiny):
    """One baseline, one tuning seed, runs of ~1 s: long enough to be killed in the middle of one."""
    tiny.update(baselines=["vpi"], baseline={}, ppo={"n_steps": 128, "batch_size": 64, "n_epochs": 2})
    tiny["tune"].update(trials=3, seeds=[1000], iterations=10)
    tiny["tune"]["space"] = {"ppo": {"learning_rate": {"low": 1e-4, "high": 1e-3, "log": True}}}
    return tiny


def _trials(db: Path, name: str) -> list[optuna.trial.FrozenTrial]:
    return optuna.load_study(study_name=name, storage=f"sqlite:///{db}").get_trials(deepcopy=True)


def test_kill_9_mid_trial_then_the_same_command_resumes(tmp_path, tiny):
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(tomli_w.dumps(_slow(tiny)))
    out = tmp_path / "tune"
    cmd = [sys.executable, "-m", "pgbaselines", "tune", str(exp_file), "--out", str(out), "--workers", "1"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    second = out / "trials" / "Pendulum-v1" / "vpi" / "trial-0001"
    deadline = time.time() + 120
    while not second.exists() and time.time() < deadline:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    name = "tiny-tune/Pendulum-v1/vpi"
    before = _trials(out / "studies.db", name)
    assert [t.state for t in before] == [TrialState.COMPLETE, TrialState.RUNNING]  # killed inside trial 1
    assert before[0].user_attrs["defaults"] is True  # trial 0: the experiment's own settings
    assert not (out / "tuned.toml").exists()

    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"resume: {name} trial 1 was left running by a killed process" in done.stderr
    after = _trials(out / "studies.db", name)
    assert after[0].value == before[0].value and after[0].datetime_complete == before[0].datetime_complete  # kept
    assert after[1].state == TrialState.FAIL
    retry = after[2]
    assert retry.state == TrialState.COMPLETE and retry.system_attrs["failed_trial"] == 1
    assert retry.params == before[1].params  # the killed trial's settings, retried
    assert sum(t.state == TrialState.COMPLETE for t in after) == 3 and len(after) == 4
    assert (out / "tuned.toml").is_file() and "3/3 trials" in done.stderr


@pytest.mark.filterwarnings("ignore:Heartbeat of storage")  # the test's own ask() of the dead trial
def test_a_stale_trial_of_a_shared_database_is_failed_and_retried(tmp_path, tiny, monkeypatch):
    """The distributed path: no lock covers a shared database, Optuna's heartbeat tells a dead trial."""
    monkeypatch.setattr(studies, "HEARTBEAT_SECONDS", 1)
    monkeypatch.setattr(studies, "GRACE_SECONDS", 1)
    tiny["tune"]["trials"] = 2
    plan = make_plan(experiment_from_document(tiny))
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    storage = studies.open_storage(url)
    found = studies.load_studies(plan, storage, create=True)
    vpi = found["tiny-tune/Pendulum-v1/vpi"]
    dead = vpi.ask()  # another machine took the defaults (trial 0) and died holding it
    storage.record_heartbeat(dead._trial_id)
    time.sleep(2.5)
    studies.work(plan, url, tmp_path / "out")
    trials = vpi.get_trials(deepcopy=True)
    assert trials[0].state == TrialState.FAIL
    retried = [t for t in trials if t.system_attrs.get("failed_trial") == 0]
    assert len(retried) == 1 and retried[0].state == TrialState.COMPLETE
    assert retried[0].params == {"ppo.learning_rate": 3e-4}
    assert sum(t.state == TrialState.COMPLETE for t in trials) == 2


def test_unopenable_storage_urls_are_config_errors(tmp_path):
    for url, message in [
        (f"sqlite:///{tmp_path / 'no' / 'such' / 'dir.db'}", "cannot be opened (OperationalError"),
        ("nope://host/db", "cannot be opened"),
        ("sqlite://", "is an in-memory database"),
        ("not a url", "is not a database URL"),
    ]:
        with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
            studies.open_storage(url)
    assert not (tmp_path / "no").exists()
    assert studies.masked("postgresql://me:secret@db.example/tune") == "postgresql://me:***@db.example/tune"


def test_a_study_made_for_another_space_is_refused(tmp_path, tiny):
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    plan = make_plan(experiment_from_document(tiny))
    studies.load_studies(plan, studies.open_storage(url), create=True)
    tiny["tune"]["space"]["ppo"]["learning_rate"]["high"] = 2e-3
    other = make_plan(experiment_from_document(tiny))
    with pytest.raises(ConfigError, match="was made for another search space or other trial settings"):
        studies.check_existing(other, studies.open_storage(url), url)
    studies.check_existing(plan, studies.open_storage(url), url)  # the same plan resumes
