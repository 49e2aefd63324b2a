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
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from telemetry.mavlink import mavlink

from ..envelope.monitor import ChannelLocator
from .errors import REASON_TEXT, CommandRefused, LinkLost, VehicleError
from .reports import PLAYER_STATES, UploadReport, VehicleSnapshot, ftp_crc32_variants
from .table_file import content_hash_words, default_remote_path, inspect_table_file

__all__ = ["VehicleClient", "AbortHandle", "CMD_VERIFY", "CMD_ARM", "CMD_START", "CMD_ABORT"]

log = logging.getLogger(__name__)

CMD_VERIFY = mavlink.MAV_CMD_USER_1  # 31010
CMD_ARM = mavlink.MAV_CMD_USER_2  # 31011
CMD_START = mavlink.MAV_CMD_USER_3  # 31012
CMD_ABORT = mavlink.MAV_CMD_USER_4  # 31013
_COMMAND_NAMES = {CMD_VERIFY: "VERIFY", CMD_ARM: "ARM", CMD_START: "START", CMD_ABORT: "ABORT"}
_RESULT_NAMES = {v: k for k, v in vars(mavlink).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)
                 and k != "MAV_RESULT_ENUM_END"}
_STEADY_WINDOW_S = 2.0
_STATUSTEXT_FRESH_S = 1.0


class _Pending:
    __slots__ = ("event", "ack")

    def __init__(self) -> None:
        self.event = threading.Event()
        self.ack: Any = None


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
    link : telemetry.link_api.MessageLink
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
    """

    def __init__(self, link: Any, *, target_system: int = 1, target_component: int = 1,
                 audit: Callable[..., Any] | None = None, command_timeout_s: float = 1.0,
                 command_retries: int = 3, abort_resend_s: float = 0.05,
                 channels: ChannelLocator | None = None) -> None:
        self._link = link
        self.target_system = target_system
        self.target_component = target_component
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.abort_resend_s = abort_resend_s
        self.channels = channels or ChannelLocator()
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
        # snapshot state
        self._hb_t: float | None = None
        self._custom_mode: int | None = None
        self._motors_armed: bool | None = None
        self._v_tas: deque[tuple[float, float]] = deque()
        self._v_array_t = -math.inf
        self._phi_deg: float | None = None
        self._rates_deg_s: tuple[float, float, float] | None = None
        self._telemetry_t: float | None = None
        self._named: dict[str, int] = {}
        self._statustext: deque[tuple[float, str]] = deque(maxlen=32)
        self._state_changed = threading.Condition()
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
        now = time.monotonic()
        if kind == "COMMAND_ACK":
            self._on_ack(msg)
        elif kind == "HEARTBEAT":
            if msg.get_srcComponent() == self.target_component and msg.type != mavlink.MAV_TYPE_GCS:
                self._hb_t = now
                self._custom_mode = int(msg.custom_mode)
                self._motors_armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "STATUSTEXT":
            self._statustext.append((now, _text(msg.text)))
        elif kind == "NAMED_VALUE_INT":
            name = _text(msg.name)
            with self._state_changed:
                self._named[name] = int(msg.value)
                self._state_changed.notify_all()
        elif kind == "ATTITUDE":
            self._phi_deg = math.degrees(msg.roll)
            self._rates_deg_s = (math.degrees(msg.rollspeed), math.degrees(msg.pitchspeed),
                                 math.degrees(msg.yawspeed))
            self._telemetry_t = now
        elif kind == "DEBUG_FLOAT_ARRAY":
            loc = self.channels.v_tas
            if loc is not None and msg.array_id == loc[0]:
                self._v_array_t = now
                self._add_v_tas(now, float(msg.data[loc[1]]))
        elif kind == "VFR_HUD":
            if now - self._v_array_t > 1.0:
                self._add_v_tas(now, float(msg.airspeed))

    def _add_v_tas(self, now: float, v: float) -> None:
        if not math.isfinite(v):
            return
        self._v_tas.append((now, v))
        self._telemetry_t = now
        while self._v_tas and self._v_tas[0][0] < now - _STEADY_WINDOW_S:
            self._v_tas.popleft()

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
        if pending is not None and msg.result != mavlink.MAV_RESULT_IN_PROGRESS:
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
                for attempt in range(retries + 1):
                    sent_t = time.monotonic()
                    self._link.send(self._command_message(command, params, attempt))
                    self._emit("command_sent", command=name, command_id=command, params=params,
                               confirmation=attempt)
                    if pending.event.wait(timeout_s):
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

    def _reason_text(self, code: int, *, since: float) -> str:
        for t, text in reversed(self._statustext):
            if t >= since and text.startswith("HPG:"):
                return text[4:].strip()
        return REASON_TEXT.get(code, f"reason code {code}")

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

        Parameters
        ----------
        table : bytes or object with ``to_file_bytes()``
            A ``hapgs-table 1`` file (e.g. ``manoeuvre_lib.Table``), or any bytes.
        slot : int
            Player slot; selects the default path.
        remote_path : str, optional
            Path on the vehicle (default ``/hapgs/manoeuvre.csv`` / ``manoeuvre_<slot>.csv``).
        ftp : telemetry.ftp.FtpClient, optional
            Reuse an FTP client (default: one for this call).

        Returns
        -------
        UploadReport
            ``verified`` is true only when the remote CRC32 equals ours (``crc32``, zlib, is what
            VERIFY sends; ``crc_algorithm`` says which of :func:`ftp_crc32_variants` matched).
        """
        from telemetry.ftp import FtpClient, FtpError, FtpTimeout

        data = bytes(table) if isinstance(table, (bytes, bytearray, memoryview)) else table.to_file_bytes()
        info = inspect_table_file(data)
        path = remote_path or default_remote_path(slot)
        own = ftp is None
        client = FtpClient(self._link, target_system=self.target_system,
                           target_component=self.target_component) if own else ftp
        t0 = time.monotonic()
        try:
            client.upload(path, data)
            remote_crc = client.crc32(path)
        except FtpTimeout as exc:
            raise LinkLost(f"FTP upload of {path} timed out: {exc}") from exc
        except FtpError as exc:
            raise VehicleError(f"FTP upload of {path} failed: {exc}") from exc
        finally:
            if own:
                client.close()
        variants = ftp_crc32_variants(data)
        local_crc = variants["zlib"]
        algorithm = next((name for name, value in variants.items() if value == remote_crc), None)
        report = UploadReport(path, len(data), local_crc, remote_crc, info.content_hash, info.table_sha256,
                              algorithm is not None, info.manoeuvre_id, time.monotonic() - t0, algorithm)
        self._emit("upload", remote_path=path, size_bytes=len(data), crc32=local_crc, remote_crc32=remote_crc,
                   content_hash=info.content_hash, table_sha256=info.table_sha256, verified=report.verified,
                   manoeuvre_id=info.manoeuvre_id)
        return report

    def read_channel_map(self) -> ChannelLocator:
        """Download ``/hapgs/channel_map.json`` and use it for V_TAS; returns the locator."""
        from telemetry.ftp import FtpClient, FtpError, FtpTimeout

        try:
            with FtpClient(self._link, target_system=self.target_system,
                           target_component=self.target_component) as ftp:
                data = ftp.download("/hapgs/channel_map.json")
        except FtpTimeout as exc:
            raise LinkLost(f"channel map download timed out: {exc}") from exc
        except FtpError as exc:
            raise VehicleError(f"channel map download failed: {exc}") from exc
        self.channels = ChannelLocator.from_channel_map(data)
        return self.channels

    # -- state --------------------------------------------------------------------------
    def snapshot(self) -> VehicleSnapshot:
        """The vehicle as last heard (see :class:`VehicleSnapshot`)."""
        now = time.monotonic()
        samples = [v for t, v in list(self._v_tas) if t >= now - _STEADY_WINDOW_S]
        v_now = samples[-1] if samples else None
        std = None
        if len(samples) >= 2:
            mean = sum(samples) / len(samples)
            std = math.sqrt(sum((v - mean) ** 2 for v in samples) / len(samples))
        named = dict(self._named)
        state = named.get("PLY_STATE")
        crc = named.get("PLY_CRC")
        return VehicleSnapshot(
            heartbeat_age_s=None if self._hb_t is None else now - self._hb_t,
            custom_mode=self._custom_mode,
            v_tas_m_s=v_now, v_tas_std_m_s=std, phi_deg=self._phi_deg,
            player_state=None if state is None else (PLAYER_STATES[state] if 0 <= state < len(PLAYER_STATES)
                                                     else f"STATE_{state}"),
            player_index=named.get("PLY_IDX"),
            telemetry_age_s=None if self._telemetry_t is None else now - self._telemetry_t,
            player_crc32=None if crc is None else crc & 0xFFFFFFFF,
            last_abort_code=named.get("PLY_ABRT"),
            armed_motors=self._motors_armed, rates_deg_s=self._rates_deg_s)

    def wait_player_state(self, states: str | Iterable[str], *, timeout_s: float) -> str:
        """Block until ``PLY_STATE`` is one of ``states``; return it.

        Raises
        ------
        LinkLost
            Not reached within ``timeout_s``.
        """
        wanted = {states} if isinstance(states, str) else set(states)
        indices = {PLAYER_STATES.index(s) for s in wanted}
        deadline = time.monotonic() + timeout_s
        with self._state_changed:
            while self._named.get("PLY_STATE") not in indices:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    current = self._named.get("PLY_STATE")
                    raise LinkLost(f"player state {sorted(wanted)} not reached in {timeout_s:.1f} s "
                                   f"(now {PLAYER_STATES[current] if current is not None else 'unknown'})")
                self._state_changed.wait(remaining)
            return PLAYER_STATES[self._named["PLY_STATE"]]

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


def _text(value: Any) -> str:
    if isinstance(value, (bytes, bytearray)):
        value = value.decode("utf-8", errors="replace")
    return str(value).split("\x00", 1)[0]
