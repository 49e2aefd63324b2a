"""Interim worker pool for identification jobs (replaced by ``heavy.HeavyWork`` once it is on main)."""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import threading
from collections.abc import Callable, Hashable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from .identification import IdentificationBusy

__all__ = ["JobPool"]


def _worker_init() -> None:
    try:
        os.setpriority(os.PRIO_PROCESS, 0, min(19, os.getpriority(os.PRIO_PROCESS, 0) + 10))
    except OSError:
        pass
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def die_with_the_service() -> None:
        import time

        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=die_with_the_service, daemon=True).start()


class JobPool:
    """``await run(key, job, *args)`` in niced spawn workers; at most ``queue`` at once."""

    def __init__(self, *, workers: int = 1, queue: int = 8) -> None:
        self.workers, self.limit, self.running = workers, queue, 0
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def _executor(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=_worker_init)
            return self._pool

    async def run(self, key: Hashable | None, job: Callable[..., Any], *args: Any) -> bytes:
        if self.running >= self.limit:
            raise IdentificationBusy(f"{self.running} jobs running or waiting, the limit is {self.limit}",
                                     retry_after_s=1.0)
        self.running += 1
        try:
            result = await asyncio.get_running_loop().run_in_executor(self._executor(), job, *args)
            return result[1]
        finally:
            self.running -= 1

    def close(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()  # a 30 s estimation must not hold up the service's stop
            pool.shutdown(wait=True, cancel_futures=True)
