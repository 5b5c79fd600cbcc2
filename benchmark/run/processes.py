"""Worker processes and interrupts: Ctrl-C (SIGINT) and SIGTERM reach the main process only,
which stops its workers and leaves nothing half-written.

A terminal's Ctrl-C goes to every process of the foreground group, so each worker would raise
``KeyboardInterrupt`` wherever it happens to be (often while it still imports torch: a
traceback on stderr, a half-written trial folder). Workers are therefore started with SIGINT
ignored (``workers_ignore_sigint``: an ignored signal stays ignored across ``exec``, and Python
installs its Ctrl-C handler only where SIGINT is at its default); the main process turns
SIGTERM into the same ``KeyboardInterrupt`` (``sigterm_interrupts``), terminates its workers
and removes the folders of the units they were running, which a resume redoes from scratch.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

INTERRUPTED = "interrupted; rerun the same command to resume"


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def workers_ignore_sigint() -> Iterator[None]:
    """Processes started in the block ignore SIGINT (the main process ignores it only meanwhile)."""
    if not _main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """In the block, SIGTERM and SIGINT raise ``KeyboardInterrupt`` (main thread only). SIGINT
    is set too because a shell starts background jobs with it ignored, and Python then installs
    no handler of its own: ``kill -INT`` would be lost."""
    if not _main_thread():
        yield
        return
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)


def terminate_pool(pool: Any) -> None:
    """Stop a ``ProcessPoolExecutor``'s workers now (SIGTERM, then SIGKILL after 10 s): shutting
    it down would wait for their running units to finish."""
    processes = list(getattr(pool, "_processes", {}).values())  # the executor's own table of workers
    for process in processes:
        with contextlib.suppress(OSError, ValueError):
            process.terminate()
    for process in processes:
        with contextlib.suppress(OSError, ValueError, AssertionError):
            process.join(10)
            if process.is_alive():
                process.kill()
                process.join(5)
    pool.shutdown(wait=False, cancel_futures=True)
