"""The ``pgbaselines`` command line (also ``python -m pgbaselines``).

Every user error (unknown name, bad key or value, missing file) prints one line naming the
problem and the valid choices and exits with code 2; nothing is half-written.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.table import Table

from pgbaselines.envs.config_tools import ConfigError
from pgbaselines.tune.cli import tune_command

app = typer.Typer(
    add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
    help="Benchmark policy-gradient baselines (V^π, Stein, Q-Prop, OC) in one PPO harness.",
)
perf_app = typer.Typer(no_args_is_help=True, help="Speed benchmarks (figures and ratios against a reference).")
app.add_typer(perf_app, name="perf")

F = TypeVar("F", bound=Callable[..., Any])
out_console = Console(width=None if sys.stdout.isatty() else 200)
DEFAULT_OC_ENVS = ("pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1")


def user_errors(fn: F) -> F:
    """Turn user errors into one line on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            raise typer.Exit(2) from None
        except FileNotFoundError as err:
            print(f"error: no such file or folder: {err.filename or err}", file=sys.stderr)
            raise typer.Exit(2) from None
        except (NotADirectoryError, FileExistsError, IsADirectoryError, PermissionError) as err:
            # a path given on the command line that cannot be a folder or be written
            print(f"error: cannot use {err.filename or err}: {err.strerror or err}", file=sys.stderr)
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


@app.command("list")
@user_errors
def list_command(as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False) -> None:
    """List the registered environments and baselines (with their config fields)."""
    from pgbaselines.baselines import available_baselines
    from pgbaselines.envs import env_summaries
    from pgbaselines.envs.config_tools import describe_fields

    envs = env_summaries()
    oc_models = {env_id: _oc_model_choice(env_id) for env_id in envs}
    baselines = {
        name: {
            "summary": cls.summary,
            "requires_task_spec": cls.requires_task_spec,
            "config": [{"name": n, "type": t, "default": d} for n, t, d in describe_fields(cls.Config)],
        }
        for name, cls in available_baselines().items()
    }
    if as_json:
        print(json.dumps({"envs": envs, "oc_models": oc_models, "baselines": baselines}, indent=2, default=str))
        return
    table = Table(title="environments")
    table.add_column("id")
    table.add_column("summary")
    table.add_column("OC model (paper §III-B selection)")
    for env_id, summary in envs.items():
        choice = oc_models[env_id]
        why = "; ".join(f"{c['model']}: {c['verdict']}" for c in choice["candidates"])
        table.add_row(env_id, summary, f"{choice['chosen']} — {why}")
    out_console.print(table)
    table = Table(title="baselines")
    table.add_column("name")
    table.add_column("summary")
    table.add_column("config (defaults)")
    for name, info in baselines.items():
        fields = ", ".join(f"{f['name']}={f['default']!r}" for f in info["config"]) or "-"
        table.add_row(name, info["summary"], fields)
    out_console.print(table)


def _oc_model_choice(env_id: str) -> dict[str, Any]:
    """The OC model the selection rule picks for an env, and each candidate's verdict."""
    from pgbaselines.baselines.oc.selection import select_model
    from pgbaselines.envs import task_spec_of

    spec = task_spec_of(env_id)
    if spec is None:
        return {"chosen": "-", "candidates": []}
    try:
        choice = select_model(spec)
    except ConfigError as err:
        return {"chosen": "none", "candidates": [{"model": "-", "verdict": str(err)}]}
    candidates = [{"model": c.model, "verdict": c.reason(spec)} for c in choice.checks]
    return {"chosen": f"{choice.model.name} (the simplest passing candidate)", "candidates": candidates}


@app.command("run")
@user_errors
def run_command(
    experiment: Annotated[str, typer.Argument(help="Packaged experiment (quick, paper, …) or a TOML path.")] = "quick",
    out: Annotated[Path | None, typer.Option(help="Run folder (default runs/<experiment>).")] = None,
    workers: Annotated[int | None, typer.Option(help="Parallel trials (default: the machine's cores).")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override, e.g. ppo.n_steps=256.")] = None,
    envs: Annotated[str | None, typer.Option(help="Comma-separated env ids to run.")] = None,
    baselines: Annotated[str | None, typer.Option(help="Comma-separated baselines to run.")] = None,
    seeds: Annotated[str | None, typer.Option(help="Comma-separated seeds to run.")] = None,
    backend: Annotated[str, typer.Option(help="local | ray")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address (with --backend ray).")] = None,
    force: Annotated[bool, typer.Option(help="Reuse a run folder that holds a different experiment.")] = False,
    report: Annotated[bool, typer.Option(help="Write the report of the run folder at the end.")] = True,
) -> None:
    """Run (or resume) an experiment grid: env × baseline × seed trials."""
    from pgbaselines.run.config import load_experiment
    from pgbaselines.run.runner import run_experiment

    def split(text: str | None, flag: str = "") -> list[str] | None:
        if text is None:
            return None
        items = [s.strip() for s in text.split(",") if s.strip()]
        if not items:
            raise ConfigError(f"{flag}: {text!r} names nothing; give comma-separated values or leave the flag out")
        return items

    try:
        seed_list = [int(s) for s in split(seeds, "--seeds") or []] or None
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers, got {seeds!r}") from None
    exp = load_experiment(experiment, set_ or [], split(envs, "--envs"), split(baselines, "--baselines"), seed_list)
    run_dir = out or Path("runs") / exp.name
    summary = run_experiment(
        exp, run_dir, workers=workers, backend=backend, address=address, force=force,
        command=["pgbaselines", *sys.argv[1:]],
    )
    print(
        f"{len(summary.completed)} trial(s) run, {summary.skipped} already complete, {len(summary.failed)} failed "
        f"in {summary.wall_seconds:.0f} s → {run_dir}",
        file=sys.stderr,
    )
    for folder, error in summary.failed:
        print(f"failed: {folder}: {error} (see error.txt there)", file=sys.stderr)
    if report:
        _write_report(run_dir, None)
    if summary.failed:
        raise typer.Exit(1)


def _write_report(run_dir: Path, out: Path | None) -> None:
    from pgbaselines.run.store import RunLock

    try:
        from pgbaselines.report.build import write_report
    except ImportError:
        from pgbaselines.report.summary import print_summary

        print_summary(run_dir, out_console)
        return
    with RunLock(run_dir, ["pgbaselines", *sys.argv[1:]]):  # no run writes the folder meanwhile
        path = write_report(run_dir, out)
    print(f"report: {path}", file=sys.stderr)


@app.command("report")
@user_errors
def report_command(
    run_dir: Annotated[Path, typer.Argument(help="A run folder written by `pgbaselines run`.")],
    out: Annotated[Path | None, typer.Option(help="Report folder (default RUN_DIR/report).")] = None,
) -> None:
    """Write trials.csv, curves.csv.gz, summary.csv, report.md and figures for a run folder."""
    if not (run_dir / "experiment.toml").is_file():
        raise ConfigError(
            f"{run_dir} is not a run folder (no experiment.toml); give a folder written by `pgbaselines run`"
        )
    _write_report(run_dir, out)


@app.command("calibrate")
@user_errors
def calibrate_command(
    plan: Annotated[str, typer.Argument(help="Packaged calibration plan or a TOML path.")] = "paper-tasks",
    out: Annotated[Path, typer.Option(help="Folder for the probes and the control arm's runs.")] = Path(
        "runs/calibration"),
    workers: Annotated[int | None, typer.Option(help="Parallel trials (default: the machine's cores).")] = None,
    only: Annotated[str | None, typer.Option(help="Comma-separated candidates to probe and train.")] = None,
    probe_only: Annotated[bool, typer.Option("--probe-only", help="Probe the candidates, train nothing.")] = False,
    report: Annotated[Path | None, typer.Option(help="Report folder (default OUT/report).")] = None,
) -> None:
    """Calibrate a task's open choices against the control arm (plain PPO): probe every candidate,
    train the control arm on those meeting the precondition, pick by the plan's rule, report all."""
    from pgbaselines.run.runner import default_workers
    from pgbaselines.run.store import git_revision
    from pgbaselines.tools.calibration import calibrate, load_plan, write_calibration_report

    n_workers = workers if workers is not None else default_workers()
    if n_workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {n_workers}")
    p = load_plan(plan)
    names = [s.strip() for s in only.split(",") if s.strip()] if only else None
    rows = calibrate(p, out, n_workers, names, train=not probe_only)
    path = write_calibration_report(p, rows, report or out / "report", git_revision(),
                                    " ".join(["pgbaselines", *sys.argv[1:]]))
    for r in rows:
        print(f"{r['candidate']:<24} random goal {r.get('random_goal', float('nan')):.3f} trap "
              f"{r.get('random_trap', float('nan')):.3f} | {r['precondition']:<28} | seeds {r['seeds_done']} "
              f"success {r.get('success_rate', float('nan')):.2f} trap {r.get('trap_rate', float('nan')):.2f}"
              f"{'  <- picked' if r['picked'] else ''}", file=sys.stderr)
    print(f"report: {path}", file=sys.stderr)


@app.command("show-env")
@user_errors
def show_env_command(
    env_id: Annotated[str, typer.Argument(help="Env id, e.g. pgbaselines/QuadTrap-v1.")],
    out: Annotated[Path, typer.Option(help="PNG file to write.")] = Path("env.png"),
    seed: Annotated[int, typer.Option(help="Seed of the sample state whose rays are drawn.")] = 0,
    random_episodes: Annotated[int | None, typer.Option(
        help="Instead of drawing: outcome rates of the experiment's untrained policy over N episodes.")] = None,
    experiment: Annotated[str, typer.Option(help="Experiment whose initial policy --random-episodes runs.")] = "paper",
    as_json: Annotated[bool, typer.Option("--json", help="With --random-episodes: print JSON.")] = False,
) -> None:
    """Draw an env's map: obstacles, start, goal, trap and the lidar rays of a sample state; or,
    with --random-episodes N, the outcome rates of an experiment's initial policy on it."""
    from pgbaselines.run.config import check_env_id

    check_env_id(env_id)
    if random_episodes is not None:
        from pgbaselines.run.config import load_experiment
        from pgbaselines.run.probe import OUTCOMES, probe_trial, random_policy_outcomes

        exp = load_experiment(experiment)
        trial = probe_trial(exp, env_id)
        rates = random_policy_outcomes(trial, random_episodes)
        if as_json:
            print(json.dumps({"env_id": env_id, "experiment": exp.name, **rates}))
        else:
            parts = ", ".join(f"{k} {rates[k]:.3f}" for k in (*OUTCOMES, "other"))
            print(f"{env_id}, initial policy of {exp.name!r}, {random_episodes} episodes: {parts}; "
                  f"return {rates['return']:.1f}, length {rates['length']:.1f}")
        return
    from pgbaselines.envs.maps import save_env_map

    save_env_map(env_id, out, seed=seed)
    print(f"wrote {out}", file=sys.stderr)


@app.command("oc-value")
@user_errors
def oc_value_command(
    env_id: Annotated[str, typer.Argument(help="Env id with a TaskSpec, e.g. pgbaselines/CarNav-v1.")],
    set_: Annotated[list[str] | None, typer.Option("--set", help="OC config override, e.g. horizon=40.")] = None,
    out: Annotated[Path, typer.Option(help="Folder for the heatmap and trajectory plots.")] = Path("oc-value"),
    as_json: Annotated[bool, typer.Option("--json", help="Print the stats (with acceptance) as JSON.")] = False,
) -> None:
    """Build (or load from cache) V_oc for an env, print its acceptance check and draw its value
    heatmap (paper Fig. 4). Exits 1 when V_oc fails the acceptance check."""
    from pgbaselines.baselines.oc.value_map import oc_value_command as build
    from pgbaselines.run.config import _parse_value, check_env_id

    check_env_id(env_id)
    overrides = {}
    for item in set_ or []:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value")
        key, value = item.split("=", 1)
        overrides[key.strip()] = _parse_value(value.strip())
    stats = build(env_id, overrides, out, as_json=as_json)
    check = stats.get("acceptance") or {}
    if not check.get("passed", False):
        print(f"V_oc of {env_id} fails the acceptance check: {'; '.join(check.get('failing', ['not computed']))}",
              file=sys.stderr)
        raise typer.Exit(1)


@app.command("check-estimators")
@user_errors
def check_estimators_command(
    batches: Annotated[int, typer.Option(help="Independent batches per variant.")] = 400,
    batch_size: Annotated[int, typer.Option(help="Samples per batch.")] = 64,
    seed: Annotated[int, typer.Option(help="Seed of the whole check.")] = 0,
    out: Annotated[Path | None, typer.Option(help="Also write the markdown table here.")] = None,
) -> None:
    """Bias and variance of each baseline's gradient estimator on an analytic problem."""
    from pgbaselines.tools.estimator_check import check_estimators_command as check

    check(batches=batches, batch_size=batch_size, seed=seed, out=out)


def _print_rows(title: str, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    table = Table(title=title)
    for key in rows[0]:
        table.add_column(str(key))
    for row in rows:
        table.add_row(*(f"{v:,.3g}" if isinstance(v, float) else str(v) for v in row.values()))
    out_console.print(table)


@perf_app.command("envs")
@user_errors
def perf_envs(seconds: Annotated[float, typer.Option(help="Seconds per measured row.")] = 1.0) -> None:
    """Env-steps/s: single env, batched env at N=1/16/64, SB3 DummyVecEnv (one process, side by side)."""
    from pgbaselines.tools.perf_envs import env_perf_table

    _print_rows("env steps per second", env_perf_table(seconds_per_row=seconds))


@perf_app.command("harness")
@user_errors
def perf_harness(iterations: Annotated[int, typer.Option(help="PPO iterations per measured row.")] = 3) -> None:
    """BaselinePPO(vpi) against stock SB3 PPO; per-iteration cost of each baseline; worker speed-up."""
    from pgbaselines.tools.perf_harness import harness_perf_tables

    for title, rows in harness_perf_tables(iterations=iterations):
        _print_rows(title, rows)


@perf_app.command("ray")
@user_errors
def perf_ray() -> None:
    """Overhead of the Ray backend against the local process pool on this machine."""
    from pgbaselines.run.ray_backend import _import_ray
    from pgbaselines.tools.perf_harness import ray_rows

    _import_ray()
    _print_rows("Ray backend against the local pool (same grid, same seeds)", ray_rows())


@perf_app.command("oc")
@user_errors
def perf_oc(
    envs: Annotated[str, typer.Option(help="Comma-separated env ids.")] = ",".join(DEFAULT_OC_ENVS),
) -> None:
    """OC dataset build time: 1 vs 2 workers, warm vs cold starts, cache hit."""
    from pgbaselines.baselines.oc.value_map import oc_perf_table

    _print_rows("OC value-function build", oc_perf_table([e.strip() for e in envs.split(",") if e.strip()]))


app.command("tune")(user_errors(tune_command))  # pgbaselines.tune: equal-budget tuning (Optuna)


def main() -> None:
    app(prog_name="pgbaselines")


if __name__ == "__main__":
    main()
