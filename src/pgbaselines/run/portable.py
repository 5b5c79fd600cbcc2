"""Paths and command lines as committed files show them: naming no machine's folders.

A report, a comparison or a calibration table is read on other machines, so an absolute path it
records is written relative to a folder the reader has: the run folder (``RUN``), the output
folder (``OUT``) or this repository.
"""

from __future__ import annotations

import os
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def repository() -> Path | None:
    """The checkout holding this source (None for an installed copy)."""
    root = Path(__file__).resolve().parents[3]  # src/pgbaselines/run/portable.py → the checkout
    return root if (root / ".git").exists() else None


def portable_path(arg: str, base: Path, base_name: str = "RUN") -> str:
    """``arg`` if relative (kept as typed); an absolute path inside ``base`` as ``base_name`` or
    ``base_name/…``, one inside the repository relative to it, any other relative to ``base``
    (``base_name/../…``)."""
    if not arg.startswith("/"):
        return arg
    path = Path(os.path.normpath(arg))
    bases = [Path(os.path.abspath(base)), Path(base).resolve()]
    for b in bases:
        if path.is_relative_to(b):
            inside = path.relative_to(b).as_posix()
            return base_name if inside == "." else f"{base_name}/{inside}"
    repo = repository()
    if repo is not None and path.is_relative_to(repo):
        return path.relative_to(repo).as_posix() or "."
    return f"{base_name}/{Path(os.path.relpath(path, bases[0])).as_posix()}"


def portable_command(command: Sequence[Any], run_dir: Path) -> str:
    """A recorded command line with every absolute path made portable (``portable_path`` against
    the run folder), also after an ``=`` (``--out=PATH``, ``--set key=PATH``); the program is its
    name alone."""
    parts = [str(a) for a in command]
    shown = [Path(parts[0]).name] if parts else []
    for arg in parts[1:]:
        key, eq, value = arg.partition("=")
        if eq and not arg.startswith("/"):
            shown.append(f"{key}={portable_path(value, run_dir)}")
        else:
            shown.append(portable_path(arg, run_dir))
    return shlex.join(shown)
