"""The random streams of one trial, the one place they are derived, by a versioned scheme.

Per-copy env seeds (``copy_seeds``):

- ``"v1"`` (every run folder before the scheme had a name): copy i of trial seed s is seeded
  ``s + i``. With ``n_envs > 1`` trials overlap: copy 1 of seed s is copy 0 of seed s + 1, so two
  "independent" seeds of a grid share an env RNG stream.
- ``"v2"``: copy 0 is still ``s`` (a one-copy trial is the same under every scheme), copy i ≥ 1 is
  a 64-bit number drawn from ``SeedSequence([s, i])`` with its top bit set, so it never equals a
  copy-0 seed (< 2^31) and two trials share a stream only by a 2^-63 accident. The vectorised
  engine's copies got these seeds; the sb3 engine's did not: SB3's ``set_random_seed``, run
  while the model is built, reset them to ``s + i`` (``VecEnv.seed``), so a ``"v2"`` sb3 trial
  with ``n_envs > 1`` ran v1's copies. Both are kept as they ran, so such run folders resume.
- ``"v3"`` (the default): v2's seeds on both engines (``BaselinePPO(env_seeds=…)`` re-seeds the
  copies after SB3's ``set_random_seed``), and stochastic evaluation (``eval.deterministic =
  false``) from its own generator per seed and evaluation (``evaluation_rng``) on both engines.
  Under v1 and v2 the sb3 engine sampled evaluation actions from torch's global generator, the
  training one, and the vectorised engine from one generator per seed that drew for as long as
  the longest episode of the cell.

The other streams of a seed s are ``SeedSequence([s, stream, …])`` generators (``stream_rng``):
action noise (``NOISE_STREAM``) and minibatch orders (``ORDER_STREAM``) of the vectorised
engine, evaluation noise (``EVAL_STREAM``, keyed by the iteration the evaluation follows).
"""

from __future__ import annotations

import numpy as np

ENV_SEEDING_SCHEMES = ("v1", "v2", "v3")
DEFAULT_SCHEME = "v3"
NOISE_STREAM, ORDER_STREAM, EVAL_STREAM = 1, 2, 3  # SeedSequence([seed, stream, …]) of each stream
_TOP_BIT = 1 << 63


def copy_seeds(seed: int, n_envs: int, scheme: str = DEFAULT_SCHEME) -> list[int]:
    """The seeds of the ``n_envs`` env copies of trial seed ``seed`` under ``scheme``."""
    if scheme == "v1":
        return [seed + i for i in range(n_envs)]
    if scheme not in ENV_SEEDING_SCHEMES:
        raise ValueError(f"unknown env seeding scheme {scheme!r}; valid: {', '.join(ENV_SEEDING_SCHEMES)}")
    derived = [int(np.random.SeedSequence([seed, i]).generate_state(1, dtype=np.uint64)[0]) | _TOP_BIT
               for i in range(1, n_envs)]
    return [seed, *derived]


def sb3_copy_seeds(seed: int, n_envs: int, scheme: str = DEFAULT_SCHEME) -> list[int]:
    """The seeds the sb3 engine's copies are reset with: ``copy_seeds``, but ``s + i`` under
    ``"v2"`` (what SB3's ``set_random_seed`` gave them; see the module's text)."""
    return copy_seeds(seed, n_envs, "v1" if scheme == "v2" else scheme)


def stream_rng(seed: int, stream: int, *keys: int) -> np.random.Generator:
    """The generator of one named stream of trial seed ``seed`` (``keys``: e.g. an iteration)."""
    return np.random.default_rng(np.random.SeedSequence([seed, stream, *keys]))


def evaluation_rng(seed: int, iteration: int, scheme: str = DEFAULT_SCHEME) -> np.random.Generator | None:
    """The noise of seed ``seed``'s stochastic evaluation after ``iteration``: its own generator,
    fresh for each evaluation, so what one evaluation draws depends on nothing else (how long other
    seeds' episodes last, earlier evaluations, training). None under v1 and v2 (their engines'
    own streams, kept as they ran)."""
    return None if scheme in ("v1", "v2") else stream_rng(seed, EVAL_STREAM, iteration)
