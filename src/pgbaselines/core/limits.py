"""Size limits of everything the suite reads from a file or the command line, checked before use.

A hand-edited or damaged file (a run folder's JSON and CSVs, an experiment or plan, tuned.toml,
a probe cache, an OC cache entry) or a ``--set`` value may hold absurd sizes: a 5000-digit
integer, tables nested thousands deep, a CSV with a million columns, a file of gigabytes. Each
is refused with one ``ConfigError`` line naming the file or key, the limit and what is valid,
before the value is used (Python would otherwise fail deep inside with a ``RecursionError``, a
``ValueError`` about integer string conversion, or run out of memory).

The limits are far above anything the suite writes itself: the paper grid's largest JSON is a
few kB, its largest CSV some thousands of rows of under a hundred columns.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from pgbaselines.core.errors import ConfigError

MAX_TEXT_BYTES = 16 * 2**20  # a JSON or TOML file [bytes]
MAX_CSV_BYTES = 256 * 2**20  # a CSV file [bytes]
MAX_CSV_COLUMNS = 1_000
MAX_CSV_ROWS = 1_000_000
MAX_DEPTH = 32  # nesting of tables/lists in a document
MAX_INT = 2**63 - 1  # |integer| in a document (a 64-bit signed integer)
MAX_ITEMS = 1_000_000  # entries in one list or table
MAX_STRING = 1_000_000  # characters of one string


def check_value(value: Any, where: str, depth: int = 0) -> Any:
    """``value`` (parsed JSON/TOML) if it is within the limits, else a ConfigError naming ``where``."""
    if len(where) > 120:
        where = where[:117] + "…"
    if depth > MAX_DEPTH:
        raise ConfigError(f"{where}: nested more than {MAX_DEPTH} levels deep; valid documents are flat tables "
                          "of numbers, strings and short lists")
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        if abs(value) > MAX_INT:
            raise ConfigError(f"{where}: integer out of range; valid integers lie within ±{MAX_INT} (64-bit)")
    elif isinstance(value, str):
        if len(value) > MAX_STRING:
            raise ConfigError(f"{where}: a string of {len(value)} characters; at most {MAX_STRING} are valid")
    elif isinstance(value, dict | list | tuple):
        if len(value) > MAX_ITEMS:
            raise ConfigError(f"{where}: {len(value)} entries; at most {MAX_ITEMS} are valid")
        items = value.items() if isinstance(value, dict) else enumerate(value)
        for key, item in items:
            check_value(item, f"{where}.{key}" if isinstance(value, dict) else f"{where}[{key}]", depth + 1)
    return value


def read_limited(path: Path, max_bytes: int = MAX_TEXT_BYTES) -> bytes:
    """The bytes of ``path`` (a regular file), ConfigError if larger than ``max_bytes``; OSError
    as raised by ``open``."""
    path = Path(path)
    with path.open("rb") as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ConfigError(f"{path}: larger than {max_bytes // 2**20} MiB, the limit for this kind of file; "
                          "is it the right file?")
    return data


def parse_json(text: str | bytes, where: str) -> Any:
    """JSON text → value within the limits, or ConfigError naming ``where``."""
    try:
        value = json.loads(text)
    except RecursionError:
        raise ConfigError(f"{where}: nested more than {MAX_DEPTH} levels deep") from None
    except (ValueError, UnicodeDecodeError) as err:  # also int conversion of > 4300 digits
        raise ConfigError(f"{where}: not valid JSON ({' '.join(str(err).split())[:160]})") from None
    return check_value(value, where)


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """TOML text → document within the limits, or ConfigError naming ``where``."""
    try:
        value = tomllib.loads(text)
    except RecursionError:
        raise ConfigError(f"{where}: nested more than {MAX_DEPTH} levels deep") from None
    except (tomllib.TOMLDecodeError, ValueError) as err:  # ValueError: an integer of > 4300 digits
        raise ConfigError(f"{where}: invalid TOML: {' '.join(str(err).split())[:160]}") from None
    return check_value(value, where)


def _read_config_file(path: Path, max_bytes: int) -> bytes:
    """``read_limited``, with any OSError but FileNotFoundError (left to the caller) as a
    ConfigError naming the file."""
    try:
        return read_limited(path, max_bytes)
    except FileNotFoundError:
        raise
    except OSError as err:
        raise ConfigError(f"{path}: unreadable ({err.strerror or err})") from None


def load_json(path: Path, max_bytes: int = MAX_TEXT_BYTES) -> Any:
    """A JSON file within the limits; ConfigError naming the file on any problem (missing
    included: FileNotFoundError is left to the caller)."""
    return parse_json(_read_config_file(path, max_bytes), str(path))


def load_toml(path: Path, max_bytes: int = MAX_TEXT_BYTES) -> dict[str, Any]:
    """A TOML file within the limits, as ``load_json``."""
    data = _read_config_file(path, max_bytes)
    try:
        text = data.decode()
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: invalid TOML: not UTF-8 text") from None
    return parse_toml(text, str(path))
