"""Counters of a :class:`telemetry.link.MavlinkLink`, as immutable snapshots."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

__all__ = ["LinkStats", "SourceStats"]


@dataclass(frozen=True, slots=True)
class SourceStats:
    """Counters of one sender (MAVLink system id, component id).

    ``lost`` counts sequence numbers skipped and never seen later; a late packet that fills
    a gap moves one count from ``lost`` to ``reordered``. ``time_backwards`` counts messages
    whose vehicle timestamp is older than the previous one of the same type.
    """

    sysid: int
    compid: int
    packets: int
    lost: int
    duplicates: int
    reordered: int
    time_backwards: int


@dataclass(frozen=True, slots=True)
class LinkStats:
    """Everything a link has counted since it opened.

    Attributes
    ----------
    chunks : int
        Datagrams (UDP) or reads (TCP, serial) taken from the transport.
    bytes : int
        Bytes received.
    packets : int
        Well-formed frames decoded (including unknown message ids).
    bad_crc : int
        Frames dropped for a CRC mismatch.
    malformed : int
        Frames dropped for another reason (length, flags, unpack error).
    garbage_bytes : int
        Bytes skipped while hunting for a frame start.
    truncated : int
        Datagrams that ended inside a frame (the partial frame is dropped).
    unknown_ids : int
        Frames whose message id ``common.xml`` does not define (kept raw).
    seq_lost, duplicates, reordered, time_backwards : int
        Sums over all sources (see :class:`SourceStats`).
    callback_errors : int
        Exceptions raised by subscribers (logged and swallowed).
    sent, send_errors : int
        Frames written, and sends that failed.
    dropped_chunks : int
        TCP/serial reads dropped because the decoder's queue was full.
    dropped_datagrams : int
        UDP datagrams the pump process dropped because its buffer was full.
    dropped_bytes : int
        Bytes of those dropped chunks and datagrams.
    kernel_drops : int
        UDP datagrams the kernel dropped because the socket's receive buffer was full.
    undelivered_at_close : int
        UDP datagrams still on their way to the decoder when the link closed.
    signed_ok : int
        Frames whose MAVLink 2 signature was checked and good (signing on).
    unsigned_rejected, bad_signature, signature_replay : int
        Frames refused while signing is on: unsigned (RADIO_STATUS excepted), signed with
        another key (or tampered with), or replayed / from a stream more than a minute old.
    rejected_by_source : Mapping[tuple[int, int], int]
        Refused frames per (sysid, compid) as the frames claim (the most recent 256 senders).
    queue_depth : int
        Chunks received but not decoded yet.
    by_type : Mapping[str, int]
        Decoded messages per message name.
    unknown_by_id : Mapping[int, int]
        Unknown frames per message id.
    sources : Mapping[tuple[int, int], SourceStats]
        Per (sysid, compid) counters.
    """

    chunks: int = 0
    bytes: int = 0
    packets: int = 0
    bad_crc: int = 0
    malformed: int = 0
    garbage_bytes: int = 0
    truncated: int = 0
    unknown_ids: int = 0
    seq_lost: int = 0
    duplicates: int = 0
    reordered: int = 0
    time_backwards: int = 0
    callback_errors: int = 0
    sent: int = 0
    send_errors: int = 0
    dropped_chunks: int = 0
    dropped_datagrams: int = 0
    dropped_bytes: int = 0
    kernel_drops: int = 0
    undelivered_at_close: int = 0
    signed_ok: int = 0
    unsigned_rejected: int = 0
    bad_signature: int = 0
    signature_replay: int = 0
    queue_depth: int = 0
    by_type: Mapping[str, int] = field(default_factory=dict)
    unknown_by_id: Mapping[int, int] = field(default_factory=dict)
    sources: Mapping[tuple[int, int], SourceStats] = field(default_factory=dict)
    rejected_by_source: Mapping[tuple[int, int], int] = field(default_factory=dict)

    @property
    def signature_rejected(self) -> int:
        """All frames refused for their signature (unsigned, bad signature, replay)."""
        return self.unsigned_rejected + self.bad_signature + self.signature_replay

    @property
    def dropped(self) -> int:
        """Chunks and datagrams received but never decoded (buffers full, or still queued at close).

        Not part of ``seq_lost``: a dropped datagram may have been garbage, and a run of more
        than a sequence period of vehicle frames would show as a much smaller gap.
        """
        return self.dropped_chunks + self.dropped_datagrams + self.kernel_drops + self.undelivered_at_close

    @property
    def errors(self) -> int:
        """All receive-side problems: bad CRC, malformed, truncated, lost, dropped."""
        return self.bad_crc + self.malformed + self.truncated + self.seq_lost + self.dropped

    def loss_summary(self) -> str:
        """One line for people: what was lost, never "0 lost" when anything was dropped.

        Examples
        --------
        >>> LinkStats(seq_lost=2).loss_summary()
        '2 lost in transit'
        >>> LinkStats(dropped_datagrams=5, dropped_bytes=325000, kernel_drops=3).loss_summary()
        '0 lost in transit, 8 dropped unread (5 datagrams, 325000 B by the receive pump; 3 by the kernel)'
        """
        text = f"{self.seq_lost} lost in transit"
        if not self.dropped:
            return text
        parts = []
        if self.dropped_datagrams:
            parts.append(f"{self.dropped_datagrams} datagrams, {self.dropped_bytes} B by the receive pump")
        if self.dropped_chunks:
            parts.append(f"{self.dropped_chunks} reads, {self.dropped_bytes} B by the receive queue")
        if self.kernel_drops:
            parts.append(f"{self.kernel_drops} by the kernel")
        if self.undelivered_at_close:
            parts.append(f"{self.undelivered_at_close} still queued at close")
        return f"{text}, {self.dropped} dropped unread ({'; '.join(parts)})"
