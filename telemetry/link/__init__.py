"""The MAVLink link: bytes in from UDP/TCP/serial, pymavlink messages out to subscribers, counted.

Modules
-------
link        :func:`open_link` → :class:`MavlinkLink` (send, subscribe, wait_for, stats, heartbeat)
receiver    the decode thread's work: chunk → frames → counters → subscribers
subscribers who is called with what (by type, everything, and what we send)
api         :class:`MessageLink` (the interface every consumer takes), :class:`ReceivedMessage`
transports  UDP/TCP/serial byte transports and the connection-string parser
udp_pump    the UDP receive process behind a udpin/udpout transport
decode      :class:`FrameDecoder` (one whole frame → pymavlink's own message object)
clock       vehicle clock offset (boot time, TIMESYNC)
sequence    per-sender sequence gaps, duplicates, reordering
stats       :class:`LinkStats` snapshot
pending     :class:`PendingMessage` / :class:`LinkTimeout` (waiting for a reply)
forward     :class:`Forwarder` (relay the vehicle to other ground stations and back)

This sub-room imports only ``protocol`` and itself.
"""

from telemetry.link.api import MessageLink, ReceivedMessage, Unsubscribe
from telemetry.link.clock import ClockOffset
from telemetry.link.forward import Forwarder, ForwardStats
from telemetry.link.link import MavlinkLink, open_link
from telemetry.link.pending import LinkTimeout, PendingMessage
from telemetry.link.stats import LinkStats, SourceStats
from telemetry.link.transports import ConnectionStringError, LinkError, NoPeerError, parse_connection

__all__ = [
    "open_link",
    "MavlinkLink",
    "MessageLink",
    "ReceivedMessage",
    "Unsubscribe",
    "LinkTimeout",
    "PendingMessage",
    "LinkError",
    "NoPeerError",
    "ConnectionStringError",
    "parse_connection",
    "LinkStats",
    "SourceStats",
    "ClockOffset",
    "Forwarder",
    "ForwardStats",
]
