"""What every command module of the command line shares: the output console, the one-line
handling of user errors (exit code 2) and the table printer of the benchmarks."""

from __future__ import annotations

import errno
import functools
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.table import Table

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.processes import INTERRUPTED, sigterm_interrupts

F = TypeVar("F", bound=Callable[..., Any])
out_console = Console(width=None if sys.stdout is not None and sys.stdout.isatty() else 200)  # None: stdout closed


MEMORY_LIMIT_HELP = ("Memory the run's processes may use together (8G, 512M; default: what is available now × 0.75); "
                     "a vectorised cell is split into units that fit one worker's share.")

def user_errors(fn: F, plugin: str | None = None) -> F:
    """Turn user errors into one line on stderr and exit code 2; Ctrl-C or SIGTERM into the line
    ``INTERRUPTED`` and exit code 130 (every write is atomic, so nothing is half-written).

    ``plugin`` names the entry point of a command another package contributes: any other
    exception of its code is one line naming that command, exit code 1 (its own failure, not a
    bad input), instead of a traceback through the suite's command line."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            with sigterm_interrupts():
                if plugin is None:
                    return fn(*args, **kwargs)
                return _plugin_call(fn, plugin, args, kwargs)
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM: every write is atomic, unfinished trials are removed
            print(INTERRUPTED, file=sys.stderr)
            raise typer.Exit(130) from None
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            raise typer.Exit(2) from None
        except FileNotFoundError as err:
            print(f"error: no such file or folder: {err.filename or err}", file=sys.stderr)
            raise typer.Exit(2) from None
        except (NotADirectoryError, FileExistsError, IsADirectoryError, PermissionError) as err:
            # a path given on the command line that cannot be a folder or be written
            why = _PATH_PROBLEMS.get(type(err), "")
            print(f"error: cannot use {err.filename or err}: {err.strerror or err}{why}", file=sys.stderr)
            raise typer.Exit(2) from None
        except OSError as err:  # the machine refuses (read-only file system, disk full, a mount point)
            where = err.filename or "the output"
            why = _ERRNO_PROBLEMS.get(err.errno or 0, "")
            print(f"error: cannot write {where}: {err.strerror or err}{why}", file=sys.stderr)
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


# What each of these means for a path given on the command line (``--out`` and the like).
_PATH_PROBLEMS = {
    FileExistsError: " (a file is where a folder is needed; give a folder path)",
    NotADirectoryError: " (a part of the path is a file, not a folder)",
    IsADirectoryError: " (a folder is where a file is needed)",
    PermissionError: " (no permission to write there; give a folder you can write)",
}


_ERRNO_PROBLEMS = {
    errno.EROFS: " (a read-only file system; give a folder you can write)",
    errno.ENOSPC: " (the disk is full; free space or give a folder on another disk)",
    errno.EDQUOT: " (the disk quota is used up; free space or give a folder on another disk)",
    errno.EBUSY: " (a mount point or a folder in use cannot be replaced; give a folder inside it)",
}


# What a command may raise on purpose: its exit code, click's usage errors, and the user errors
# ``user_errors`` turns into one line itself.
_PASSED_ON = (typer.Exit, typer.Abort, KeyboardInterrupt, ConfigError, OSError,  # OSError: every path problem
              next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException"))


def _plugin_call(fn: Callable[..., Any], plugin: str, args: Any, kwargs: Any) -> Any:
    try:
        return fn(*args, **kwargs)
    except _PASSED_ON:
        raise
    except Exception as err:
        text = " ".join(f"{type(err).__name__}: {err}".split())
        print(f"error: command {plugin} failed: {text[:300]}", file=sys.stderr)
        raise typer.Exit(1) from None


def check_range(flag: str, value: float, low: float, high: float) -> None:
    """``ConfigError`` unless ``low <= value <= high`` (NaN lies in no range): a count of zero or
    a negative duration would fail deep inside a measurement, a huge one would never end."""
    if not (isinstance(value, int | float) and not isinstance(value, bool) and low <= value <= high):
        raise ConfigError(f"{flag} must lie in [{low:,}, {high:,}], got {value}")


def print_rows(title: str, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    table = Table(title=title)
    for key in rows[0]:
        table.add_column(str(key))
    for row in rows:
        table.add_row(*(f"{v:,.3g}" if isinstance(v, float) else str(v) for v in row.values()))
    out_console.print(table)
