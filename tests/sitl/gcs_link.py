"""Test-side ground station link: pymavlink ``mavutil`` + a reader thread, as a MessageLink.

Only for the SITL tests (the product link is ``telemetry.link.MavlinkLink``).
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from typing import Any

from telemetry.link.api import ReceivedMessage
from protocol.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID, mavlink

from pymavlink import mavutil  # noqa: E402  (after protocol.mavlink chose MAVLink 2)


class PymavlinkLink:
    """A MessageLink over ``mavutil.mavlink_connection`` that also records what it received."""

    def __init__(self, connection: str, *, source_system: int = GCS_SYSTEM_ID,
                 source_component: int = GCS_COMPONENT_ID, record: bool = True) -> None:
        self.conn = mavutil.mavlink_connection(connection, source_system=source_system,
                                               source_component=source_component, dialect="common",
                                               autoreconnect=False)
        self.conn.mav.robust_parsing = True
        self._subs: list[tuple[Callable[[ReceivedMessage], None], frozenset[str] | None]] = []
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self.record = record
        self.received: dict[str, list[ReceivedMessage]] = defaultdict(list)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="test-gcs")
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            item = ReceivedMessage(msg, time.time_ns(), bytes(msg.get_msgbuf()))
            with self._cond:
                if self.record:
                    self.received[msg.get_type()].append(item)
                self._cond.notify_all()
            with self._lock:
                subs = list(self._subs)
            for callback, types in subs:
                if types is None or msg.get_type() in types:
                    callback(item)

    def send(self, msg: Any) -> None:
        with self._send_lock:
            self.conn.mav.send(msg)

    def send_bytes(self, data: bytes) -> None:
        with self._send_lock:
            self.conn.write(data)

    def subscribe(self, callback: Callable[[ReceivedMessage], None], *, types: Iterable[str] | None = None):
        entry = (callback, frozenset(types) if types is not None else None)
        with self._lock:
            self._subs.append(entry)

        def unsubscribe() -> None:
            with self._lock:
                if entry in self._subs:
                    self._subs.remove(entry)
        return unsubscribe

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE, 3))

    def wait_for(self, kind: str, condition: Callable[[Any], bool] = lambda m: True, *,
                 timeout_s: float = 20.0, since: int = 0) -> Any:
        """First ``kind`` message (from index ``since`` of the record) meeting ``condition``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for item in self.received[kind][since:]:
                    if condition(item.msg):
                        return item.msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"no {kind} within {timeout_s} s")
                self._cond.wait(remaining)

    def barrier(self, *, timeout_s: float = 20.0) -> None:
        """Block until everything the vehicle sent before now has been received and recorded.

        Sends a TIMESYNC request with a fresh ``ts1`` and waits for its answer: the vehicle
        answers in the order it reads, after every frame it had already sent, and one socket
        (TCP, or UDP on loopback) delivers in order. An event, where a sleep would be a guess.
        """
        self._barrier_ts1 = getattr(self, "_barrier_ts1", 0x7E57_0000_0000) + 1
        ts1 = self._barrier_ts1
        since = self.count("TIMESYNC")
        self.send(mavlink.MAVLink_timesync_message(0, ts1))
        self.wait_for("TIMESYNC", lambda m: m.ts1 == ts1 and m.get_srcSystem() != self.conn.mav.srcSystem,
                      timeout_s=timeout_s, since=since)

    def count(self, kind: str) -> int:
        with self._cond:
            return len(self.received[kind])

    def messages(self, kind: str) -> list[Any]:
        with self._cond:
            return [i.msg for i in self.received[kind]]

    def clear(self) -> None:
        with self._cond:
            self.received.clear()

    def command(self, command: int, *params: float, confirmation: int = 0, timeout_s: float = 20.0) -> Any:
        """Send COMMAND_LONG to the vehicle and return its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        since = self.count("COMMAND_ACK")
        self.send(mavlink.MAVLink_command_long_message(1, 1, command, confirmation, *p))
        return self.wait_for("COMMAND_ACK", lambda m: m.command == command, timeout_s=timeout_s, since=since)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()
