"""On-disk cache of the OC dataset and the fitted V_oc, keyed by what determines them.

Key = sha256 of ``repr(TaskSpec)`` (a frozen dataclass, so its repr lists every field), the
``repr`` of the OC/dataset/fit configs (fields that cannot change the result — worker count,
progress bar, cache location — are ``repr=False``) and ``PIPELINE_VERSION`` (bump it whenever
the pipeline's code changes its output). One folder per key under the cache root
(``cache_dir`` config, else ``$PGBASELINES_CACHE``, else ``~/.cache/pgbaselines/oc``)::

    <root>/<key>/value.npz  value.json  stats.json  dataset.npz

An entry is written into a private temporary folder and moved into place with one
``os.replace`` (atomic: readers see a whole entry or none); builders of the same key serialise
on ``<root>/<key>.lock`` so that parallel trials solve once. Only numpy arrays and JSON are
stored (no pickles).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.config import ValueConfig
from pgbaselines.baselines.oc.dataset import Dataset
from pgbaselines.baselines.oc.fit import ValueFunction
from pgbaselines.envs.task_spec import TaskSpec

PIPELINE_VERSION = "oc-3"  # oc-3: the acceptance check is part of every entry


def cache_root(cache_dir: str | None = None) -> Path:
    if cache_dir:
        return Path(cache_dir).expanduser()
    env = os.environ.get("PGBASELINES_CACHE")
    if env:
        return Path(env).expanduser()
    return Path("~/.cache/pgbaselines/oc").expanduser()


def cache_key(task: TaskSpec, cfg: ValueConfig) -> str:
    """Hex key of (TaskSpec, OC config, dataset config, fit config, pipeline version)."""
    text = "\n".join([PIPELINE_VERSION, repr(task), repr(cfg.oc), repr(cfg.dataset), repr(cfg.fit)])
    return hashlib.sha256(text.encode()).hexdigest()[:20]


@contextlib.contextmanager
def build_lock(root: Path, key: str) -> Iterator[None]:
    """Exclusive lock for building ``key`` (blocks while another process builds it)."""
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f"{key}.lock", "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def save_entry(root: Path, key: str, vf: ValueFunction, stats: dict[str, Any], dataset: Dataset) -> Path:
    """Write one entry atomically; returns its folder. If another process won the race, its
    (identical) entry is kept."""
    root.mkdir(parents=True, exist_ok=True)
    final = root / key
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=root))
    try:
        state = vf.state_dict()
        arrays = {f"w{i}": w for i, w in enumerate(state.pop("weights"))}
        arrays.update({f"norm_{k}": v for k, v in state.pop("norm").items()})
        np.savez(tmp / "value.npz", **arrays)
        (tmp / "value.json").write_text(json.dumps(state))
        np.savez_compressed(tmp / "dataset.npz", **dataset.arrays())
        (tmp / "stats.json").write_text(json.dumps(stats, default=_json_default, indent=1))
        try:
            os.replace(tmp, final)
        except OSError:  # a complete entry is already there
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def load_value(root: Path, key: str) -> tuple[ValueFunction, dict[str, Any]] | None:
    """(V_oc, stats) of a complete entry, or None."""
    folder = root / key
    try:
        stats = json.loads((folder / "stats.json").read_text())
        meta = json.loads((folder / "value.json").read_text())
        with np.load(folder / "value.npz", allow_pickle=False) as z:
            n_w = sum(1 for k in z.files if k.startswith("w"))
            meta["weights"] = [z[f"w{i}"] for i in range(n_w)]
            meta["norm"] = {k[5:]: z[k] for k in z.files if k.startswith("norm_")}
    except (FileNotFoundError, NotADirectoryError, KeyError, ValueError):
        return None
    return ValueFunction.from_state_dict(meta), stats


def load_dataset(root: Path, key: str) -> Dataset | None:
    path = root / key / "dataset.npz"
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    stats_path = root / key / "stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    return Dataset(**arrays, stats=stats)
