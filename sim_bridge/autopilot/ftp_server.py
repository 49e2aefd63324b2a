"""MAVLink FTP server over a :class:`VirtualFilesystem` (pure: payload in, payloads out).

Implements every opcode of the MAVLink FTP spec. Errors are NAKs with the spec's codes:
``FileNotFound``, ``FileExists``, ``FileProtected``, ``InvalidSession``, ``InvalidDataSize``,
``NoSessionsAvailable``, ``EOF``, ``UnknownCommand`` and ``FailErrno`` (errno in data[1]).
Every request is answered, whatever its sequence number; a request that repeats the previous
one (same sequence number, same bytes) gets the previous answer again without being executed
twice, so a client retry after a lost answer is safe.

Several clients at once: a session belongs to the client that opened it (``client``: who sent
the request, e.g. ``(transport peer, sysid, compid)``). Only its owner can read, write or
terminate it, and ResetSessions closes only the sender's own sessions. Each client may hold
:data:`MAX_SESSIONS_PER_CLIENT` sessions and each transport peer :data:`MAX_SESSIONS_PER_PEER`
(so one peer cannot exhaust the session ids by varying its MAVLink ids); exhaustion is a NAK
``NoSessionsAvailable`` for that client only. :meth:`FtpServer.forget` closes the sessions of
a peer that has gone. The per-client replay memory is bounded too
(:data:`MAX_REMEMBERED_CLIENTS`, least recently heard forgotten first).
"""

from __future__ import annotations

import errno
import struct
import logging
from collections import Counter, OrderedDict
from dataclasses import dataclass
from typing import Any

from sim_bridge.autopilot.vfs import VfsFull, VirtualFilesystem
from protocol.ftp import MAX_DATA_SIZE, FtpErrorCode, FtpPayload, Opcode, ftp_crc32

__all__ = ["FtpServer", "MAX_SESSIONS_PER_CLIENT", "MAX_SESSIONS_PER_PEER", "MAX_REMEMBERED_CLIENTS"]

log = logging.getLogger(__name__)

#: Sessions one client (peer, sysid, compid) may hold open at once.
MAX_SESSIONS_PER_CLIENT = 4
#: Sessions all clients behind one transport peer may hold open at once.
MAX_SESSIONS_PER_PEER = 8
#: Clients whose last answer (retry memory) and expected sequence number are kept.
MAX_REMEMBERED_CLIENTS = 64
_SESSION_IDS = 256  # the session field is one byte
_BURST_PACKETS = 64


class _Nak(Exception):
    def __init__(self, code: FtpErrorCode, errno_value: int = 0) -> None:
        super().__init__(code)
        self.code = code
        self.errno_value = errno_value


@dataclass
class _Session:
    path: str
    writable: bool
    owner: Any
    peer: Any


def _nak_for(exc: OSError) -> _Nak:
    if isinstance(exc, FileNotFoundError):
        return _Nak(FtpErrorCode.FILE_NOT_FOUND)
    if isinstance(exc, FileExistsError):
        return _Nak(FtpErrorCode.FILE_EXISTS)
    if isinstance(exc, PermissionError):
        return _Nak(FtpErrorCode.FILE_PROTECTED)
    if isinstance(exc, VfsFull):
        return _Nak(FtpErrorCode.FAIL_ERRNO, errno.ENOSPC)
    return _Nak(FtpErrorCode.FAIL_ERRNO, exc.errno or errno.EIO)


class FtpServer:
    """Answer FILE_TRANSFER_PROTOCOL payloads from one or more clients.

    Parameters
    ----------
    vfs : VirtualFilesystem
        The files served.

    Attributes
    ----------
    counters : collections.Counter
        ``requests``, ``naks``, ``duplicates`` (re-sent answers), ``out_of_sequence``,
        ``foreign_session`` (a session id used by a client that does not own it),
        ``sessions_refused`` (NoSessionsAvailable), ``protection_violations`` (always 0: a
        protected file changed, which :class:`VirtualFilesystem` prevents).
    """

    def __init__(self, vfs: VirtualFilesystem) -> None:
        self.vfs = vfs
        self.counters: Counter[str] = Counter()
        self._sessions: dict[int, _Session] = {}
        # client -> (fingerprint of its last request, the answers, expected next seq)
        self._memory: OrderedDict[Any, tuple[bytes, list[FtpPayload], int]] = OrderedDict()
        self._client: Any = None
        self._peer: Any = None

    def handle(self, request: FtpPayload, *, client: Any = None, peer: Any = None) -> list[FtpPayload]:
        """Answer one request from ``client`` (any hashable, e.g. ``(peer, sysid, compid)``).

        ``peer`` is the transport peer the client speaks through (default: the client itself);
        it bounds the sessions of all clients behind it.
        """
        self.counters["requests"] += 1
        fingerprint = bytes(request.pack())
        previous = self._memory.get(client)
        if previous is not None:
            self._memory.move_to_end(client)
            if previous[0] == fingerprint:
                self.counters["duplicates"] += 1
                return previous[1]
            if request.seq_number != previous[2]:
                self.counters["out_of_sequence"] += 1
        self._client, self._peer = client, client if peer is None else peer
        try:
            replies = self._dispatch(request)
        finally:
            self._client = self._peer = None
        self._memory[client] = (fingerprint, replies, (replies[-1].seq_number + 1) & 0xFFFF)
        self._memory.move_to_end(client)
        while len(self._memory) > MAX_REMEMBERED_CLIENTS:
            self._memory.popitem(last=False)
        return replies

    def forget(self, peer: Any) -> int:
        """Close every session opened through transport ``peer`` (it has gone); return how many."""
        gone = [i for i, s in self._sessions.items() if s.peer == peer]
        for session_id in gone:
            del self._sessions[session_id]
        for client in [c for c in self._memory if isinstance(c, tuple) and c and c[0] == peer]:
            del self._memory[client]
        return len(gone)

    def sessions_of(self, client: Any) -> list[int]:
        """Session ids ``client`` holds open."""
        return sorted(i for i, s in self._sessions.items() if s.owner == client)

    # -- dispatch -------------------------------------------------------------------------
    def _dispatch(self, req: FtpPayload) -> list[FtpPayload]:
        handler = self._handlers.get(req.opcode)
        try:
            if handler is None:
                raise _Nak(FtpErrorCode.UNKNOWN_COMMAND)
            result = handler(self, req)
        except (_Nak, OSError) as exc:
            nak = exc if isinstance(exc, _Nak) else _nak_for(exc)
            self.counters["naks"] += 1
            data = bytes([nak.code])
            if nak.code == FtpErrorCode.FAIL_ERRNO:
                data += bytes([nak.errno_value & 0xFF])
            return [self._reply(req, Opcode.NAK, data)]
        finally:
            self._check_protected()
        return result if isinstance(result, list) else [result]

    def _check_protected(self) -> None:
        try:
            self.vfs.check_protected()
        except AssertionError as exc:  # pragma: no cover - the filesystem refuses such changes
            self.counters["protection_violations"] += 1
            log.error("FTP: %s", exc)

    @staticmethod
    def _reply(req: FtpPayload, opcode: Opcode, data: bytes = b"", *, session: int | None = None,
               offset: int | None = None, seq_step: int = 1, burst_complete: int = 0) -> FtpPayload:
        return FtpPayload(
            seq_number=(req.seq_number + seq_step) & 0xFFFF,
            session=req.session if session is None else session,
            opcode=opcode, size=len(data), req_opcode=req.opcode, burst_complete=burst_complete,
            offset=req.offset if offset is None else offset, data=data,
        )

    @staticmethod
    def _path(req: FtpPayload) -> str:
        if req.size == 0 or req.size > MAX_DATA_SIZE:
            raise _Nak(FtpErrorCode.INVALID_DATA_SIZE)
        try:
            return req.data[:req.size].split(b"\0", 1)[0].decode("utf-8")
        except UnicodeDecodeError:
            raise _Nak(FtpErrorCode.FAIL_ERRNO, errno.EINVAL) from None

    def _session(self, req: FtpPayload, *, writable: bool = False) -> _Session:
        session = self._sessions.get(req.session)
        if session is not None and session.owner != self._client:
            self.counters["foreign_session"] += 1
            raise _Nak(FtpErrorCode.INVALID_SESSION)  # not yours: as if it did not exist
        if session is None or (writable and not session.writable):
            raise _Nak(FtpErrorCode.INVALID_SESSION)
        return session

    def _open(self, path: str, *, writable: bool) -> int:
        owned = sum(1 for s in self._sessions.values() if s.owner == self._client)
        behind_peer = sum(1 for s in self._sessions.values() if s.peer == self._peer)
        if (owned >= MAX_SESSIONS_PER_CLIENT or behind_peer >= MAX_SESSIONS_PER_PEER
                or len(self._sessions) >= _SESSION_IDS):
            self.counters["sessions_refused"] += 1
            raise _Nak(FtpErrorCode.NO_SESSIONS_AVAILABLE)
        session_id = next(i for i in range(_SESSION_IDS) if i not in self._sessions)
        self._sessions[session_id] = _Session(path, writable, self._client, self._peer)
        return session_id

    # -- opcodes --------------------------------------------------------------------------
    def _terminate(self, req: FtpPayload) -> FtpPayload:
        self._session(req)
        del self._sessions[req.session]
        return self._reply(req, Opcode.ACK)

    def _reset(self, req: FtpPayload) -> FtpPayload:
        for session_id in self.sessions_of(self._client):
            del self._sessions[session_id]
        return self._reply(req, Opcode.ACK)

    def _list(self, req: FtpPayload) -> FtpPayload:
        entries = self.vfs.list_dir(self._path(req))
        if req.offset >= len(entries):
            raise _Nak(FtpErrorCode.EOF)
        data = b""
        for name, kind, size in entries[req.offset:]:
            item = (f"D{name}" if kind == "dir" else f"F{name}\t{size}").encode("utf-8") + b"\0"
            if len(data) + len(item) > MAX_DATA_SIZE:
                break
            data += item
        return self._reply(req, Opcode.ACK, data)

    def _open_ro(self, req: FtpPayload) -> FtpPayload:
        path = self._path(req)
        size = self.vfs.size(path)
        session = self._open(path, writable=False)
        return self._reply(req, Opcode.ACK, struct.pack("<I", size), session=session, offset=0)

    def _read(self, req: FtpPayload) -> FtpPayload:
        data = self._chunk(self._session(req), req.offset, req.size)
        return self._reply(req, Opcode.ACK, data)

    def _chunk(self, session: _Session, offset: int, size: int) -> bytes:
        content = self.vfs.read(session.path)
        if offset >= len(content):
            raise _Nak(FtpErrorCode.EOF)
        length = min(size or MAX_DATA_SIZE, MAX_DATA_SIZE)
        return content[offset:offset + length]

    def _burst(self, req: FtpPayload) -> list[FtpPayload]:
        session = self._session(req)
        content = self.vfs.read(session.path)
        if req.offset >= len(content):
            raise _Nak(FtpErrorCode.EOF)
        length = min(req.size or MAX_DATA_SIZE, MAX_DATA_SIZE)
        replies = []
        offset = req.offset
        for index in range(_BURST_PACKETS):
            data = content[offset:offset + length]
            last = offset + len(data) >= len(content) or index == _BURST_PACKETS - 1
            replies.append(self._reply(req, Opcode.ACK, data, offset=offset, seq_step=index + 1,
                                       burst_complete=int(last)))
            offset += len(data)
            if last:
                break
        return replies

    def _create(self, req: FtpPayload) -> FtpPayload:
        path = self._path(req)
        self.vfs.create(path)
        return self._reply(req, Opcode.ACK, session=self._open(path, writable=True))

    def _open_wo(self, req: FtpPayload) -> FtpPayload:
        path = self._path(req)
        self.vfs.open_for_write(path)
        return self._reply(req, Opcode.ACK, session=self._open(path, writable=True))

    def _write(self, req: FtpPayload) -> FtpPayload:
        session = self._session(req, writable=True)
        if req.size > MAX_DATA_SIZE:
            raise _Nak(FtpErrorCode.INVALID_DATA_SIZE)
        self.vfs.write_at(session.path, req.offset, req.data[:req.size])
        return self._reply(req, Opcode.ACK)

    def _remove(self, req: FtpPayload) -> FtpPayload:
        self.vfs.remove(self._path(req))
        return self._reply(req, Opcode.ACK)

    def _mkdir(self, req: FtpPayload) -> FtpPayload:
        self.vfs.mkdir(self._path(req))
        return self._reply(req, Opcode.ACK)

    def _rmdir(self, req: FtpPayload) -> FtpPayload:
        self.vfs.rmdir(self._path(req))
        return self._reply(req, Opcode.ACK)

    def _truncate(self, req: FtpPayload) -> FtpPayload:
        self.vfs.truncate(self._path(req), req.offset)
        return self._reply(req, Opcode.ACK)

    def _rename(self, req: FtpPayload) -> FtpPayload:
        if req.size == 0 or req.size > MAX_DATA_SIZE:
            raise _Nak(FtpErrorCode.INVALID_DATA_SIZE)
        parts = req.data[:req.size].split(b"\0")
        if len(parts) < 2 or not parts[0] or not parts[1]:
            raise _Nak(FtpErrorCode.INVALID_DATA_SIZE)
        self.vfs.rename(parts[0].decode("utf-8", "replace"), parts[1].decode("utf-8", "replace"))
        return self._reply(req, Opcode.ACK)

    def _crc(self, req: FtpPayload) -> FtpPayload:
        crc = ftp_crc32(self.vfs.read(self._path(req)))
        return self._reply(req, Opcode.ACK, struct.pack("<I", crc))

    _handlers = {
        Opcode.TERMINATE_SESSION: _terminate,
        Opcode.RESET_SESSIONS: _reset,
        Opcode.LIST_DIRECTORY: _list,
        Opcode.OPEN_FILE_RO: _open_ro,
        Opcode.READ_FILE: _read,
        Opcode.BURST_READ_FILE: _burst,
        Opcode.CREATE_FILE: _create,
        Opcode.OPEN_FILE_WO: _open_wo,
        Opcode.WRITE_FILE: _write,
        Opcode.REMOVE_FILE: _remove,
        Opcode.CREATE_DIRECTORY: _mkdir,
        Opcode.REMOVE_DIRECTORY: _rmdir,
        Opcode.TRUNCATE_FILE: _truncate,
        Opcode.RENAME: _rename,
        Opcode.CALC_FILE_CRC32: _crc,
    }
