"""Heavy-work pool workers end with the service that made them (real processes, no mocks).

A worker process that starts after its service was killed (the quick-look verdict of a run that
completed just before a SIGKILL) found init as its parent and, before the fix, watched init
forever: an orphan that also held the service's stdout open.
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time

import pytest

from groundstation.app.services.heavy import _worker_init

pytestmark = pytest.mark.timeout(120)


def _initialise_then_idle(service_pid: int) -> None:
    _worker_init(0, service_pid)
    time.sleep(600)  # a pool worker waiting for jobs


def _wait_exit(process, timeout_s: float) -> int | None:
    process.join(timeout_s)
    return process.exitcode


def test_a_worker_whose_service_is_already_gone_ends_at_once() -> None:
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    service_pid = int(gone.stdout)  # a service that has exited: not this worker's parent
    worker = multiprocessing.get_context("spawn").Process(target=_initialise_then_idle, args=(service_pid,))
    worker.start()
    try:
        assert _wait_exit(worker, 60.0) == 0, "the worker outlived its service"
    finally:
        if worker.is_alive():
            worker.kill()


def test_a_worker_of_a_live_service_keeps_working_until_the_service_ends() -> None:
    worker = multiprocessing.get_context("spawn").Process(target=_initialise_then_idle, args=(os.getpid(),))
    worker.start()
    try:
        # the lifeline runs once a second; two of its rounds must leave the worker alive
        deadline = time.monotonic() + 2.5
        while time.monotonic() < deadline:
            assert worker.is_alive(), f"the worker ended with {worker.exitcode} while its service runs"
            time.sleep(0.1)
    finally:
        worker.kill()
        worker.join(10)
