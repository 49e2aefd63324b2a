"""Lossless MAVLink link over UDP, TCP or serial: :func:`open_link` → :class:`MavlinkLink`.

UDP: the transport's pump process (telemetry.udp_pump) drains the socket and stamps each
datagram; one *decoder* thread here reads the pump's pipe and decodes. TCP and serial: a
*reader* thread takes chunks from the transport into an unbounded queue with their UTC
receive time, and the *decoder* thread takes them from there. The decoder decodes whole-frame
datagrams with :class:`telemetry.fast_decode.FrameDecoder` and anything else with pymavlink's
``parse_buffer``, counts every frame, bad CRC, garbage byte, truncated datagram, unknown id
and per-(sysid, compid) sequence gap, and calls the subscribers.

Errors::

    LinkTimeout(TimeoutError)           wait_for saw no matching message in time
    ConnectionStringError(ValueError)   (telemetry.transports) bad connection string
    LinkError(ConnectionError)          (telemetry.transports) the transport failed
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

import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from telemetry.clock import ClockOffset, VehicleClocks
from telemetry.fast_decode import FrameDecoder
from telemetry.link_api import ReceivedMessage, Unsubscribe
from telemetry.link_stats import LinkStats, SourceStats
from telemetry.pending import LinkTimeout, PendingMessage
from telemetry.sequence import SequenceTracker
from telemetry.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID, mavlink, new_codec
from telemetry.transports import (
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

_log = logging.getLogger(__name__)
_BAD_DATA = mavlink.MAVLink_bad_data
_UNKNOWN = mavlink.MAVLink_unknown
_TIMESYNC = mavlink.MAVLink_timesync_message
_COMPACT_AT = 1 << 16


def open_link(
    connection: str,
    *,
    source_system: int = GCS_SYSTEM_ID,
    source_component: int = GCS_COMPONENT_ID,
    heartbeat: bool = False,
) -> "MavlinkLink":
    """Open a MAVLink link from a pymavlink-style connection string.

    Parameters
    ----------
    connection : str
        ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``,
        ``serial:DEVICE[:BAUD]`` or ``DEVICE[,BAUD]``. Port 0 binds a free port
        (see :attr:`MavlinkLink.local_address`).
    source_system, source_component : int
        Ids stamped on what we send (default the ground station, 255/190).
    heartbeat : bool
        Start the 1 Hz GCS heartbeat right away (see :meth:`MavlinkLink.start_heartbeat`).
    """
    endpoint = parse_connection(connection)
    link = MavlinkLink(open_transport(endpoint), source_system=source_system, source_component=source_component)
    if heartbeat:
        link.start_heartbeat()
    return link


class MavlinkLink:
    """A :class:`telemetry.link_api.MessageLink` over a byte transport."""

    def __init__(self, transport: Transport, *, source_system: int = GCS_SYSTEM_ID, source_component: int = GCS_COMPONENT_ID) -> None:
        self._transport = transport
        self._datagram = bool(transport.datagram)
        self._rx = new_codec(source_system, source_component)
        self._frames = FrameDecoder(self._rx)
        self._tx = new_codec(source_system, source_component)
        self._tx_lock = threading.Lock()
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._sub_lock = threading.Lock()
        self._subs_all: tuple[Callable[[ReceivedMessage], None], ...] = ()
        self._subs_by_type: dict[str, tuple[Callable[[ReceivedMessage], None], ...]] = {}
        self._sent_subs: tuple[Callable[[ReceivedMessage], None], ...] = ()
        self._last: dict[str, ReceivedMessage] = {}
        self._c = dict.fromkeys(
            ("chunks", "bytes", "packets", "bad_crc", "malformed", "garbage_bytes", "truncated", "unknown_ids", "callback_errors", "sent", "send_errors"), 0
        )
        self._by_type: dict[str, int] = {}
        self._unknown_by_id: dict[int, int] = {}
        # per source: [packets, lost, duplicates, reordered, time_backwards, last_seq], seen-bitmap
        self._sequences = SequenceTracker()
        self._sources = self._sequences.sources  # [packets, lost, duplicates, reordered, time_backwards, last_seq]
        self._vclocks = VehicleClocks()
        self._flush_requests: queue.SimpleQueue[threading.Event] = queue.SimpleQueue()
        self._batched = bool(getattr(transport, "batched", False))
        self._flush_tokens: dict[int, threading.Event] = {}
        self._tokens = itertools.count(1)
        self._token_lock = threading.Lock()
        self._tokens_closed = False
        self._closing = threading.Event()
        self._heartbeat_stop: threading.Event | None = None
        self.failure: Exception | None = None
        if self._batched:
            # the pump process already drains the socket: one thread reads its pipe and decodes
            self._reader = threading.Thread(target=self._read_and_decode_batches, name="mavlink-decoder", daemon=True)
            self._decoder = None
        else:
            self._reader = threading.Thread(target=self._read_loop, name="mavlink-reader", daemon=True)
            self._decoder = threading.Thread(target=self._decode_loop, name="mavlink-decoder", daemon=True)
            self._decoder.start()
        self._reader.start()

    # ----------------------------------------------------------------- public API
    @property
    def local_address(self) -> tuple[str, int] | str:
        """Our bound address ``(host, port)`` (or the serial device)."""
        return self._transport.local_address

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
            self._write(frame)
        if self._sent_subs:
            self._notify_sent(msg, frame)

    def send_bytes(self, frame: bytes) -> None:
        """Write already-packed frame bytes unchanged (replay)."""
        with self._tx_lock:
            self._write(frame)

    def subscribe(self, callback: Callable[[ReceivedMessage], None], *, types: Iterable[str] | None = None) -> Unsubscribe:
        """Call ``callback(received)`` on the decode thread for every message or only ``types``.

        Unknown ids arrive as type ``UNKNOWN_<id>``. Exceptions in callbacks are logged and
        counted (``stats().callback_errors``), never raised into the link.
        """
        wanted = None if types is None else tuple(dict.fromkeys([types] if isinstance(types, str) else types))
        with self._sub_lock:
            if wanted is None:
                self._subs_all = self._subs_all + (callback,)
            else:
                for name in wanted:
                    self._subs_by_type[name] = self._subs_by_type.get(name, ()) + (callback,)

        def unsubscribe() -> None:
            with self._sub_lock:
                if wanted is None:
                    self._subs_all = _without(self._subs_all, callback)
                else:
                    for name in wanted:
                        self._subs_by_type[name] = _without(self._subs_by_type.get(name, ()), callback)

        return unsubscribe

    def subscribe_sent(self, callback: Callable[[ReceivedMessage], None]) -> Unsubscribe:
        """Call ``callback`` with every message we send (``recv_time_ns`` = send time)."""
        with self._sub_lock:
            self._sent_subs = self._sent_subs + (callback,)

        def unsubscribe() -> None:
            with self._sub_lock:
                self._sent_subs = _without(self._sent_subs, callback)

        return unsubscribe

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
                last = self._last.get(name)
                if last is not None and last.recv_time_ns >= since_ns:
                    pending._offer(last)
        return pending

    def last(self, message_type: str) -> ReceivedMessage | None:
        """The newest message of ``message_type`` decoded so far, or ``None``."""
        return self._last.get(message_type)

    def flush(self, *, timeout_s: float = 5.0) -> None:
        """Block until everything received before this call has been decoded and delivered."""
        marker = threading.Event()
        if self._batched:
            with self._token_lock:
                if self._tokens_closed:
                    return  # the decode thread has stopped: nothing more will be delivered
                token = next(self._tokens)
                self._flush_tokens[token] = marker
            self._transport.send_flush_marker(token)  # comes back behind everything received so far
        elif self._reader.is_alive():
            self._flush_requests.put(marker)  # the reader drains the kernel buffer first
        else:
            self._queue.put(marker)
        if not marker.wait(timeout_s):
            raise LinkTimeout(f"decoder did not catch up within {timeout_s:g} s ({self._queue.qsize()} chunks queued)")

    def stats(self) -> LinkStats:
        """A consistent-enough snapshot of every counter (see :class:`LinkStats`)."""
        sources = {
            key: SourceStats(key[0], key[1], s[0], s[1], s[2], s[3], s[4]) for key, s in list(self._sources.items())
        }
        c = dict(self._c)
        return LinkStats(
            **c,
            seq_lost=sum(s.lost for s in sources.values()),
            duplicates=sum(s.duplicates for s in sources.values()),
            reordered=sum(s.reordered for s in sources.values()),
            time_backwards=sum(s.time_backwards for s in sources.values()),
            queue_depth=self._queue.qsize(),
            by_type=dict(self._by_type),
            unknown_by_id=dict(self._unknown_by_id),
            sources=sources,
        )

    def clock_offset(self, source: tuple[int, int] | None = None) -> ClockOffset | None:
        """Estimated ``utc_ns − vehicle_ns`` of ``source`` (default: the first timed sender)."""
        return self._vclocks.estimate(source)

    def sync_clock(self, *, timeout_s: float = 1.0, rounds: int = 3) -> ClockOffset:
        """Run TIMESYNC round trips and return the refined offset.

        Raises :class:`LinkTimeout` when the vehicle answers none of them.
        """
        answered = 0
        for _ in range(rounds):
            ts1 = time.time_ns()
            self._vclocks.expect_reply(ts1)
            self.send(mavlink.MAVLink_timesync_message(0, ts1))
            try:
                self.wait_for("TIMESYNC", timeout_s=timeout_s, condition=lambda m, ts1=ts1: m.tc1 != 0 and m.ts1 == ts1)
                answered += 1
            except LinkTimeout:
                self._vclocks.forget_request(ts1)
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
        if self._closing.is_set():
            return
        self.stop_heartbeat()
        self._closing.set()
        if self._decoder is None:
            self._reader.join(timeout=30.0)  # it decodes the batch in hand, then stops
        else:
            self._reader.join(timeout=2.0)
            self._queue.put(None)
            self._decoder.join(timeout=30.0)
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
            self._c["send_errors"] += 1
            raise
        self._c["sent"] += 1

    def _notify_sent(self, msg: Any, frame: bytes) -> None:
        received = ReceivedMessage(msg, time.time_ns(), frame)
        for callback in self._sent_subs:
            try:
                callback(received)
            except Exception:  # noqa: BLE001 - a subscriber must not break sending
                self._c["callback_errors"] += 1
                _log.exception("send subscriber failed")

    def _read_loop(self) -> None:
        recv, put, now = self._transport.recv, self._queue.put, time.time_ns
        flushes = self._flush_requests
        try:
            while not self._closing.is_set():
                item = recv(0.05)
                if item is not None:
                    put((now(), item[0]))
                if not flushes.empty():
                    while (item := recv(0.0)) is not None:
                        put((now(), item[0]))
                    while not flushes.empty():
                        put(flushes.get())
        except LinkError as exc:
            _log.warning("link receive stopped: %s", exc)
            self.failure = exc
        finally:
            while not flushes.empty():
                put(flushes.get())

    def _read_and_decode_batches(self) -> None:
        recv_batch, decode = self._transport.recv_batch, self._decode_chunk
        try:
            while not self._closing.is_set():
                for recv_ns, data in recv_batch(0.05):
                    if recv_ns >= 0:
                        decode(recv_ns, data)
                        continue
                    with self._token_lock:
                        marker = self._flush_tokens.pop(int.from_bytes(data, "little"), None)
                    if marker is not None:
                        marker.set()
        except LinkError as exc:
            _log.warning("link receive stopped: %s", exc)
            self.failure = exc
        finally:
            with self._token_lock:
                self._tokens_closed = True
                waiting, self._flush_tokens = list(self._flush_tokens.values()), {}
            for marker in waiting:
                marker.set()

    def _decode_loop(self) -> None:
        get, decode = self._queue.get, self._decode_chunk
        while True:
            item = get()
            if item is None:
                return
            if isinstance(item, threading.Event):
                item.set()
                continue
            if isinstance(item, list):
                for recv_ns, data in item:
                    decode(recv_ns, data)
                continue
            decode(*item)

    def _decode_chunk(self, recv_ns: int, data: bytes) -> None:
        codec, c = self._rx, self._c
        c["chunks"] += 1
        size = len(data)
        c["bytes"] += size
        if self._datagram and size >= 8 and not codec.buf_len():
            # Fast path for the usual datagram holding exactly one whole frame: decoded into
            # pymavlink's own message objects without the byte-wise stream machinery.
            magic = data[0]
            if magic == 0xFD:
                frame_size = data[1] + 12 + (13 if data[2] & 0x01 else 0)
            elif magic == 0xFE:
                frame_size = data[1] + 8
            else:
                frame_size = -1
            if frame_size == size:
                try:
                    msg = self._frames.decode(data)
                except mavlink.MAVError as exc:
                    msg = _BAD_DATA(data, exc.message)
                self._handle(msg, recv_ns, data)
                return
        messages = codec.parse_buffer(data)
        if self._datagram:
            if codec.buf_len():
                c["truncated"] += 1
                _reset_parser(codec)
        elif codec.buf_index > _COMPACT_AT:
            del codec.buf[: codec.buf_index]
            codec.buf_index = 0
        if messages:
            handle = self._handle
            for msg in messages:
                handle(msg, recv_ns)

    def _handle(self, msg: Any, recv_ns: int, raw: bytes | None = None) -> None:
        kind = type(msg)
        c = self._c
        if kind is _BAD_DATA:
            reason = msg.reason
            if reason == "Bad prefix":
                c["garbage_bytes"] += len(msg.data)
            elif "CRC" in reason:
                c["bad_crc"] += 1
            else:
                c["malformed"] += 1
            return
        c["packets"] += 1
        name = msg._type
        if kind is _UNKNOWN:
            c["unknown_ids"] += 1
            unknown_id = int(name[8:])
            self._unknown_by_id[unknown_id] = self._unknown_by_id.get(unknown_id, 0) + 1
        by_type = self._by_type
        by_type[name] = by_type.get(name, 0) + 1
        if kind is _UNKNOWN:  # pymavlink leaves its header empty: read ids from the frame
            buf = msg._msgbuf
            seq, key = (buf[4], (buf[5], buf[6])) if buf[0] == 0xFD else (buf[2], (buf[3], buf[4]))
        else:
            header = msg._header
            seq, key = header.seq, (header.srcSystem, header.srcComponent)
        duplicate = self._sequences.track(key, seq)
        vehicle_ns, backwards = self._vclocks.observe(msg, name, key, recv_ns)
        if backwards:
            self._sources[key][4] += 1
        if kind is _TIMESYNC:
            self._on_timesync(msg, key, recv_ns)
        received = ReceivedMessage(msg, recv_ns, raw if raw is not None else bytes(msg._msgbuf), vehicle_ns, duplicate)
        if not duplicate:
            self._last[name] = received
        for callback in self._subs_all:
            try:
                callback(received)
            except Exception:  # noqa: BLE001 - bad subscribers are counted, not fatal
                self._callback_failed(callback, received)
        typed = self._subs_by_type.get(name)
        if typed:
            for callback in typed:
                try:
                    callback(received)
                except Exception:  # noqa: BLE001
                    self._callback_failed(callback, received)

    def _callback_failed(self, callback: Callable[[ReceivedMessage], None], received: ReceivedMessage) -> None:
        self._c["callback_errors"] += 1
        _log.exception("subscriber %r failed on %s", callback, received.msg._type)

    def _on_timesync(self, msg: Any, key: tuple[int, int], recv_ns: int) -> None:
        if msg.tc1 == 0:  # a request: answer with our time
            try:
                self.send(mavlink.MAVLink_timesync_message(time.time_ns(), msg.ts1))
            except LinkError:
                pass
            return
        self._vclocks.add_timesync_reply(key, msg.ts1, msg.tc1, recv_ns)


def _without(callbacks: tuple[Callable[..., None], ...], callback: Callable[..., None]) -> tuple[Callable[..., None], ...]:
    items = list(callbacks)
    if callback in items:
        items.remove(callback)
    return tuple(items)


def _reset_parser(codec: Any) -> None:
    codec.buf = bytearray()
    codec.buf_index = 0
    codec.expected_length = mavlink.HEADER_LEN_V1 + 2
