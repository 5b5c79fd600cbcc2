"""Faults of one seed in a vectorised cell: which seeds are still training, and why the others stopped.

A seed stops alone when its own hook raises (a baseline hook called for that seed, its actor
loss), when a value of its own is not finite (its advantages, its loss, its
gradient norm, its parameters after the update: one ``isfinite`` reduction per seed each), or when
a hook's diagnostics for it are not numbers. A stopped seed is *dead*: its rows take no part in
any later update (its gradient is masked, its Adam state is left as it was), its parameters are
replaced by zeros so that its env copies and evaluation episodes keep stepping with finite actions
(what they produce is read by nobody), and no hook is called for it again except a batched
group's, whose rows are per seed. The other seeds' numbers do not change: nothing the engine
computes mixes two seeds' rows.

A batched hook (``SeedGroup``) that raises names no seed, and the group's stacked state may be
half changed by then: ``GroupFault``. The unit's seeds are then trained again from scratch in two
halves, recursively (``run.execute``), until the seed whose group raises is alone; every other
seed ends as it would have in any cell, since a seed's numbers do not depend on its cell.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass

import torch as th


class GroupFault(Exception):
    """A batched hook of every seed at once raised: no single seed can be blamed."""

    def __init__(self, hook: str, cause: BaseException) -> None:
        super().__init__(f"{hook} (batched over the cell's seeds) raised {type(cause).__name__}: "
                         f"{' '.join(str(cause).split())[:200]}")
        self.hook = hook
        self.details = "".join(traceback.format_exception(cause))


@dataclass
class SeedFault:
    """Why one seed stopped: a one-line reason and the details (a traceback) for its error.txt."""

    iteration: int  # the iteration (1-based) in which it stopped
    reason: str
    details: str = ""


class SeedFaults:
    """The cell's alive mask (K,) and each dead seed's ``SeedFault``."""

    def __init__(self, k: int) -> None:
        self.alive = th.ones(k, dtype=th.bool)
        self.faults: dict[int, SeedFault] = {}
        self.iteration = 0  # set by the trainer at the start of each iteration
        self._new: list[int] = []

    def is_alive(self, index: int) -> bool:
        return bool(self.alive[index])

    def alive_indices(self) -> list[int]:
        return self.alive.nonzero().flatten().tolist()

    def fail(self, index: int, reason: str, details: str = "") -> None:
        """Seed ``index`` stops now (its first reason is kept)."""
        if not self.is_alive(index):
            return
        self.alive[index] = False
        self.faults[index] = SeedFault(self.iteration, " ".join(reason.split()), details)
        self._new.append(index)

    def fail_raised(self, index: int, where: str, err: BaseException) -> None:
        """Seed ``index`` stops: ``where`` raised ``err`` (its traceback kept)."""
        self.fail(index, f"{where} raised {type(err).__name__}: {' '.join(str(err).split())[:300]}",
                  "".join(traceback.format_exception(err)))

    def check_finite(self, values: th.Tensor, what: str) -> None:
        """Each alive seed whose entry of ``values`` (K,) is NaN or ±inf stops, ``what`` naming it."""
        finite = th.isfinite(values.detach())
        if bool(finite.all()):  # the usual case: one reduction, nothing more
            return
        for index in (~finite & self.alive).nonzero().flatten().tolist():
            self.fail(int(index), f"non-finite {what} ({float(values[index])})")

    def pop_new(self) -> list[int]:
        """The seeds that died since the last call."""
        new, self._new = self._new, []
        return new
