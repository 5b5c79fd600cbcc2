"""Ctrl-C around starting worker processes: the workers never get it, the main process always
does, even when it lands while a worker is being started."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from pgbaselines.run.processes import sigterm_interrupts, workers_ignore_sigint

# The child sends itself SIGINT: exit 0 and "alive" only if it never receives it. It sets
# Python's Ctrl-C handler itself: a disposition inherited from the test's own parent (a shell's
# background job has SIGINT ignored) must not decide the outcome.
CHILD = ("import os, signal, time; signal.signal(signal.SIGINT, signal.default_int_handler); "
         "os.kill(os.getpid(), signal.SIGINT); time.sleep(0.3); print('alive')")


def test_a_ctrl_c_while_workers_start_is_raised_when_the_block_ends():
    """Not lost (an ignored SIGINT was), and not raised inside the block either, even when the
    kernel hands it to another thread of the process (as torch's and the pool's threads are)."""
    other_thread_waits = threading.Event()
    other = threading.Thread(target=other_thread_waits.wait, daemon=True)
    other.start()
    reached_the_end_of_the_block = False
    try:
        with sigterm_interrupts(), pytest.raises(KeyboardInterrupt):
            with workers_ignore_sigint():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.1)
                reached_the_end_of_the_block = True
    finally:
        other_thread_waits.set()
    assert reached_the_end_of_the_block
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, set())  # the mask is restored


def test_a_process_started_in_the_block_never_receives_sigint():
    with workers_ignore_sigint():
        child = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True)
    out, err = child.communicate(timeout=60)
    assert child.returncode == 0 and out.strip() == "alive" and "KeyboardInterrupt" not in err, (out, err)


def test_a_process_started_outside_the_block_does_receive_it():  # the check above can fail
    child = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=60)
    assert child.returncode != 0 and "alive" not in child.stdout
