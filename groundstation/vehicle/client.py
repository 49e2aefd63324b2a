"""Commands to the onboard manoeuvre player over MAVLink (docs/protocol.md).

:class:`VehicleClient` sends COMMAND_LONG and waits for COMMAND_ACK (resending with an
incremented ``confirmation`` when an ack is lost), uploads tables over MAVLink FTP and checks
the autopilot's CRC32, and keeps a :class:`VehicleSnapshot` of what the pre-start checks need.

The abort path is separate from every other command: it never waits for a lock held by a
slower command, its first packet leaves on the calling thread, and a resender thread repeats
it every ``abort_resend_s`` until the vehicle acknowledges.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from protocol.mavlink import mavlink
from protocol.player import Command

from ..envelope.monitor import ChannelLocator
from ..envelope.sources import TelemetrySources
from .errors import REASON_TEXT, CommandRefused, LinkLost, VehicleError
from .observer import VehicleObserver
from .reports import UploadReport, VehicleSnapshot
from .table_file import content_hash_words
from .transfer import download_channel_map, upload_table_file

__all__ = ["VehicleClient", "AbortHandle", "CMD_VERIFY", "CMD_ARM", "CMD_START", "CMD_ABORT"]

log = logging.getLogger(__name__)

CMD_VERIFY = int(Command.VERIFY)  # 31010
CMD_ARM = int(Command.ARM)  # 31011
CMD_START = int(Command.START)  # 31012
CMD_ABORT = int(Command.ABORT)  # 31013
_COMMAND_NAMES = {CMD_VERIFY: "VERIFY", CMD_ARM: "ARM", CMD_START: "START", CMD_ABORT: "ABORT"}
_RESULT_NAMES = {v: k for k, v in vars(mavlink).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)
                 and k != "MAV_RESULT_ENUM_END"}


class _Pending:
    __slots__ = ("event", "ack", "progress_acks")

    def __init__(self) -> None:
        self.event = threading.Event()
        self.ack: Any = None
        self.progress_acks = 0  # MAV_RESULT_IN_PROGRESS acks: the vehicle is still working on it


class AbortHandle:
    """An abort in flight: resent until acknowledged or ``timeout_s`` passes."""

    def __init__(self, deadline_s: float) -> None:
        self.deadline_s = deadline_s
        self.acked = threading.Event()
        self.finished = threading.Event()
        self.ack: Any = None
        self.sends = 0
        self.first_send_ns = 0
        self.ack_ns = 0

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until acked (True) or given up (False)."""
        self.finished.wait(timeout_s)
        return self.acked.is_set()

    @property
    def ack_latency_s(self) -> float | None:
        """First send to ack, seconds."""
        return (self.ack_ns - self.first_send_ns) / 1e9 if self.acked.is_set() else None


class VehicleClient:
    """Command the onboard manoeuvre player of one vehicle over a MessageLink.

    Parameters
    ----------
    link : telemetry.link.api.MessageLink
        The vehicle link.
    target_system, target_component : int
        The vehicle's MAVLink ids.
    audit : callable(event: str, **fields), optional
        Called for every command sent (``command_sent``), every ack (``command_ack``), every
        upload (``upload``) and abort outcome (``abort_acked`` / ``abort_unacked``), in order,
        from a worker thread (never on the receive or abort path).
    command_timeout_s : float
        Wait for each ack before resending (s).
    command_retries : int
        Resends of a non-abort command before :class:`LinkLost`.
    abort_resend_s : float
        Abort resend period (s).
    channels : ChannelLocator, optional
        Where V_TAS lives in DEBUG_FLOAT_ARRAY (default: the protocol's layout).
    sources : TelemetrySources, optional
        Where the snapshot's V_TAS comes from (default: the project's SITL; see an aircraft
        profile's ``[telemetry]``).
    in_progress_limit_s : float
        Longest wait for a command the vehicle keeps answering with MAV_RESULT_IN_PROGRESS (s):
        while such acks keep coming the command is not resent.
    """

    def __init__(self, link: Any, *, target_system: int = 1, target_component: int = 1,
                 audit: Callable[..., Any] | None = None, command_timeout_s: float = 1.0,
                 command_retries: int = 3, abort_resend_s: float = 0.05,
                 channels: ChannelLocator | None = None, in_progress_limit_s: float = 120.0,
                 sources: TelemetrySources | None = None) -> None:
        self._link = link
        self.target_system = target_system
        self.target_component = target_component
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.abort_resend_s = abort_resend_s
        self.in_progress_limit_s = in_progress_limit_s
        self._audit = audit
        self._audit_queue: queue.SimpleQueue[tuple[str, dict[str, Any]] | None] = queue.SimpleQueue()
        self._audit_thread = threading.Thread(target=self._run_audit, name="vehicle-audit", daemon=True)
        self._audit_thread.start()
        self._command_lock = threading.Lock()
        self._pending: dict[int, _Pending] = {}
        self._pending_lock = threading.Lock()
        self._abort: AbortHandle | None = None
        self._abort_lock = threading.Lock()
        self._abort_wakeup = threading.Event()
        self._abort_thread: threading.Thread | None = None
        self._rx_thread_ident: int | None = None
        self._closed = False
        self._observer = VehicleObserver(target_component=target_component, channels=channels, sources=sources)
        self._unsubscribe = link.subscribe(self._on_message, types=(
            "COMMAND_ACK", "STATUSTEXT", "HEARTBEAT", "NAMED_VALUE_INT", "ATTITUDE", "VFR_HUD",
            "DEBUG_FLOAT_ARRAY"))

    # -- receive ------------------------------------------------------------------------
    def _on_message(self, received: Any) -> None:
        self._rx_thread_ident = threading.get_ident()
        msg = received.msg
        if msg.get_srcSystem() != self.target_system:
            return
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            self._on_ack(msg)
        else:
            self._observer.observe(msg, kind, time.monotonic())

    def _on_ack(self, msg: Any) -> None:
        command = int(msg.command)
        if command == CMD_ABORT:
            handle = self._abort
            if handle is not None and not handle.acked.is_set():
                handle.ack = msg
                handle.ack_ns = time.monotonic_ns()
                handle.acked.set()
                self._abort_wakeup.set()
        with self._pending_lock:
            pending = self._pending.get(command)
        if pending is not None:
            if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
                pending.progress_acks += 1
            else:
                pending.ack = msg
                pending.event.set()
        self._emit("command_ack", command=_COMMAND_NAMES.get(command, str(command)), command_id=command,
                   result=int(msg.result), result_name=_RESULT_NAMES.get(int(msg.result), str(msg.result)),
                   reason_code=int(getattr(msg, "result_param2", 0) or 0))

    # -- commands -----------------------------------------------------------------------
    def _command_message(self, command: int, params: Iterable[float], confirmation: int) -> Any:
        p = [float(x) for x in params] + [0.0] * 7
        return mavlink.MAVLink_command_long_message(
            self.target_system, self.target_component, command, confirmation % 256, *p[:7])

    def command(self, command: int, params: Iterable[float] = (), *, timeout_s: float | None = None,
                retries: int | None = None) -> Any:
        """Send COMMAND_LONG ``command`` and return its accepting COMMAND_ACK.

        Raises
        ------
        CommandRefused
            The ack is not ``MAV_RESULT_ACCEPTED``.
        LinkLost
            No ack after ``retries`` resends of ``timeout_s`` each.
        """
        name = _COMMAND_NAMES.get(command, str(command))
        params = [float(x) for x in params]
        timeout_s = self.command_timeout_s if timeout_s is None else timeout_s
        retries = self.command_retries if retries is None else retries
        with self._command_lock:
            pending = _Pending()
            with self._pending_lock:
                self._pending[command] = pending
            try:
                deadline = time.monotonic() + self.in_progress_limit_s
                for attempt in range(retries + 1):
                    sent_t = time.monotonic()
                    # recorded before the bytes leave: the ack is handled on the link's thread and,
                    # when this one loses the CPU after the send, was logged before its command
                    self._emit("command_sent", command=name, command_id=command, params=params,
                               confirmation=attempt)
                    self._link.send(self._command_message(command, params, attempt))
                    if self._wait_final(pending, timeout_s, deadline):
                        break
                else:
                    raise LinkLost(f"no COMMAND_ACK for {name} after {retries + 1} tries "
                                   f"of {timeout_s:.1f} s")
            finally:
                with self._pending_lock:
                    self._pending.pop(command, None)
        ack = pending.ack
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            code = int(getattr(ack, "result_param2", 0) or 0)
            raise CommandRefused(name, int(ack.result), code, self._reason_text(code, since=sent_t - 0.5))
        return ack

    @staticmethod
    def _wait_final(pending: _Pending, timeout_s: float, deadline: float) -> bool:
        """Wait for the final ack; every IN_PROGRESS ack in a period buys another ``timeout_s``
        (a long LOAD/VERIFY on a real autopilot, docs/protocol.md), up to ``deadline``."""
        while True:
            seen = pending.progress_acks
            if pending.event.wait(timeout_s):
                return True
            if pending.progress_acks == seen or time.monotonic() > deadline:
                return False

    def _reason_text(self, code: int, *, since: float) -> str:
        text = self._observer.recent_refusal_text(since=since)
        return text if text is not None else REASON_TEXT.get(code, f"reason code {code}")

    def verify(self, report: UploadReport, *, slot: int = 0) -> None:
        """LOAD/VERIFY (MAV_CMD_USER_1): the player checks CRC, content hash, format and limits.

        Raises
        ------
        VehicleError
            The upload itself was not verified (nothing is sent).
        CommandRefused
            The player refused the table (``reason_code`` 1..11).
        """
        if not report.verified:
            raise VehicleError(f"upload of {report.remote_path} not verified (CRC32 0x{report.crc32:08x} "
                               f"sent, 0x{report.remote_crc32:08x} on the vehicle): refusing to load it")
        if report.content_hash is None:
            raise VehicleError(f"{report.remote_path} carries no content_hash: not an approved table")
        words = content_hash_words(report.content_hash)
        crc = report.crc32
        self.command(CMD_VERIFY, (crc >> 16, crc & 0xFFFF, *words, slot))

    def arm(self) -> None:
        """ARM (MAV_CMD_USER_2, p1 = 1): VERIFIED -> ARMED."""
        self.command(CMD_ARM, (1,))

    def disarm(self) -> None:
        """Disarm (MAV_CMD_USER_2, p1 = 0): ARMED -> VERIFIED."""
        self.command(CMD_ARM, (0,))

    def start(self) -> None:
        """START (MAV_CMD_USER_3): ARMED -> RUNNING; sample 0 plays at the next control tick."""
        self.command(CMD_START)

    # -- abort --------------------------------------------------------------------------
    def send_abort(self, *, reason_code: int = 20, timeout_s: float = 5.0) -> AbortHandle:
        """Send ABORT now and keep resending every ``abort_resend_s`` until acked; never blocks.

        Safe to call from a link receive callback (the envelope monitor's ``on_abort``).
        """
        message = self._command_message(CMD_ABORT, (reason_code,), 0)
        with self._abort_lock:
            handle = self._abort
            fresh = handle is None or handle.finished.is_set()
            if fresh:
                handle = AbortHandle(time.monotonic() + timeout_s)
                handle.first_send_ns = time.monotonic_ns()
                self._abort = handle
        self._link.send(message)  # the fast path: on the wire before any bookkeeping
        handle.sends += 1
        if fresh:
            self._abort_thread = threading.Thread(
                target=self._resend_abort, args=(handle, reason_code), name="vehicle-abort", daemon=True)
            self._abort_thread.start()
        return handle

    def abort(self, *, reason_code: int = 20, timeout_s: float = 5.0) -> None:
        """ABORT (MAV_CMD_USER_4), resent every ``abort_resend_s`` until COMMAND_ACK.

        Called on the link's receive thread (where the ack would arrive) it sends and returns
        at once instead of waiting.

        Raises
        ------
        LinkLost
            No ack within ``timeout_s``.
        CommandRefused
            The ack is not ``MAV_RESULT_ACCEPTED`` (the protocol says abort is always accepted).
        """
        handle = self.send_abort(reason_code=reason_code, timeout_s=timeout_s)
        if threading.get_ident() == self._rx_thread_ident:
            log.warning("abort() called on the receive thread: sent, not waiting for the ack")
            return
        if not handle.wait(timeout_s + 1.0):
            raise LinkLost(f"no COMMAND_ACK for ABORT after {handle.sends} sends in {timeout_s:.1f} s")
        if handle.ack.result != mavlink.MAV_RESULT_ACCEPTED:
            code = int(getattr(handle.ack, "result_param2", 0) or 0)
            raise CommandRefused("ABORT", int(handle.ack.result), code, REASON_TEXT.get(code, str(code)))

    def _resend_abort(self, handle: AbortHandle, reason_code: int) -> None:
        self._emit("command_sent", command="ABORT", command_id=CMD_ABORT, params=[float(reason_code)],
                   confirmation=0)
        confirmation = 0
        while not handle.acked.is_set():
            remaining = handle.deadline_s - time.monotonic()
            if remaining <= 0:
                break
            self._abort_wakeup.wait(min(self.abort_resend_s, remaining))
            self._abort_wakeup.clear()
            if handle.acked.is_set() or self._closed:
                break
            confirmation += 1
            self._link.send(self._command_message(CMD_ABORT, (reason_code,), confirmation))
            handle.sends += 1
            self._emit("command_sent", command="ABORT", command_id=CMD_ABORT, params=[float(reason_code)],
                       confirmation=confirmation)
        if handle.acked.is_set():
            self._emit("abort_acked", sends=handle.sends, ack_latency_s=handle.ack_latency_s,
                       result=int(handle.ack.result))
        else:
            self._emit("abort_unacked", sends=handle.sends)
            log.error("ABORT not acknowledged after %d sends", handle.sends)
        handle.finished.set()

    # -- upload -------------------------------------------------------------------------
    def upload_table(self, table: Any, *, slot: int = 0, remote_path: str | None = None,
                     ftp: Any = None) -> UploadReport:
        """Write a table file over MAVLink FTP and compare the autopilot's CRC32 with ours.

        ``table`` is the file's bytes or an object with ``to_file_bytes()`` (``manoeuvre_lib.Table``);
        the rest as :func:`~groundstation.vehicle.transfer.upload_table_file`.
        """
        data = bytes(table) if isinstance(table, (bytes, bytearray, memoryview)) else table.to_file_bytes()
        report = upload_table_file(self._link, data, target=(self.target_system, self.target_component),
                                   slot=slot, remote_path=remote_path, ftp=ftp)
        self._emit("upload", remote_path=report.remote_path, size_bytes=report.size_bytes, crc32=report.crc32,
                   remote_crc32=report.remote_crc32, content_hash=report.content_hash,
                   table_sha256=report.table_sha256, verified=report.verified, manoeuvre_id=report.manoeuvre_id)
        return report

    def read_channel_map(self) -> ChannelLocator:
        """Download ``/hapgs/channel_map.json`` and use it for V_TAS; returns the locator."""
        self.channels = download_channel_map(self._link, target=(self.target_system, self.target_component))
        return self.channels

    # -- state --------------------------------------------------------------------------
    def set_target(self, system_id: int, component_id: int) -> None:
        """Command (and listen to) the vehicle ``(system_id, component_id)`` from now on.

        For an identity pinned from the vehicle's first heartbeat after the client was made.
        """
        self.target_system = int(system_id)
        self.target_component = int(component_id)
        self._observer.target_component = int(component_id)

    @property
    def channels(self) -> ChannelLocator:
        """Where V_TAS lives in DEBUG_FLOAT_ARRAY (set by :meth:`read_channel_map`)."""
        return self._observer.channels

    @channels.setter
    def channels(self, locator: ChannelLocator) -> None:
        self._observer.channels = locator

    def snapshot(self) -> VehicleSnapshot:
        """The vehicle as last heard (see :class:`VehicleSnapshot`)."""
        return self._observer.snapshot()

    def wait_player_state(self, states: str | Iterable[str], *, timeout_s: float) -> str:
        """Block until ``PLY_STATE`` is one of ``states``; return it (:class:`LinkLost` on timeout)."""
        return self._observer.wait_player_state(states, timeout_s=timeout_s)

    # -- audit --------------------------------------------------------------------------
    def _emit(self, event: str, **fields: Any) -> None:
        if self._audit is not None:
            self._audit_queue.put((event, fields))

    def _run_audit(self) -> None:
        while True:
            item = self._audit_queue.get()
            if item is None:
                return
            event, fields = item
            try:
                self._audit(event, **fields)  # type: ignore[misc]
            except Exception:
                log.exception("vehicle audit callback failed for %s", event)

    def close(self) -> None:
        """Unsubscribe, finish a pending abort's bookkeeping and flush the audit queue."""
        self._closed = True
        self._abort_wakeup.set()
        self._unsubscribe()
        if self._abort_thread is not None:
            self._abort_thread.join(timeout=2.0)
        self._audit_queue.put(None)
        self._audit_thread.join(timeout=5.0)

    def __enter__(self) -> "VehicleClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
