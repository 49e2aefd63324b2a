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
is woken promptly on a busy machine (it needs a few per cent of a core at 20,000 msg/s). The parent reads the pipe in large chunks — one lock
hand-off per chunk instead of per datagram. Replies are sent from the parent on its copy of
the same socket, so ``udpin`` still answers the last sender.
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
from collections.abc import Iterator

__all__ = ["UdpPump", "RECORD_HEADER"]

RECORD_HEADER = struct.Struct("<QIHH")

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
head = struct.Struct("<QIHH")
buf = bytearray(65535)
filling = bytearray()
ready = collections.deque()   # full blocks waiting for the pipe; never one huge buffer to shift
sent_of_head = 0
now = time.time_ns
recv_into = sock.recvfrom_into
while True:
    wlist = [out_fd] if (ready or filling) else []
    readable, writable, _ = select.select([sock_fd, ctl_fd], wlist, [], 1.0)
    if ctl_fd in readable and not os.read(ctl_fd, 1):
        break
    if sock_fd in readable:
        for _ in range(8192):
            try:
                size, peer = recv_into(buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            ip = int.from_bytes(socket.inet_aton(peer[0]), "big")
            filling += head.pack(now(), ip, peer[1], size)
            filling += buf[:size]
            if len(filling) >= 262144:
                ready.append(bytes(filling))
                filling = bytearray()
    if filling and not ready:
        ready.append(bytes(filling))
        filling = bytearray()
    while ready:
        block = ready[0]
        try:
            written = os.write(out_fd, memoryview(block)[sent_of_head:])
        except BlockingIOError:
            break
        except BrokenPipeError:
            raise SystemExit(0)
        sent_of_head += written
        if sent_of_head < len(block):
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

    @property
    def pid(self) -> int:
        """Process id of the pump."""
        return self._proc.pid

    def read(self, timeout_s: float) -> list[tuple[int, bytes, tuple[str, int]]] | None:
        """Whole records available within ``timeout_s``: ``[(recv_ns, datagram, peer)]``.

        Returns ``None`` on timeout and raises ``EOFError`` when the pump has gone.
        """
        import select

        readable, _, _ = select.select([self._out], [], [], timeout_s)
        if not readable:
            return None
        chunk = os.read(self._out, 4 << 20)
        if not chunk:
            raise EOFError("UDP pump process ended")
        data = self._rest + chunk if self._rest else chunk
        records, self._rest = _split(data)
        return records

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


def _split(data: bytes) -> tuple[list[tuple[int, bytes, tuple[str, int]]], bytes]:
    out = []
    pos, end = 0, len(data)
    unpack = RECORD_HEADER.unpack_from
    size_head = RECORD_HEADER.size
    peers: dict[tuple[int, int], tuple[str, int]] = {}
    while end - pos >= size_head:
        recv_ns, ip, port, length = unpack(data, pos)
        stop = pos + size_head + length
        if stop > end:
            break
        peer = peers.get((ip, port))
        if peer is None:
            peer = peers[(ip, port)] = (socket.inet_ntoa(ip.to_bytes(4, "big")), port)
        out.append((recv_ns, data[pos + size_head:stop], peer))
        pos = stop
    return out, data[pos:]


def iter_records(data: bytes) -> Iterator[tuple[int, bytes, tuple[str, int]]]:
    """Split a complete pump stream (tests)."""
    records, _rest = _split(data)
    return iter(records)
