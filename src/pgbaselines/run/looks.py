"""``looks.json``: the record of ``run --until-decided`` in its run folder, one entry per look.

Written atomically (``json_files.atomic_write_json``) after each round, never edited in place: a
new look is appended to what was read and verified. The file carries a digest of its content
(``json_files.content_digest``), so a reader tells a damaged or hand-edited record from the one
the command wrote, and refuses it in one line. Layout::

    {"format": 1, "experiment": "paper",
     "settings": {"alpha": 0.05, "equivalence_band": [0.45, 0.55], "round": 10, "max_seeds": 300,
                  "claims_digest": "…"},  # the [[claim]] tables the looks were made with
     "plan": [5, 6, …],            # the seed list, fixed before the first trial: the experiment's
                                   # seeds, then fresh ones (no excluded, calibration or tuning seed)
     "initial_seeds": [5, …],      # the experiment's own seeds (round 0)
     "looks": [{"look": 0, "seeds": [[env, baseline, seeds that count], …],
                "items": [Item.to_json(), …], "capped": [ids], "next": [[env, baseline, n], …] | null}],
     "digest": "<16 hex digits>"}

A look's ``next`` is the seeds per cell of the following round (``null``: nothing is undecided
below the cap, the command is done).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.core.limits import load_json
from pgbaselines.run.json_files import atomic_write_json, content_digest

LOOKS_FILE = "looks.json"
FORMAT = 1
Cells = dict[tuple[str, str], int]


def cells_json(cells: Mapping[tuple[str, str], int]) -> list[list[Any]]:
    return [[env, baseline, int(n)] for (env, baseline), n in sorted(cells.items())]


def cells_of(rows: Any, where: str) -> Cells:
    """A ``[[env, baseline, n], …]`` list back into {(env, baseline): n}."""
    if not isinstance(rows, list) or not all(isinstance(r, list) and len(r) == 3 and isinstance(r[0], str)
                                             and isinstance(r[1], str) and isinstance(r[2], int) for r in rows):
        raise ConfigError(f"{where} must be a list of [env, baseline, seeds], got {rows!r}"[:300])
    return {(r[0], r[1]): r[2] for r in rows}


def write_looks(run_dir: Path, record: Mapping[str, Any]) -> None:
    """``record`` (without its digest) into RUN_DIR/looks.json, with its digest."""
    body = {k: v for k, v in record.items() if k != "digest"}
    atomic_write_json(Path(run_dir) / LOOKS_FILE, {**body, "digest": content_digest(body)})


def read_looks(run_dir: Path) -> dict[str, Any] | None:
    """The verified record of RUN_DIR/looks.json, None when the folder has none; a damaged or
    altered one is a ``ConfigError`` line."""
    path = Path(run_dir) / LOOKS_FILE
    if not path.exists():
        return None
    data = load_json(path)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ConfigError(f"{path} is not a looks record of format {FORMAT}; move it aside to start the looks anew")
    body = {k: v for k, v in data.items() if k != "digest"}
    if data.get("digest") != content_digest(body):
        raise ConfigError(f"{path} does not match its digest (damaged or edited); the looks cannot be trusted: "
                          "move it aside and rerun to record them anew from the trials")
    for key, kind in (("settings", dict), ("plan", list), ("initial_seeds", list), ("looks", list)):
        if not isinstance(data.get(key), kind):
            raise ConfigError(f"{path}: {key!r} must be a {kind.__name__}")
    for i, look in enumerate(data["looks"]):
        if not isinstance(look, dict) or look.get("look") != i or not isinstance(look.get("items"), list):
            raise ConfigError(f"{path}: look #{i} is malformed")
        cells_of(look.get("seeds"), f"{path}: look #{i} seeds")
        if look.get("next") is not None:
            cells_of(look["next"], f"{path}: look #{i} next")
    return data


def trial_round(record: Mapping[str, Any], env: str, baseline: str, seed: int,
                counts: Callable[[str, int], bool]) -> int | None:
    """The round (look index) whose training added ``seed`` to the cell: 0 for the experiment's own
    seeds, else the first look whose seeds per cell reach the seed's place among the env's seeds
    that count (``counts(env, seed)``); None for a seed no look covers."""
    if seed in record["initial_seeds"]:
        return 0
    counting = [s for s in record["plan"] if counts(env, s)]
    if seed not in counting:
        return None
    place = counting.index(seed)
    for look in record["looks"]:
        if cells_of(look["seeds"], "seeds").get((env, baseline), 0) > place:
            return int(look["look"])
    return None
