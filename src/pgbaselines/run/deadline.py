"""``run --stop-after``: a wall-clock budget for one invocation. Once it has passed, no new
unit of work starts; the running ones finish and are saved, and a rerun of the same command
resumes with the rest. Each worker's first unit starts whatever the budget (the OC baseline's
V_oc build before it may take minutes), so every invocation makes progress. On a machine with
a time limit (a batch job, a session) nothing is lost to the limit, where an interrupt
discards the units it stops."""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field

from pgbaselines.core.config_tools import ConfigError

MAX_SECONDS = 366 * 24 * 3600  # [s] a year: anything longer is a typo
_PART = re.compile(r"(\d+(?:\.\d+)?)([hms])")
_EXAMPLES = "a duration such as 90m, 2h30m, 1.5h or 3600s (units h, m, s; above 0 and at most 366 days)"


def parse_duration(text: str, flag: str = "--stop-after") -> float:
    """Seconds of ``text``: ``h``/``m``/``s`` parts in that order (``2h30m``), or a plain number
    of seconds; anything else is one ``ConfigError`` line naming the valid forms."""
    compact = text.strip().lower().replace(" ", "")
    seconds: float | None = None
    if re.fullmatch(r"\d+(?:\.\d+)?", compact):
        seconds = float(compact)
    elif compact and _PART.sub("", compact) == "":
        units = [unit for _, unit in _PART.findall(compact)]
        if units == sorted(set(units), key="hms".index):  # each unit once, largest first
            scale = {"h": 3600.0, "m": 60.0, "s": 1.0}
            seconds = sum(float(number) * scale[unit] for number, unit in _PART.findall(compact))
    if seconds is None or not 0 < seconds <= MAX_SECONDS:
        raise ConfigError(f"{flag} must be {_EXAMPLES}, got {text!r}")
    return seconds


@dataclass(frozen=True)
class Deadline:
    """``seconds`` after construction (None: never)."""

    seconds: float | None = None
    started: float = field(default_factory=time.monotonic)

    def passed(self) -> bool:
        return self.seconds is not None and time.monotonic() - self.started >= self.seconds

    def remaining(self) -> float | None:
        """[s] left of the budget, 0 once it has passed (None: no budget)."""
        return None if self.seconds is None else max(0.0, self.seconds - (time.monotonic() - self.started))
