"""Loopback transports for the vehicle, named by pymavlink-style connection strings.

=========================  ==========================================================
``udpin:HOST:PORT``        vehicle binds, answers every peer that sent it valid MAVLink
``udpout:HOST:PORT``       vehicle sends to a ground station listening at HOST:PORT
``tcpin:HOST:PORT``        vehicle is a TCP server (up to MAX_TCP_CLIENTS clients)
``tcp:HOST:PORT``          vehicle connects to a TCP server
=========================  ==========================================================

Port 0 binds a free port; :attr:`Transport.local_address` tells which. Each UDP datagram sent
carries one MAVLink frame (what pymavlink's ``mavutil`` expects).

UDP peers: a datagram alone makes nobody a peer. The vehicle core asks :meth:`Transport.admit`
when a datagram held valid MAVLink (a whole frame with a good CRC and a known id, MAVLink 2
unless allowed otherwise, signed once signing is on); only then does its sender receive
telemetry. At most :data:`MAX_UDP_PEERS` peers at once (the configured ``udpout`` peer is one
and never leaves). A peer silent for :data:`UDP_PEER_EXPIRY_S` is forgotten; when the table is
full, a new sender takes the place of the peer heard longest ago among those silent for
:data:`UDP_PEER_REPLACE_AFTER_S` that are not established (heard over a span of less than
:data:`UDP_PEER_ESTABLISHED_S`), and is refused otherwise (``counters["udp_peers_refused"]``):
a one-shot sender's place is free again after 2 s, while a ground station that has been
talking for 3 s keeps its place until 30 s of silence, even if a flood makes the kernel drop
some of its heartbeats.
Datagrams longer than :data:`MAX_DATAGRAM_BYTES` are dropped unread (``counters["rx_oversize"]``).
``tcpin`` accepts at most :data:`MAX_TCP_CLIENTS` clients (``counters["tcp_refused"]``).

Error tree::

    ValueError
     └── ConnectionStringError   malformed string, unknown scheme, non-loopback host
"""

from __future__ import annotations

import ipaddress
import logging
import math
import selectors
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable

__all__ = ["Transport", "ConnectionStringError", "open_transport", "parse_connection", "MAX_UDP_PEERS",
           "UDP_PEER_EXPIRY_S", "UDP_PEER_REPLACE_AFTER_S", "UDP_PEER_ESTABLISHED_S", "MAX_TCP_CLIENTS",
           "MAX_DATAGRAM_BYTES"]

log = logging.getLogger(__name__)
_SCHEMES = ("udpin", "udpout", "tcpin", "tcp")
#: A UDP peer not heard from for this long (s) no longer receives telemetry.
UDP_PEER_EXPIRY_S = 30.0
#: UDP peers at most (the configured udpout peer included).
MAX_UDP_PEERS = 8
#: When the peer table is full, a peer silent this long (s) may be replaced by a new sender ...
UDP_PEER_REPLACE_AFTER_S = 2.0
#: ... unless it is established: heard over at least this span (s) (then only expiry removes it).
UDP_PEER_ESTABLISHED_S = 3.0
#: TCP clients at most (``tcpin``).
MAX_TCP_CLIENTS = 8
#: Longer UDP datagrams are not MAVLink from a ground station (one frame, at most 280 B, per
#: datagram; a router may pack a few): dropped unread, so garbage cannot cost parse time.
MAX_DATAGRAM_BYTES = 2048
_MAX_READS_PER_POLL = 256


class ConnectionStringError(ValueError):
    """The connection string cannot be used (names the string and what is wrong)."""


def parse_connection(connection: str) -> tuple[str, str, int]:
    """Split ``scheme:host:port``; the host must be a loopback address or ``localhost``."""
    parts = connection.split(":")
    if len(parts) != 3 or parts[0] not in _SCHEMES:
        raise ConnectionStringError(f"connection {connection!r}: expected one of "
                                    f"{', '.join(s + ':HOST:PORT' for s in _SCHEMES)}")
    scheme, host, port_text = parts
    try:
        port = int(port_text)
    except ValueError:
        raise ConnectionStringError(f"connection {connection!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ConnectionStringError(f"connection {connection!r}: port {port} outside 0..65535")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise ConnectionStringError(f"connection {connection!r}: host {host!r} is not a loopback address")
    if scheme in ("udpout", "tcp") and port == 0:
        raise ConnectionStringError(f"connection {connection!r}: {scheme} needs the peer's port, not 0")
    return scheme, host, port


class Transport:
    """A vehicle-side socket set: poll for ``(peer, bytes)``, send frames to every peer."""

    def __init__(self, connection: str, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.connection = connection
        self.scheme, host, port = parse_connection(connection)
        self._selector = selectors.DefaultSelector()
        self._send_lock = threading.Lock()
        self._udp_peers: dict[tuple[str, int], float] = {}  # address -> last heard (monotonic s)
        self._udp_first: dict[tuple[str, int], float] = {}  # address -> first heard (monotonic s)
        self._pinned: tuple[str, int] | None = None
        self._forgotten: list[object] = []
        self._tcp_clients: dict[socket.socket, tuple[str, int]] = {}
        self._listener: socket.socket | None = None
        self._udp: socket.socket | None = None
        self._clock = clock  # seconds, for peer expiry and replacement
        self.dropped_frames = 0
        #: ``rx_oversize``, ``udp_peers_refused``, ``udp_peers_replaced``, ``udp_peers_expired``,
        #: ``tcp_refused``
        self.counters: Counter[str] = Counter()
        if self.scheme in ("udpin", "udpout"):
            self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._udp.bind((host, port) if self.scheme == "udpin" else (host, 0))
            self._udp.setblocking(False)
            self._udp.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 21)
            self._udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # bursts, not floods
            if self.scheme == "udpout":
                self._pinned = (host, port)  # the configured peer never expires
                self._udp_peers[self._pinned] = math.inf
            self._selector.register(self._udp, selectors.EVENT_READ)
            self.local_address: tuple[str, int] = self._udp.getsockname()
        elif self.scheme == "tcpin":
            self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind((host, port))
            self._listener.listen(8)
            self._listener.setblocking(False)
            self._selector.register(self._listener, selectors.EVENT_READ)
            self.local_address = self._listener.getsockname()
        else:
            client = socket.create_connection((host, port), timeout=5.0)
            self._add_client(client, (host, port))
            self.local_address = client.getsockname()

    def _add_client(self, client: socket.socket, address: tuple[str, int]) -> None:
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client.settimeout(2.0)
        self._tcp_clients[client] = address
        self._selector.register(client, selectors.EVENT_READ)

    @property
    def peers(self) -> list[tuple[str, int]]:
        """Addresses we currently send to."""
        return list(self._udp_peers) + list(self._tcp_clients.values())

    @property
    def datagram(self) -> bool:
        """True for UDP: every chunk from :meth:`poll` is one whole datagram."""
        return self._udp is not None

    def admit(self, address: object) -> bool:
        """A datagram from ``address`` held valid MAVLink: make (or keep) it a peer.

        Returns False when the table is full of peers heard within
        :data:`UDP_PEER_REPLACE_AFTER_S` (the sender is refused and counted). TCP clients are
        peers by their connection: always True.
        """
        if self._udp is None or not isinstance(address, tuple):
            return True
        with self._send_lock:
            return self._admit(address)

    def _admit(self, address: tuple[str, int]) -> bool:
        now = self._clock()
        peers = self._udp_peers
        if address in peers:
            if peers[address] != math.inf:
                peers[address] = now
            return True
        self._expire(now)
        if len(peers) >= MAX_UDP_PEERS:
            first = self._udp_first
            # only a newcomer that has not kept talking can be replaced: an established peer
            # (a ground station, whose heartbeats may be lost in the very flood) keeps its place
            replaceable = [p for p in peers if p != self._pinned and now - peers[p] >= UDP_PEER_REPLACE_AFTER_S
                           and peers[p] - first.get(p, peers[p]) < UDP_PEER_ESTABLISHED_S]
            if not replaceable:
                self.counters["udp_peers_refused"] += 1
                return False
            oldest = min(replaceable, key=peers.__getitem__)
            self._remove_udp_peer(oldest)
            self.counters["udp_peers_replaced"] += 1
        peers[address] = now
        self._udp_first[address] = now
        return True

    def _remove_udp_peer(self, address: tuple[str, int]) -> None:
        del self._udp_peers[address]
        self._udp_first.pop(address, None)
        self._forgotten.append(address)

    def is_peer(self, address: object) -> bool:
        """True if we send telemetry to ``address``."""
        return address in self._udp_peers or address in self._tcp_clients.values()

    def take_forgotten(self) -> list[object]:
        """Peers dropped since the last call (expired, replaced, disconnected)."""
        with self._send_lock:
            self._expire(self._clock())
            gone, self._forgotten = self._forgotten, []
        return gone

    def _expire(self, now: float) -> None:
        for peer, heard in list(self._udp_peers.items()):
            if now - heard > UDP_PEER_EXPIRY_S:
                self._remove_udp_peer(peer)  # a ground station silent this long has gone
                self.counters["udp_peers_expired"] += 1

    def poll(self, timeout_s: float) -> list[tuple[object, bytes]]:
        """Wait up to ``timeout_s`` for input; return ``(peer, data)`` chunks received."""
        received: list[tuple[object, bytes]] = []
        for key, _events in self._selector.select(max(0.0, timeout_s)):
            sock = key.fileobj
            if sock is self._listener:
                try:
                    client, address = self._listener.accept()
                except OSError:
                    continue
                if len(self._tcp_clients) >= MAX_TCP_CLIENTS:
                    self.counters["tcp_refused"] += 1
                    client.close()
                    continue
                self._add_client(client, address)
                log.info("TCP client %s:%d connected", *address)
            elif sock is self._udp:
                recvfrom = self._udp.recvfrom
                for _ in range(_MAX_READS_PER_POLL):
                    try:
                        data, address = recvfrom(MAX_DATAGRAM_BYTES + 1)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # ICMP port unreachable of an earlier send
                        break
                    if len(data) > MAX_DATAGRAM_BYTES:
                        self.counters["rx_oversize"] += 1
                        continue
                    received.append((address, data))
            else:
                try:
                    data = sock.recv(65536)  # type: ignore[union-attr]
                except OSError:
                    data = b""
                if data:
                    received.append((self._tcp_clients[sock], data))  # type: ignore[index]
                else:
                    self._drop_client(sock)  # type: ignore[arg-type]
        return received

    def _drop_client(self, client: socket.socket) -> None:
        address = self._tcp_clients.pop(client, None)
        try:
            self._selector.unregister(client)
        except (KeyError, ValueError):
            pass
        client.close()
        if address:
            self._forgotten.append(address)
            log.info("TCP client %s:%d disconnected", *address)

    def send_frames(self, frames: Iterable[bytes]) -> None:
        """Send each frame to every peer (one datagram per frame on UDP)."""
        self.send_routed([(None, frame) for frame in frames])

    def send_routed(self, items: Iterable[tuple[object, bytes]]) -> None:
        """Send ``(peer, frame)`` items in order: to that peer only, or to every peer if ``None``.

        A frame for a peer we no longer know (a TCP client that left) is dropped and counted.
        """
        items = list(items)
        if not items:
            return
        with self._send_lock:
            if self._udp is not None:
                self._send_udp(items)
            if self._tcp_clients:
                self._send_tcp(items)

    def _send_udp(self, items: list[tuple[object, bytes]]) -> None:
        assert self._udp is not None
        self._expire(self._clock())
        sendto = self._udp.sendto
        broadcast = list(self._udp_peers)
        failed: set[object] = set()
        for to, frame in items:
            for peer in (broadcast if to is None else (to,)):
                if peer in failed or not isinstance(peer, tuple):
                    continue
                try:
                    sendto(frame, peer)
                except BlockingIOError:
                    self.dropped_frames += 1
                except OSError:
                    self.dropped_frames += 1
                    failed.add(peer)

    def _send_tcp(self, items: list[tuple[object, bytes]]) -> None:
        by_address = {address: client for client, address in self._tcp_clients.items()}
        blobs: dict[socket.socket, list[bytes]] = {client: [] for client in self._tcp_clients}
        for to, frame in items:
            if to is None:
                for parts in blobs.values():
                    parts.append(frame)
            elif to in by_address:
                blobs[by_address[to]].append(frame)
            elif not (isinstance(to, tuple) and to in self._udp_peers):
                self.dropped_frames += 1  # its client has gone
        for client, parts in blobs.items():
            if not parts:
                continue
            try:
                client.sendall(b"".join(parts))
            except OSError as exc:
                log.warning("TCP client dropped: %s", exc)
                self._drop_client(client)

    def close(self) -> None:
        """Close every socket."""
        with self._send_lock:
            for client in list(self._tcp_clients):
                self._drop_client(client)
            for sock in (self._udp, self._listener):
                if sock is not None:
                    try:
                        self._selector.unregister(sock)
                    except (KeyError, ValueError):
                        pass
                    sock.close()
            self._selector.close()


def open_transport(connection: str, *, clock: Callable[[], float] = time.monotonic) -> Transport:
    """Open the transport named by ``connection`` (see the module table)."""
    return Transport(connection, clock=clock)
