"""The receive side of a link: transport → decode thread → counters → subscribers.

UDP: the transport's pump process (:mod:`telemetry.link.udp_pump`) drains the socket and stamps
each datagram; one *decoder* thread here reads the pump's pipe and decodes. TCP and serial: a
*reader* thread takes chunks from the transport into a queue with their UTC receive time, and
the *decoder* thread takes them from there. The decoder splits bytes into frames exactly as
pymavlink's robust ``parse_buffer`` does (same frames, same garbage runs, same bad frames), but
finds frame starts with ``bytes.find`` instead of a byte-at-a-time loop, and decodes each frame
with :class:`~telemetry.link.decode.FrameDecoder`; it counts every frame, bad CRC, garbage
byte, truncated datagram, unknown id and per-(sysid, compid) sequence gap, and hands each
message to :class:`Subscribers`.

Every receive buffer is bounded, and what does not fit is counted, never silently lost:
the TCP/serial queue holds at most :data:`MAX_QUEUED_BYTES` (a chunk that does not fit is
dropped: ``dropped_chunks``, ``dropped_bytes``), the UDP pump holds at most its own bound (its
drops come back through the pipe: ``dropped_datagrams``, ``dropped_bytes``), the kernel's
socket buffer drops are read from ``/proc/net/udp`` (``kernel_drops``), and datagrams still
undelivered when the link closes are counted (``undelivered_at_close``) after the decoder has
had :data:`CLOSE_DRAIN_S` to catch up.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from protocol.mavlink import mavlink, new_codec
from protocol.signing import BAD_SIGNATURE, OK, UNSIGNED, UNSIGNED_ALLOWED, MessageSigning, frame_msg_id, \
    frame_source
from telemetry.link.api import ReceivedMessage
from telemetry.link.clock import VehicleClocks
from telemetry.link.decode import FrameDecoder
from telemetry.link.pending import LinkTimeout
from telemetry.link.sequence import SequenceTracker
from telemetry.link.subscribers import Subscribers
from telemetry.link.transports import LinkError, Transport

__all__ = ["Receiver", "RECEIVE_COUNTERS", "DROP_COUNTERS", "SIGNING_COUNTERS", "MAX_QUEUED_BYTES", "CLOSE_DRAIN_S"]

_log = logging.getLogger("telemetry.link")
_BAD_DATA = mavlink.MAVLink_bad_data
_UNKNOWN = mavlink.MAVLink_unknown
_TIMESYNC = mavlink.MAVLink_timesync_message

#: The receive-side counters of :class:`~telemetry.link.stats.LinkStats`.
RECEIVE_COUNTERS = ("chunks", "bytes", "packets", "bad_crc", "malformed", "garbage_bytes", "truncated", "unknown_ids")
#: The drop counters (receive buffers full) of :class:`~telemetry.link.stats.LinkStats`.
DROP_COUNTERS = ("dropped_chunks", "dropped_bytes")
#: The signing counters of :class:`~telemetry.link.stats.LinkStats` (all 0 while signing is off).
SIGNING_COUNTERS = ("signed_ok", "unsigned_rejected", "bad_signature", "signature_replay")
_MAX_REJECTED_SOURCES = 256
#: Bytes the TCP/serial reader may queue for the decoder (at 20,000 frames/s, seconds of traffic).
MAX_QUEUED_BYTES = 32 * 1024 * 1024
#: How long closing waits for the decoder to catch up with what was received before (s).
CLOSE_DRAIN_S = 10.0
_MAGIC_V1 = 0xFE
_MAGIC_V2 = 0xFD


class Receiver:
    """Reads ``transport`` on its own thread(s), decodes, counts and delivers to ``subscribers``.

    Parameters
    ----------
    transport : Transport
        Where the bytes come from; ``transport.batched`` selects the pump-pipe reader.
    subscribers : Subscribers
        Called on the decode thread with every decoded message.
    answer_timesync : callable
        ``answer_timesync(msg)`` sends our reply to a TIMESYNC request (``tc1 == 0``).
    max_queued_bytes : int, optional
        Bound of the TCP/serial queue, bytes (default :data:`MAX_QUEUED_BYTES`).
    signing : MessageSigning, optional
        Check every frame's MAVLink 2 signature before decoding it (settable later as
        :attr:`signing`): unsigned frames (but RADIO_STATUS), wrong signatures, replays and
        stale streams are dropped and counted (``SIGNING_COUNTERS``, and per sender in
        :attr:`rejected_by_source`), and each rejection is offered to :attr:`on_rejected`.
    """

    def __init__(self, transport: Transport, subscribers: Subscribers, *,
                 answer_timesync: Callable[[Any], None], max_queued_bytes: int | None = None,
                 signing: MessageSigning | None = None) -> None:
        self._transport = transport
        self._subscribers = subscribers
        self._answer_timesync = answer_timesync
        self._datagram = bool(transport.datagram)
        self._rx = new_codec(0, 0)  # decode only: its own ids are never used
        self._frames = FrameDecoder(self._rx)
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._queued_bytes = 0  # bytes of the chunks in _queue (reader adds, decoder subtracts)
        self._max_queued = MAX_QUEUED_BYTES if max_queued_bytes is None else int(max_queued_bytes)
        self._queued_lock = threading.Lock()
        self._pending = b""  # stream transports: the start of a frame the next chunk completes
        self.counters = dict.fromkeys(RECEIVE_COUNTERS, 0)
        self.drops = dict.fromkeys(DROP_COUNTERS, 0)
        self.signing = signing
        self.signing_counters = dict.fromkeys(SIGNING_COUNTERS, 0)
        #: (sysid, compid) -> frames refused for their signature (bounded: the most recent senders)
        self.rejected_by_source: dict[tuple[int, int], int] = {}
        #: called as ``on_rejected(source, verdict)`` on the decode thread for each refused frame
        self.on_rejected: Callable[[tuple[int, int], str], None] | None = None
        self.by_type: dict[str, int] = {}
        self.unknown_by_id: dict[int, int] = {}
        self.last: dict[str, ReceivedMessage] = {}
        self.sequences = SequenceTracker()
        # per source: [packets, lost, duplicates, reordered, time_backwards, last_seq]
        self.sources = self.sequences.sources
        self.clocks = VehicleClocks()
        self.failure: Exception | None = None
        self._flush_requests: queue.SimpleQueue[threading.Event] = queue.SimpleQueue()
        self._batched = bool(getattr(transport, "batched", False))
        self._flush_tokens: dict[int, threading.Event] = {}
        self._tokens = itertools.count(1)
        self._token_lock = threading.Lock()
        self._tokens_closed = False
        self._closing = threading.Event()
        if self._batched:
            # the pump process already drains the socket: one thread reads its pipe and decodes
            self._reader = threading.Thread(target=self._read_and_decode_batches, name="mavlink-decoder", daemon=True)
            self._decoder: threading.Thread | None = None
        else:
            self._reader = threading.Thread(target=self._read_loop, name="mavlink-reader", daemon=True)
            self._decoder = threading.Thread(target=self._decode_loop, name="mavlink-decoder", daemon=True)
            self._decoder.start()
        self._reader.start()

    @property
    def queue_depth(self) -> int:
        """Chunks received but not decoded yet."""
        return self._queue.qsize()

    def flush(self, *, timeout_s: float) -> None:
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

    def close(self, *, drain_s: float = CLOSE_DRAIN_S) -> None:
        """Stop the threads, decoding whatever was already received (the transport stays open).

        What the UDP pump still holds is decoded first, for up to ``drain_s`` seconds; what is
        left after that is counted by the transport when it closes.
        """
        if self._batched and self._reader.is_alive() and drain_s > 0:
            try:
                self.flush(timeout_s=drain_s)
            except LinkTimeout:
                _log.warning("link closing: decoder still %.0f s behind; the rest is counted as undelivered", drain_s)
        self._closing.set()
        if self._decoder is None:
            self._reader.join(timeout=30.0)  # it decodes the batch in hand, then stops
        else:
            self._reader.join(timeout=2.0)
            self._queue.put(None)
            self._decoder.join(timeout=30.0)

    # ----------------------------------------------------------------- threads
    def _read_loop(self) -> None:
        recv, now = self._transport.recv, time.time_ns
        put = self._queue.put
        offer = self._offer
        flushes = self._flush_requests
        try:
            while not self._closing.is_set():
                item = recv(0.05)
                if item is not None:
                    offer(now(), item[0])
                if not flushes.empty():
                    while (item := recv(0.0)) is not None:
                        offer(now(), item[0])
                    while not flushes.empty():
                        put(flushes.get())
        except LinkError as exc:
            _log.warning("link receive stopped: %s", exc)
            self.failure = exc
        finally:
            while not flushes.empty():
                put(flushes.get())

    def _offer(self, recv_ns: int, data: bytes) -> None:
        """Queue one chunk for the decoder, or drop and count it when the queue is full."""
        size = len(data)
        with self._queued_lock:
            if self._queued_bytes + size > self._max_queued:
                self.drops["dropped_chunks"] += 1
                self.drops["dropped_bytes"] += size
                return
            self._queued_bytes += size
        self._queue.put((recv_ns, data))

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
            with self._queued_lock:
                self._queued_bytes -= len(item[1])
            decode(*item)

    # ----------------------------------------------------------------- decoding
    def _decode_chunk(self, recv_ns: int, data: bytes) -> None:
        c = self.counters
        c["chunks"] += 1
        size = len(data)
        c["bytes"] += size
        if self._datagram:
            if size >= 8:
                # Fast path for the usual datagram holding exactly one whole frame: decoded into
                # pymavlink's own message objects without any splitting.
                magic = data[0]
                if magic == _MAGIC_V2:
                    frame_size = data[1] + 12 + (13 if data[2] & 0x01 else 0)
                    if data[2] & 0xFE:
                        frame_size = -1  # unknown incompat flags: the scanner counts it
                elif magic == _MAGIC_V1:
                    frame_size = data[1] + 8
                else:
                    frame_size = -1
                if frame_size == size:
                    self._frame(data, recv_ns)
                    return
            if self._scan(data, recv_ns) < size:
                c["truncated"] += 1  # the datagram ended inside a frame: that part is dropped
            return
        buffer = self._pending + data if self._pending else data
        end = self._scan(buffer, recv_ns)
        self._pending = buffer[end:] if end < len(buffer) else b""

    def _frame(self, frame: bytes, recv_ns: int) -> None:
        signing = self.signing
        if signing is not None:
            verdict = signing.check(frame)
            if verdict != OK and not (verdict == UNSIGNED and frame_msg_id(frame) in UNSIGNED_ALLOWED):
                self._reject(frame, verdict)
                return
        try:
            msg = self._frames.decode(frame)
        except mavlink.MAVError as exc:
            reason = exc.message
            self.counters["bad_crc" if "CRC" in reason else "malformed"] += 1
            return
        if signing is not None and verdict == OK:
            self.signing_counters["signed_ok"] += 1
            msg._signed, msg._link_id = True, frame[-13]
        self._handle(msg, recv_ns, frame)

    def _reject(self, frame: bytes, verdict: str) -> None:
        counters = self.signing_counters
        if verdict == UNSIGNED:
            counters["unsigned_rejected"] += 1
        elif verdict == BAD_SIGNATURE:
            counters["bad_signature"] += 1
        else:  # REPLAY or STALE
            counters["signature_replay"] += 1
        source = frame_source(frame)
        by_source = self.rejected_by_source
        if source not in by_source and len(by_source) >= _MAX_REJECTED_SOURCES:
            by_source.pop(next(iter(by_source)))
        by_source[source] = by_source.get(source, 0) + 1
        callback = self.on_rejected
        if callback is not None:
            try:
                callback(source, verdict)
            except Exception:  # noqa: BLE001 - an alert hook must not stop the decoder
                _log.exception("on_rejected callback failed")

    def _scan(self, buffer: bytes, recv_ns: int) -> int:
        """Decode every whole frame in ``buffer``; return where an unfinished frame starts.

        The split is pymavlink's robust parsing, byte for byte: a run of bytes up to the next
        0xFD/0xFE is garbage; at a marker, the header's length byte (and the signed flag of
        MAVLink 2) gives the frame size and the frame is taken whole, good or bad (a bad frame
        is not searched for a marker inside); MAVLink 2 with unknown incompat flags is malformed.
        """
        c = self.counters
        find = buffer.find
        frame = self._frame
        end = len(buffer)
        pos = 0
        while pos < end:
            magic = buffer[pos]
            if magic != _MAGIC_V2 and magic != _MAGIC_V1:
                v2, v1 = find(b"\xfd", pos), find(b"\xfe", pos)
                nxt = end if v2 < 0 and v1 < 0 else (v1 if v2 < 0 else v2 if v1 < 0 else min(v1, v2))
                c["garbage_bytes"] += nxt - pos
                pos = nxt
                continue
            if end - pos < 3:
                return pos
            flags = buffer[pos + 2]
            if magic == _MAGIC_V2:
                size = buffer[pos + 1] + 12 + (13 if flags & 0x01 else 0)
            else:
                size = buffer[pos + 1] + 8
            if end - pos < size:
                return pos
            start, pos = pos, pos + size
            if magic == _MAGIC_V2 and flags & 0xFE:
                c["malformed"] += 1  # pymavlink: "invalid incompat_flags"
                continue
            frame(buffer[start:pos], recv_ns)
        return end

    def _handle(self, msg: Any, recv_ns: int, raw: bytes | None = None) -> None:
        kind = type(msg)
        c = self.counters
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
            self.unknown_by_id[unknown_id] = self.unknown_by_id.get(unknown_id, 0) + 1
        by_type = self.by_type
        by_type[name] = by_type.get(name, 0) + 1
        if kind is _UNKNOWN:  # pymavlink leaves its header empty: read ids from the frame
            buf = msg._msgbuf
            seq, key = (buf[4], (buf[5], buf[6])) if buf[0] == 0xFD else (buf[2], (buf[3], buf[4]))
        else:
            header = msg._header
            seq, key = header.seq, (header.srcSystem, header.srcComponent)
        duplicate = self.sequences.track(key, seq)
        vehicle_ns, backwards = self.clocks.observe(msg, name, key, recv_ns)
        if backwards:
            self.sources[key][4] += 1
        if kind is _TIMESYNC:
            self._on_timesync(msg, key, recv_ns)
        received = ReceivedMessage(msg, recv_ns, raw if raw is not None else bytes(msg._msgbuf), vehicle_ns, duplicate)
        if not duplicate:
            self.last[name] = received
        self._subscribers.deliver(received, name)

    def _on_timesync(self, msg: Any, key: tuple[int, int], recv_ns: int) -> None:
        if msg.tc1 == 0:  # a request: answer with our time
            try:
                self._answer_timesync(msg)
            except LinkError:
                pass
            return
        self.clocks.add_timesync_reply(key, msg.ts1, msg.tc1, recv_ns)

