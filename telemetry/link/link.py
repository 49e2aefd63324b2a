"""Lossless MAVLink link over UDP, TCP or serial: :func:`open_link` → :class:`MavlinkLink`.

The link is the send side (pack, sequence numbers, the GCS heartbeat, TIMESYNC round trips) plus
a :class:`~telemetry.link.receiver.Receiver` (the receive threads, decoding and counting) and its
:class:`~telemetry.link.subscribers.Subscribers`.

Errors::

    LinkTimeout(TimeoutError)           wait_for saw no matching message in time
    ConnectionStringError(ValueError)   (telemetry.link.transports) bad connection string
    LinkError(ConnectionError)          (telemetry.link.transports) the transport failed
     └── NoPeerError                    nobody to send to yet (udpin/tcpin)

Examples
--------
>>> link = open_link("udpin:127.0.0.1:0")
>>> host, port = link.local_address
>>> link.stats().packets
0
>>> link.close()
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from protocol.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID, mavlink, new_codec
from protocol.signing import MessageSigning
from telemetry.link.api import ReceivedMessage, Unsubscribe
from telemetry.link.clock import ClockOffset
from telemetry.link.pending import LinkTimeout, PendingMessage
from telemetry.link.receiver import Receiver
from telemetry.link.stats import LinkStats, SourceStats
from telemetry.link.subscribers import Subscribers
from telemetry.link.transports import (
    ConnectionStringError,
    LinkError,
    NoPeerError,
    Transport,
    open_transport,
    parse_connection,
)

__all__ = [
    "open_link",
    "MavlinkLink",
    "LinkTimeout",
    "PendingMessage",
    "LinkError",
    "NoPeerError",
    "ConnectionStringError",
    "LinkStats",
    "SourceStats",
    "ClockOffset",
]

_log = logging.getLogger("telemetry.link")


def open_link(
    connection: str,
    *,
    source_system: int = GCS_SYSTEM_ID,
    source_component: int = GCS_COMPONENT_ID,
    heartbeat: bool = False,
    receive_buffer_bytes: int | None = None,
    signing_key: bytes | None = None,
    signing_link_id: int = 0,
) -> "MavlinkLink":
    """Open a MAVLink link from a pymavlink-style connection string.

    Parameters
    ----------
    connection : str
        ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``,
        ``serial:DEVICE[:BAUD]`` or ``DEVICE[,BAUD]``. Port 0 binds a free port
        (see :attr:`MavlinkLink.local_address`).
    source_system, source_component : int
        Ids stamped on what we send (default hapgs's ground-station ids, ``protocol.mavlink.GCS_SYSTEM_ID``
        / ``GCS_COMPONENT_ID``, 245/190).
    heartbeat : bool
        Start the 1 Hz GCS heartbeat right away (see :meth:`MavlinkLink.start_heartbeat`).
    receive_buffer_bytes : int, optional
        Bound of what may wait for the decoder: the UDP pump's buffer or the TCP/serial queue,
        bytes (default 16 MiB / 32 MiB). What does not fit is dropped and counted
        (``stats().dropped``).
    signing_key : bytes, optional
        The 32-byte MAVLink 2 signing key (:func:`protocol.signing.load_key_file`). With it the
        link signs everything it sends and drops every received frame that is not correctly
        signed (but RADIO_STATUS), counting it (``stats().unsigned_rejected``, ``bad_signature``,
        ``signature_replay``, ``rejected_by_source``); see :meth:`MavlinkLink.set_signing`.
    signing_link_id : int
        Our link id in the signatures (0..255).
    """
    endpoint = parse_connection(connection)
    link = MavlinkLink(open_transport(endpoint, receive_buffer_bytes=receive_buffer_bytes),
                       source_system=source_system, source_component=source_component,
                       receive_buffer_bytes=receive_buffer_bytes)
    if signing_key is not None:
        link.set_signing(signing_key, link_id=signing_link_id)
    if heartbeat:
        link.start_heartbeat()
    return link


class MavlinkLink:
    """A :class:`telemetry.link.api.MessageLink` over a byte transport."""

    def __init__(self, transport: Transport, *, source_system: int = GCS_SYSTEM_ID, source_component: int = GCS_COMPONENT_ID,
                 receive_buffer_bytes: int | None = None) -> None:
        self._transport = transport
        self._tx = new_codec(source_system, source_component)
        self._tx_lock = threading.Lock()
        self._sent = 0
        self._send_errors = 0
        self._subscribers = Subscribers()
        self._heartbeat_stop: threading.Event | None = None
        self._closed = False
        self._signing: MessageSigning | None = None
        self._rejected_callbacks: list[Callable[[tuple[int, int], str], None]] = []
        self._receiver = Receiver(transport, self._subscribers, answer_timesync=self._answer_timesync,
                                  max_queued_bytes=receive_buffer_bytes)

    # ----------------------------------------------------------------- public API
    @property
    def local_address(self) -> tuple[str, int] | str:
        """Our bound address ``(host, port)`` (or the serial device)."""
        return self._transport.local_address

    @property
    def failure(self) -> Exception | None:
        """Why the receive thread stopped (a :class:`LinkError`), or ``None`` while it runs."""
        return self._receiver.failure

    def send(self, msg: Any) -> None:
        """Pack ``msg`` with our ids and the next sequence number and write it.

        Raises
        ------
        NoPeerError
            A listening link (udpin, tcpin) has not heard from anybody yet.
        LinkError
            The transport failed.
        """
        with self._tx_lock:
            frame = bytes(msg.pack(self._tx))
            self._tx.seq = (self._tx.seq + 1) % 256
            signing = self._signing
            if signing is not None:
                frame = signing.sign(frame)
            self._write(frame)
        if self._subscribers.to_sent:
            self._subscribers.deliver_sent(ReceivedMessage(msg, time.time_ns(), frame))

    def send_bytes(self, frame: bytes) -> None:
        """Write already-packed frame bytes (replay): unchanged, or signed anew while signing is on.

        Raises
        ------
        LinkError
            Signing is on and ``frame`` is not a MAVLink 2 frame (MAVLink 1 cannot be signed).
        """
        with self._tx_lock:
            signing = self._signing
            if signing is not None:
                try:
                    frame = signing.sign(frame)
                except ValueError as exc:
                    raise LinkError(f"signing is on and this frame cannot be signed: {exc}") from exc
            self._write(frame)

    def set_signing(self, key: bytes | None, *, link_id: int = 0) -> None:
        """Sign what we send with ``key`` and accept only frames signed with it; ``None`` turns it off.

        The key itself is kept only in memory; logs name it by
        :func:`protocol.signing.key_fingerprint`.
        """
        signing = None if key is None else MessageSigning(key, link_id=link_id)
        with self._tx_lock:
            self._signing = signing
        self._receiver.signing = signing
        if signing is not None:
            _log.info("MAVLink 2 signing on (key %s, link id %d)", signing.fingerprint, link_id)

    @property
    def signing(self) -> MessageSigning | None:
        """The signing state (``None`` while signing is off)."""
        return self._signing

    def subscribe_rejected(self, callback: Callable[[tuple[int, int], str], None]) -> Unsubscribe:
        """Call ``callback((sysid, compid), verdict)`` on the decode thread for every frame refused
        for its signature (``"unsigned"``, ``"bad_signature"``, ``"replay"``, ``"stale"``), e.g. to
        raise an alert. Counted in :meth:`stats` either way."""
        self._rejected_callbacks.append(callback)
        self._receiver.on_rejected = self._on_rejected

        def unsubscribe() -> None:
            if callback in self._rejected_callbacks:
                self._rejected_callbacks.remove(callback)
        return unsubscribe

    def _on_rejected(self, source: tuple[int, int], verdict: str) -> None:
        for callback in list(self._rejected_callbacks):
            callback(source, verdict)

    def subscribe(self, callback: Callable[[ReceivedMessage], None], *, types: Iterable[str] | None = None) -> Unsubscribe:
        """Call ``callback(received)`` on the decode thread for every message or only ``types``.

        Unknown ids arrive as type ``UNKNOWN_<id>``. Exceptions in callbacks are logged and
        counted (``stats().callback_errors``), never raised into the link.
        """
        return self._subscribers.subscribe(callback, types=types)

    def subscribe_sent(self, callback: Callable[[ReceivedMessage], None]) -> Unsubscribe:
        """Call ``callback`` with every message we send (``recv_time_ns`` = send time)."""
        return self._subscribers.subscribe_sent(callback)

    def wait_for(
        self,
        message_type: str | Iterable[str],
        *,
        timeout_s: float,
        condition: Callable[[Any], bool] | None = None,
        since_ns: int | None = None,
    ) -> ReceivedMessage:
        """Block until a message of ``message_type`` (for which ``condition(msg)`` holds) arrives.

        Parameters
        ----------
        message_type : str or iterable of str
            Message name(s), e.g. ``"COMMAND_ACK"``.
        timeout_s : float
            Give up after this many seconds with :class:`LinkTimeout` (never returns ``None``).
        condition : callable, optional
            ``condition(msg) -> bool`` on the pymavlink message.
        since_ns : int, optional
            Also accept the newest already-decoded message of that type if it was received at
            or after this UTC time (``time.time_ns()`` taken *before* sending a request), so a
            reply that beat the call is not missed. Without it only later messages count; or
            use :meth:`expect` to subscribe before sending.
        """
        with self.expect(message_type, condition=condition, since_ns=since_ns) as pending:
            pass
        return pending.result(timeout_s=timeout_s)

    def expect(
        self, message_type: str | Iterable[str], *, condition: Callable[[Any], bool] | None = None, since_ns: int | None = None
    ) -> "PendingMessage":
        """Start listening for a message now; collect it later with ``.result(timeout_s=...)``.

        Examples
        --------
        >>> link = open_link("udpin:127.0.0.1:0")
        >>> with link.expect("COMMAND_ACK", condition=lambda m: m.command == 31012) as ack:
        ...     pass  # link.send(start_command) goes here
        >>> try:
        ...     ack.result(timeout_s=0.01)
        ... except LinkTimeout as exc:
        ...     print(exc)
        no COMMAND_ACK matching the condition within 0.01 s
        >>> link.close()
        """
        pending = PendingMessage(message_type, condition)
        pending._unsubscribe = self.subscribe(pending._offer, types=message_type)
        if since_ns is not None:
            for name in ([message_type] if isinstance(message_type, str) else list(message_type)):
                last = self._receiver.last.get(name)
                if last is not None and last.recv_time_ns >= since_ns:
                    pending._offer(last)
        return pending

    def last(self, message_type: str) -> ReceivedMessage | None:
        """The newest message of ``message_type`` decoded so far, or ``None``."""
        return self._receiver.last.get(message_type)

    def flush(self, *, timeout_s: float = 5.0) -> None:
        """Block until everything received before this call has been decoded and delivered."""
        self._receiver.flush(timeout_s=timeout_s)

    def stats(self) -> LinkStats:
        """A consistent-enough snapshot of every counter (see :class:`LinkStats`)."""
        receiver = self._receiver
        sources = {
            key: SourceStats(key[0], key[1], s[0], s[1], s[2], s[3], s[4]) for key, s in list(receiver.sources.items())
        }
        transport_drops = self._transport.drops() if hasattr(self._transport, "drops") else {}
        return LinkStats(
            **receiver.counters,
            **receiver.signing_counters,
            rejected_by_source=dict(receiver.rejected_by_source),
            callback_errors=self._subscribers.errors,
            sent=self._sent,
            send_errors=self._send_errors,
            dropped_chunks=receiver.drops["dropped_chunks"],
            dropped_datagrams=transport_drops.get("dropped_datagrams", 0),
            dropped_bytes=receiver.drops["dropped_bytes"] + transport_drops.get("dropped_bytes", 0),
            kernel_drops=transport_drops.get("kernel_drops", 0),
            undelivered_at_close=transport_drops.get("undelivered_at_close", 0),
            seq_lost=sum(s.lost for s in sources.values()),
            duplicates=sum(s.duplicates for s in sources.values()),
            reordered=sum(s.reordered for s in sources.values()),
            time_backwards=sum(s.time_backwards for s in sources.values()),
            queue_depth=receiver.queue_depth,
            by_type=dict(receiver.by_type),
            unknown_by_id=dict(receiver.unknown_by_id),
            sources=sources,
        )

    def clock_offset(self, source: tuple[int, int] | None = None) -> ClockOffset | None:
        """Estimated ``utc_ns − vehicle_ns`` of ``source`` (default: the first timed sender)."""
        return self._receiver.clocks.estimate(source)

    def sync_clock(self, *, timeout_s: float = 1.0, rounds: int = 3) -> ClockOffset:
        """Run TIMESYNC round trips and return the refined offset.

        Raises :class:`LinkTimeout` when the vehicle answers none of them.
        """
        answered = 0
        for _ in range(rounds):
            ts1 = time.time_ns()
            self._receiver.clocks.expect_reply(ts1)
            # listening before the send, so an answer that beats this thread back is not missed
            with self.expect("TIMESYNC", condition=lambda m, ts1=ts1: m.tc1 != 0 and m.ts1 == ts1) as answer:
                self.send(mavlink.MAVLink_timesync_message(0, ts1))
            try:
                answer.result(timeout_s=timeout_s)
                answered += 1
            except LinkTimeout:
                self._receiver.clocks.forget_request(ts1)
        offset = self.clock_offset()
        if not answered or offset is None or offset.method != "timesync":
            raise LinkTimeout(f"no TIMESYNC answer within {timeout_s:g} s")
        return offset

    def start_heartbeat(self, *, rate_hz: float = 1.0) -> None:
        """Send HEARTBEAT (MAV_TYPE_GCS) at ``rate_hz`` from a background thread until stopped."""
        if self._heartbeat_stop is not None:
            return
        stop = self._heartbeat_stop = threading.Event()

        def beat() -> None:
            while not stop.is_set():
                try:
                    self.send(mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))
                except NoPeerError:
                    pass  # udpin before the vehicle spoke: nobody to tell yet
                except LinkError as exc:
                    _log.warning("GCS heartbeat not sent: %s", exc)
                stop.wait(1.0 / rate_hz)

        threading.Thread(target=beat, name="gcs-heartbeat", daemon=True).start()

    def stop_heartbeat(self) -> None:
        """Stop the GCS heartbeat (the vehicle will abort after ``HPG_GCS_TMO``)."""
        if self._heartbeat_stop is not None:
            self._heartbeat_stop.set()
            self._heartbeat_stop = None

    @property
    def heartbeat_running(self) -> bool:
        """Whether the GCS heartbeat is being sent."""
        return self._heartbeat_stop is not None

    def close(self) -> None:
        """Stop the threads (decoding whatever was already received) and close the transport."""
        if self._closed:
            return
        self._closed = True
        self.stop_heartbeat()
        self._receiver.close()
        self._transport.close()

    def __enter__(self) -> "MavlinkLink":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ----------------------------------------------------------------- internals
    def _write(self, frame: bytes) -> None:
        try:
            self._transport.send(frame)
        except LinkError:
            self._send_errors += 1
            raise
        self._sent += 1

    def _answer_timesync(self, request: Any) -> None:
        self.send(mavlink.MAVLink_timesync_message(time.time_ns(), request.ts1))
