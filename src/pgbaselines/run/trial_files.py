"""A trial folder's files: where they live and whether they make a complete, consistent trial.

Nothing in a run folder is trusted. A trial counts as complete only when every file parses, the
config's digest is the hash of the config it stores, the folder is where that config belongs,
and ``result.json``, ``progress.csv`` and ``eval.csv`` hold numbers of the right kind and range
for exactly the iterations that config schedules. Anything else is named and the trial reruns.
"""

from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path
from typing import Any

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.core.limits import MAX_CSV_BYTES, MAX_CSV_COLUMNS, MAX_CSV_ROWS, load_json
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES
from pgbaselines.run.trial_config import trial_digest

RATE_KEYS = tuple(o.rate_column for o in EPISODE_OUTCOMES)  # fractions of episodes, in [0, 1]


def env_slug(env_id: str) -> str:
    """Folder name of an env id: ``pgbaselines/CarNav-v1`` → ``CarNav-v1``; other namespaces keep
    theirs with ``/`` replaced."""
    return env_id.removeprefix("pgbaselines/").replace("/", "__")


def expected_eval_iterations(iterations: int, every: int) -> list[int]:
    """Iterations after which a trial evaluates: every ``every`` and after the last one."""
    points = {it for it in range(1, iterations + 1) if every > 0 and it % every == 0} | {iterations}
    return sorted(points)


def expected_eval_rows(iterations: int, every: int) -> int:
    return len(expected_eval_iterations(iterations, every))


def read_json_file(path: Path) -> tuple[Any, str | None]:
    """(parsed JSON, None) or (None, why it cannot be read)."""
    try:
        return load_json(path), None
    except FileNotFoundError:
        return None, f"no {path.name}"
    except ConfigError as err:  # unreadable, too large, absurdly nested, out-of-range integers
        return None, f"{path.name} unreadable ({str(err).removeprefix(str(path) + ': ')})"


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _config_problem(folder: Path, config: Any, digest: str | None, layout: bool) -> str | None:
    if not isinstance(config, dict) or not isinstance(config.get("trial"), dict):
        return "config.json is not an object with a 'trial' table"
    trial = config["trial"]
    if digest is not None and config.get("digest") != digest:
        return "config digest differs from the experiment's"
    if config.get("digest") != trial_digest(trial):
        return "config.json's digest is not the hash of the config it stores (edited?)"
    env_id, baseline, seed = trial.get("env_id"), trial.get("baseline"), trial.get("seed")
    if not (isinstance(env_id, str) and isinstance(baseline, str) and _is_int(seed)):
        return "config.json lacks env_id / baseline / seed"
    where = (env_slug(env_id), baseline, f"seed-{seed}")
    if layout and (folder.parent.parent.name, folder.parent.name, folder.name) != where:
        return f"config.json is for {'/'.join(where)}, not for this folder"
    try:
        iterations, every = trial["iterations"], trial["eval"]["every_iterations"]
        steps = trial["ppo"]["n_steps"] * trial["ppo"]["n_envs"]
    except (KeyError, TypeError):
        return "config.json lacks iterations / eval.every_iterations / ppo.n_steps / ppo.n_envs"
    if not all(_is_int(v) and v > 0 for v in (iterations, steps)) or not (_is_int(every) and every >= 0):
        return "config.json's iterations / eval.every_iterations / ppo.n_steps are not counts"
    return None


def _result_problem(result: Any, trial: dict[str, Any]) -> str | None:
    if not isinstance(result, dict):
        return "result.json is not an object"
    for key in ("env_id", "baseline", "seed"):
        if result.get(key) != trial[key]:
            return f"result.json's {key} {result.get(key)!r} is not the config's {trial[key]!r}"
    if result.get("iterations") != trial["iterations"]:
        return f"result.json reports {result.get('iterations')} iterations of {trial['iterations']}"
    timesteps = trial["iterations"] * trial["ppo"]["n_steps"] * trial["ppo"]["n_envs"]
    if result.get("timesteps") != timesteps:
        return f"result.json reports {result.get('timesteps')!r} env steps of {timesteps}"
    for key in RATE_KEYS:
        if not (_is_finite(result.get(key)) and 0.0 <= result[key] <= 1.0):
            return f"result.json's {key} is {result.get(key)!r}, not a fraction in [0, 1]"
    for key in ("return", "length"):
        if not _is_finite(result.get(key)):
            return f"result.json's {key} is {result.get(key)!r}, not a finite number"
    if not (_is_finite(result.get("wall_seconds")) and result["wall_seconds"] >= 0):
        return f"result.json's wall_seconds is {result.get('wall_seconds')!r}, not a duration"
    training = result.get("mean_training_return")
    if training is not None and not _is_finite(training):  # null: no training episode ended
        return f"result.json's mean_training_return is {training!r}, not a finite number or null"
    if not isinstance(result.get("baseline_info", {}), dict):
        return "result.json's baseline_info is not an object"
    return None


def _number(cell: str) -> float | None:
    """A CSV cell as a number; an empty cell (a metric not logged that iteration) is NaN."""
    if cell == "":
        return math.nan
    try:
        return float(cell)
    except ValueError:
        return None


MAX_STEP_COUNT = 2**53  # env steps of a trial: exact as a float, far above any budget


def _step_count(v: float) -> bool:
    """An empty cell (NaN) or a whole number of env steps in [0, 2**53)."""
    return math.isnan(v) or (0.0 <= v < MAX_STEP_COUNT and v == int(v))


def csv_problem(path: Path, iterations: list[int], name: str, fractions: tuple[str, ...] = (),
                counts: tuple[str, ...] = ()) -> str | None:
    """Why ``path`` is not a numeric table with one row per iteration in ``iterations`` (columns
    ``fractions`` in [0, 1], columns ``counts`` whole step counts in [0, 2**53)), or None."""
    try:
        if path.stat().st_size > MAX_CSV_BYTES:
            return f"{name} is larger than {MAX_CSV_BYTES // 2**20} MiB"
        with path.open(newline="") as fh:  # one row more than expected is enough to tell
            lines = list(itertools.islice(csv.reader(fh), min(len(iterations), MAX_CSV_ROWS) + 2))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        return f"{name} unreadable ({type(err).__name__})"
    if not lines or not lines[0] or lines[0][0] != "iteration":
        return f"{name} has no header"
    if len(lines[0]) > MAX_CSV_COLUMNS:
        return f"{name} has {len(lines[0])} columns; at most {MAX_CSV_COLUMNS} are valid"
    header, body = lines[0], lines[1:]
    if any(r and r[0] == "iteration" for r in body):
        return f"{name} has a second header (two writers?)"
    if len(body) != len(iterations) or any(len(r) != len(header) for r in body):
        return f"{name} has {len(body)} complete rows of {len(iterations)}"
    if [r[0] for r in body] != [str(it) for it in iterations]:
        return f"{name} does not hold iterations {iterations[0]}..{iterations[-1]} in order"
    bounded = [i for i, column in enumerate(header) if column.removeprefix("eval/") in fractions]
    steps = [i for i, column in enumerate(header) if column in counts]
    for row_number, row in enumerate(body, start=2):
        values = [_number(cell) for cell in row]
        if any(v is None for v in values):
            return f"{name} line {row_number} holds a value that is not a number"
        if any(not (0.0 <= values[i] <= 1.0) for i in bounded):  # type: ignore[operator]
            return f"{name} line {row_number} holds a rate outside [0, 1]"
        if any(not _step_count(values[i]) for i in steps):  # type: ignore[arg-type]
            return f"{name} line {row_number} holds a step count that is not a whole number in [0, 2**53)"
    return None


def trial_problem(folder: Path, digest: str | None = None, layout: bool = True) -> str | None:
    """Why ``folder`` is not a complete, consistent trial (see the module doc), or None when it
    is. ``digest``: the experiment's digest for this trial, when the caller knows it; ``layout``:
    the folder must sit at ``<env>/<baseline>/seed-<k>`` of its own config (the run store's layout)."""
    config, problem = read_json_file(folder / "config.json")
    if problem is not None:
        return problem
    problem = _config_problem(folder, config, digest, layout)
    if problem is not None:
        return problem
    trial = config["trial"]
    result, problem = read_json_file(folder / "result.json")
    if problem is not None:
        return problem
    if isinstance(result, dict) and result.get("digest") != config["digest"]:
        return "result.json belongs to another config"
    problem = _result_problem(result, trial)
    if problem is not None:
        return problem
    iterations = trial["iterations"]
    return (csv_problem(folder / "progress.csv", list(range(1, iterations + 1)), "progress.csv",
                        counts=("time/total_timesteps",))
            or csv_problem(folder / "eval.csv", expected_eval_iterations(iterations, trial["eval"]["every_iterations"]),
                           "eval.csv", fractions=RATE_KEYS, counts=("timesteps",)))
