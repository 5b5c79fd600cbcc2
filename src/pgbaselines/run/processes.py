"""Worker processes and interrupts: Ctrl-C (SIGINT) and SIGTERM reach the main process only,
which stops its workers and leaves nothing half-written.

A terminal's Ctrl-C goes to every process of the foreground group, so each worker would raise
``KeyboardInterrupt`` wherever it happens to be (often while it still imports torch: a
traceback on stderr, a half-written trial folder). Workers are therefore started with SIGINT
blocked (``workers_ignore_sigint``): the signal mask is inherited across ``fork`` and kept
across ``exec``, so a worker never receives it. A Ctrl-C that reaches the main process while
it starts them is held back and delivered when the block ends; with SIGINT *ignored* there
instead, a Ctrl-C landing while the next unit is submitted would be lost and the run go on.
The main process turns SIGTERM into the same ``KeyboardInterrupt`` (``sigterm_interrupts``),
terminates its workers and removes the folders of the units they were running, which a
resume redoes from scratch.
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
    """Processes started in the block never receive SIGINT (it is blocked for them). The main
    process only notes a Ctrl-C that comes meanwhile (another of its threads may be the one
    the kernel hands it to) and receives it, as its handler then says, when the block ends:
    never lost, and never raised halfway through starting a worker."""
    if not _main_thread():
        yield
        return
    received: list[int] = []
    old_handler = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        signal.signal(signal.SIGINT, old_handler)  # runs a pending handler first: ``received`` is final
        if received:
            signal.raise_signal(signal.SIGINT)  # to the restored handler, in this thread, now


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
