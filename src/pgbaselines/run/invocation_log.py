"""Reading a run folder's invocation log (``run.json``) without trusting it.

``RunStore`` writes one entry per ``run`` invocation: its command line, start time, git revision,
package versions, machine facts and timing. A reader (the report, ``compare``, the tuning
section) gets only the entries that are objects and, in each, only the fields of the type the
store writes; everything dropped is counted in one line, so a damaged log can neither stop a
report nor put a wrong-typed value into one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pgbaselines.run.trial_files import read_json_file


def _text(value: Any) -> bool:
    return isinstance(value, str)


def _count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _seconds(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value >= 0


def _command(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def _facts(value: Any) -> bool:
    return isinstance(value, dict) and all(isinstance(v, str | int | float) and not isinstance(v, bool)
                                           for v in value.values())


# The fields RunStore writes, and the type each must have to be shown.
FIELDS: dict[str, Callable[[Any], bool]] = {
    "command": _command, "started": _text, "git_revision": _text, "packages": _facts, "machine": _facts,
    "wall_seconds": _seconds, "wall_seconds_so_far": _seconds, "trials_done": _count, "trials_run": _count,
    "trials_left": _count,
}


def read_invocations(path: Path) -> tuple[list[dict[str, Any]], str | None]:
    """(the invocation entries, each with only its well-typed known fields; None, or one line
    saying what of ``path`` was missing, unreadable or dropped)."""
    data, problem = read_json_file(path)
    if problem is not None:
        return [], problem
    raw = data.get("invocations") if isinstance(data, dict) else None
    if not isinstance(raw, list):
        return [], f"{path.name} holds no invocation list"
    entries = [entry for entry in raw if isinstance(entry, dict)]
    kept = [{k: v for k, v in entry.items() if k in FIELDS and FIELDS[k](v)} for entry in entries]
    dropped = sum(len(entry) - len(clean) for entry, clean in zip(entries, kept, strict=True))
    bad = len(raw) - len(entries)
    notes = ([f"{bad} entr{'y is not an object' if bad == 1 else 'ies are not objects'}"] if bad else []) + (
        [f"{dropped} field(s) unknown or of the wrong type"] if dropped else [])
    return kept, f"{path.name}: {', '.join(notes)} (left out)" if notes else None
