"""CPU-heavy reads, bounded: previews and rehearsals run in worker processes, never in the service.

:class:`HeavyWork` is the service's one door to that work:

- **worker processes** (``Settings.heavy_workers``, default 1) run the jobs of
  :mod:`.heavy_jobs` at a lower CPU priority (nice +10), so neither the service's interpreter
  (HTTP, the abort endpoint, the live stream) nor the safety process waits for them;
- **a bounded queue**: at most ``Settings.heavy_queue`` jobs run or wait at once; one more is
  refused at once with ``503 busy`` (``{"error": "busy", "detail", "field": null,
  "retry_after_s"}`` and a ``Retry-After`` header), so reads degrade, the control endpoints never;
- **a result cache** (least recently used, by content hash and parameters, bounded in bytes):
  the same preview asked again is answered from memory; identical requests in flight share
  one computation;
- **answers are made in the worker** (the JSON bytes), so the service only sends them.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from ..core.errors import InvalidInput, ServiceError

__all__ = ["HeavyWork", "Busy"]

logger = logging.getLogger(__name__)

_NICE = 10


class Busy(ServiceError):
    """Too many heavy requests at once (503); try again after ``retry_after_s``."""

    status_code = 503
    code = "busy"


def _worker_init(base_nice: int, service_pid: int) -> None:
    try:  # absolute: the pool is started from the event loop's thread, which may run raised
        os.setpriority(os.PRIO_PROCESS, 0, min(19, base_nice + _NICE))
    except OSError:
        pass
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the group; the service ends the pool

    def die_with_the_service() -> None:  # a killed service must not leave workers behind
        import time

        # the service's pid comes from the service: a worker that starts after the service was
        # killed already has init as its parent, and must end at once, not watch init forever
        while os.getppid() == service_pid:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=die_with_the_service, name="heavy-lifeline", daemon=True).start()


class HeavyWork:
    """Run heavy jobs in a small process pool with a bounded queue and a result cache.

    Parameters
    ----------
    workers : int
        Worker processes (started on first use).
    queue : int
        Jobs running or waiting at once; more are refused with :class:`Busy`.
    cache_bytes : int
        Total size of cached answers kept, B.
    """

    def __init__(self, *, workers: int = 1, queue: int = 8, cache_bytes: int = 128 << 20) -> None:
        if workers < 1 or queue < 1:
            raise ValueError(f"heavy work needs workers >= 1 and queue >= 1, got {workers}, {queue}")
        self.workers = workers
        self.limit = queue
        self.cache_bytes = cache_bytes
        self._pool: ProcessPoolExecutor | None = None
        self._pool_lock = threading.Lock()
        self._cache: OrderedDict[Hashable, bytes] = OrderedDict()
        self._cached_bytes = 0
        self._inflight: dict[Hashable, asyncio.Future[bytes]] = {}
        self._hints: dict[Hashable, Hashable] = {}  # a cheap name of a request -> its cache key
        self.running = 0
        self._base_nice = os.getpriority(os.PRIO_PROCESS, 0)  # the priority of the thread that made us
        self.refused = 0
        self.hits = 0
        self.misses = 0

    def _executor(self) -> ProcessPoolExecutor:
        with self._pool_lock:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=_worker_init, initargs=(self._base_nice, os.getpid()))
            return self._pool

    def full(self) -> bool:
        """Whether one more job would be refused now."""
        return self.running >= self.limit

    def has(self, hint: Hashable) -> bool:
        """Whether an answer cached under ``hint`` (see :meth:`run`) is at hand."""
        key = self._hints.get(hint)
        return key is not None and key in self._cache

    def refusal(self) -> Busy:
        """The :class:`Busy` error of a full queue (counted)."""
        self.refused += 1
        return Busy(f"{self.running} heavy requests (previews, rehearsals) are running or waiting, the limit is "
                    f"{self.limit}; try again shortly", retry_after_s=1.0)

    async def run(self, key: Hashable | None, job: Callable[..., Any], *args: Any,
                  hint: Hashable | None = None) -> bytes:
        """The answer (bytes) of ``job(*args)``, from the cache under ``key`` or from a worker.

        ``job`` returns ``("ok", bytes)`` or ``("invalid", detail, field)`` (a 422).

        Raises
        ------
        Busy
            ``queue`` jobs are running or waiting already.
        InvalidInput
            The job refused its input.
        """
        if key is not None:
            cached = self._cache.get(key)
            if cached is not None:
                self._cache.move_to_end(key)
                self.hits += 1
                return cached
            shared = self._inflight.get(key)
            if shared is not None:
                return await asyncio.shield(shared)
        if self.running >= self.limit:
            raise self.refusal()
        self.misses += 1
        self.running += 1
        loop = asyncio.get_running_loop()
        future: asyncio.Future[bytes] = loop.create_future()
        if key is not None:
            self._inflight[key] = future
        try:
            result = await loop.run_in_executor(self._executor(), job, *args)
            if result[0] == "invalid":
                raise InvalidInput(result[1], field=result[2])
            data = result[1]
            if key is not None:
                self._store(key, data)
                if hint is not None:
                    self._hints[hint] = key
            future.set_result(data)
            return data
        except BaseException as exc:
            if not future.done():
                future.set_exception(exc)
                future.exception()  # retrieved: no "never retrieved" warning when nobody shares it
            raise
        finally:
            self.running -= 1
            if key is not None:
                self._inflight.pop(key, None)

    def _store(self, key: Hashable, data: bytes) -> None:
        if len(data) > self.cache_bytes // 4:
            return  # one huge answer must not push out everything else
        self._cache[key] = data
        self._cached_bytes += len(data)
        while self._cached_bytes > self.cache_bytes and self._cache:
            _, old = self._cache.popitem(last=False)
            self._cached_bytes -= len(old)
        if len(self._hints) > 4 * len(self._cache) + 64:
            self._hints = {h: k for h, k in self._hints.items() if k in self._cache}

    def stats(self) -> dict[str, Any]:
        """Counters: running, limit, refused, cache hits/misses/entries/bytes."""
        return {"running": self.running, "limit": self.limit, "workers": self.workers, "refused": self.refused,
                "cache_hits": self.hits, "cache_misses": self.misses, "cache_entries": len(self._cache),
                "cache_bytes": self._cached_bytes}

    def close(self, *, terminate: bool = False) -> None:
        """Stop the worker processes; ``terminate``: at once, not after the jobs they are running."""
        with self._pool_lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            if terminate:
                for process in list((getattr(pool, "_processes", None) or {}).values()):
                    process.terminate()  # SIGTERM: a worker ignores only SIGINT
            pool.shutdown(wait=True, cancel_futures=True)
