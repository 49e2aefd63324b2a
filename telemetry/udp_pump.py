"""A UDP receive pump in its own process, so datagrams are drained even while our
interpreter is busy decoding.

Why a process: in one interpreter, a reader thread that has to re-acquire the GIL after
every ``recvfrom`` gets it only once per switch interval (5 ms) while the decoder is busy,
so under load it reads ~200 datagrams/s and the kernel buffer overflows. The pump is a tiny
stdlib-only Python process that shares the socket (``pass_fds``), reads every datagram as
soon as it arrives, stamps it with ``time.time_ns()`` and streams records through a pipe:

    u64 recv_time_ns | u32 peer IPv4 | u16 peer port | u16 length | datagram bytes

It buffers without limit in its own memory when the pipe is full, and exits when the control
pipe closes (our side closed or died). Where permitted it lowers its nice value by 5 so it
is woken promptly on a busy machine (it needs a few per cent of a core at 20,000 msg/s).
Each datagram is received straight into the outgoing block behind its header. The parent's
decode thread reads the pipe in large chunks itself, so no second thread in our interpreter
competes for the lock. Replies are sent from the parent on its copy of
the same socket, so ``udpin`` still answers the last sender.
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
from typing import NamedTuple

__all__ = ["UdpPump", "PumpBatch", "RECORD_HEADER", "MARKER"]

RECORD_HEADER = struct.Struct("<QIHH")
# A flush marker: this plus an 8-byte token, sent by the link to its own socket.
MARKER = b"HPGFLUSH"

# Runs with ``python -I -S -c``: standard library only, no hapgs import, quick to start.
_PUMP_SOURCE = r"""
import collections, os, select, socket, struct, sys, time
sock_fd, out_fd, ctl_fd = (int(a) for a in sys.argv[1:4])
try:
    os.setpriority(os.PRIO_PROCESS, 0, -5)  # wake promptly on a busy machine; tiny CPU use
except OSError:
    pass
sock = socket.socket(fileno=sock_fd)
sock.setblocking(False)
os.set_blocking(out_fd, False)
BLOCK = 262144
HEAD = 16
pack_into = struct.Struct("<QIHH").pack_into
# datagrams go straight into the block behind their header: no per-datagram copy or concat
block = bytearray(BLOCK + 65535 + HEAD)
view = memoryview(block)
fill = 0
peers = {}
ready = collections.deque()   # full blocks waiting for the pipe; never one huge buffer to shift
sent_of_head = 0
now = time.time_ns
recv_into = sock.recvfrom_into
while True:
    wlist = [out_fd] if (ready or fill) else []
    readable, writable, _ = select.select([sock_fd, ctl_fd], wlist, [], 1.0)
    if ctl_fd in readable and not os.read(ctl_fd, 1):
        break
    if sock_fd in readable:
        for _ in range(8192):
            try:
                size, peer = recv_into(view[fill + HEAD:])
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            key = peers.get(peer)
            if key is None:
                if len(peers) > 4096:
                    peers.clear()  # a flood of spoofed senders must not grow us without bound
                key = peers[peer] = (int.from_bytes(socket.inet_aton(peer[0]), "big"), peer[1])
            pack_into(block, fill, now(), key[0], key[1], size)
            fill += HEAD + size
            if fill >= BLOCK:
                ready.append(bytes(view[:fill]))
                fill = 0
    if fill and not ready:
        ready.append(bytes(view[:fill]))
        fill = 0
    while ready:
        head = ready[0]
        try:
            written = os.write(out_fd, memoryview(head)[sent_of_head:])
        except BlockingIOError:
            break
        except BrokenPipeError:
            raise SystemExit(0)
        sent_of_head += written
        if sent_of_head < len(head):
            break
        ready.popleft()
        sent_of_head = 0
"""


class UdpPump:
    """Start the pump process for ``sock``; iterate :meth:`records` from one reader thread.

    Parameters
    ----------
    sock : socket.socket
        A bound UDP socket (the parent keeps using it for sending).
    """

    def __init__(self, sock: socket.socket) -> None:
        out_r, out_w = os.pipe()
        ctl_r, ctl_w = os.pipe()
        try:
            import fcntl

            fcntl.fcntl(out_r, 1031, 1 << 20)  # F_SETPIPE_SZ: fewer, larger reads
        except (ImportError, OSError):
            pass
        fds = (sock.fileno(), out_w, ctl_r)
        self._proc = subprocess.Popen(
            [sys.executable, "-I", "-S", "-c", _PUMP_SOURCE, *map(str, fds)],
            pass_fds=fds, stdin=subprocess.DEVNULL, close_fds=True,
        )
        os.close(out_w)
        os.close(ctl_r)
        self._out = out_r
        self._ctl = ctl_w
        self._rest = b""
        self._marker_peer: tuple[str, int] | None = None
        self._marker_key: tuple[int, int] | None = None

    @property
    def pid(self) -> int:
        """Process id of the pump."""
        return self._proc.pid

    def read(self, timeout_s: float, marker_peer: tuple[str, int] | None = None) -> PumpBatch | None:
        """Whole records available within ``timeout_s`` as a :class:`PumpBatch`.

        Datagrams of 16 bytes from ``marker_peer`` that start with ``MARKER`` are flush
        markers: their record gets ``recv_ns = -1`` and the 8-byte token as data, so it keeps
        its place in the order. Returns ``None`` on timeout and raises ``EOFError`` when the
        pump has gone.
        """
        import select

        readable, _, _ = select.select([self._out], [], [], timeout_s)
        if not readable:
            return None
        chunk = os.read(self._out, 4 << 20)
        if not chunk:
            raise EOFError("UDP pump process ended")
        data = self._rest + chunk if self._rest else chunk
        if marker_peer is not None and marker_peer != self._marker_peer:
            self._marker_peer = marker_peer
            self._marker_key = (int.from_bytes(socket.inet_aton(marker_peer[0]), "big"), marker_peer[1])
        batch, self._rest = _split(data, self._marker_key if marker_peer is not None else None)
        return batch

    def close(self) -> None:
        """Stop the pump (closing the control pipe) and reap it."""
        try:
            os.close(self._ctl)
        except OSError:
            pass
        try:
            self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        os.close(self._out)


class PumpBatch(NamedTuple):
    """What one :meth:`UdpPump.read` returned.

    ``records`` are ``(recv_ns, datagram)`` in arrival order (markers as ``(-1, token)``);
    ``markers`` counts the markers among them; ``last_peer`` is the sender of the newest
    non-marker datagram, or ``None``.
    """

    records: list[tuple[int, bytes]]
    markers: int
    last_peer: tuple[str, int] | None


def _split(data: bytes, marker_key: tuple[int, int] | None) -> tuple[PumpBatch, bytes]:
    # One pass, one small tuple per datagram: this loop runs for every frame we receive.
    out: list[tuple[int, bytes]] = []
    append = out.append
    pos, end = 0, len(data)
    unpack = RECORD_HEADER.unpack_from
    size_head = RECORD_HEADER.size
    markers = 0
    last_ip = last_port = -1
    marker_ip, marker_port = marker_key if marker_key is not None else (-1, -1)
    while end - pos >= size_head:
        recv_ns, ip, port, length = unpack(data, pos)
        start = pos + size_head
        stop = start + length
        if stop > end:
            break
        if length == 16 and port == marker_port and ip == marker_ip and data[start:start + 8] == MARKER:
            append((-1, data[start + 8:stop]))
            markers += 1
        else:
            append((recv_ns, data[start:stop]))
            last_ip, last_port = ip, port
        pos = stop
    peer = None if last_port < 0 else (socket.inet_ntoa(last_ip.to_bytes(4, "big")), last_port)
    return PumpBatch(out, markers, peer), data[pos:]

