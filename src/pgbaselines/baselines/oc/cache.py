"""On-disk cache of the OC dataset and the fitted V_oc, keyed by what determines them.

Key = sha256 of ``repr(TaskSpec)`` (a frozen dataclass, so its repr lists every field), the
``repr`` of the OC/dataset/fit configs (fields that cannot change the result — worker count,
progress bar, cache location — are ``repr=False``) and ``PIPELINE_VERSION`` (bump it whenever
the pipeline's code changes its output). One folder per key under the cache root
(``cache_dir`` config, else ``$PGBASELINES_CACHE``, else ``~/.cache/pgbaselines/oc``)::

    <root>/<key>/value.npz  value.json  stats.json  dataset.npz  entry.json (key, key text, sha256s)

An entry is written into a private temporary folder and moved into place with one
``os.replace`` (``envs.atomic_io.atomic_folder``: readers see a whole entry or none, files
fsync'ed with the umask's mode, as the run store writes); builders of the same key serialise
on ``<root>/<key>.lock`` so that parallel trials solve once. Only numpy arrays and JSON are
stored (no pickles).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import os
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.config import ValueConfig, resolve_solver
from pgbaselines.baselines.oc.dataset import Dataset
from pgbaselines.baselines.oc.fit import ValueFunction
from pgbaselines.core.atomic_io import (
    atomic_folder,
    atomic_write_bytes,
    atomic_write_text,
    locked_file,
    move,
    remove_tree,
)
from pgbaselines.core.limits import load_json
from pgbaselines.envs.task_spec import TaskSpec

# Part of every entry's key (module doc): an entry built by code whose output differs is never
# loaded. An entry of this version holds V_oc with its terminal and doom heads and support clip,
# and its acceptance check with every figure (acceptance.py, doom_figures.py).
PIPELINE_VERSION = "oc-5"


def cache_root(cache_dir: str | None = None) -> Path:
    if cache_dir:
        return Path(cache_dir).expanduser()
    env = os.environ.get("PGBASELINES_CACHE")
    if env:
        return Path(env).expanduser()
    return Path("~/.cache/pgbaselines/oc").expanduser()


def _versions() -> str:
    """The numeric libraries whose versions can change a build's numbers."""
    from importlib import metadata

    out = []
    for name in ("casadi", "torch", "numpy"):
        try:
            out.append(f"{name}=={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            out.append(f"{name}==absent")
    return " ".join(out)


def key_text(task: TaskSpec, cfg: ValueConfig) -> str:
    """Everything an entry depends on, as text: pipeline version, library versions, TaskSpec
    and the OC/dataset/fit configs (the model's solver defaults filled in, ``config.resolve_solver``,
    so that leaving dt at None and writing the model's default give one key). Stored in each entry
    and compared on load."""
    if cfg.oc.dt is None or cfg.oc.horizon is None or cfg.oc.retries is None:
        from pgbaselines.baselines.oc.selection import select_model

        model = select_model(task, cfg.oc.model, dict(cfg.oc.model_params)).model.name
        cfg = dataclasses.replace(cfg, oc=resolve_solver(cfg.oc, model))
    return "\n".join([PIPELINE_VERSION, _versions(), repr(task), repr(cfg.oc), repr(cfg.dataset), repr(cfg.fit)])


def cache_key(task: TaskSpec, cfg: ValueConfig) -> str:
    """Hex key of ``key_text``."""
    return hashlib.sha256(key_text(task, cfg).encode()).hexdigest()[:20]


@contextlib.contextmanager
def build_lock(root: Path, key: str) -> Iterator[None]:
    """Exclusive lock for building ``key`` (blocks while another process builds it)."""
    with locked_file(root / f"{key}.lock", remove=True):
        yield


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


ENTRY_FILES = ("value.npz", "value.json", "stats.json", "dataset.npz")
MANIFEST = "entry.json"  # the key, its text and the sha256 of every file


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _npz(save: Callable[..., None], arrays: dict[str, np.ndarray]) -> bytes:
    """The bytes of an .npz archive written by ``save`` (``np.savez`` or ``np.savez_compressed``)."""
    buffer = io.BytesIO()
    save(buffer, **arrays)
    return buffer.getvalue()


def save_entry(root: Path, key: str, vf: ValueFunction, stats: dict[str, Any], dataset: Dataset,
               text: str = "") -> Path:
    """Write one entry atomically; returns its folder. A complete, valid entry already there
    (another process won the race) is kept; a damaged one is replaced. Call under
    ``build_lock``."""
    final = root / key
    with atomic_folder(final) as tmp:
        state = vf.state_dict()
        arrays = {f"w{i}": w for i, w in enumerate(state.pop("weights"))}
        arrays.update({f"norm_{k}": v for k, v in state.pop("norm").items()})
        atomic_write_bytes(tmp / "value.npz", _npz(np.savez, arrays))
        atomic_write_text(tmp / "value.json", json.dumps(state))
        atomic_write_bytes(tmp / "dataset.npz", _npz(np.savez_compressed, dataset.arrays()))
        atomic_write_text(tmp / "stats.json", json.dumps(stats, default=_json_default, indent=1))
        manifest = {"key": key, "key_text": text, "files": {n: _sha256(tmp / n) for n in ENTRY_FILES}}
        atomic_write_text(tmp / MANIFEST, json.dumps(manifest, indent=1))
        if final.exists() and (entry_problem(root, key, text) is not None or isinstance(_read_value(final), str)):
            broken = root / f".broken.{key}.{os.getpid()}"
            move(final, broken)  # the damaged entry goes; under build_lock nobody reads it now
            with contextlib.suppress(OSError):
                remove_tree(broken)
    return final


def entry_problem(root: Path, key: str, text: str | None = None) -> str | None:
    """Why ``root/key`` is not a valid entry for ``text`` (None: it is): manifest missing or
    unreadable, another key or key text, a file missing or with another sha256."""
    folder = root / key
    if not folder.is_dir():
        return "no entry"
    try:
        manifest = load_json(folder / MANIFEST)
        files = manifest["files"]
        if not isinstance(files, dict):
            raise TypeError(MANIFEST)
    except (OSError, ValueError, KeyError, TypeError):  # ValueError: ConfigError of the size limits too
        return f"{MANIFEST} missing or unreadable"
    if manifest.get("key") != key:
        return f"it holds key {manifest.get('key')!r}"
    if text is not None and manifest.get("key_text") != text:
        return "it was built for another TaskSpec, config or library versions"
    for name in ENTRY_FILES:
        try:
            if _sha256(folder / name) != files.get(name):
                return f"{name} differs from its checksum"
        except OSError:
            return f"{name} missing"
    return None


def _notice(key: str, why: str) -> None:
    import sys

    print(f"OC cache: entry {key} is not usable ({why}); rebuilding it", file=sys.stderr)


def load_value(root: Path, key: str, text: str | None = None) -> tuple[ValueFunction, dict[str, Any]] | None:
    """(V_oc, stats) of a verified entry, or None (no entry, or a damaged one: a notice says why)."""
    why = entry_problem(root, key, text)
    if why is not None:
        if why != "no entry":
            _notice(key, why)
        return None
    loaded = _read_value(root / key)
    if isinstance(loaded, str):
        _notice(key, loaded)  # replaced by the rebuild (save_entry)
        return None
    return loaded


def _read_value(folder: Path) -> tuple[ValueFunction, dict[str, Any]] | str:
    """(V_oc, stats) of an entry whose checksums match, or why it cannot be loaded (e.g. a
    value.npz that holds a pickle: never unpickled)."""
    try:
        stats = load_json(folder / "stats.json")
        meta = load_json(folder / "value.json")
        with np.load(folder / "value.npz", allow_pickle=False) as z:
            n_w = sum(1 for k in z.files if k.startswith("w"))
            meta["weights"] = [z[f"w{i}"] for i in range(n_w)]
            meta["norm"] = {k[5:]: z[k] for k in z.files if k.startswith("norm_")}
        return ValueFunction.from_state_dict(meta), stats
    except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile, EOFError) as err:
        return f"{type(err).__name__}"


def load_dataset(root: Path, key: str) -> Dataset | None:
    """The dataset of a verified entry, or None."""
    if entry_problem(root, key) is not None:
        return None
    try:
        with np.load(root / key / "dataset.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        stats = load_json(root / key / "stats.json")
        return Dataset(**arrays, stats=stats)
    except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile, EOFError):
        return None
