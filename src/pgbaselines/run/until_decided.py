"""``run EXPERIMENT --until-decided``: seeds added in rounds until every claim and comparison is
decided, with verdicts from anytime-valid confidence sequences (``pgbaselines.report.sequential``).

1. The seed list is fixed before any trial: the experiment's seeds, then fresh ones counting up
   from the largest, skipping every seed an ``[[excluded_seeds]]`` table or ``[tuned].seeds``
   names (calibration and tuning seeds), until every env has ``max_seeds`` seeds that count. The
   run folder's experiment is the experiment with this list as its seeds, so every trial is a
   planned trial of the grid (same configs and digests as a plain ``run``).
2. Round 0 trains the experiment's own seeds (``runner.run_experiment``, the one training path).
3. After each round, a look: every claim and comparison from its confidence sequence over the
   seeds trained so far (``report.sequential_claims``), recorded in RUN_DIR/looks.json
   (``run.looks``). Each undecided one asks for ``round_size`` more seeds on its arms (paired arms
   grow together), at most ``max_seeds`` (the cap, where it stays "inconclusive at the cap").
4. The next round trains the next seeds of the list on the cells asked for, and so on until nothing
   undecided is below the cap.

Resumable: the looks recorded are read back (verified) and the rounds continue from the last; a
round whose trials are all complete already (an interrupted invocation) is looked at once. A run
folder of the plain experiment (``run`` with its own seeds) is taken over with ``--force`` (its
trials are the same and are kept).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.claims import CLAIM_KEY, SequentialConfig, excluded_seeds, parse_sequential
from pgbaselines.run.config import Experiment, TrialConfig, experiment_from_document
from pgbaselines.run.deadline import Deadline
from pgbaselines.run.json_files import content_digest
from pgbaselines.run.looks import FORMAT, Cells, cells_json, cells_of, read_looks, write_looks
from pgbaselines.run.store import RunLock

MAX_SEED = 2**31 - 1


@dataclass
class Outcome:
    """What one invocation did."""

    looks: list[dict[str, Any]] = field(default_factory=list)  # every look recorded so far
    finished: bool = False  # nothing undecided below the cap
    trials_run: int = 0
    skipped: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    left: int = 0  # trials of the current round not started (--stop-after); a rerun resumes
    wall_seconds: float = 0.0


def seed_plan(experiment: Experiment, max_seeds: int) -> list[int]:
    """The experiment's seeds, then fresh seeds until every env has ``max_seeds`` that count."""
    excluded = excluded_seeds(experiment.raw, experiment.envs)
    reserved = {s for e in excluded for s in e.seeds} | set(experiment.seeds)
    counting = min(sum(1 for s in experiment.seeds if not any(e.covers(env, s) for e in excluded))
                   for env in experiment.envs)
    plan, seed = list(experiment.seeds), max(experiment.seeds)
    while counting < max_seeds:
        seed += 1
        if seed > MAX_SEED:
            raise ConfigError(f"--max-seeds {max_seeds}: the seed list would pass 2^31 − 1; use a smaller cap")
        if seed not in reserved:
            plan.append(seed)
            counting += 1
    return plan


def _settings(experiment: Experiment, sequential: SequentialConfig, round_size: int, max_seeds: int) -> dict[str, Any]:
    """What the looks depend on besides the trials; a resume with other settings is refused (a claim
    edited between looks would let its verdict be chosen)."""
    return {"alpha": sequential.alpha, "equivalence_band": list(sequential.equivalence_band),
            "round": round_size, "max_seeds": max_seeds,
            "claims_digest": content_digest(experiment.raw.get(CLAIM_KEY, []))}


def _check_arguments(experiment: Experiment, max_seeds: int, round_size: int) -> None:
    if experiment.selection:
        raise ConfigError("--until-decided runs the whole grid: leave out --envs, --baselines and --seeds")
    if not 1 <= round_size <= 10_000:
        raise ConfigError(f"--round must be in [1, 10000] seeds per arm, got {round_size}")
    if not len(experiment.seeds) <= max_seeds <= 100_000:
        raise ConfigError(f"--max-seeds must be at least the experiment's {len(experiment.seeds)} seeds and at most "
                          f"100000, got {max_seeds}")


class Plan:
    """The seed list of an until-decided run and which seeds a round's cells hold."""

    def __init__(self, experiment: Experiment, seeds: list[int]) -> None:
        excluded = excluded_seeds(experiment.raw, experiment.envs)
        self.seeds = seeds
        self.initial = set(experiment.seeds)  # round 0: the experiment's own seeds
        self.counted = {env: [s for s in seeds if not any(e.covers(env, s) for e in excluded)]
                        for env in experiment.envs}
        self.place = {env: {s: i for i, s in enumerate(c)} for env, c in self.counted.items()}
        self.cells = [(env, b) for env in experiment.envs for b in experiment.baselines]

    def initial_counts(self) -> Cells:
        return {(env, b): sum(1 for s in self.counted[env] if s in self.initial) for env, b in self.cells}

    def holds(self, counts: Cells) -> Callable[[str, str, int], bool]:
        """Whether a (env, baseline, seed) trial belongs to a round with ``counts`` seeds per cell."""
        def inside(env: str, baseline: str, seed: int) -> bool:
            place = self.place[env].get(seed)
            return seed in self.initial or (place is not None and place < counts.get((env, baseline), 0))
        return inside


def look(run_dir: Path, plan: Plan, sequential: SequentialConfig, counts: Cells, index: int, round_size: int,
         max_seeds: int) -> dict[str, Any]:
    """The look after round ``index``: every item over the trials the round's cells hold."""
    from pgbaselines.report.load import load_run, trials_frame  # lazy: pandas
    from pgbaselines.report.sequential_claims import look_items, needed_cells

    run = load_run(run_dir)
    inside = plan.holds(counts)
    run = dataclasses.replace(run, trials=[t for t in run.trials if inside(t.env_id, t.baseline, t.seed)])
    every = trials_frame(run)
    trials = every[every["counted"].astype(bool)] if len(every) else every
    items = look_items(run, trials, plan.seeds, sequential)
    following, capped = needed_cells(items, counts, round_size, max_seeds)
    return {"look": index, "seeds": cells_json(counts), "items": [i.to_json() for i in items],
            "capped": sorted(capped), "next": None if following == counts else cells_json(following)}


def run_until_decided(experiment: Experiment, run_dir: Path, max_seeds: int, round_size: int,
                      stop_after: float | None = None, force: bool = False,
                      train: Callable[..., Any] | None = None, **runner: Any) -> Outcome:
    """Rounds of ``runner.run_experiment`` (``runner``: its keyword arguments, e.g. workers,
    backend, command) and a look after each, until decided or capped (see the module docstring)."""
    from pgbaselines.run.runner import run_experiment  # lazy: torch and stable-baselines3

    train = train or run_experiment
    _check_arguments(experiment, max_seeds, round_size)
    sequential = parse_sequential(experiment.raw)
    seeds = seed_plan(experiment, max_seeds)
    planned = experiment_from_document({**experiment.raw, "seeds": seeds})
    plan = Plan(experiment, seeds)
    settings = _settings(experiment, sequential, round_size, max_seeds)
    record = read_looks(run_dir) if Path(run_dir).is_dir() else None
    if record is not None and (record["settings"] != settings or record["plan"] != seeds):
        was = record["settings"]
        changed = [k for k in settings if was.get(k) != settings[k]] or ["the seed list (the excluded seeds)"]
        raise ConfigError(f"{run_dir} holds looks of --round {was.get('round')} --max-seeds {was.get('max_seeds')} "
                          f"(alpha {was.get('alpha')}, band {was.get('equivalence_band')}); changed: "
                          f"{', '.join(changed)}; rerun with the looks' settings to resume, or give another --out")
    record = record or {"format": FORMAT, "experiment": experiment.name, "settings": settings, "plan": seeds,
                        "initial_seeds": list(experiment.seeds), "looks": []}
    outcome = Outcome(looks=record["looks"])
    deadline = Deadline(stop_after)
    first = True
    while True:
        looks = record["looks"]
        if looks and looks[-1]["next"] is None:
            outcome.finished = True
            return outcome
        counts = cells_of(looks[-1]["next"], "next") if looks else plan.initial_counts()
        inside = plan.holds(counts)

        def only(trial: TrialConfig, inside: Callable[[str, str, int], bool] = inside) -> bool:
            return inside(trial.env_id, trial.baseline, trial.seed)

        summary = train(planned, run_dir, force=force and first, stop_after=deadline.remaining(), only=only,
                        **runner)
        outcome.trials_run += len(summary.completed)
        outcome.skipped += summary.skipped if first else 0  # a later round's skipped trials are earlier rounds'
        first = False
        outcome.failed += summary.failed
        outcome.left = summary.left
        outcome.wall_seconds += summary.wall_seconds
        if summary.failed or summary.left:
            return outcome
        with RunLock(run_dir, runner.get("command") or sys.argv):  # no other command writes the folder meanwhile
            looks.append(look(run_dir, plan, sequential, counts, len(looks), round_size, max_seeds))
            write_looks(run_dir, record)
        _print_look(looks[-1])
        if deadline.passed() and looks[-1]["next"] is not None:
            outcome.left = sum(cells_of(looks[-1]["next"], "next").values()) - sum(counts.values())
            return outcome


def _print_look(entry: dict[str, Any]) -> None:
    items = entry["items"]
    decided = sum(1 for i in items if i["verdict"] not in ("inconclusive", "undecided"))
    sizes = sorted({n for _, _, n in entry["seeds"]})
    print(f"look {entry['look']}: {decided} of {len(items)} decided ({len(entry['capped'])} at the cap); seeds per "
          f"cell {sizes[0]}–{sizes[-1]}" + ("; done" if entry["next"] is None else ""), file=sys.stderr)
