"""Tuning across machines on a real PostgreSQL server: two `tune` processes on one set of
studies, one killed with kill -9 mid-trial; the other finishes, its killed trial is failed once
its heartbeat is stale and its parameters retried, every study ends with the same number of
counted trials (budget parity) and no trial is left running.

The server is a throwaway cluster (Debian's ``postgresql`` package: initdb and pg_ctl, run as
the ``postgres`` user when the tests run as root) on a Unix socket only; the test is skipped,
saying why, where no server can start or no PostgreSQL driver is installed."""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import tomli_w

from tests.tune.conftest import TINY

GRACE = 4  # [s] heartbeat grace period of this test's processes (the default is 90 s)


def _pg_bin() -> Path | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


@pytest.fixture(scope="module")
def postgres_url() -> Iterator[str]:
    pytest.importorskip("psycopg", reason="no PostgreSQL driver (pip install 'pgbaselines[postgres]')")
    pg = _pg_bin()
    if pg is None:
        pytest.skip("no PostgreSQL server installed (Debian: apt-get install postgresql)")
    as_user: list[str] = []
    if os.geteuid() == 0:  # the server refuses to run as root
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no 'postgres' user to run the server as")
        as_user = ["runuser", "-u", "postgres", "--"]
    folder = Path(tempfile.mkdtemp(prefix="pgbaselines-pg-"))
    folder.chmod(0o777)
    data, port = folder / "data", 40000 + os.getpid() % 20000
    try:
        steps = [[*as_user, str(pg / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres"],
                 [*as_user, str(pg / "pg_ctl"), "-D", str(data), "-w", "-l", str(folder / "log"), "-o",
                  f"-k {folder} -c listen_addresses='' -p {port}", "start"]]
        for step in steps:
            done = subprocess.run(step, capture_output=True, text=True, timeout=120)
            if done.returncode != 0:
                pytest.skip(f"the PostgreSQL server did not start: {' '.join(step[-2:])}: "
                            f"{(done.stderr or done.stdout).strip().splitlines()[-1:]}")
        yield f"postgresql+psycopg://postgres@/postgres?host={folder}&port={port}"
    finally:
        with contextlib.suppress(Exception):
            subprocess.run([*as_user, str(pg / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"],
                           capture_output=True, timeout=60)
        shutil.rmtree(folder, ignore_errors=True)


def test_two_processes_one_killed_mid_trial(postgres_url, tmp_path):
    import optuna
    from optuna.trial import TrialState

    doc = {**TINY, "iterations": 6, "tune": {**TINY["tune"], "iterations": 6, "trials": 2}}
    exp = tmp_path / "tune.toml"
    exp.write_text(tomli_w.dumps(doc))
    env = {**os.environ, "PGBASELINES_TUNE_GRACE_SECONDS": str(GRACE)}

    def command(name: str) -> list[str]:
        return [sys.executable, "-m", "pgbaselines", "tune", str(exp), "--storage", postgres_url, "--out",
                str(tmp_path / name), "--workers", "1"]

    with (tmp_path / "a.err").open("w") as err:
        killed = subprocess.Popen(command("a"), env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                                  stderr=err)
    other = subprocess.Popen(command("b"), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while not list((tmp_path / "a").glob("trials/*/*/trial-*/seed-*/progress.csv")):
            assert killed.poll() is None and time.time() < deadline, (tmp_path / "a.err").read_text()
            time.sleep(0.02)
        os.killpg(killed.pid, signal.SIGKILL)  # mid-trial: its trial stays RUNNING in the database
        killed.wait(10)
        other.communicate(timeout=300)
        for _ in range(3):  # once the killed trial's heartbeat is stale it is failed and retried
            again = subprocess.run(command("b"), env=env, capture_output=True, text=True, timeout=300)
            if again.returncode == 0:
                break
            time.sleep(GRACE)
        assert again.returncode == 0, again.stderr
    finally:
        for proc in (killed, other):
            if proc.poll() is None:
                proc.kill()
    storage = optuna.storages.RDBStorage(postgres_url)
    counted = {}
    for summary in optuna.study.get_all_study_summaries(storage):
        trials = optuna.load_study(study_name=summary.study_name, storage=storage).get_trials(deepcopy=False)
        assert not [t.number for t in trials if t.state == TrialState.RUNNING]  # every trial accounted for
        finished = [t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
        counted[summary.study_name] = min(len(finished), 2)
        for failed in (t for t in trials if t.state == TrialState.FAIL):  # the killed one, retried
            assert any(t.system_attrs.get("failed_trial") == failed.number for t in trials), failed.number
    assert len(counted) == 2 and set(counted.values()) == {2}  # budget parity
    assert any(t.state == TrialState.FAIL for s in optuna.study.get_all_study_summaries(storage)
               for t in optuna.load_study(study_name=s.study_name, storage=storage).get_trials())
    assert (tmp_path / "b" / "tuned.toml").is_file()
