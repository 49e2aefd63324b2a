"""A real lossy UDP relay on loopback: ground station <-> relay <-> vehicle.

Each datagram from the ground station is decoded with pymavlink; ``drop(msg)`` decides whether
it is forwarded. Datagrams from the vehicle always pass. Used to lose an ABORT on the wire.
Tests wait for what the relay has seen with :meth:`LossyUdpRelay.wait_dropped` (an event),
never by reading :attr:`LossyUdpRelay.dropped` while the relay thread may still be behind.
"""

from __future__ import annotations

import select
import socket
import threading
from collections.abc import Callable
from typing import Any

from protocol.mavlink import new_codec


class LossyUdpRelay:
    """Forward UDP between a ground station (talking to :attr:`address`) and ``upstream``."""

    def __init__(self, upstream: tuple[str, int], *, drop: Callable[[Any], bool]) -> None:
        self.upstream = upstream
        self._drop = drop
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(("127.0.0.1", 0))
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back.bind(("127.0.0.1", 0))
        self._gcs: tuple[str, int] | None = None
        self._codec = new_codec(0, 0)
        self.dropped: list[Any] = []
        self.forwarded = 0
        self._seen = threading.Condition()
        #: When true, nothing from the vehicle reaches the ground station (a telemetry blackout).
        self.block_vehicle = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-relay", daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        """Where the ground station sends."""
        return self._front.getsockname()

    def _run(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self._front, self._back], [], [], 0.05)
            for sock in readable:
                data, peer = sock.recvfrom(65536)
                if sock is self._front:
                    self._gcs = peer
                    messages = self._codec.parse_buffer(data) or []
                    if any(self._drop(m) for m in messages):
                        with self._seen:
                            self.dropped.extend(messages)
                            self._seen.notify_all()
                        continue
                    self._back.sendto(data, self.upstream)
                    with self._seen:
                        self.forwarded += 1
                        self._seen.notify_all()
                elif self._gcs is not None and not self.block_vehicle:
                    self._front.sendto(data, self._gcs)

    def wait_dropped(self, predicate: Callable[[Any], bool], count: int, *, timeout_s: float) -> list[Any]:
        """Block until ``count`` dropped messages satisfy ``predicate``; return all that do.

        Raises ``TimeoutError`` naming how many were seen, so a failure says what happened.
        """
        with self._seen:
            matching: list[Any] = []

            def enough() -> bool:
                matching[:] = [m for m in self.dropped if predicate(m)]
                return len(matching) >= count

            if not self._seen.wait_for(enough, timeout=timeout_s):
                raise TimeoutError(f"relay dropped {len(matching)} matching messages, expected {count} "
                                   f"within {timeout_s} s")
            return list(matching)

    def close(self) -> None:
        """Stop and close both sockets."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._front.close()
        self._back.close()


def drop_first(count: int, predicate: Callable[[Any], bool]) -> Callable[[Any], bool]:
    """A drop rule that loses the first ``count`` messages matching ``predicate``."""
    left = [count]

    def rule(msg: Any) -> bool:
        if left[0] > 0 and predicate(msg):
            left[0] -= 1
            return True
        return False

    return rule
