"""COMMAND_LONG / COMMAND_INT handling: the player commands and the standard service commands.

Every command gets a COMMAND_ACK, sent only to the peer that sent the command. A refused
player command also gets a STATUSTEXT (WARNING) ``HPG: <reason>`` just before the ack, to
that peer too, and carries the reason code in ``result_param2``. A retransmission
(``confirmation`` > 0) of the command just answered, from the same peer and ids, gets the same
ack again instead of running twice, so a lost ack cannot turn a START into "already running".
"""

from __future__ import annotations

import math
import zlib
from typing import Any, Protocol

from protocol.mavlink import mavlink
from protocol.player import AbortReason, Command, Reason, hash_prefix_words, table_path
from sim_bridge.autopilot.player import CommandRefused, Player
from sim_bridge.autopilot.table import TableLimits, TableRejected, parse_and_verify

__all__ = ["CommandHandler", "CommandTarget", "CMD_LOAD", "CMD_ARM", "CMD_START", "CMD_ABORT"]

CMD_LOAD = int(Command.VERIFY)
CMD_ARM = int(Command.ARM)
CMD_START = int(Command.START)
CMD_ABORT = int(Command.ABORT)
_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0 release
_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_FTP
                 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)


class _Ack(Exception):
    def __init__(self, result: int, reason: int = 0, text: str = "") -> None:
        super().__init__(text)
        self.result, self.reason, self.text = result, reason, text


class CommandTarget(Protocol):
    """What :class:`CommandHandler` needs of the vehicle (``VehicleCore`` provides it).

    Declared here so that the handler does not import the vehicle that owns it.
    """

    counters: Any  # collections.Counter of event names
    params: Any  # ParameterTable: ``params["HPG_..."]`` → float
    vfs: Any  # VirtualFilesystem: ``read(path) -> bytes``
    player: Player

    @property
    def requester(self) -> object: ...  # the peer whose message is being handled

    def send(self, msg: Any, *, to: object = None) -> None: ...
    def reply(self, msg: Any) -> None: ...  # to the requester only
    def status_text(self, text: str, *, severity: str = "info", reply: bool = False) -> None: ...
    def set_message_interval(self, message_id: int, interval_us: float) -> bool: ...
    def can_emit(self, message_id: int) -> bool: ...
    def emit(self, message_id: int) -> bool: ...
    def report_player(self) -> None: ...
    def envelope_reason(self) -> AbortReason: ...
    def abort(self, reason: AbortReason) -> bool: ...


class CommandHandler:
    """Executes commands against a vehicle (a :class:`CommandTarget`)."""

    def __init__(self, vehicle: CommandTarget) -> None:
        self.vehicle = vehicle
        self._last: tuple[tuple[object, int, int, int], Any] | None = None

    def autopilot_version(self) -> Any:
        """AUTOPILOT_VERSION: capabilities MAVLINK2 | FTP | PARAM_ENCODE_C_CAST | COMMAND_INT."""
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES, _VERSION, _VERSION, 0, 0, list(b"hapgs\0\0\0"), [0] * 8, [0] * 8, 0, 0,
            0x48415047, [0] * 18)

    def handle(self, msg: Any, params: tuple[float, ...]) -> None:
        """Execute one COMMAND_LONG/COMMAND_INT and send its COMMAND_ACK."""
        source = (self.vehicle.requester, msg.get_srcSystem(), msg.get_srcComponent(), msg.command)
        if getattr(msg, "confirmation", 0) > 0 and self._last is not None and self._last[0] == source:
            self.vehicle.counters["command_retries"] += 1
            self.vehicle.reply(self._last[1])
            return
        after: Any = None
        try:
            after = self._run(msg.command, params)
            result, reason = mavlink.MAV_RESULT_ACCEPTED, 0
        except _Ack as ack:
            result, reason = ack.result, ack.reason
            if ack.text:
                self.vehicle.status_text(ack.text, severity="warning", reply=True)
        except (ValueError, OverflowError) as exc:  # e.g. NaN where an integer parameter belongs
            self.vehicle.counters["command_bad_params"] += 1
            result, reason = mavlink.MAV_RESULT_DENIED, 0
            self.vehicle.status_text(f"command {msg.command} bad parameter: {exc}", severity="warning", reply=True)
        ack_msg = mavlink.MAVLink_command_ack_message(msg.command, result, 0, reason,
                                                      msg.get_srcSystem(), msg.get_srcComponent())
        self._last = (source, ack_msg)
        self.vehicle.reply(ack_msg)
        if after is not None:
            after()  # a requested message goes out after its ack (docs/protocol.md)

    def _run(self, command: int, p: tuple[float, ...]) -> Any:
        """Execute ``command``; may return a callable to run once the ack has been sent."""
        v = self.vehicle
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not v.set_message_interval(int(p[0]), p[1]):
                raise _Ack(mavlink.MAV_RESULT_DENIED, Reason.UNKNOWN_COMMAND)
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            message_id = int(p[0])
            if not v.can_emit(message_id):
                raise _Ack(mavlink.MAV_RESULT_DENIED, Reason.UNKNOWN_COMMAND)
            return lambda: v.emit(message_id)
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return lambda: v.reply(self.autopilot_version())
        elif command == CMD_LOAD:
            self._load(p)
        elif command in (CMD_ARM, CMD_START):
            try:
                if command == CMD_ARM:
                    v.player.arm(p[0] >= 0.5)
                else:
                    v.player.start(envelope_ok=v.envelope_reason() == AbortReason.NONE)
            except CommandRefused as exc:
                raise _Ack(mavlink.MAV_RESULT_DENIED, exc.reason, str(exc)) from exc
            finally:
                v.report_player()  # the new state goes out before the ack
        elif command == CMD_ABORT:
            was_active = v.abort(AbortReason.GROUND_COMMAND)
            code = int(p[0]) if math.isfinite(p[0]) else 0  # never let a bad p1 refuse an abort
            v.status_text(f"ground abort (code {code}){'' if was_active else ', nothing running'}",
                          severity="warning")
        else:
            raise _Ack(mavlink.MAV_RESULT_UNSUPPORTED, Reason.UNKNOWN_COMMAND)

    def _load(self, p: tuple[float, ...]) -> None:
        v = self.vehicle
        if v.player.state.name == "RUNNING":
            raise _Ack(mavlink.MAV_RESULT_DENIED, Reason.RUNNING, "a manoeuvre is running")
        slot = int(p[6])
        path = table_path(slot)
        try:
            try:
                data = v.vfs.read(path)
            except OSError:
                raise TableRejected(Reason.NO_FILE, f"no table at {path}") from None
            claimed_crc = ((int(p[0]) & 0xFFFF) << 16) | (int(p[1]) & 0xFFFF)
            actual_crc = zlib.crc32(data) & 0xFFFFFFFF  # LOAD carries zlib.crc32 (docs/protocol.md)
            limits = TableLimits(v.params["HPG_LOOP_HZ"], v.params["HPG_RATE_LIM"], v.params["HPG_LIM_STAB"],
                                 v.params["HPG_LIM_AIL"], v.params["HPG_LIM_RUD"], int(v.params["HPG_TBL_MAXB"]))
            if len(data) > limits.max_bytes:
                raise TableRejected(Reason.TOO_LARGE, f"table {len(data)} B > HPG_TBL_MAXB {limits.max_bytes} B")
            if claimed_crc != actual_crc:
                raise TableRejected(Reason.CRC_MISMATCH, f"crc 0x{actual_crc:08x} != sent 0x{claimed_crc:08x}")
            table = parse_and_verify(data, limits)
            claimed_prefix = tuple(int(x) & 0xFFFF for x in p[2:6])
            if hash_prefix_words(table.content_hash) != claimed_prefix:
                raise TableRejected(Reason.CONTENT_HASH_MISMATCH,
                                    f"content hash {table.content_hash[7:23]} not the approved one")
        except TableRejected as exc:
            v.player.reject()
            v.report_player()
            raise _Ack(mavlink.MAV_RESULT_DENIED, exc.reason, str(exc)) from exc
        v.player.load(table, actual_crc)
        v.report_player()
