"""The Ray backend on a real local Ray instance: same results as the local pool, resumable, and a
worker killed mid-cell retried by Ray to every trial complete exactly once."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest
from rich.console import Console

from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment
from pgbaselines.run.store import RunStore

ray = pytest.importorskip("ray", reason="the `ray` extra is not installed (pip install -e '.[ray]')")

QUIET = Console(stderr=True, quiet=True)
DOC = {
    "name": "ray-tiny",
    "envs": ["Pendulum-v1"],
    "baselines": ["vpi"],
    "seeds": [0, 1],
    "iterations": 2,
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "eval": {"every_iterations": 0, "episodes": 2},
    "save_model": False,
}



@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ray_matches_local_and_resumes(tmp_path, local_ray, csv_numbers):
    exp = experiment_from_document(DOC)
    run_experiment(exp, tmp_path / "local", workers=1, console=QUIET)
    summary = run_experiment(exp, tmp_path / "ray", backend="ray", console=QUIET)
    assert len(summary.completed) == 2 and not summary.failed
    for seed in (0, 1):
        rel = Path(f"Pendulum-v1/vpi/seed-{seed}")
        local, on_ray = tmp_path / "local" / rel / "progress.csv", tmp_path / "ray" / rel / "progress.csv"
        assert csv_numbers(local) == csv_numbers(on_ray)
    # Interrupted on Ray (one trial lost) → resumes on the local backend, and vice versa.
    (tmp_path / "ray" / "Pendulum-v1/vpi/seed-1/result.json").unlink()
    summary = run_experiment(exp, tmp_path / "ray", workers=1, console=QUIET)
    assert (summary.skipped, len(summary.completed)) == (1, 1)
    (tmp_path / "local" / "Pendulum-v1/vpi/seed-0/result.json").unlink()
    summary = run_experiment(exp, tmp_path / "local", backend="ray", console=QUIET)
    assert (summary.skipped, len(summary.completed)) == (1, 1)


def _descends_from_us(pid: int) -> bool:
    """Whether ``pid`` is a descendant of this test process (the local Ray's raylet starts the
    workers), so that nothing but this test's own worker is ever killed."""
    while pid > 1:
        try:
            pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            return False
        if pid == os.getpid():
            return True
    return False


def _unit_workers() -> list[int]:
    """Ray workers of this test now running ``execute_unit`` (Ray titles a busy worker ``ray::<task>``)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            title = (entry / "cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            continue
        if entry.name.isdigit() and title.startswith(b"ray::execute_unit") and _descends_from_us(int(entry.name)):
            found.append(int(entry.name))
    return found


def _kill_once_training(progress: Path, killed: list[int], stop: threading.Event) -> None:
    """SIGKILL the worker of the running cell once its first iteration is written, then stop."""
    while not stop.is_set():
        if progress.exists() and len(progress.read_text().splitlines()) >= 2:
            for pid in _unit_workers():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            if killed:
                return
        time.sleep(0.01)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the Ray worker through /proc (Linux)")
def test_a_worker_killed_mid_cell_is_retried_to_every_trial_once(tmp_path, local_ray, csv_numbers):
    doc = {**DOC, "name": "ray-killed", "engine": "vectorized", "seeds": [0, 1, 2], "iterations": 8}
    exp = experiment_from_document(doc)
    run_dir = tmp_path / "ray"
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_once_training, daemon=True,
                              args=(run_dir / "Pendulum-v1/vpi/seed-0/progress.csv", killed, stop))
    killer.start()
    try:
        summary = run_experiment(exp, run_dir, backend="ray", workers=1, console=QUIET)  # one unit of 3 seeds
    finally:
        stop.set()
        killer.join()
    assert len(killed) == 1, "the running unit's worker was not found and killed"
    # without Ray's retry the killed task would fail its three trials (WorkerCrashedError)
    assert not summary.failed and sorted(r["seed"] for r in summary.completed) == [0, 1, 2]
    store = RunStore(run_dir)
    assert all(store.is_complete(t) for t in exp.trials())  # verified: config, result, every csv row once
    assert not (run_dir / "damaged").exists()
    run_experiment(exp, tmp_path / "local", workers=1, console=QUIET)
    for seed in (0, 1, 2):
        rel = Path(f"Pendulum-v1/vpi/seed-{seed}/progress.csv")
        rows = csv_numbers(run_dir / rel)
        assert [int(r["iteration"]) for r in rows] == list(range(1, 9))
        assert rows == csv_numbers(tmp_path / "local" / rel)
