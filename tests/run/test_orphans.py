"""Workers never outlive the run that started them: ``kill -9`` of the main ``run`` process
alone (not its group), then an immediate resume. Every trial finished before the kill is kept
byte for byte, none is moved to damaged/ or redone, and no worker writes on after the kill."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pgbaselines.run.store import RunStore

COMMON = ('envs = ["Pendulum-v1"]\niterations = 4\n[ppo]\nn_steps = 128\nbatch_size = 64\nn_epochs = 1\n'
          "[eval]\nevery_iterations = 0\nepisodes = 1\n")  # after the top-level keys of each experiment
EXPERIMENTS = {
    # three sb3 trials, each its own unit of work
    "sb3": 'name = "orphan-sb3"\nbaselines = ["vpi"]\nseeds = [0, 1, 2]\n' + COMMON,
    # three vectorised cells of two seeds, each cell one unit
    "vectorized": ('name = "orphan-vec"\nengine = "vectorized"\nbaselines = ["vpi", "b2", "b3"]\nseeds = [0, 1]\n'
                   + COMMON + '[baseline.b2]\nuse = "vpi"\n[baseline.b3]\nuse = "vpi"\n'),
}


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if int(fields[1]) == pid and b"resource_tracker" not in cmdline:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _snapshot(folders: list[Path]) -> dict[str, str]:
    return {str(f): hashlib.sha256(f.read_bytes()).hexdigest() for d in folders for f in sorted(d.rglob("*"))
            if f.is_file()}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process table from /proc (Linux)")
@pytest.mark.parametrize("engine", sorted(EXPERIMENTS))
def test_kill_9_of_the_main_process_alone_then_an_immediate_resume(tmp_path, engine):
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(EXPERIMENTS[engine])
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "pgbaselines", "run", str(exp_file), "--out", str(out), "--workers", "2",
           "--no-report"]
    with (tmp_path / "first.err").open("w") as err:
        proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=err)
    store = RunStore(out)
    workers: list[int] = []
    try:
        deadline = time.time() + 120
        while not any((f / "result.json").exists() for f in store.trial_folders()) and time.time() < deadline:
            assert proc.poll() is None, (tmp_path / "first.err").read_text()
            workers = _children(proc.pid) or workers
            time.sleep(0.02)
        workers = sorted(set(workers) | set(_children(proc.pid)))
        proc.send_signal(signal.SIGKILL)  # the main process only: its workers are not signalled
        proc.wait(10)
        done = [f for f in store.trial_folders() if (f / "result.json").exists()]
        kept = _snapshot(done)
        assert workers and 1 <= len(done) < (3 if engine == "sb3" else 6)
        # at once, in-process (no worker of its own to start: the test stays short)
        resumed = subprocess.run([*cmd[:-2], "1", "--no-report"], capture_output=True, text=True, timeout=300)
        assert resumed.returncode == 0, resumed.stderr
        assert f"{len(done)} already complete" in resumed.stderr
        assert not (out / "damaged").exists()
        assert all(not _alive(pid) for pid in workers)
        assert _snapshot(done) == kept  # the finished trials, byte for byte
        everything = _snapshot(store.trial_folders())
        assert all(store.is_complete(t) for t in _trials(out))
        time.sleep(1.5)  # an orphan would still be writing now
        assert _snapshot(store.trial_folders()) == everything
    finally:
        for pid in [proc.pid, *workers]:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _trials(out: Path) -> list:
    from pgbaselines.run.config import load_experiment

    return load_experiment(str(out / "experiment.toml")).trials()
