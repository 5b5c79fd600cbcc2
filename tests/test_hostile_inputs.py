"""Every command against damaged or hostile input it can meet: hand-edited files with wrong
types, absurd sizes (a 5000-digit integer, nesting hundreds deep, files over their size limit,
a CSV with too many columns), links planted where the suite writes, empty selections and paths.
Each ends with one line naming the problem, exit code 2, no traceback, nothing written outside
the folders the command owns, and no lock left behind."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
import tomli_w
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.core.limits import MAX_TEXT_BYTES
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment

TINY = {"name": "hostile", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["vpi"], "seeds": [0], "iterations": 1,
        "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 1}, "eval": {"every_iterations": 1, "episodes": 1},
        "save_model": False}
BIG_INT = "9" * 5000
NESTED = "{a = " * 200 + "1" + "}" * 200


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("hostile") / "run"
    run_experiment(experiment_from_document(TINY), run_dir, workers=1)
    return run_dir


def _exp(tmp: Path, **change) -> str:
    path = tmp / "exp.toml"
    path.write_text(tomli_w.dumps({**TINY, **change}))
    return str(path)


def _run_copy(tmp: Path, finished: Path) -> Path:
    run_dir = tmp / "run"
    shutil.copytree(finished, run_dir, symlinks=True)
    return run_dir


def _plan(tmp: Path, text: str) -> str:
    path = tmp / "plan.toml"
    path.write_text('name = "p"\nexperiment = "quick"\nrandom_episodes = 2\n' + text)
    return str(path)


GOOD_ENV = '[[env]]\nid = "pgbaselines/CarNav-v1"\ntarget_success = 0.5\n'
GOOD_CAND = '[[candidate]]\nname = "a"\nenv = "pgbaselines/CarNav-v1"\n'


def _outside(tmp: Path) -> Path:
    victim = tmp / "outside"
    victim.mkdir(exist_ok=True)
    return victim


def _damaged_link(tmp: Path, finished: Path) -> list[str]:
    run_dir = _run_copy(tmp, finished)
    result = next(run_dir.glob("*/*/seed-0/result.json"))
    result.write_text("{broken")  # claims to be complete, fails the check: would move to damaged/
    (run_dir / "damaged").symlink_to(_outside(tmp))
    return ["run", _exp(tmp), "--out", str(run_dir), "--no-report"]


def _lock_link(command: str) -> Callable[[Path, Path], list[str]]:
    def setup(tmp: Path, finished: Path) -> list[str]:
        run_dir = _run_copy(tmp, finished)
        (run_dir / ".lock").symlink_to(_outside(tmp) / "lock")
        return [command, *([_exp(tmp), "--out"] if command == "run" else []), str(run_dir)]

    return setup


def _report_file_link(tmp: Path, finished: Path) -> list[str]:
    run_dir = _run_copy(tmp, finished)
    (_outside(tmp) / "report.md").write_text("keep")
    (run_dir / "report").mkdir(exist_ok=True)
    (run_dir / "report" / "report.md").unlink(missing_ok=True)
    (run_dir / "report" / "report.md").symlink_to(_outside(tmp) / "report.md")
    return ["report", str(run_dir)]


def _run_folder_file(name: str, content: bytes) -> Callable[[Path, Path], list[str]]:
    def setup(tmp: Path, finished: Path) -> list[str]:
        run_dir = _run_copy(tmp, finished)
        (run_dir / name).write_bytes(content)
        return ["report", str(run_dir)]

    return setup


def _edited_experiment(line: str) -> Callable[[Path, Path], list[str]]:
    def setup(tmp: Path, finished: Path) -> list[str]:
        run_dir = _run_copy(tmp, finished)
        toml = run_dir / "experiment.toml"
        toml.write_text(line + "\n" + toml.read_text())
        return ["report", str(run_dir)]

    return setup


def _tune_folder(toml: bytes | None) -> Callable[[Path, Path], list[str]]:
    """A tuning folder of tune-quick (``toml`` None: its own experiment.toml) with a garbage study
    database, or with the experiment.toml ``toml``."""
    def setup(tmp: Path, finished: Path) -> list[str]:
        from pgbaselines.run.config import load_experiment

        folder = tmp / "tuning"
        folder.mkdir()
        (folder / "studies.db").write_bytes(b"not a database" * 100)
        (folder / "experiment.toml").write_bytes(toml if toml is not None else
                                                  tomli_w.dumps(dict(load_experiment("tune-quick").raw)).encode())
        return ["tune", "tune-quick", "--out", str(folder)]

    return setup


def _other_program(tmp: Path, finished: Path) -> list[str]:
    folder = tmp / "theirs"
    folder.mkdir()
    (folder / "experiment.toml").write_text('name = "x"\nunknown_key = 1\n')
    (folder / "data.bin").write_bytes(b"\0" * 10)
    return ["report", str(folder)]


def _tuned(tmp: Path, tuned: dict) -> str:
    return _exp(tmp, tuned=tuned)


def _probe_setup(tmp: Path, _: Path) -> list[str]:
    return ["calibrate", _plan(tmp, GOOD_ENV + GOOD_CAND), "--out", str(tmp / "cal"), "--only", " , "]


def _unknown_experiment(tmp: Path, _: Path) -> list[str]:
    path = Path(_plan(tmp, GOOD_ENV + GOOD_CAND))
    path.write_text(path.read_text().replace('"quick"', '"no-such-experiment"'))
    return ["calibrate", str(path), "--out", str(tmp / "cal"), "--probe-only"]


GOOD_TRIALS = "env,baseline,seed,final_return,success_rate,counted\nE,vpi,0,1.0,0.5,True\nE,vpi,1,2.0,0.25,True\n"


def _reports(trials: str | bytes = GOOD_TRIALS, curves: bytes | None = None,
             name: str = "a") -> Callable[..., list[str]]:
    """compare of report folder ``name`` (this ``trials.csv``, ``cell_curves.csv.gz``) against a good one."""

    def setup(tmp: Path, _: Path) -> list[str]:
        for folder, text, gz in ((tmp / name, trials, curves), (tmp / "good", GOOD_TRIALS, None)):
            folder.mkdir(parents=True)
            (folder / "trials.csv").write_bytes(text if isinstance(text, bytes) else text.encode())
            if gz is not None:
                (folder / "cell_curves.csv.gz").write_bytes(gz)
        return ["compare", str(tmp / name), str(tmp / "good"), "--out", str(tmp / "cmp")]

    return setup


def _compare_out(where: str) -> Callable[[Path, Path], list[str]]:
    def setup(tmp: Path, finished: Path) -> list[str]:
        args = _reports(name="x/a")(tmp, finished)
        (tmp / "afile").write_text("keep")
        _theirs(tmp)
        out = {"inside": tmp / "x" / "a" / "cmp", "holding": tmp / "x", "file": tmp / "afile",
               "other folder": tmp / "theirs", "same": tmp / "good"}[where]
        return [*args[:-1], str(out)]

    return setup


def _theirs(tmp: Path) -> Path:
    """A folder of someone else's files."""
    (tmp / "theirs").mkdir()
    (tmp / "theirs" / "notes.txt").write_text("keep")
    return tmp / "theirs"


def _gz(text: str) -> bytes:
    import gzip

    return gzip.compress(text.encode())


CELL_HEADER = "env,baseline,iteration,timesteps,series,n,mean,std,p5,p25,p50,p75,p95\n"

CASES: dict[str, tuple[Callable[[Path, Path], list[str]], str]] = {
    # run: --set values, experiment files, tuned.toml provenance, links in the run folder
    "run --set 5000-digit int": (lambda t, f: ["run", _exp(t), "--set", f"iterations={BIG_INT}"], "size limits"),
    "run --set nested table": (lambda t, f: ["run", _exp(t), "--set", f"ppo.n_steps={NESTED}"], "nested more than"),
    "run --set 10**400": (lambda t, f: ["run", _exp(t), "--set", "ppo.n_steps=1" + "0" * 400], "out of range"),
    "run --set n_steps 10**18": (lambda t, f: ["run", _exp(t), "--set", "ppo.n_steps=" + "1" + "0" * 18],
                                 "ppo.n_steps must lie in"),
    "run --set eval.episodes huge": (lambda t, f: ["run", _exp(t), "--set", "eval.episodes=10000000000"],
                                     "eval.episodes must lie in"),
    "run experiment nested": (lambda t, f: ["run", str(_write(t / "n.toml", "x = " + NESTED))], "n.toml"),
    "run experiment 5000-digit": (lambda t, f: ["run", str(_write(t / "d.toml", f"iterations = {BIG_INT}"))],
                                  "invalid TOML"),
    "run experiment too large": (lambda t, f: ["run", str(_write(t / "big.toml", "#" * (MAX_TEXT_BYTES + 1)))],
                                 "larger than"),
    "run bootstrap_reps text": (lambda t, f: ["run", _exp(t, bootstrap_reps="many")], "bootstrap_reps"),
    "run tuned trials text": (lambda t, f: ["run", _tuned(t, {"trials": "many"})], "[tuned].trials"),
    "run tuned best value text": (lambda t, f: ["run", _tuned(t, {"best": {"e": {"vpi": {"value": "high"}}}})],
                                  "must be a finite number"),
    "run tuned pairs list": (lambda t, f: ["run", _tuned(t, {"pairs": [1, 2]})], "[tuned].pairs must be a table"),
    "run tuned seeds text": (lambda t, f: ["run", _tuned(t, {"seeds": "0,1"})], "[tuned].seeds"),
    "run out empty": (lambda t, f: ["run", _exp(t), "--out", ""], "--out: an empty value"),
    "run out inside a run folder": (lambda t, f: ["run", _exp(t), "--out", str(_run_copy(t, f) / "report" / "r")],
                                    "lies inside the run folder"),
    "tune out inside a run folder": (lambda t, f: ["tune", "tune-quick", "--out", str(_run_copy(t, f) / "CarNav-v1")],
                                     "lies inside the run folder"),
    "run out holds other files": (lambda t, f: ["run", _exp(t), "--out", str(_theirs(t))],
                                  "is a folder of other files (notes.txt) and not a run folder"),
    "tune out holds other files": (lambda t, f: ["tune", "tune-quick", "--out", str(_theirs(t))],
                                   "is a folder of other files (notes.txt)"),
    "tune out is a run folder": (lambda t, f: ["tune", "tune-quick", "--out", str(_run_copy(t, f))],
                                 "holds a run folder, not a tuning (no study database)"),
    "tune out experiment.toml damaged": (_tune_folder(b"name = [\n"), "holds a damaged experiment.toml"),
    "tune out studies.db damaged": (_tune_folder(None), "studies.db cannot be opened as the tuning's study database"),
    "report out inside a trial folder": (lambda t, f: ["report", str(run := _run_copy(t, f)), "--out",
                                                       str(run / "CarNav-v1" / "vpi" / "seed-0" / "r")],
                                         "lies inside the trials of"),
    "report out inside damaged/": (lambda t, f: ["report", str(run := _run_copy(t, f)), "--out",
                                                 str(run / "damaged" / "r")], "lies inside the trials of"),
    "run damaged/ is a link": (_damaged_link, "is a symbolic link"),
    "run .lock is a link": (_lock_link("run"), "is a symbolic link"),
    # report: links, damaged files, a folder of another program
    "report .lock is a link": (_lock_link("report"), "is a symbolic link"),
    "report report.md is a link": (_report_file_link, "is a symbolic link"),
    "report experiment.toml binary": (_run_folder_file("experiment.toml", b"\xff\xfe\0"), "is damaged"),
    "report experiment.toml nested": (_run_folder_file("experiment.toml", f"x = {NESTED}".encode()), "is damaged"),
    "report folder of another program": (_other_program, "unknown experiment key"),
    "report bootstrap_reps edited huge": (_edited_experiment("bootstrap_reps = 1000000000000"),
                                          "bootstrap_reps must be an integer in [100, 10000000]"),
    # calibrate: where it writes, checked before any probe
    "calibrate out of another program": (lambda t, f: ["calibrate", "--out", str(_theirs(t)), "--probe-only"],
                                         "which are not candidates of 'paper-tasks'"),
    "calibrate report in a run folder": (lambda t, f: ["calibrate", "--out", str(t / "c"), "--probe-only",
                                                       "--report", str(f)], "not a calibration report"),
    "calibrate report is a file": (lambda t, f: ["calibrate", "--out", str(t / "c"), "--report",
                                                 str(f / "experiment.toml")], "--report"),
    "report out empty": (lambda t, f: ["report", str(f), "--out", ""], "--out: an empty value"),
    # calibrate: plan tables of the wrong shape, empty selections, unknown experiment
    "calibrate env not tables": (lambda t, f: ["calibrate", _plan(t, "env = 5\n" + GOOD_CAND)],
                                 "env must be an array of tables"),
    "calibrate seeds int": (lambda t, f: ["calibrate", _plan(t, "seeds = 3\n" + GOOD_ENV + GOOD_CAND)],
                            "seeds must be a list"),
    "calibrate candidate strings": (lambda t, f: ["calibrate", _plan(t, 'candidate = ["x"]\n' + GOOD_ENV)],
                                    "candidate must be an array of tables"),
    "calibrate --only empty": (lambda t, f: ["calibrate", _plan(t, GOOD_ENV + GOOD_CAND), "--only", ""],
                               "--only: an empty value"),
    "calibrate --only commas": (_probe_setup, "--only: ' , ' names nothing"),
    "calibrate unknown experiment": (_unknown_experiment, "no-such-experiment"),
    # show-env, check-estimators, oc-value, tune, compare
    "show-env episodes huge": (lambda t, f: ["show-env", "pgbaselines/CarNav-v1", "--random-episodes",
                                             "100000000000000000000"], "--random-episodes"),
    "show-env out txt": (lambda t, f: ["show-env", "pgbaselines/CarNav-v1", "--out", str(t / "map.txt")],
                         "give the path of a .png file"),
    "show-env out folder": (lambda t, f: ["show-env", "pgbaselines/CarNav-v1", "--out", str(t)], "not a folder"),
    "show-env seed negative": (lambda t, f: ["show-env", "pgbaselines/CarNav-v1", "--seed", "-1"], "--seed"),
    "check-estimators batches huge": (lambda t, f: ["check-estimators", "--batches", "100000000000000000000"],
                                      "--batches must lie in"),
    "oc-value --set 5000-digit": (lambda t, f: ["oc-value", "pgbaselines/CarNav-v1", "--set", f"horizon={BIG_INT}"],
                                  "size limits"),
    "oc-value resolution huge": (lambda t, f: ["oc-value", "pgbaselines/CarNav-v1", "--set", "resolution=10000000"],
                                 "resolution must be an integer in"),
    "tune --set nested": (lambda t, f: ["tune", "tune-quick", "--set", f"tune.trials={NESTED}"], "nested more than"),
    "tune --set trials 10**15": (lambda t, f: ["tune", "tune-quick", "--set", "tune.trials=1000000000000000"],
                                 "tune.trials must be an integer in"),
    "tune --storage empty": (lambda t, f: ["tune", "tune-quick", "--storage", ""], "--storage: an empty value"),
    "compare out empty": (lambda t, f: ["compare", str(f / "report"), str(f / "report"), "--out", ""],
                          "--out: an empty value"),
    # compare: where it writes, and report folders that are damaged or of another program
    "compare out inside a compared folder": (_compare_out("inside"), "must not be one of the compared folders"),
    "compare out holds a compared folder": (_compare_out("holding"), "lie inside one or hold one"),
    "compare out is a compared folder": (_compare_out("same"), "must not be one of the compared folders"),
    "compare out is a file": (_compare_out("file"), "is not an earlier output of this command"),
    "compare out holds other files": (_compare_out("other folder"), "(no compare.md); give a new or empty folder"),
    "compare trials.csv binary": (_reports(trials=b"\xff\xfe\x00\x01garbage\n"), "trials.csv: not a readable CSV"),
    "compare trials.csv empty": (_reports(trials=""), "trials.csv: not a readable CSV (EmptyDataError)"),
    "compare trials.csv other columns": (_reports(trials="a,b\n1,2\n"), "lacks column(s) env, baseline, seed"),
    "compare trials.csv seeds not integers": (
        _reports(trials=GOOD_TRIALS.replace(",0,", ",x,").replace(",1,", ",1.5,")), "seed 'x' is not an integer"),
    "compare trials.csv too many columns": (_reports(trials=",".join(f"c{i}" for i in range(1500)) + "\n"),
                                            "more than 1,000,000 rows or 1,000 columns"),
    "compare cell_curves not gzip": (_reports(curves=b"env,baseline\nE,vpi\n"), "not a readable gzip CSV"),
    "compare cell_curves truncated": (_reports(curves=_gz(CELL_HEADER * 50)[:30]), "not a readable gzip CSV"),
    "compare cell_curves empty gzip": (_reports(curves=_gz("")), "not a readable gzip CSV (EmptyDataError)"),
    "compare cell_curves other columns": (_reports(curves=_gz("a,b\n1,2\n")),
                                          "cell_curves.csv.gz: lacks column(s) env, baseline, iteration"),
    "compare labels twice": (lambda t, f: [*_reports()(t, f), "--label", "A", "--label", "A"], "labels must differ"),
    "compare one folder": (lambda t, f: [*_reports()(t, f)[:2], "--out", str(t / "cmp")], "give at least two"),
    "compare folder missing": (lambda t, f: ["compare", str(t / "nope"), str(f), "--out", str(t / "cmp")],
                               "is not a folder"),
    # attribute: the same readers as compare, plus the ceiling files and labels
    "attribute trials.csv binary": (lambda t, f: [*_attribute(t, b"\xff\xfe\x00garbage\n")], "not a readable CSV"),
    "attribute folder missing": (lambda t, f: ["attribute", str(t / "nope"), "--out", str(t / "att")],
                                 "is not a folder"),
    "attribute ceiling not JSON": (lambda t, f: [*_attribute(t), "--ceiling", str(_write_in(t / "ceil", "x.json",
                                                                                              "{bad"))],
                                   "x.json: not valid JSON"),
    "attribute labels per folder": (lambda t, f: [*_attribute(t), "--label", "A", "--label", "B"],
                                    "one --label per folder"),
    # perf and the worker counts
    "perf envs seconds NaN": (lambda t, f: ["perf", "envs", "--seconds", "nan"], "--seconds must lie in"),
    "perf envs seconds negative": (lambda t, f: ["perf", "envs", "--seconds", "-1"], "--seconds must lie in"),
    "perf harness iterations 0": (lambda t, f: ["perf", "harness", "--iterations", "0"], "--iterations must lie in"),
    "perf baselines iterations huge": (lambda t, f: ["perf", "baselines", "--iterations", "10000000"],
                                       "--iterations must lie in"),
    "perf engine iterations huge": (lambda t, f: ["perf", "engine", "--iterations", "10000000"],
                                    "--iterations must lie in"),
    "perf oc unknown env": (lambda t, f: ["perf", "oc", "--envs", "CarNav-v9"], "unknown env id 'CarNav-v9'"),
    "perf oc no env": (lambda t, f: ["perf", "oc", "--envs", " , "], "--envs: ' , ' names nothing"),
    "perf evaluation one evaluation": (lambda t, f: ["perf", "evaluation", "--evaluations", "1"],
                                       "--evaluations must lie in [2, 1,000], got 1"),
    "perf evaluation no copies": (lambda t, f: ["perf", "evaluation", "--episodes", "0"], "--episodes must lie in"),
    "perf evaluation unknown env": (lambda t, f: ["perf", "evaluation", "--envs", "CarNav-v9"], "unknown env id"),
    "run workers huge": (lambda t, f: ["run", _exp(t), "--workers", "100000000000000000000"],
                         "--workers must be >= 1 and at most"),
    "tune workers huge": (lambda t, f: ["tune", "tune-quick", "--workers", "5000"], "--workers must be >= 1"),
    "calibrate workers huge": (lambda t, f: ["calibrate", _plan(t, GOOD_ENV + GOOD_CAND), "--workers", "5000"],
                               "--workers must be >= 1"),
    "show-env --json without episodes": (lambda t, f: ["show-env", "pgbaselines/CarNav-v1", "--json"],
                                         "--json prints the outcome rates of --random-episodes N"),
    "check-estimators too few batches": (lambda t, f: ["check-estimators", "--batches", "2"],
                                         "--batches must lie in [30, "),
    "check-estimators batch-size 1": (lambda t, f: ["check-estimators", "--batch-size", "1"],
                                      "--batch-size must lie in [2,"),
    "check-estimators out under a file": (
        lambda t, f: ["check-estimators", "--out", str(_write(t / "f", "x") / "m.md")], "is a file, not a folder"),
}


def _attribute(tmp: Path, trials: str | bytes = GOOD_TRIALS) -> list[str]:
    """``attribute`` of one report folder holding this ``trials.csv``."""
    (tmp / "a").mkdir()
    (tmp / "a" / "trials.csv").write_bytes(trials if isinstance(trials, bytes) else trials.encode())
    return ["attribute", str(tmp / "a"), "--out", str(tmp / "att")]


def _write_in(folder: Path, name: str, text: str) -> Path:
    folder.mkdir()
    (folder / name).write_text(text)
    return folder


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize("case", sorted(CASES))
def test_hostile_input_is_one_line_and_exit_code_2(case, tmp_path, finished, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a wrongly chosen current folder would be written here
    setup, message = CASES[case]
    args = setup(tmp_path, finished)
    before = sorted(p.name for p in tmp_path.iterdir())
    result = CliRunner().invoke(app, args)
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (args, result.output)
    assert message in lines[0] and "Traceback" not in result.output, lines[0]
    outside = tmp_path / "outside"
    if outside.is_dir():  # a link's target: nothing written there, nothing changed
        assert sorted(p.name for p in outside.iterdir()) in ([], ["report.md"]), list(outside.iterdir())
        if (outside / "report.md").exists():
            assert (outside / "report.md").read_text() == "keep"
    assert not list(tmp_path.rglob(".lock.json")) and not [p for p in tmp_path.rglob(".lock") if not p.is_symlink()]
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no folder or file made where it failed
    if case == "report folder of another program":
        assert sorted(p.name for p in (tmp_path / "theirs").iterdir()) == ["data.bin", "experiment.toml"]


def test_a_folder_left_with_only_a_lock_is_run_into(tmp_path):
    """What a first invocation killed before experiment.toml leaves (the lock files) is no one
    else's: the folder is still taken as new."""
    out = tmp_path / "run"
    out.mkdir()
    (out / ".lock").write_text("")
    (out / ".lock.json").write_text('{"pid": 1}')
    result = CliRunner().invoke(app, ["run", _exp(tmp_path), "--out", str(out), "--no-report", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert (out / "CarNav-v1" / "vpi" / "seed-0" / "result.json").is_file()


def test_a_damaged_probe_cache_is_replaced(tmp_path):
    """A probe cache that fails verification is recomputed and replaced (not recomputed on every
    run): a JSON list, a truncated object, rates out of range."""
    from pgbaselines.tools.calibration import load_plan, probe_candidate, read_probe

    plan = load_plan(_plan(tmp_path, GOOD_ENV + GOOD_CAND))
    folder = tmp_path / "a"
    folder.mkdir()
    for damaged in ("[1, 2]", '{"digest": "x", "episodes": 2, "ra', None):
        if damaged is None:  # a well-formed file whose rate lies outside [0, 1]
            good = json.loads((folder / "probe.json").read_text())
            damaged = json.dumps({**good, "rates": {**good["rates"], "goal": 7}})
        (folder / "probe.json").write_text(damaged)
        assert read_probe(folder / "probe.json") is None
        rates = probe_candidate(plan, plan.candidates[0], folder)
        assert read_probe(folder / "probe.json")["rates"] == rates
        stamp = (folder / "probe.json").stat().st_mtime_ns
        assert probe_candidate(plan, plan.candidates[0], folder) == rates  # now a cache hit
        assert (folder / "probe.json").stat().st_mtime_ns == stamp


@pytest.mark.parametrize(("level", "why"), [("CarNav-v1/vpi/seed-0", "a file, not a trial folder"),
                                           ("CarNav-v1", "a file, not a folder of trial folders")])
def test_a_file_where_a_trial_folder_belongs_is_kept_aside_and_the_trial_rerun(level, why, tmp_path, finished):
    """Not a link, not a trial: a file where the layout needs a folder is moved into ``damaged/``
    with why (never deleted: the suite did not write it) and the trial runs again."""
    run_dir = _run_copy(tmp_path, finished)
    shutil.rmtree(run_dir / level)
    (run_dir / level).write_text("someone's notes")
    result = CliRunner().invoke(app, ["run", _exp(tmp_path), "--out", str(run_dir), "--no-report", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert (run_dir / "CarNav-v1" / "vpi" / "seed-0" / "result.json").is_file()
    (kept,) = (run_dir / "damaged" / Path(level).parent).iterdir()
    assert (kept / Path(level).name).read_text() == "someone's notes"
    assert why in (kept / "WHY.txt").read_text()
