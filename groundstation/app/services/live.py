"""Fan-out of live messages to WebSocket clients.

Producers (run listener, envelope watch, the periodic sampler) call :meth:`LiveHub.publish`
from any thread; each message is serialised once and queued for every client. A slow client
loses its oldest messages, never blocks the others.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Callable
from typing import Any

__all__ = ["LiveHub"]

logger = logging.getLogger(__name__)


class LiveHub:
    """Broadcast JSON messages to subscribed queues.

    Parameters
    ----------
    queue_size : int
        Messages buffered per client before the oldest are dropped.
    """

    def __init__(self, *, queue_size: int = 256) -> None:
        self._queues: set[asyncio.Queue[str]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue_size = queue_size
        self._task: asyncio.Task[None] | None = None
        self.dropped = 0
        self.sent = 0

    @property
    def clients(self) -> int:
        return len(self._queues)

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """Remember the event loop that owns the client queues."""
        self._loop = loop

    def subscribe(self) -> asyncio.Queue[str]:
        queue: asyncio.Queue[str] = asyncio.Queue(maxsize=self._queue_size)
        self._queues.add(queue)
        return queue

    def unsubscribe(self, queue: asyncio.Queue[str]) -> None:
        self._queues.discard(queue)

    def publish(self, message: dict[str, Any]) -> None:
        """Queue ``message`` for every client; safe to call from any thread."""
        if self._loop is None or self._loop.is_closed() or not self._queues:
            return
        text = json.dumps(message, separators=(",", ":"), allow_nan=False, default=str)
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._loop:
            self._fanout(text)
        else:
            try:
                self._loop.call_soon_threadsafe(self._fanout, text)
            except RuntimeError:  # loop closed while shutting down
                pass

    def _fanout(self, text: str) -> None:
        for queue in list(self._queues):
            if queue.full():
                try:
                    queue.get_nowait()
                    self.dropped += 1
                except asyncio.QueueEmpty:
                    pass
            queue.put_nowait(text)
            self.sent += 1

    def start_sampler(self, rate_hz: float, sample: Callable[[bool], list[dict[str, Any]]]) -> None:
        """Every ``1/rate_hz`` s publish ``sample(slow_tick)``; ``slow_tick`` is true once a second."""

        async def loop() -> None:
            period = 1.0 / rate_hz
            next_t = time.monotonic()
            last_slow = 0.0
            while True:
                next_t += period
                await asyncio.sleep(max(0.0, next_t - time.monotonic()))
                if not self._queues:
                    continue
                now = time.monotonic()
                slow = now - last_slow >= 1.0
                if slow:
                    last_slow = now
                try:
                    for message in sample(slow):
                        self.publish(message)
                except Exception:
                    logger.exception("live sampler failed")

        self._task = asyncio.get_running_loop().create_task(loop())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
