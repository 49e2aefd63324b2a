"""Byte transports under :class:`telemetry.link.MavlinkLink`: UDP, TCP and serial.

A transport only moves bytes; it knows nothing about MAVLink. ``recv`` blocks for at most
``timeout_s`` and returns ``None`` on timeout. Datagram transports return exactly one
datagram per call, stream transports whatever chunk the kernel had.

Connection strings follow pymavlink (``mavutil.mavlink_connection``)::

    udpin:HOST:PORT     listen for datagrams; replies go to the last sender  (alias ``udp:``)
    udpout:HOST:PORT    send datagrams to HOST:PORT, receive the replies on our own port
    tcp:HOST:PORT       connect to a TCP server
    tcpin:HOST:PORT     listen for one TCP client at a time (the newest wins)
    serial:DEVICE[:BAUD]  or  DEVICE[,BAUD]   a serial port (raw 8N1), default 57600 baud

Errors (all subclasses of builtins)::

    ConnectionStringError(ValueError)   the string cannot be understood
    LinkError(ConnectionError)          the transport failed
     └── NoPeerError                    udpin/tcpin: nobody has talked to us yet
"""

from __future__ import annotations

import os
import select
import socket
import sys
import threading
from dataclasses import dataclass
from typing import Protocol

from telemetry.link.udp_pump import MARKER, UdpPump

__all__ = [
    "ConnectionStringError",
    "LinkError",
    "NoPeerError",
    "Transport",
    "Endpoint",
    "parse_connection",
    "open_transport",
    "UDP_RECEIVE_BUFFER_BYTES",
]

# 32 MiB: at 20,000 datagrams/s (~1.3 KiB of kernel accounting each) the kernel can hold
# more than a second of traffic while the reader thread waits for the interpreter lock.
UDP_RECEIVE_BUFFER_BYTES = 32 * 1024 * 1024
_MAX_DATAGRAM = 65535


class ConnectionStringError(ValueError):
    """The connection string names no known transport or has a bad host, port or baud rate."""


class LinkError(ConnectionError):
    """The transport under a link failed."""


class NoPeerError(LinkError):
    """Nothing to send to: a listening link has not heard from anybody yet."""


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed connection string: ``kind`` is udpin, udpout, tcp, tcpin or serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600


class Transport(Protocol):
    """Moves bytes; ``datagram`` tells whether each ``recv`` is one whole datagram."""

    datagram: bool

    def recv(self, timeout_s: float) -> tuple[bytes, object] | None:
        """Return ``(data, peer)`` or ``None`` after ``timeout_s`` seconds without data."""

    def send(self, data: bytes) -> None:
        """Write ``data``; raise :class:`LinkError` (or :class:`NoPeerError`)."""

    def close(self) -> None:
        """Release the socket or device."""

    @property
    def local_address(self) -> tuple[str, int] | str:
        """Where we are bound: ``(host, port)`` or the device path."""


def parse_connection(connection: str) -> Endpoint:
    """Parse a pymavlink-style connection string.

    Examples
    --------
    >>> parse_connection("udpin:127.0.0.1:14550")
    Endpoint(kind='udpin', host='127.0.0.1', port=14550, device='', baud=57600)
    >>> parse_connection("/dev/ttyUSB0,115200").baud
    115200
    """
    text = connection.strip()
    if not text:
        raise ConnectionStringError("connection string is empty (e.g. udpin:127.0.0.1:14550)")
    if text.startswith("/") or text.startswith("serial:"):
        body = text[len("serial:"):] if text.startswith("serial:") else text
        device, _, baud_text = body.replace(",", ":").partition(":")
        baud = 57600
        if baud_text:
            try:
                baud = int(baud_text)
            except ValueError as exc:
                raise ConnectionStringError(f"serial baud rate {baud_text!r} is not an integer") from exc
        if baud <= 0:
            raise ConnectionStringError(f"serial baud rate must be positive, got {baud}")
        return Endpoint("serial", device=device, baud=baud)
    kind, sep, rest = text.partition(":")
    kind = {"udp": "udpin"}.get(kind, kind)
    if not sep or kind not in {"udpin", "udpout", "tcp", "tcpin"}:
        raise ConnectionStringError(
            f"unknown connection {connection!r}: use udpin:, udpout:, tcp:, tcpin:, serial: or a /dev path"
        )
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ConnectionStringError(f"connection {connection!r} needs HOST:PORT")
    try:
        port = int(port_text)
    except ValueError as exc:
        raise ConnectionStringError(f"port {port_text!r} in {connection!r} is not an integer") from exc
    if not 0 <= port <= 65535:
        raise ConnectionStringError(f"port {port} in {connection!r} is outside 0..65535")
    return Endpoint(kind, host=host, port=port)


def open_transport(endpoint: Endpoint, *, receive_buffer_bytes: int | None = None) -> Transport:
    """Open the transport an :class:`Endpoint` describes (binds/connects immediately).

    ``receive_buffer_bytes`` bounds the UDP pump's buffer (default its own).
    """
    try:
        if endpoint.kind == "udpin":
            return UdpTransport(endpoint, listen=True, pump_max_buffered_bytes=receive_buffer_bytes)
        if endpoint.kind == "udpout":
            return UdpTransport(endpoint, listen=False, pump_max_buffered_bytes=receive_buffer_bytes)
        if endpoint.kind == "tcp":
            return TcpClientTransport(endpoint)
        if endpoint.kind == "tcpin":
            return TcpServerTransport(endpoint)
        return SerialTransport(endpoint)
    except OSError as exc:
        raise LinkError(f"cannot open {endpoint.kind} {endpoint.host or endpoint.device}:{endpoint.port}: {exc}") from exc


def _wait_readable(sock: socket.socket | int, timeout_s: float) -> bool:
    readable, _, _ = select.select([sock], [], [], timeout_s)
    return bool(readable)


class UdpTransport:
    """UDP in either direction; ``listen`` binds the given address, else sends to it.

    With ``pump=True`` (the default) a :class:`~telemetry.link.udp_pump.UdpPump` process drains
    the socket and :meth:`recv_batch` hands out whole batches; ``recv`` is then unused.
    """

    datagram = True

    def __init__(self, endpoint: Endpoint, *, listen: bool, pump: bool = True,
                 pump_max_buffered_bytes: int | None = None) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        _grow_receive_buffer(self._sock)
        self._peer: tuple[str, int] | None = None
        if listen:
            self._sock.bind((endpoint.host, endpoint.port))
        else:
            self._peer = (endpoint.host, endpoint.port)
            self._sock.bind(("127.0.0.1" if endpoint.host.startswith("127.") else "0.0.0.0", 0))
        self._listen = listen
        self._timeout_s: float | None = None
        self._buffer = bytearray(_MAX_DATAGRAM)
        self._pump = None
        self._marker_sock: socket.socket | None = None
        self._marker_peer: tuple[str, int] | None = None
        self._closed_drops: dict[str, int] | None = None
        if pump:
            marker_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            marker_sock.bind(("127.0.0.1", 0))
            options: dict[str, object] = {"marker_peer": marker_sock.getsockname()}
            if pump_max_buffered_bytes is not None:
                options["max_buffered_bytes"] = pump_max_buffered_bytes
            try:
                self._pump = UdpPump(self._sock, **options)  # type: ignore[arg-type]
            except OSError as exc:  # no subprocess possible: fall back to the reader thread
                marker_sock.close()
                _log_fallback(exc)
            else:
                self._marker_sock = marker_sock
                self._marker_peer = marker_sock.getsockname()

    @property
    def batched(self) -> bool:
        """Whether :meth:`recv_batch` (the pump) is in use."""
        return self._pump is not None

    def recv_batch(self, timeout_s: float) -> list[tuple[int, bytes]]:
        """Datagrams the pump forwarded within ``timeout_s`` as ``(recv_ns, data)``.

        A flush marker (see :meth:`send_flush_marker`) comes back in its place as
        ``(-1, token)``.
        """
        assert self._pump is not None
        try:
            batch = self._pump.read(timeout_s, self._marker_peer)
        except EOFError as exc:
            raise LinkError(str(exc)) from exc
        if batch is None:
            return []
        if self._listen and batch.last_peer is not None:
            self._peer = batch.last_peer
        return batch.records

    def send_flush_marker(self, token: int) -> None:
        """Send a marker datagram to ourselves; it comes back after everything before it."""
        assert self._marker_sock is not None
        host, port = self._sock.getsockname()
        self._marker_sock.sendto(MARKER + token.to_bytes(8, "little"), ("127.0.0.1" if host == "0.0.0.0" else host, port))

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def drops(self) -> dict[str, int]:
        """What was dropped before our decoder saw it (counters of :class:`LinkStats`).

        ``dropped_datagrams``/``dropped_bytes``: the pump's buffer was full;
        ``kernel_drops``: the socket's receive buffer was full (``/proc/net/udp``, Linux);
        ``undelivered_at_close``: still in the pump or its pipe when the link closed.
        """
        if self._closed_drops is not None:
            return dict(self._closed_drops)
        pump = self._pump
        return {"dropped_datagrams": pump.dropped_datagrams if pump else 0,
                "dropped_bytes": pump.dropped_bytes if pump else 0,
                "kernel_drops": _kernel_drops(self._sock),
                "undelivered_at_close": pump.undelivered if pump else 0}

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where ``send`` goes: the fixed target (udpout) or the last sender (udpin)."""
        return self._peer

    def recv(self, timeout_s: float) -> tuple[bytes, object] | None:
        if timeout_s != self._timeout_s:
            self._sock.settimeout(timeout_s)
            self._timeout_s = timeout_s
        try:
            size, peer = self._sock.recvfrom_into(self._buffer)
        except (TimeoutError, BlockingIOError):
            return None
        except OSError as exc:
            raise LinkError(f"UDP receive failed: {exc}") from exc
        if self._listen:
            self._peer = peer
        return bytes(self._buffer[:size]), peer

    def send(self, data: bytes) -> None:
        peer = self._peer
        if peer is None:
            raise NoPeerError("udpin link has received nothing yet, so it has nobody to reply to")
        try:
            self._sock.sendto(data, peer)
        except OSError as exc:
            raise LinkError(f"UDP send to {peer} failed: {exc}") from exc

    def close(self) -> None:
        if self._closed_drops is not None:
            return
        if self._pump is not None:
            self._pump.close()
        drops = self.drops()  # the last kernel count, while the socket is still open
        if self._marker_sock is not None:
            self._marker_sock.close()
        self._sock.close()
        self._closed_drops = drops


def _kernel_drops(sock: socket.socket) -> int:
    """Datagrams the kernel dropped for ``sock`` (its receive buffer was full); 0 if unknown."""
    try:
        inode = str(os.fstat(sock.fileno()).st_ino)
        with open("/proc/net/udp", encoding="ascii") as table:
            next(table)
            for line in table:
                fields = line.split()
                if len(fields) >= 13 and fields[9] == inode:
                    return int(fields[12])
    except (OSError, ValueError, StopIteration):
        pass
    return 0


def _log_fallback(exc: OSError) -> None:
    import logging

    logging.getLogger(__name__).warning("UDP pump process not started (%s); reading in a thread", exc)


def _grow_receive_buffer(sock: socket.socket) -> None:
    # Python does not export SO_RCVBUFFORCE; on Linux it is 33 (needs CAP_NET_ADMIN, which lets
    # us exceed net.core.rmem_max without changing the system's settings).
    force = getattr(socket, "SO_RCVBUFFORCE", 33 if sys.platform.startswith("linux") else None)
    try:
        if force is not None:
            sock.setsockopt(socket.SOL_SOCKET, force, UDP_RECEIVE_BUFFER_BYTES)
            return
    except OSError:
        pass  # not privileged: fall back to what rmem_max allows
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)


class TcpClientTransport:
    """A TCP connection to a server (``tcp:HOST:PORT``)."""

    datagram = False

    def __init__(self, endpoint: Endpoint) -> None:
        self._sock = socket.create_connection((endpoint.host, endpoint.port), timeout=5.0)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._peer = self._sock.getpeername()
        self._timeout_s: float | None = None
        self._send_lock = threading.Lock()

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def recv(self, timeout_s: float) -> tuple[bytes, object] | None:
        if timeout_s != self._timeout_s:
            self._sock.settimeout(timeout_s)
            self._timeout_s = timeout_s
        try:
            data = self._sock.recv(_MAX_DATAGRAM)
        except (TimeoutError, BlockingIOError):
            return None
        except OSError as exc:
            raise LinkError(f"TCP receive failed: {exc}") from exc
        if not data:
            raise LinkError(f"TCP peer {self._peer} closed the connection")
        return data, self._peer

    def send(self, data: bytes) -> None:
        with self._send_lock:
            try:
                self._sock.sendall(data)
            except OSError as exc:
                raise LinkError(f"TCP send failed: {exc}") from exc

    def close(self) -> None:
        self._sock.close()


class TcpServerTransport:
    """Listen for TCP clients (``tcpin:HOST:PORT``); talks to the newest one."""

    datagram = False

    def __init__(self, endpoint: Endpoint) -> None:
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind((endpoint.host, endpoint.port))
        self._server.listen(4)
        self._client: socket.socket | None = None
        self._peer: object = None
        self._send_lock = threading.Lock()

    @property
    def local_address(self) -> tuple[str, int]:
        return self._server.getsockname()

    def recv(self, timeout_s: float) -> tuple[bytes, object] | None:
        watched = [self._server] + ([self._client] if self._client is not None else [])
        readable, _, _ = select.select(watched, [], [], timeout_s)
        if self._server in readable:
            client, peer = self._server.accept()
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self._client is not None:
                self._client.close()
            self._client, self._peer = client, peer
            return None
        if self._client is not None and self._client in readable:
            try:
                data = self._client.recv(_MAX_DATAGRAM)
            except OSError:
                data = b""
            if not data:  # client went away; wait for the next one
                self._client.close()
                self._client = None
                return None
            return data, self._peer
        return None

    def send(self, data: bytes) -> None:
        client = self._client
        if client is None:
            raise NoPeerError("tcpin link has no client connected")
        with self._send_lock:
            try:
                client.sendall(data)
            except OSError as exc:
                raise LinkError(f"TCP send failed: {exc}") from exc

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
        self._server.close()


class SerialTransport:
    """A serial device in raw 8N1 mode through ``termios`` (works on ptys too)."""

    datagram = False

    def __init__(self, endpoint: Endpoint) -> None:
        import termios
        import tty

        self._device = endpoint.device
        self._fd = os.open(endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self._fd)
        speed = getattr(termios, f"B{endpoint.baud}", None)
        if speed is None:
            os.close(self._fd)
            raise ConnectionStringError(f"serial baud rate {endpoint.baud} is not supported by termios")
        attrs = termios.tcgetattr(self._fd)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self._fd, termios.TCSANOW, attrs)
        self._send_lock = threading.Lock()

    @property
    def local_address(self) -> str:
        return self._device

    def recv(self, timeout_s: float) -> tuple[bytes, object] | None:
        if not _wait_readable(self._fd, timeout_s):
            return None
        try:
            data = os.read(self._fd, _MAX_DATAGRAM)
        except BlockingIOError:
            return None
        except OSError as exc:
            raise LinkError(f"serial read from {self._device} failed: {exc}") from exc
        return (data, self._device) if data else None

    def send(self, data: bytes) -> None:
        with self._send_lock:
            view = memoryview(data)
            while view:
                try:
                    written = os.write(self._fd, view)
                except BlockingIOError:
                    select.select([], [self._fd], [], 1.0)
                    continue
                except OSError as exc:
                    raise LinkError(f"serial write to {self._device} failed: {exc}") from exc
                view = view[written:]

    def close(self) -> None:
        os.close(self._fd)
