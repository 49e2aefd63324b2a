"""A UDP receive pump in its own process, so datagrams are drained even while our
interpreter is busy decoding.

Why a process: in one interpreter, a reader thread that has to re-acquire the GIL after
every ``recvfrom`` gets it only once per switch interval (5 ms) while the decoder is busy,
so under load it reads ~200 datagrams/s and the kernel buffer overflows. The pump is a tiny
stdlib-only Python process that shares the socket (``pass_fds``), reads every datagram as
soon as it arrives, stamps it with its receive time (UTC, ns) and streams records through a
pipe:

    u64 recv_time_ns | u32 peer IPv4 | u16 peer port | u16 length | datagram bytes

How it receives, on Linux: ``recvmmsg`` through ``ctypes`` takes up to 64 datagrams per
system call into preallocated 64 KiB slots (any UDP datagram fits, nothing is truncated),
and ``SO_TIMESTAMPNS`` makes the kernel attach each datagram's arrival time (CLOCK_REALTIME)
as a control message, so the stamp is when the datagram reached the socket, not when the
pump got round to it. The per-datagram Python is a few unpacks, one header pack and one copy
behind the header in the outgoing block. At high rates the wake-ups, not the datagrams, cost
most (select, a pipe write and two context switches each, at ~3 datagrams per wake-up at
50,000/s); so above 10,000 datagrams/s the pump pauses 1 ms after each drained round and the
next round takes dozens at once. Only the forwarding waits (by at most that 1 ms, at those
rates only): the kernel stamps stay exact. A datagram without a timestamp control message
is stamped with ``time.time_ns()``.

Fallback: where ``ctypes``, libc's ``recvmmsg`` or the system call is missing (not Linux,
``ENOSYS``), or with ``HAPGS_PUMP_NO_MMSG=1`` in the environment (tests), the pump reads
with one ``recvfrom_into`` per datagram, straight into the outgoing block, stamped with
``time.time_ns()``, and never pauses.

When the pipe is full it buffers in its own memory, up to ``max_buffered_bytes`` (default
:data:`MAX_BUFFERED_BYTES`); a datagram that does not fit is dropped and counted, and the
counts (datagrams, bytes, both cumulative) travel to the parent through the pipe as a
*drop record* (``recv_ns`` = :data:`DROP_RECORD_NS`, 16 bytes of data), in their place in the
stream, so a flood can neither grow the pump without bound nor lose data silently. When the
control pipe closes (our side closed or died), it writes a last drop record and everything it
still holds to the pipe and exits; :meth:`UdpPump.close` reads that rest and counts the
datagrams in it (``undelivered``). Where permitted it lowers its nice value by 5 so it
is woken promptly on a busy machine. The parent's decode thread reads the pipe in large
chunks itself, so no second thread in our interpreter competes for the lock. Replies are
sent from the parent on its copy of the same socket, so ``udpin`` still answers the last
sender.
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
from typing import NamedTuple

__all__ = ["UdpPump", "PumpBatch", "RECORD_HEADER", "MARKER", "MAX_BUFFERED_BYTES", "DROP_RECORD_NS"]

RECORD_HEADER = struct.Struct("<QIHH")
# A flush marker: this plus an 8-byte token, sent by the link to its own socket.
MARKER = b"HPGFLUSH"
#: What the pump may hold while the pipe is full, bytes (then it drops datagrams and counts them).
MAX_BUFFERED_BYTES = 16 * 1024 * 1024
#: ``recv_ns`` of a drop record: its data is ``<QQ`` datagrams and bytes dropped so far.
DROP_RECORD_NS = 2**64 - 1
_DROPS = struct.Struct("<QQ")

# Runs with ``python -I -S -c``: standard library only, no hapgs import, quick to start.
# Everything lives in functions: module-level names would cost a dict lookup per use.
_PUMP_SOURCE = r"""
import signal
signal.signal(signal.SIGINT, signal.SIG_IGN)  # first: Ctrl-C reaches the process group, the parent closes us
import collections, errno, os, select, socket, struct, sys, time

VLEN = 64       # datagrams per recvmmsg call
SLOT = 65536    # bytes per receive slot: any UDP payload fits, nothing is ever truncated
NAME = 16       # sizeof(struct sockaddr_in)
CTL = 64        # control bytes per datagram: CMSG_SPACE(sizeof(struct timespec)) and slack
HOLD_RATE = 10000     # datagrams/s above which a drained round is followed by a pause
HOLD_S = 0.001        # s of that pause
RATE_WINDOW_S = 0.01  # s over which the rate is counted


def setup_mmsg(sock):
    # Structures for recvmmsg, all allocated once; None where that is not possible (the
    # caller then keeps recvfrom_into).
    if os.environ.get("HAPGS_PUMP_NO_MMSG") == "1" or not sys.platform.startswith("linux"):
        return None
    if sock.family != socket.AF_INET:
        return None
    try:
        import ctypes as c
        recvmmsg = c.CDLL(None, use_errno=True).recvmmsg
    except (ImportError, OSError, AttributeError):
        return None

    class IoVec(c.Structure):
        _fields_ = [("base", c.c_void_p), ("len", c.c_size_t)]

    class MsgHdr(c.Structure):
        _fields_ = [("name", c.c_void_p), ("namelen", c.c_uint32), ("iov", c.c_void_p),
                    ("iovlen", c.c_size_t), ("control", c.c_void_p),
                    ("controllen", c.c_size_t), ("flags", c.c_int)]

    class MMsgHdr(c.Structure):
        _fields_ = [("hdr", MsgHdr), ("len", c.c_uint)]

    msg_size = c.sizeof(MMsgHdr)
    names_at = msg_size * VLEN
    ctl_at = names_at + NAME * VLEN
    iov_at = ctl_at + CTL * VLEN
    # One buffer for every header. The kernel rewrites namelen, controllen, flags and len,
    # so one slice assignment from a pristine copy restores them before each call; the
    # copy's control space is zero, so a stale timestamp can never be read twice.
    meta = bytearray(iov_at + c.sizeof(IoVec) * VLEN)
    meta_addr = c.addressof(c.c_char.from_buffer(meta))
    slots = bytearray(SLOT * VLEN)
    slots_addr = c.addressof(c.c_char.from_buffer(slots))
    msgs = (MMsgHdr * VLEN).from_buffer(meta)
    iovs = (IoVec * VLEN).from_buffer(meta, iov_at)
    for i in range(VLEN):
        iovs[i].base = slots_addr + i * SLOT
        iovs[i].len = SLOT
        hdr = msgs[i].hdr
        hdr.name = meta_addr + names_at + i * NAME
        hdr.namelen = NAME
        hdr.iov = meta_addr + iov_at + i * c.sizeof(IoVec)
        hdr.iovlen = 1
        hdr.control = meta_addr + ctl_at + i * CTL
        hdr.controllen = CTL
    pristine = bytes(meta[:iov_at])
    # UdpPump switched SO_TIMESTAMPNS on before starting us; where that failed, the type check
    # below sends every datagram to time_ns()
    so_timestampns = getattr(socket, "SO_TIMESTAMPNS", 35)  # 35 in asm-generic/socket.h
    # cmsghdr {size_t len; int level; int type;} then struct timespec {time_t; long}: with
    # native alignment the timespec lands at CMSG_DATA = CMSG_ALIGN(sizeof(cmsghdr)).
    cmsg_fmt = "%dxiill" % c.sizeof(c.c_size_t)
    cmsg_fmt += "%dx" % (CTL - struct.calcsize("@" + cmsg_fmt))
    len_at = MMsgHdr.len.offset
    len_fmt = "%dxI%dx" % (len_at, msg_size - len_at - 4)
    # one unpack per call and field kind, from a Struct per possible count, built once
    counts = range(VLEN + 1)
    lens_of = [struct.Struct("=" + len_fmt * n).unpack_from for n in counts]
    peers_of = [struct.Struct("!" + "2xHI8x" * n).unpack_from for n in counts]
    cmsgs_of = [struct.Struct("@" + cmsg_fmt * n).unpack_from for n in counts]
    slot_views = [memoryview(slots)[i * SLOT:(i + 1) * SLOT] for i in range(VLEN)]
    return (recvmmsg, msgs, meta, pristine, names_at, ctl_at, lens_of, peers_of, cmsgs_of,
            slot_views, c.get_errno, so_timestampns)


def run(sock_fd, out_fd, ctl_fd, max_buffered, marker_ip, marker_port):
    sock = socket.socket(fileno=sock_fd)
    sock.setblocking(False)
    os.set_blocking(out_fd, False)
    BLOCK = 262144
    HEAD = 16
    DROP_NS = 2**64 - 1
    pack_into = struct.Struct("<QIHH").pack_into
    pack_drops = struct.Struct("<QQ").pack_into
    marker = (socket.inet_ntoa(marker_ip.to_bytes(4, "big")), marker_port)
    queued = 0          # bytes held: full blocks in ready plus the block being filled
    dropped = 0         # datagrams that did not fit, since the start
    dropped_bytes = 0
    reported = 0        # ``dropped`` as of the last drop record
    # datagrams are received (fallback) or copied once (recvmmsg) into the block behind
    # their header: no concatenation per datagram
    block = bytearray(BLOCK + 65535 + HEAD)
    view = memoryview(block)
    fill = 0
    peers = {}
    ready = collections.deque()   # full blocks waiting for the pipe; never one huge buffer to shift
    sent_of_head = 0
    now = time.time_ns
    recv_into = sock.recvfrom_into
    use_mmsg = False
    mmsg = setup_mmsg(sock)
    if mmsg is not None:
        use_mmsg = True
        (recvmmsg, msgs, meta, pristine, names_at, ctl_at, lens_of, peers_of, cmsgs_of,
         slot_views, get_errno, scm_timestampns) = mmsg
        reset = len(pristine)
        sol_socket = socket.SOL_SOCKET
        dontwait = socket.MSG_DONTWAIT
    select_ = select.select
    clock = time.monotonic
    sleep = time.sleep
    window_start = clock()
    window_count = 0
    hold = False
    while True:
        wlist = [out_fd] if (ready or fill) else []
        readable, writable, _ = select_([sock_fd, ctl_fd], wlist, [], 1.0)
        if ctl_fd in readable and not os.read(ctl_fd, 1):
            break
        drained = False
        room = max_buffered - queued
        if sock_fd in readable and use_mmsg:
            for _ in range(128):
                meta[:reset] = pristine
                n = recvmmsg(sock_fd, msgs, VLEN, dontwait, None)
                if n <= 0:
                    if n < 0 and get_errno() == errno.ENOSYS:
                        use_mmsg = False  # kernel without recvmmsg: recvfrom_into from now on
                    drained = True
                    break  # EAGAIN, EINTR or a socket error: this round is over
                window_count += n
                cm = cmsgs_of[n](meta, ctl_at)
                pp = peers_of[n](meta, names_at)
                for size, port, ip, level, kind, sec, nsec, slot in zip(
                        lens_of[n](meta), pp[0::2], pp[1::2], cm[0::4], cm[1::4], cm[2::4],
                        cm[3::4], slot_views):
                    if size + HEAD > room and not (size == 16 and port == marker_port and ip == marker_ip):
                        dropped += 1  # full: this one is counted, not kept (a flush marker always is)
                        dropped_bytes += size
                        continue
                    room -= size + HEAD
                    queued += size + HEAD
                    if kind == scm_timestampns and level == sol_socket:
                        stamp = sec * 1000000000 + nsec
                    else:
                        stamp = now()
                    pack_into(block, fill, stamp, ip, port, size)
                    start = fill + HEAD
                    fill = start + size
                    block[start:fill] = slot[:size]
                    if fill >= BLOCK:
                        ready.append(bytes(view[:fill]))
                        fill = 0
                if n < VLEN:
                    drained = True
                    break  # the queue is drained: no second call just to hear EAGAIN
        elif sock_fd in readable:
            for _ in range(8192):
                try:
                    size, peer = recv_into(view[fill + HEAD:])
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                if size + HEAD > room and not (size == 16 and peer == marker):
                    dropped += 1  # read into the block but not kept: the next one overwrites it
                    dropped_bytes += size
                    continue
                room -= size + HEAD
                queued += size + HEAD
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
        if dropped != reported:
            # a drop record, in its place in the stream; it is tiny and never refused
            pack_into(block, fill, DROP_NS, 0, 0, 16)
            pack_drops(block, fill + HEAD, dropped, dropped_bytes)
            fill += HEAD + 16
            queued += HEAD + 16
            reported = dropped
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
            queued -= len(head)
            sent_of_head = 0
        if drained:
            elapsed = clock() - window_start
            if elapsed >= RATE_WINDOW_S:
                hold = window_count >= HOLD_RATE * elapsed
                window_start += elapsed
                window_count = 0
            if hold:
                # At high rates each wake-up (select, a call, a pipe write, two context
                # switches) costs far more than a datagram. Pausing after a drained round
                # lets the next one take dozens at once; stamps are the kernel's, so they
                # stay exact, and below HOLD_RATE nothing waits.
                sleep(HOLD_S)
    # closing: the last counts, then everything still held, so the parent can count it
    pack_into(block, fill, DROP_NS, 0, 0, 16)
    pack_drops(block, fill + HEAD, dropped, dropped_bytes)
    fill += HEAD + 16
    ready.append(bytes(view[:fill]))
    os.set_blocking(out_fd, True)
    try:
        first = True
        for head in ready:
            rest = memoryview(head)[sent_of_head if first else 0:]
            first = False
            while rest:
                rest = rest[os.write(out_fd, rest):]
    except OSError:
        pass


try:
    os.setpriority(os.PRIO_PROCESS, 0, -5)  # wake promptly on a busy machine; tiny CPU use
except OSError:
    pass
run(*(int(a) for a in sys.argv[1:7]))
"""


class UdpPump:
    """Start the pump process for ``sock``; iterate :meth:`records` from one reader thread.

    Parameters
    ----------
    sock : socket.socket
        A bound UDP socket (the parent keeps using it for sending).
    max_buffered_bytes : int
        What the pump may hold while the pipe is full (then it drops and counts), bytes.
    marker_peer : (host, port), optional
        Where flush markers come from: they are kept even when the buffer is full.

    Attributes
    ----------
    dropped_datagrams, dropped_bytes : int
        What the pump dropped because its buffer was full, as its latest drop record says.
    undelivered : int
        Datagrams still in the pump or the pipe when :meth:`close` was called (counted there).
    """

    def __init__(self, sock: socket.socket, *, max_buffered_bytes: int = MAX_BUFFERED_BYTES,
                 marker_peer: tuple[str, int] | None = None) -> None:
        if sys.platform.startswith("linux"):
            try:
                # Kernel stamps from now on, not from when the pump has started: datagrams
                # queued while it starts would otherwise get the later time they are read at.
                sock.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_TIMESTAMPNS", 35), 1)
            except OSError:
                pass
        out_r, out_w = os.pipe()
        ctl_r, ctl_w = os.pipe()
        try:
            import fcntl

            fcntl.fcntl(out_r, 1031, 1 << 20)  # F_SETPIPE_SZ: fewer, larger reads
        except (ImportError, OSError):
            pass
        fds = (sock.fileno(), out_w, ctl_r)
        marker_ip, marker_port = (0, 0) if marker_peer is None else (
            int.from_bytes(socket.inet_aton(marker_peer[0]), "big"), marker_peer[1])
        self._proc = subprocess.Popen(
            [sys.executable, "-I", "-S", "-c", _PUMP_SOURCE, *map(str, fds), str(int(max_buffered_bytes)),
             str(marker_ip), str(marker_port)],
            pass_fds=fds, stdin=subprocess.DEVNULL, close_fds=True,
        )
        os.close(out_w)
        os.close(ctl_r)
        self._out = out_r
        self._ctl = ctl_w
        self._rest = b""
        self._marker_peer: tuple[str, int] | None = None
        self._marker_key: tuple[int, int] | None = None
        self.dropped_datagrams = 0
        self.dropped_bytes = 0
        self.undelivered = 0
        self._closed = False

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
        if batch.drops is not None:
            self.dropped_datagrams, self.dropped_bytes = batch.drops
        return batch

    def close(self, *, timeout_s: float = 10.0) -> None:
        """Stop the pump (closing the control pipe), count what it still held, and reap it.

        The pump writes its last drop record and everything it holds before it exits; the
        datagrams in that rest were never delivered and are counted in :attr:`undelivered`.
        """
        if self._closed:
            return
        self._closed = True
        import select
        import time

        try:
            os.close(self._ctl)
        except OSError:
            pass
        deadline = time.monotonic() + timeout_s
        rest = self._rest
        while time.monotonic() < deadline:
            readable, _, _ = select.select([self._out], [], [], max(0.0, deadline - time.monotonic()))
            if not readable:
                break
            chunk = os.read(self._out, 4 << 20)
            if not chunk:
                break
            batch, rest = _split(rest + chunk if rest else chunk, self._marker_key)
            self.undelivered += len(batch.records) - batch.markers
            if batch.drops is not None:
                self.dropped_datagrams, self.dropped_bytes = batch.drops
        self._rest = b""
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
    non-marker datagram, or ``None``; ``drops`` the pump's latest ``(datagrams, bytes)``
    dropped so far if a drop record was among them (drop records are not in ``records``).
    """

    records: list[tuple[int, bytes]]
    markers: int
    last_peer: tuple[str, int] | None
    drops: tuple[int, int] | None = None


def _split(data: bytes, marker_key: tuple[int, int] | None) -> tuple[PumpBatch, bytes]:
    # One pass, one small tuple per datagram: this loop runs for every frame we receive.
    out: list[tuple[int, bytes]] = []
    append = out.append
    pos, end = 0, len(data)
    unpack = RECORD_HEADER.unpack_from
    size_head = RECORD_HEADER.size
    markers = 0
    drops = None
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
        elif recv_ns == DROP_RECORD_NS and length == 16:
            drops = _DROPS.unpack_from(data, start)
        else:
            append((recv_ns, data[start:stop]))
            last_ip, last_port = ip, port
        pos = stop
    peer = None if last_port < 0 else (socket.inet_ntoa(last_ip.to_bytes(4, "big")), last_port)
    return PumpBatch(out, markers, peer, drops), data[pos:]

