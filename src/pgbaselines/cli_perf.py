"""``pgbaselines perf …``: the speed benchmarks, each printing its figures beside a stated reference."""

from __future__ import annotations

from typing import Annotated

import typer

from pgbaselines.cli_common import check_range, print_rows, user_errors
from pgbaselines.core.config_tools import ConfigError, comma_items
from pgbaselines.envs import check_env_id
from pgbaselines.tools.perf_envs import env_perf_table

MAX_SECONDS = 3600.0  # per measured row [s]
MAX_ITERATIONS = 10_000  # PPO iterations per measured row
MAX_REPEATS = 100  # rounds of `perf engine`

def _registered(baselines: str) -> list[str]:
    """The names of ``--baselines``, each a registered baseline."""
    from pgbaselines.baselines import available_baselines  # lazy: the registry loads every baseline and torch

    names = comma_items(baselines, "--baselines")
    unknown = [b for b in names if b not in available_baselines()]
    if unknown:
        raise ConfigError(f"--baselines: {', '.join(unknown)} not registered; "
                          f"valid: {', '.join(available_baselines())}")
    return names


perf_app = typer.Typer(no_args_is_help=True, help="Speed benchmarks (figures and ratios against a reference).")


@perf_app.command("envs")
@user_errors
def perf_envs(seconds: Annotated[float, typer.Option(help="Seconds per measured row.")] = 1.0) -> None:
    """Env-steps/s: single env, batched env at N=1/16/64, SB3 DummyVecEnv (one process, side by side)."""
    check_range("--seconds", seconds, 0.01, MAX_SECONDS)
    print_rows("env steps per second", env_perf_table(seconds_per_row=seconds))


@perf_app.command("harness")
@user_errors
def perf_harness(iterations: Annotated[int, typer.Option(help="PPO iterations per measured row.")] = 3) -> None:
    """BaselinePPO(vpi) against stock SB3 PPO; per-iteration cost of each baseline; worker speed-up."""
    from pgbaselines.tools.perf_harness import harness_perf_tables  # lazy: torch and stable-baselines3

    check_range("--iterations", iterations, 1, MAX_ITERATIONS)
    for title, rows in harness_perf_tables(iterations=iterations):
        print_rows(title, rows)


@perf_app.command("baselines")
@user_errors
def perf_baselines(
    env: Annotated[str, typer.Option(help="Env id the baselines train on.")] = "pgbaselines/CarNav-v1",
    iterations: Annotated[int, typer.Option(help="Interleaved PPO iterations per baseline.")] = 3,
) -> None:
    """Wall and CPU time per PPO iteration of stein and qprop against vpi at the paper's settings (targets 1.5×, 2×)."""
    from pgbaselines.tools.perf_baselines import baseline_cost_table  # lazy: torch

    check_env_id(env)
    check_range("--iterations", iterations, 1, MAX_ITERATIONS)
    print_rows("seconds per PPO iteration against vpi", baseline_cost_table(env, iterations=iterations))


@perf_app.command("engine")
@user_errors
def perf_engine(
    iterations: Annotated[int, typer.Option(help="Measured PPO iterations per row (after one warm-up).")] = 3,
    baselines: Annotated[str, typer.Option(help="Comma-separated baselines to measure.")] = "vpi,oc,stein,qprop",
    seeds: Annotated[str, typer.Option(help="Comma-separated K values (seeds per vectorised cell).")] = "1,10,30,64",
    repeats: Annotated[int, typer.Option(help="Rounds of every measurement; rows show their median and range, "
                                              "verdicts use the median.")] = 1,
) -> None:
    """The vectorised engine (K seeds in one process) against K stock-SB3 trials' work on one core, paper settings."""
    from pgbaselines.tools.perf_engine import engine_perf_rows, stacking_rows  # lazy: torch on use

    check_range("--iterations", iterations, 1, MAX_ITERATIONS)
    check_range("--repeats", repeats, 1, MAX_REPEATS)
    names = _registered(baselines)
    seed_items = comma_items(seeds, "--seeds")
    try:
        ks = [int(k) for k in seed_items]
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers >= 1, got {seeds!r}") from None
    if not ks or any(k < 1 or k > 1000 for k in ks):
        raise ConfigError(f"--seeds must be comma-separated integers in [1, 1000], got {seeds!r}")
    spread = "" if repeats == 1 else f"; median (min–max) of {repeats} rounds"
    print_rows(f"vectorised engine against K sb3 trials, CPU s per PPO iteration ({iterations} measured{spread})",
               engine_perf_rows(names, ks, iterations, repeats))
    print_rows("stacking K actor-critics: forward + backward of one 64-sample minibatch (best of 3)",
               stacking_rows([k for k in ks if k > 1] or [10]))


@perf_app.command("engine-cost")
@user_errors
def perf_engine_cost(
    iterations: Annotated[int, typer.Option(help="Interleaved PPO iterations per cell (after one warm-up).")] = 3,
    baselines: Annotated[str, typer.Option(help="Comma-separated baselines (vpi is always added).")] = (
        "vpi,stein,qprop,oc"),
    envs: Annotated[str, typer.Option(help="Comma-separated env ids.")] = (
        "pgbaselines/CarNav-v1,pgbaselines/QuadTrap-v1"),
    seeds: Annotated[int, typer.Option(help="K, the seeds of each vectorised cell.")] = 8,
) -> None:
    """CPU and wall seconds per iteration of each baseline's K-seed vectorised cell against vpi's, interleaved."""
    from pgbaselines.tools.perf_engine import cell_cost_rows  # lazy: torch on use

    if iterations < 1:
        raise ConfigError(f"--iterations must be >= 1, got {iterations}")
    if not 1 <= seeds <= 1000:
        raise ConfigError(f"--seeds must be an integer in [1, 1000], got {seeds}")
    names = _registered(baselines)
    env_ids = comma_items(envs, "--envs")
    for env in env_ids:
        check_env_id(env)
    print_rows(f"vectorised cells of K = {seeds} seeds, seconds per PPO iteration against vpi "
               f"(median of {iterations} interleaved)", cell_cost_rows(names, env_ids, seeds, iterations))


@perf_app.command("ray")
@user_errors
def perf_ray() -> None:
    """Overhead of the Ray backend against the local process pool on this machine."""
    from pgbaselines.run.ray_backend import import_ray  # lazy: the run store (ray itself on call)
    from pgbaselines.tools.perf_harness import ray_rows  # lazy: torch and stable-baselines3

    import_ray()
    print_rows("Ray backend against the local pool (same grid, same seeds)", ray_rows())


@perf_app.command("evaluation")
@user_errors
def perf_evaluation(
    envs: Annotated[str, typer.Option(help="Comma-separated env ids.")] = "PointMaze_UMaze-v3,pgbaselines/CarNav-v1",
    episodes: Annotated[int, typer.Option(help="Env copies (episodes) per evaluation.")] = 100,
    evaluations: Annotated[int, typer.Option(help="Evaluations per route (the first builds the copies).")] = 3,
) -> None:
    """Evaluation copies built anew each evaluation against one evaluation env reseeded for each (CPU s)."""
    from pgbaselines.tools.perf_evaluation import evaluation_perf_rows  # lazy: the envs' packages

    env_ids = comma_items(envs, "--envs")
    for env_id in env_ids:
        check_env_id(env_id)
    check_range("--episodes", episodes, 1, 10_000)
    check_range("--evaluations", evaluations, 2, 1000)
    print_rows("CPU seconds per evaluation: copies rebuilt vs reused (reseeded)",
               evaluation_perf_rows(env_ids, episodes, evaluations))

