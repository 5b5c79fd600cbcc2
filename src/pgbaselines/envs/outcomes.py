"""How an episode of a suite env ends — the outcome vocabulary, defined once for every layer.

An episode ends in one of four ways: **success** (the goal region is reached), **trap** (the trap
region, QuadTrap only), **collision** (an obstacle, a wall, or QuadTrap's turnover) or **timeout**
(the time limit). Each ``Outcome`` carries every name the suite spells it with:

- ``info_key`` — the env's flag in the final ``info``: ``is_success``, ``is_trap``, …
- ``reward_key`` — the env's reward part in every ``info``: ``reward_goal``, ``reward_trap``, …
- ``rate_column`` — the fraction of episodes ending so, as the benchmark writes it: ``success_rate``
  in result.json, trials.csv and summary.csv, ``eval/success_rate`` in eval.csv,
  ``rollout/outcome_success_rate`` in progress.csv (stored run folders are read by these names).
- ``label`` — the short word of the region or event (``goal`` for success): the random-policy
  probe's keys and task_checks.csv's columns.

``code`` is ``TaskSpec.classify``'s integer code of a position that ends the episode so (the
timeout has none: it ends by the step count). ``outcome_rates`` is the one count of outcomes over
the final infos of ended episodes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

# Integer codes of TaskSpec.classify (one per position; vectorised, so plain ints in int64 arrays).
OUTCOME_NONE, OUTCOME_GOAL, OUTCOME_COLLISION, OUTCOME_TRAP = 0, 1, 2, 3


@dataclass(frozen=True)
class Outcome:
    """One way an episode ends (see the module docstring for the names derived from it)."""

    name: str  # "success", "trap", "collision", "timeout"
    label: str  # "goal" for success, else the name
    code: int | None  # TaskSpec.classify code (OUTCOME_*), None for the timeout

    @property
    def info_key(self) -> str:
        return f"is_{self.name}"

    @property
    def reward_key(self) -> str:
        return f"reward_{self.label}"

    @property
    def rate_column(self) -> str:
        return f"{self.name}_rate"


SUCCESS = Outcome("success", "goal", OUTCOME_GOAL)
TRAP = Outcome("trap", "trap", OUTCOME_TRAP)
COLLISION = Outcome("collision", "collision", OUTCOME_COLLISION)
TIMEOUT = Outcome("timeout", "timeout", None)
EPISODE_OUTCOMES: tuple[Outcome, ...] = (SUCCESS, TRAP, COLLISION, TIMEOUT)  # the order of every table


def ended_as(info: Mapping[str, Any]) -> dict[str, bool]:
    """Per outcome name, whether the episode whose final ``info`` this is ended so: the env's
    ``is_<name>`` flag, and a timeout also when gymnasium's ``TimeLimit`` truncated the episode
    (``info["TimeLimit.truncated"]``, as SB3's VecEnvs and ``BatchedVecEnv`` report it), so that
    gymnasium envs without our flags still count their time-limit ends."""
    flags = {o.name: bool(info.get(o.info_key, False)) for o in EPISODE_OUTCOMES}
    if info.get("TimeLimit.truncated", False):
        flags[TIMEOUT.name] = True
    return flags


def outcome_rates(final_infos: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Per outcome name, the fraction of the episodes (one final info each) that ended so; NaN
    for every outcome when no episode ended."""
    n = len(final_infos)
    if not n:
        return {o.name: math.nan for o in EPISODE_OUTCOMES}
    flags = [ended_as(info) for info in final_infos]
    return {o.name: sum(f[o.name] for f in flags) / n for o in EPISODE_OUTCOMES}


# Wall contacts: an event an env may count without it ending anything (PointMaze: the walls stop
# the ball, there is no crash). Such an env puts into every step's ``info`` whether the robot
# touches a wall now (``WALL_CONTACT_KEY``) and how many steps of the episode so far it did
# (``WALL_CONTACT_STEPS_KEY``), so the final info of an episode carries the episode's count.
WALL_CONTACT_KEY = "wall_contact"
WALL_CONTACT_STEPS_KEY = "wall_contact_steps"


def wall_contact_rates(final_infos: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Over the episodes (one final info each) of an env that counts wall contacts:
    ``wall_contact``, the fraction that touched a wall on at least one step, and
    ``wall_contact_steps``, the mean number of such steps per episode. Empty when no episode
    ended or an info lacks the count (an env that does not count contacts)."""
    if not final_infos or any(WALL_CONTACT_STEPS_KEY not in info for info in final_infos):
        return {}
    steps = [float(info[WALL_CONTACT_STEPS_KEY]) for info in final_infos]
    return {WALL_CONTACT_KEY: sum(s > 0 for s in steps) / len(steps),
            WALL_CONTACT_STEPS_KEY: sum(steps) / len(steps)}
