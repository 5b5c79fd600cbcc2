"""Units of work sized to the machine's memory: a vectorised cell whose seeds would not fit in one
process is split into units that do (``execute.work_units`` does the split).

A unit of K seeds is estimated at ``process + K × seed`` bytes: ``PROCESS_BYTES`` (Python, torch,
stable-baselines3 and one env loaded) plus the baseline's ``memory_per_process``; per seed, the
harness's own arrays (``harness_seed_bytes``: rollout buffer, policy and critic with gradients
and Adam moments, minibatch activations, ``SEED_OVERHEAD_BYTES`` for env copies and Python
objects) plus the baseline's ``memory_per_seed`` (Q-Prop's replay buffer, Stein's φ, OC's V_oc).
Each of ``--workers`` concurrent units gets an equal share of the run's memory: the memory
available now (``MemAvailable``, or what the cgroup still allows if less) times
``SAFETY_FRACTION``, or ``--memory-limit`` as given. A seed's numbers do not depend on the unit
it runs in (``tests/engine``), so the split changes no result.
"""

from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import TrialConfig

MIB = 2**20
GIB = 2**30
# Of the memory available when the run starts, the share its units are planned to fill: the rest
# absorbs what the estimate does not model (allocator fragmentation, torch's caches, the page
# cache the kernel keeps, other processes growing meanwhile).
SAFETY_FRACTION = 0.75
PROCESS_BYTES = 400 * MIB  # a worker with Python, torch, stable-baselines3 and one env loaded, before any seed
SEED_OVERHEAD_BYTES = 8 * MIB  # per seed beyond the counted arrays: its env copies, SB3 policy objects, recorder
FLOAT32_BYTES = 4
_CGROUP_FILES = (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),  # cgroup v2
                 ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes"))
_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([kmgt]?)i?b?\s*$", re.IGNORECASE)


def available_memory() -> tuple[int, str]:
    """(bytes a new process may still take, where the figure comes from): the kernel's
    ``MemAvailable``, or the cgroup's limit minus its usage when that is smaller."""
    best: tuple[int, str] | None = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                best = (int(line.split()[1]) * 1024, "MemAvailable")
    except OSError:
        pass
    if best is None:
        import os

        best = (os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "free physical pages")
    for limit_file, usage_file in _CGROUP_FILES:
        try:
            limit, usage = Path(limit_file).read_text().strip(), Path(usage_file).read_text().strip()
        except OSError:
            continue
        if limit.isdigit() and usage.isdigit() and int(limit) - int(usage) < best[0]:
            best = (max(0, int(limit) - int(usage)), "cgroup limit")
    return best


def parse_size(text: str, flag: str = "--memory-limit") -> int:
    """Bytes of a size such as ``8G``, ``512M``, ``2.5GiB`` or ``1000000`` (binary units)."""
    match = _SIZE.match(str(text))
    if not match or float(match.group(1)) <= 0:
        raise ConfigError(f"{flag} must be a positive size such as 8G, 512M or 2.5GiB, got {text!r}")
    scale = 1024 ** " kmgt".index(match.group(2).lower() or " ")
    return int(float(match.group(1)) * scale)


def size_text(n: float) -> str:
    return f"{n / GIB:.2f} GiB" if n >= GIB else f"{n / MIB:.0f} MiB"


def _mlp_parameters(n_in: int, hidden: tuple[int, ...], n_out: int) -> int:
    widths = (n_in, *hidden, n_out)
    return sum((a + 1) * b for a, b in itertools.pairwise(widths))


def memory_request(trial: TrialConfig, observation_space: Any, action_space: Any) -> Any:
    """The ``MemoryRequest`` of one seed of ``trial`` on an env with these spaces."""
    import numpy as np
    from gymnasium import spaces

    from pgbaselines.baselines import MemoryRequest

    obs_dim, act_dim = spaces.flatdim(observation_space), spaces.flatdim(action_space)
    dtype = getattr(observation_space, "dtype", None)
    itemsize = max(FLOAT32_BYTES, np.dtype(dtype).itemsize if dtype is not None else FLOAT32_BYTES)
    hidden = tuple(trial.ppo.net_arch)
    params = _mlp_parameters(obs_dim, hidden, act_dim) + act_dim + _mlp_parameters(obs_dim, hidden, 1)  # + log σ
    return MemoryRequest(obs_dim=obs_dim, obs_itemsize=itemsize, act_dim=act_dim, n_envs=trial.ppo.n_envs,
                         n_steps=trial.ppo.n_steps, iterations=trial.iterations, policy_parameters=params)


def harness_seed_bytes(trial: TrialConfig, request: Any) -> int:
    """What the harness holds per seed whatever the baseline: the rollout (observations, actions
    sampled and clipped, eight per-sample scalars), twice (the engine's stacked arrays and the
    per-seed view a baseline gets); the policy and critic with gradients and Adam moments, three
    times (the engine's stack, the seed's SB3 policy, its optimiser); a minibatch's activations."""
    per_sample = request.obs_dim * request.obs_itemsize + FLOAT32_BYTES * (2 * request.act_dim + 8)
    rollout = request.rollout_rows * per_sample
    networks = FLOAT32_BYTES * 3 * 4 * request.policy_parameters
    minibatch = FLOAT32_BYTES * 3 * 2 * trial.ppo.batch_size * sum(trial.ppo.net_arch)
    return 2 * rollout + networks + minibatch + SEED_OVERHEAD_BYTES


@dataclass(frozen=True)
class UnitEstimate:
    """A unit's estimate: ``process + seeds × seed`` bytes."""

    process: int
    seed: int

    def of(self, seeds: int) -> int:
        return self.process + seeds * self.seed


def estimate(trial: TrialConfig, request: Any) -> UnitEstimate:
    from pgbaselines.baselines import get_baseline_class

    cls = get_baseline_class(trial.baseline_class)
    seed = harness_seed_bytes(trial, request) + int(cls.memory_per_seed(trial.baseline_config, request))
    process = PROCESS_BYTES + int(cls.memory_per_process(trial.baseline_config, request))
    return UnitEstimate(process=process, seed=seed)


@dataclass(frozen=True)
class MemoryBudget:
    """Bytes each concurrent unit may use, and how that figure was reached (for the plan)."""

    per_unit: int
    how: str

    @classmethod
    def of(cls, workers: int, limit: int | None = None) -> MemoryBudget:
        if limit is not None:
            return cls(limit // workers, f"--memory-limit {size_text(limit)} / {workers} worker(s)")
        free, source = available_memory()
        return cls(int(free * SAFETY_FRACTION) // workers,
                   f"{size_text(free)} available ({source}) × {SAFETY_FRACTION} / {workers} worker(s)")


def _label(trial: TrialConfig) -> str:
    return f"{trial.env_id.removeprefix('pgbaselines/')}/{trial.baseline}"


def cell_estimates(pending: list[TrialConfig]) -> dict[str, UnitEstimate]:
    """Every cell's (``TrialConfig.cell_key``) unit estimate; each env built once for its spaces."""
    from pgbaselines.envs import make_env

    spaces_of: dict[str, tuple[Any, Any]] = {}
    out: dict[str, UnitEstimate] = {}
    for trial in pending:
        key = trial.cell_key()
        if key in out:
            continue
        env_key = json.dumps([trial.env_id, trial.to_dict()["env_config"]], sort_keys=True, default=str)
        if env_key not in spaces_of:
            env = make_env(trial.env_id, trial.env_config)
            spaces_of[env_key] = (env.observation_space, env.action_space)
            env.close()
        out[key] = estimate(trial, memory_request(trial, *spaces_of[env_key]))
    return out


def seeds_that_fit(pending: list[TrialConfig], estimates: dict[str, UnitEstimate],
                   budget: MemoryBudget) -> dict[str, int]:
    """The most seeds of each cell one unit may hold within ``budget``; a ``ConfigError`` naming
    the estimate and the budget when not even one seed fits."""
    caps: dict[str, int] = {}
    for trial in pending:
        key = trial.cell_key()
        if key in caps:
            continue
        est = estimates[key]
        caps[key] = max(0, (budget.per_unit - est.process) // est.seed)
        if caps[key] < 1:
            raise ConfigError(
                f"{_label(trial)}: one seed is estimated at {size_text(est.of(1))} ({size_text(est.process)} per "
                f"process + {size_text(est.seed)} per seed), but each unit has {size_text(budget.per_unit)} "
                f"({budget.how}); use fewer --workers, a larger --memory-limit or a machine with more memory")
    return caps


def plan_lines(units: list[list[TrialConfig]], estimates: dict[str, UnitEstimate], caps: dict[str, int],
               budget: MemoryBudget) -> list[str]:
    """The plan printed at the start of ``run``: the budget, then per cell its units' K and the
    estimate of each (sb3 trials: one per unit)."""
    lines = [f"memory: {size_text(budget.per_unit)} per unit ({budget.how})"]
    cells: dict[str, list[list[TrialConfig]]] = {}
    for unit in units:
        cells.setdefault(unit[0].cell_key(), []).append(unit)
    for key, cell_units in cells.items():
        est, first = estimates[key], cell_units[0][0]
        sizes = [len(u) for u in cell_units]
        per_seed = f"{size_text(est.process)} per process + {size_text(est.seed)} per seed"
        if first.engine != "vectorized":
            lines.append(f"  {_label(first)}: {len(cell_units)} sb3 trial(s), ≈ {size_text(est.of(1))} each "
                         f"({per_seed})")
            continue
        shown = ", ".join(str(k) for k in sizes) if len(sizes) <= 8 else f"{sizes[0]}, …, {sizes[-1]}"
        lines.append(f"  {_label(first)}: {len(sizes)} unit(s) of K = {shown}, ≈ {size_text(est.of(max(sizes)))} "
                     f"for K = {max(sizes)} ({per_seed}; at most {caps[key]} fit)")
    return lines


def memory_plan(pending: list[TrialConfig], workers: int, max_cell_seeds: int | None = None,
                memory_limit: int | None = None) -> tuple[list[list[TrialConfig]], list[str]]:
    """(units of work, plan lines): ``execute.work_units`` with each cell's units no larger than
    what fits in a worker's share of memory, or ``max_cell_seeds`` if smaller."""
    from pgbaselines.run.execute import work_units

    if not pending:
        return [], []
    estimates = cell_estimates(pending)
    budget = MemoryBudget.of(workers, memory_limit)
    caps = seeds_that_fit(pending, estimates, budget)
    units = work_units(pending, workers, max_cell_seeds, caps)
    return units, plan_lines(units, estimates, caps, budget)
