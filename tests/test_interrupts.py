"""Real SIGINT/SIGTERM on the command line's subprocesses: one line, exit code 130, no
traceback, nothing half-written (run, tune, report, oc-value, calibrate), and a rerun resumes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import tomli_w

from pgbaselines.run.config import load_experiment
from pgbaselines.run.processes import INTERRUPTED
from pgbaselines.run.runner import run_experiment
from pgbaselines.run.store import RunStore

PENDULUM = {"envs": ["Pendulum-v1"], "iterations": 4, "ppo": {"n_steps": 128, "batch_size": 64, "n_epochs": 1},
            "eval": {"every_iterations": 0, "episodes": 1}}


def _start(args: list[str], tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    err = tmp_path / "stderr.txt"
    with err.open("w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "pgbaselines", *args], start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=fh)
    return proc, err


def _interrupt_when(proc: subprocess.Popen, err: Path, ready: Callable[[], bool], signum: int, group: bool) -> str:
    """Send ``signum`` (to the process group, as a terminal's Ctrl-C does, or to the main process
    alone) once ``ready()``; returns stderr after the process ended."""
    try:
        deadline = time.time() + 120
        while not ready():
            assert proc.poll() is None and time.time() < deadline, err.read_text()
            time.sleep(0.02)
        if group:
            os.killpg(proc.pid, signum)
        else:
            proc.send_signal(signum)
        assert proc.wait(60) == 130, err.read_text()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = err.read_text()
    assert "Traceback" not in text and text.strip().splitlines()[-1] == INTERRUPTED, text
    return text


def _no_litter(folder: Path) -> None:
    left = [p.name for p in folder.rglob("*") if p.name.startswith(".") and p.name != ".lock.json"]
    assert not left and not (folder / ".lock.json").exists(), left


def test_ctrl_c_during_run_with_workers_then_resume(tmp_path):
    exp = tmp_path / "exp.toml"
    exp.write_text(tomli_w.dumps({"name": "intr", "baselines": ["vpi"], "seeds": [0, 1, 2, 3, 4, 5], **PENDULUM}))
    out = tmp_path / "run"
    args = ["run", str(exp), "--out", str(out), "--workers", "2", "--no-report"]
    proc, err = _start(args, tmp_path)
    store = RunStore(out)
    _interrupt_when(proc, err, lambda: any((f / "result.json").exists() for f in store.trial_folders()),
                    signal.SIGINT, group=True)
    folders = store.trial_folders()
    assert folders and all((f / "result.json").exists() for f in folders)  # no half-written trial folder
    _no_litter(out)
    resumed = subprocess.run([sys.executable, "-m", "pgbaselines", *args[:-2], "1", "--no-report"],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0 and f"{len(folders)} already complete" in resumed.stderr, resumed.stderr


def test_sigterm_during_report_keeps_the_old_report(tmp_path):
    exp = tmp_path / "exp.toml"
    exp.write_text(tomli_w.dumps({"name": "rep", "baselines": ["vpi"], "seeds": [0], **PENDULUM}))
    out = tmp_path / "run"
    run_experiment(load_experiment(str(exp)), out, workers=1)
    (out / "report" / "figures").mkdir(parents=True)  # an earlier report (its content does not matter here)
    (out / "report" / "report.md").write_text("# the earlier report\n")
    (out / "report" / "figures" / "curves.png").write_bytes(b"earlier figure")
    old = {str(p): p.read_bytes() for p in (out / "report").rglob("*") if p.is_file()}
    proc, err = _start(["report", str(out)], tmp_path)
    _interrupt_when(proc, err, lambda: any(out.glob(".report.new.*/trials.csv")), signal.SIGTERM, group=False)
    assert {str(p): p.read_bytes() for p in (out / "report").rglob("*") if p.is_file()} == old
    _no_litter(out)


def test_ctrl_c_during_tune_with_workers(tmp_path):
    from tests.tune.conftest import TINY

    exp = tmp_path / "tune.toml"
    exp.write_text(tomli_w.dumps({**TINY, "tune": {**TINY["tune"], "trials": 6}}))
    out = tmp_path / "tune"
    proc, err = _start(["tune", str(exp), "--out", str(out), "--workers", "2"], tmp_path)
    err_text = _interrupt_when(proc, err, lambda: any(out.glob("trials/*/*/trial-*/seed-*/config.json")),
                               signal.SIGINT,
                    group=True)
    assert not (out / ".lock.json").exists()
    unfinished = [str(f) for f in out.glob("trials/*/*/trial-*/seed-*") if not (f / "result.json").exists()]
    assert not unfinished, (unfinished, err_text)


def test_ctrl_c_during_an_oc_value_build_leaves_no_cache_entry(tmp_path):
    """Ctrl-C while the MPC solves run (its pool workers get it too, as from a terminal): one line,
    exit 130, and the cache holds no entry, whole or half-built, and no leftovers; the output
    folder holds no partial report."""
    cache, out = tmp_path / "cache", tmp_path / "out"
    args = ["oc-value", "pgbaselines/CarNav-v1", "--set", f"cache_dir={cache}", "--set", "n_starts=400",
            "--set", "n_workers=2", "--out", str(out)]
    proc, err = _start(args, tmp_path)
    started = time.time()
    _interrupt_when(proc, err, lambda: time.time() - started > 6.0 and cache.exists(), signal.SIGINT, group=True)
    assert list(cache.rglob("*")) == []  # no entry, no half-built folder, no lock file
    assert not out.exists() or not any(out.rglob("*")), list(out.rglob("*"))


def test_ctrl_c_during_calibrate_with_workers_then_resume(tmp_path):
    """Ctrl-C to the process group while the control arm trains: one line, exit 130, no trial
    folder without its result.json, no lock; the same command then finishes the calibration."""
    from tests.tools.test_calibration import CANDIDATES, TINY_EXPERIMENT, _plan

    plan = _plan(tmp_path, CANDIDATES)
    (tmp_path / "tiny.toml").write_text(TINY_EXPERIMENT.replace("iterations = 1", "iterations = 30"))
    out = tmp_path / "cal"
    args = ["calibrate", str(plan), "--out", str(out), "--workers", "2", "--report", str(tmp_path / "report")]
    proc, err = _start(args, tmp_path)
    _interrupt_when(proc, err, lambda: any(out.rglob("seed-*/progress.csv")), signal.SIGINT, group=True)
    half = [str(p.parent) for p in out.rglob("seed-*/config.json") if not (p.parent / "result.json").exists()]
    assert not half, half
    assert not list(out.rglob(".lock.json")) and not (tmp_path / "report").exists()
    resumed = subprocess.run([sys.executable, "-m", "pgbaselines", *args], capture_output=True, text=True,
                             timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert (tmp_path / "report" / "candidates.csv").exists()
