"""Per-copy env seeds of one trial, by a versioned scheme.

- ``"v1"`` (every run folder before the scheme had a name): copy i of trial seed s is seeded
  ``s + i``. With ``n_envs > 1`` trials overlap: copy 1 of seed s is copy 0 of seed s + 1, so two
  "independent" seeds of a grid share an env RNG stream.
- ``"v2"`` (the default): copy 0 is still ``s`` (a one-copy trial is the same under both schemes),
  copy i ≥ 1 is a 64-bit number drawn from ``SeedSequence([s, i])`` with its top bit set, so it
  never equals a copy-0 seed (< 2^31) and two trials share a stream only by a 2^-63 accident.
"""

from __future__ import annotations

import numpy as np

ENV_SEEDING_SCHEMES = ("v1", "v2")
_TOP_BIT = 1 << 63


def copy_seeds(seed: int, n_envs: int, scheme: str = "v2") -> list[int]:
    """The seeds of the ``n_envs`` env copies of trial seed ``seed`` under ``scheme``."""
    if scheme == "v1":
        return [seed + i for i in range(n_envs)]
    if scheme != "v2":
        raise ValueError(f"unknown env seeding scheme {scheme!r}; valid: {', '.join(ENV_SEEDING_SCHEMES)}")
    derived = [int(np.random.SeedSequence([seed, i]).generate_state(1, dtype=np.uint64)[0]) | _TOP_BIT
               for i in range(1, n_envs)]
    return [seed, *derived]
