"""Relay the vehicle's stream to other ground stations and their traffic back (one radio, two GCS).

A test team keeps QGroundControl or Mission Planner running beside hapgs. With one telemetry
radio, hapgs holds the vehicle link and relays: :class:`Forwarder` writes every frame the
vehicle sends, byte for byte (its own system id, sequence numbers and signature), to each other
ground station, and every frame they send back onto the vehicle link. It acts as a MAVLink
router for two kinds of traffic only:

- vehicle → other GCS: everything except what is addressed to hapgs itself (a message whose
  ``target_system``/``target_component`` are hapgs's ids: our command acks, FTP replies), which
  the other ground station would only have to ignore;
- other GCS → vehicle: everything, except what is addressed to hapgs and frames of a vehicle
  (a system whose HEARTBEAT on the vehicle link is not a GCS's) echoed back by a relaying GCS.

What hapgs sends itself is not copied to the other ground stations. Frames are relayed on the
vehicle link's decode thread (vehicle → GCS) and on each GCS link's (GCS → vehicle): a send is
one socket write. Every frame relayed and every one dropped is counted (:meth:`stats`).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from .link import MavlinkLink, open_link
from .transports import LinkError, parse_connection

__all__ = ["Forwarder", "ForwardStats", "ForwardTarget"]

_log = logging.getLogger("telemetry.link.forward")
_MAV_TYPE_GCS = 6


@dataclass(frozen=True)
class ForwardStats:
    """Counters of one relay target.

    ``to_gcs`` / ``to_vehicle``: frames relayed each way; ``skipped_to_gcs`` /
    ``skipped_to_vehicle``: frames addressed to hapgs, not relayed; ``looped``: frames from the
    vehicle's side that came back from the GCS, not relayed; ``send_errors``: frames the
    transport refused (e.g. nobody listening on the target's port yet), each counted, none fatal.
    ``peer_systems``: the system ids heard from that ground station.
    """

    connection: str
    to_gcs: int = 0
    to_vehicle: int = 0
    skipped_to_gcs: int = 0
    skipped_to_vehicle: int = 0
    looped: int = 0
    send_errors: int = 0
    peer_systems: tuple[int, ...] = ()


class ForwardTarget:
    """One other ground station: a link of its own and the two relay directions."""

    def __init__(self, vehicle: Any, connection: str, own_ids: tuple[int, int], vehicle_systems: set[int]) -> None:
        self.connection = connection
        self._vehicle = vehicle
        self._own = own_ids
        self._vehicle_systems = vehicle_systems
        self._lock = threading.Lock()
        self._counts = {"to_gcs": 0, "to_vehicle": 0, "skipped_to_gcs": 0, "skipped_to_vehicle": 0, "looped": 0,
                        "send_errors": 0}
        self._peers: set[int] = set()
        self.link: MavlinkLink = open_link(connection, source_system=own_ids[0], source_component=own_ids[1])
        self._unsubscribe_gcs = self.link.subscribe(self._from_gcs)

    def _count(self, key: str) -> None:
        with self._lock:
            self._counts[key] += 1

    def _for_us(self, msg: Any) -> bool:
        target = getattr(msg, "target_system", None)
        if target != self._own[0]:
            return False
        component = getattr(msg, "target_component", 0)
        return component in (0, self._own[1])

    def to_gcs(self, received: Any) -> None:
        """Relay one frame from the vehicle (called on the vehicle link's decode thread)."""
        if self._for_us(received.msg):
            self._count("skipped_to_gcs")
            return
        try:
            self.link.send_bytes(received.raw)
        except (LinkError, OSError):
            self._count("send_errors")
            return
        self._count("to_gcs")

    def _from_gcs(self, received: Any) -> None:
        msg = received.msg
        source = int(msg.get_srcSystem())
        if source in self._vehicle_systems:
            self._count("looped")
            return
        self._peers.add(source)
        if self._for_us(msg):
            self._count("skipped_to_vehicle")
            return
        try:
            self._vehicle.send_bytes(received.raw)
        except (LinkError, OSError):
            self._count("send_errors")
            return
        self._count("to_vehicle")

    def stats(self) -> ForwardStats:
        with self._lock:
            counts = dict(self._counts)
        return ForwardStats(self.connection, peer_systems=tuple(sorted(self._peers)), **counts)

    def close(self) -> None:
        self._unsubscribe_gcs()
        self.link.close()


class Forwarder:
    """Relay between the vehicle link and other ground stations (see the module docstring).

    Parameters
    ----------
    vehicle : MavlinkLink
        hapgs's link to the vehicle (``subscribe`` and ``send_bytes``).
    connections : sequence of str
        One connection string per other ground station, usually ``udpout:HOST:PORT`` (QGC and
        Mission Planner listen on UDP 14550). Checked before anything is opened.
    own_ids : (int, int)
        hapgs's system and component id: traffic addressed to them is not relayed.

    Raises
    ------
    ConnectionStringError
        A connection string is malformed.
    LinkError
        A target's socket cannot be opened (nothing is left open then).

    Examples
    --------
    >>> from telemetry.link import open_link
    >>> vehicle = open_link("udpin:127.0.0.1:0")
    >>> forwarder = Forwarder(vehicle, ["udpout:127.0.0.1:14599"], own_ids=(245, 190))
    >>> [s.connection for s in forwarder.stats()]
    ['udpout:127.0.0.1:14599']
    >>> forwarder.close(); vehicle.close()
    """

    def __init__(self, vehicle: Any, connections: Sequence[str], *, own_ids: tuple[int, int]) -> None:
        for connection in connections:
            parse_connection(connection)
        self._targets: list[ForwardTarget] = []
        self._vehicle_systems: set[int] = set()
        try:
            for connection in connections:
                self._targets.append(ForwardTarget(vehicle, connection, own_ids, self._vehicle_systems))
        except BaseException:
            self.close()
            raise
        self._unsubscribe = vehicle.subscribe(self._to_gcs) if self._targets else (lambda: None)

    def _to_gcs(self, received: Any) -> None:
        msg = received.msg
        if msg.get_type() == "HEARTBEAT" and msg.type != _MAV_TYPE_GCS:
            self._vehicle_systems.add(int(msg.get_srcSystem()))
        for target in self._targets:
            target.to_gcs(received)

    @property
    def targets(self) -> Iterable[ForwardTarget]:
        """The relay targets, in the order given."""
        return tuple(self._targets)

    def stats(self) -> list[ForwardStats]:
        """Counters per target."""
        return [t.stats() for t in self._targets]

    def close(self) -> None:
        """Stop relaying and close the targets' links (idempotent)."""
        unsubscribe, self._unsubscribe = getattr(self, "_unsubscribe", None), None
        if unsubscribe is not None:
            unsubscribe()
        for target in self._targets:
            try:
                target.close()
            except Exception:  # closing one must not keep the others open
                _log.exception("closing forward target %s", target.connection)
        self._targets = []
