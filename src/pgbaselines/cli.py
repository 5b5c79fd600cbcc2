"""The ``pgbaselines`` command line (also ``python -m pgbaselines``).

Every user error (unknown name, bad key or value, missing file) prints one line naming the problem
and the valid choices and exits with code 2; nothing is half-written."""

from __future__ import annotations

import json
import sys
import warnings
from importlib.metadata import entry_points
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from pgbaselines.cli_common import MEMORY_LIMIT_HELP, out_console, user_errors
from pgbaselines.cli_errors import OneLineErrorGroup
from pgbaselines.cli_perf import perf_app
from pgbaselines.cli_until_decided import MAX_SEEDS_HELP, ROUND_HELP, UNTIL_DECIDED_HELP, until_decided_command
from pgbaselines.core.atomic_io import output_root
from pgbaselines.core.config_tools import ConfigError, comma_items, describe_fields
from pgbaselines.envs import check_env_id, env_config_class, env_summaries, task_spec_of
from pgbaselines.envs.adapters import adapter_summaries
from pgbaselines.run.portable import portable_command
from pgbaselines.tune.cli import tune_command

app = typer.Typer(
    cls=OneLineErrorGroup, add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
    help="Benchmark policy-gradient baselines (V^π, Stein, Q-Prop, OC) in one PPO harness.",
)
app.add_typer(perf_app, name="perf")

COMMAND_GROUP = "pgbaselines.commands"


@app.command("list")
@user_errors
def list_command(as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False) -> None:
    """List the registered environments and baselines (each config key with its type, default and meaning)."""
    from pgbaselines.baselines import available_baselines  # lazy: the registry loads every baseline and torch

    envs = env_summaries() | adapter_summaries()
    classes = available_baselines()
    notes: dict[str, dict[str, str]] = {env_id: {} for env_id in envs}
    for env_id in envs:
        try:
            spec = task_spec_of(env_id)
        except ConfigError as err:  # a plug-in adapter's broken TaskSpec must not take the listing down
            spec, notes[env_id]["TaskSpec (RL info)"] = None, f"error: {err}"
        if spec is not None:
            notes[env_id]["TaskSpec (RL info)"] = spec.summary()
        for name, cls in classes.items():
            try:
                notes[env_id].update(cls.env_notes(spec))
            except Exception as err:  # a plug-in's note must not take the listing down
                notes[env_id][f"{name} note"] = f"error: {type(err).__name__}: {err}"
    baselines = {
        name: {
            "summary": cls.summary,
            "requires_task_spec": cls.requires_task_spec,
            # the vectorised engine's form: stacked across seeds, or its hooks called seed by seed
            "batched": cls.is_batched(),
            "config": _fields(cls.Config),
        }
        for name, cls in classes.items()
    }
    env_configs = {env_id: _fields(cfg) for env_id in envs if (cfg := env_config_class(env_id)) is not None}
    from pgbaselines.run.claims import CLAIM_KEY, EXCLUDED_KEY, SEQUENTIAL_KEY, Claim, ExcludedSeeds, SequentialConfig
    from pgbaselines.run.config import DocumentKeys, Experiment, document_fields
    from pgbaselines.run.trial_config import EvalConfig, PPOConfig

    # an experiment file's top-level keys, its [ppo] and [eval], [[claim]], [[excluded_seeds]] and [sequential]
    keys = {f.name for f, _ in document_fields()}
    top = [row for cls in (Experiment, DocumentKeys) for row in _fields(cls) if row["name"] in keys]
    trial_configs = {"experiment": top, "ppo": _fields(PPOConfig), "eval": _fields(EvalConfig), CLAIM_KEY: _fields(
        Claim), EXCLUDED_KEY: _fields(ExcludedSeeds), SEQUENTIAL_KEY: _fields(SequentialConfig)}
    if as_json:
        print(json.dumps({"envs": envs, "env_notes": notes, "env_config": env_configs, "baselines": baselines,
                          "trial_config": trial_configs}, indent=2, default=str))
        return
    columns = sorted({title for n in notes.values() for title in n})
    table = Table(title="environments")
    for title in ("id", "summary", *columns):
        table.add_column(title)
    for env_id, summary in envs.items():
        table.add_row(env_id, summary, *(notes[env_id].get(c, "-") for c in columns))
    out_console.print(table)
    table = Table(title="baselines")
    table.add_column("name")
    table.add_column("summary")
    table.add_column("vectorized engine")
    for name, info in baselines.items():
        table.add_row(name, info["summary"], "batched" if info["batched"] else "per-seed hooks")
    out_console.print(table)
    for title, fields in [*((f"baseline {n}", i["config"]) for n, i in baselines.items()),
                          *((f"env {e}", f) for e, f in env_configs.items()),
                          *((_experiment_title(t), f) for t, f in trial_configs.items())]:
        if not fields:
            continue
        table = Table(title=f"{title}: config keys")
        for column in ("key", "type", "default", "meaning"):
            table.add_column(column)
        for f in fields:
            # escaped: a meaning such as "[ppo]: …" is text, not rich markup
            table.add_row(f["name"], f["type"], escape(repr(f["default"])), escape(f["doc"] or ""))
        out_console.print(table)


def _experiment_title(table: str) -> str:
    """The experiment file's part: its top level, a [table] or an [[array of tables]]."""
    from pgbaselines.run.claims import CLAIM_KEY, EXCLUDED_KEY

    if table == "experiment":
        return "experiment file (top level)"
    return "experiment " + escape(f"[[{table}]]" if table in (CLAIM_KEY, EXCLUDED_KEY) else f"[{table}]")


def _fields(config_class: type) -> list[dict[str, Any]]:
    return [{"name": n, "type": t, "default": d, "doc": doc} for n, t, d, doc in describe_fields(config_class)]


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
    max_cell_seeds: Annotated[int | None, typer.Option(
        help="Vectorised engine: at most this many seeds of a cell per process (less lost to an interrupt).")] = None,
    stop_after: Annotated[str | None, typer.Option(
        help="Start no new unit of work after this wall time (90m, 2h30m, 3600s; each worker's first starts "
             "anyway); running ones finish and are saved, a rerun resumes. Exit code 3 if trials are left.")] = None,
    memory_limit: Annotated[str | None, typer.Option(help=MEMORY_LIMIT_HELP)] = None,
    until_decided: Annotated[bool, typer.Option("--until-decided", help=UNTIL_DECIDED_HELP)] = False,
    max_seeds: Annotated[int | None, typer.Option(help=MAX_SEEDS_HELP)] = None,
    round_: Annotated[int | None, typer.Option("--round", help=ROUND_HELP)] = None,
) -> None:
    """Run (or resume) an experiment grid: env × baseline × seed trials."""
    from pgbaselines.run.config import load_experiment  # lazy: experiment parsing
    from pgbaselines.run.deadline import parse_duration
    from pgbaselines.run.runner import run_experiment  # lazy: torch and stable-baselines3

    def split(text: str | None, flag: str) -> list[str] | None:
        return None if text is None else comma_items(text, flag)

    seed_items = split(seeds, "--seeds") or []
    try:
        seed_list = [int(s) for s in seed_items] or None
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers, got {seeds!r}") from None
    budget = None if stop_after is None else parse_duration(stop_after)
    exp = load_experiment(experiment, set_ or [], split(envs, "--envs"), split(baselines, "--baselines"), seed_list)
    run_dir = out or Path("runs") / exp.name
    runner = dict(workers=workers, backend=backend, address=address, force=force, max_cell_seeds=max_cell_seeds,
                  memory_limit=memory_limit)
    if until_decided or max_seeds is not None or round_ is not None:
        return until_decided_command(exp, run_dir, until_decided, max_seeds, round_, stop_after,
                                     report and _write_report, **runner)
    summary = run_experiment(exp, run_dir, command=["pgbaselines", *sys.argv[1:]], stop_after=budget, **runner)
    print(
        f"{len(summary.completed)} trial(s) run, {summary.skipped} already complete, {len(summary.failed)} failed "
        f"in {summary.wall_seconds:.0f} s → {run_dir}",
        file=sys.stderr,
    )
    for folder, error in summary.failed:
        print(f"failed: {folder}: {error} (see error.txt there)", file=sys.stderr)
    if summary.left:
        print(f"stopped: --stop-after {stop_after} had passed with {summary.left} trial(s) not started; "
              "rerun the same command to resume", file=sys.stderr)
    if report:
        _write_report(run_dir, None)
    if summary.failed:
        raise typer.Exit(1)
    if summary.left:
        raise typer.Exit(3)


def _write_report(run_dir: Path, out: Path | None) -> None:
    from pgbaselines.report.build import write_report  # lazy: pandas, matplotlib, scipy, rliable
    from pgbaselines.run.out_folders import refuse_report_in_trials  # lazy: with the run store
    from pgbaselines.run.store import RunLock  # lazy: the run store and its writers

    if out is not None:
        refuse_report_in_trials(run_dir, out)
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
    if not (experiment := run_dir / "experiment.toml").is_file():
        why = "experiment.toml is not a file" if experiment.exists() else "no experiment.toml"
        raise ConfigError(f"{run_dir} is not a run folder ({why}); give a folder written by `pgbaselines run`")
    _write_report(run_dir, out)


@app.command("compare")
@user_errors
def compare_command(
    folders: Annotated[list[Path], typer.Argument(
        help="Two or more run folders or report folders; the first is the reference.")],
    out: Annotated[Path, typer.Option(help="Folder for compare.md, compare.csv and figures.")] = Path("compare"),
    label: Annotated[list[str] | None, typer.Option(
        help="Name of each folder in the tables, in order (repeat it); default A, B, C, …")] = None,
    label_a: Annotated[str | None, typer.Option(help="Name of the first folder (same as the first --label).")] = None,
    label_b: Annotated[str | None, typer.Option(help="Name of the second folder (same as the second --label).")] = None,
    paired: Annotated[bool, typer.Option(
        help="Also set each seed against the same seed of the reference; refused unless they are the same trials "
        "(run folders of one clean code revision, equal config digests).")] = False,
) -> None:
    """Cells of several folders side by side as distributions: difference of means and P(improvement) with
    bootstrap CIs, Welch and Mann–Whitney tests, evaluation curves overlaid."""
    from pgbaselines.report.compare import write_comparison  # lazy: pandas, matplotlib, scipy, rliable

    for folder in folders:
        if not folder.is_dir():
            raise ConfigError(f"{folder} is not a folder; give run folders (`pgbaselines run`) or report folders")
    if label and (label_a is not None or label_b is not None):
        raise ConfigError("give the labels either as --label (one per folder) or as --label-a/--label-b, not both")
    labels = list(label or [chr(ord("A") + i) if i < 26 else f"F{i}" for i in range(len(folders))])
    for i, given in ((0, label_a), (1, label_b)):
        if given is not None and i < len(labels):
            labels[i] = given
    with output_root(out):  # no write below --out goes through a link
        path = write_comparison(folders, out, labels, paired=paired)
    out_console.print(f"comparison → {path}")


@app.command("attribute")
@user_errors
def attribute_command(
    folders: Annotated[list[Path], typer.Argument(help="Run folders or report folders, in the order of the tables.")],
    out: Annotated[Path, typer.Option(help="Folder for attribution.md and attribution.csv.")] = Path("attribution"),
    label: Annotated[list[str] | None, typer.Option(
        help="Name of each folder in the tables, in order (repeat it); default the folders' names.")] = None,
    ceiling: Annotated[Path | None, typer.Option(
        help="Folder of `oc-value --closed-loop` JSON results: the MPC ceiling line of each env.")] = None,
    reference: Annotated[str, typer.Option(
        help="The control arm: first in each table, P(arm > it) within each folder.")] = "vpi",
    exclude: Annotated[list[str] | None, typer.Option(
        help="A cell to leave out: ARM (in every folder) or LABEL:ARM (repeat it).")] = None,
    claims: Annotated[str | None, typer.Option(
        help="Experiment (packaged name or TOML file) whose [[claim]] tables to attribute; default: those of the "
        "first run folder that declares any.")] = None,
) -> None:
    """What the evidence attributes to the OC-information arms: per env the MPC ceiling, every arm's rates with
    bootstrap CIs and P(arm > reference) within its folder, then one rule-made paragraph per paper claim."""
    from pgbaselines.report.attribution import write_attribution  # lazy: pandas, scipy, rliable

    with output_root(out):  # no write below --out goes through a link
        path = write_attribution(folders, out, label, ceiling=ceiling, reference=reference, exclude=exclude or (),
                                 claims=claims)
    out_console.print(f"attribution → {path}")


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
    stop_after: Annotated[str | None, typer.Option(
        help="Start no new control-arm unit after this wall time (as `run --stop-after`); the report lists "
             "what is done, a rerun resumes. Exit code 3 if trials are left.")] = None,
) -> None:
    """Calibrate a task's open choices against the control arm (plain PPO): probe every candidate,
    train the control arm on those meeting the precondition, pick by the plan's rule, report all."""
    from pgbaselines.run.deadline import parse_duration
    from pgbaselines.run.runner import checked_workers  # lazy: torch and stable-baselines3
    from pgbaselines.run.store import git_revision  # lazy: the run store
    from pgbaselines.tools.calibration import calibrate, check_outputs, load_plan, write_calibration_report

    n_workers = checked_workers(workers)
    budget = None if stop_after is None else parse_duration(stop_after)
    p = load_plan(plan)
    names = comma_items(only, "--only") if only else None
    check_outputs(p, out, report)  # before the probes and the training: a bad folder fails at once
    with output_root(out, *([report] if report else [])):  # no write below them goes through a link
        done = calibrate(p, out, n_workers, names, train=not probe_only, stop_after=budget)
        rows = done.rows
        path = write_calibration_report(p, rows, report or out / "report", git_revision(),
                                        portable_command(["pgbaselines", *sys.argv[1:]], out))
    for r in rows:
        print(f"{r['candidate']:<24} random goal {r.get('random_goal', float('nan')):.3f} trap "
              f"{r.get('random_trap', float('nan')):.3f} | {r['precondition']:<28} | seeds {r['seeds_done']} "
              f"success {r.get('success_rate', float('nan')):.2f} trap {r.get('trap_rate', float('nan')):.2f}"
              f"{'  <- picked' if r['picked'] else ''}", file=sys.stderr)
    print(f"report: {path}", file=sys.stderr)
    if done.failed:
        print(f"failed: {done.failed} control-arm trial(s) (see error.txt in their folders under {out})",
              file=sys.stderr)
        raise typer.Exit(1)
    if done.left:
        print(f"stopped: --stop-after {stop_after} had passed with {done.left} trial(s) not started; "
              "rerun the same command to resume", file=sys.stderr)
        raise typer.Exit(3)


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
    check_env_id(env_id)
    if as_json and random_episodes is None:
        raise ConfigError("--json prints the outcome rates of --random-episodes N; give both, or leave --json out "
                          "to draw the map")
    if not 0 <= seed <= 2**32 - 1:  # numpy's and gymnasium's seed range
        raise ConfigError(f"--seed must lie in [0, {2**32 - 1}], got {seed}")
    if random_episodes is not None:
        from pgbaselines.run.config import load_experiment  # lazy: experiment parsing
        from pgbaselines.run.probe import CONTACTS, OUTCOMES, probe_trial, random_policy_outcomes  # lazy: torch on use
        from pgbaselines.run.runner import check_requirements  # lazy: torch, SB3

        exp = load_experiment(experiment)
        trial = probe_trial(exp, env_id)
        check_requirements([trial])  # spaces the policy takes, gymnasium's API: one line, as for `run`
        rates = random_policy_outcomes(trial, random_episodes)
        if as_json:
            print(json.dumps({"env_id": env_id, "experiment": exp.name, **rates}))
        else:
            parts = ", ".join(f"{k} {rates[k]:.3f}" for k in (*OUTCOMES, "other"))
            if CONTACTS[0] in rates:  # an env that counts wall contacts (PointMaze)
                parts += (f"; touched a wall {rates[CONTACTS[0]]:.3f} of episodes, "
                          f"{rates[CONTACTS[1]]:.1f} contact steps per episode")
            print(f"{env_id}, initial policy of {exp.name!r}, {random_episodes} episodes: {parts}; "
                  f"return {rates['return']:.1f}, length {rates['length']:.1f}")
        return
    from pgbaselines.envs.maps import save_env_map  # lazy: matplotlib

    save_env_map(env_id, out, seed=seed)
    print(f"wrote {out}", file=sys.stderr)


@app.command("check-estimators")
@user_errors
def check_estimators_command(
    batches: Annotated[int, typer.Option(help="Independent batches per row documented unbiased.")] = 10_000,
    batch_size: Annotated[int, typer.Option(help="Samples per batch.")] = 64,
    seed: Annotated[int, typer.Option(help="Seed of the whole check.")] = 0,
    problems: Annotated[str | None, typer.Option(
        help="Comma-separated problems (smooth, clipped, heavy-tailed); default: all.")] = None,
    out: Annotated[Path | None, typer.Option(help="Also write the markdown report here.")] = None,
) -> None:
    """Bias and variance of every baseline's gradient estimator, through its hooks (per seed and
    batched), on one-step problems with a known ∇J; exit 1 if one documented unbiased is biased."""
    from pgbaselines.tools.estimator_check import check_estimators_command as check  # lazy: torch

    chosen = None if problems is None else [p.strip() for p in problems.split(",") if p.strip()]
    rows = check(batches=batches, batch_size=batch_size, seed=seed, out=out, problems=chosen)
    if any(r["failed"] for r in rows):
        raise typer.Exit(1)


def add_plugin_commands() -> None:
    """Commands that packages contribute through the entry-point group ``pgbaselines.commands``
    (e.g. the OC baseline's ``oc-value``): ``name`` becomes ``pgbaselines name``, ``group.name``
    a subcommand of that group (``perf.oc`` → ``pgbaselines perf oc``). Loading one imports only
    its module, so the command line stays fast; user errors get the one-line treatment."""
    groups = {"perf": perf_app}
    known = {c.name for c in app.registered_commands}
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        group, _, name = ep.name.rpartition(".")
        target = groups.get(group) if group else app
        if target is None or (target is app and name in known):
            continue  # an unknown group, or a name the suite already uses
        try:
            command = ep.load()
        except Exception as err:  # a broken plug-in loses its command, not the command line
            print(f"warning: command {ep.name!r} of {ep.value} not loaded: {type(err).__name__}: {err}",
                  file=sys.stderr)
            continue
        wrapped = user_errors(command, plugin=f"{ep.name!r} ({ep.value})") if callable(command) else command
        try:  # typer builds every command when the line is parsed: one it cannot build would stop them all
            trial = typer.Typer()
            trial.command(name)(wrapped)
            typer.main.get_command(trial)
        except Exception as err:
            print(f"warning: command {ep.name!r} of {ep.value} not loaded: {type(err).__name__}: {err}",
                  file=sys.stderr)
            continue
        target.command(name)(wrapped)


add_plugin_commands()


app.command("tune")(user_errors(tune_command))  # pgbaselines.tune: equal-budget tuning (Optuna)


def _warning_line(message: Warning | str, category: type[Warning], *_: object, **__: object) -> str:
    """A warning on the command line is one line (a rejected plug-in, a library's notice), without
    the source line Python's default format echoes after it."""
    return f"warning: {' '.join(str(message).split())}\n"


def main() -> None:
    warnings.formatwarning = _warning_line
    app(prog_name="pgbaselines")


if __name__ == "__main__":
    main()
