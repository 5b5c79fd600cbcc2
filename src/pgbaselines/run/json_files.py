"""The run store's JSON: strict (no NaN), sorted, written atomically; and the content digest.

A trial's digest is a hash of its resolved config in exactly the form ``config.json`` stores it,
so a reader can recompute it from the file and tell a doctored config from the one that ran.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from pgbaselines.core.atomic_io import atomic_write_text


def _nan_to_none(value: Any) -> Any:
    """Strict JSON has no NaN: undefined numbers (e.g. a rate with no episode) become null."""
    if isinstance(value, float) and value != value:
        return None
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_nan_to_none(v) for v in value]
    return value


def _json_default(value: Any) -> Any:
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, tuple | set):
        return list(value)
    return str(value)


def json_text(data: Any, indent: int | None = 2) -> str:
    """``data`` as the store writes it (infinities are refused, NaN becomes null)."""
    return json.dumps(_nan_to_none(data), indent=indent, sort_keys=True, default=_json_default, allow_nan=False)


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json_text(data) + "\n")


def content_digest(data: Any) -> str:
    """16 hex digits of SHA-256 over ``data`` in its stored JSON form; the same for the object
    and for what ``json.loads`` gives back from its file."""
    stored = json.loads(json_text(data, indent=None))
    return hashlib.sha256(json.dumps(stored, sort_keys=True).encode()).hexdigest()[:16]
