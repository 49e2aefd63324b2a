"""The vehicle core: a state machine over MAVLink bytes, driven by simulated time.

:class:`VehicleCore` consumes received bytes (:meth:`VehicleCore.receive`), advances one
control-loop period per :meth:`VehicleCore.step`, and collects the frames to send
(:meth:`VehicleCore.take_output`). It never touches a socket or a clock: the transports and
the runner (``sim_bridge.autopilot.runner``) do, so the same code runs in real time and in
lockstep. Bad input is counted in :attr:`VehicleCore.counters` and skipped, never raised.

Who gets what: telemetry, player state and events go to every peer; an answer meant for one
peer (COMMAND_ACK and a refusal's STATUSTEXT, FTP replies, PARAM_VALUE answering a request,
TIMESYNC answers, a message sent on REQUEST_MESSAGE) goes only to the peer whose request it
answers (:meth:`VehicleCore.reply`). The echo of a PARAM_SET goes to everybody, as ArduPilot
does, so every ground station sees the new value.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, NamedTuple

from protocol.ftp import FtpPayload
from protocol.mavlink import VEHICLE_COMPONENT_ID, VEHICLE_SYSTEM_ID, mavlink, new_codec
from protocol.player import CHANNEL_MAP_PATH, AbortReason, PlayerState
from protocol.signing import BAD_SIGNATURE, OK, UNSIGNED, UNSIGNED_ALLOWED, MessageSigning
from sim_bridge.api import AircraftState, Simulator, SurfaceCommand
from sim_bridge.autopilot.commands import CommandHandler
from sim_bridge.autopilot.framing import pack_frame
from sim_bridge.autopilot.ftp_server import FtpServer
from sim_bridge.autopilot.messages import TelemetryBuilder, channel_map_json
from sim_bridge.autopilot.params import ParameterError, ParameterTable
from sim_bridge.autopilot.player import Player
from sim_bridge.autopilot.vfs import VirtualFilesystem

__all__ = ["VehicleCore", "Outgoing", "DEFAULT_RATES_HZ"]

log = logging.getLogger(__name__)


#: Default stream rates (Hz) of docs/protocol.md, by message id.
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 100.0,
    mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE: 20.0,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 50.0,
    mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: 100.0,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT: 10.0,
}
_MAX_PEERS = 64  # per-sender parsers kept (UDP peers are bounded far below by the transport)
_REFUSAL_COUNTER = {UNSIGNED: "rx_unsigned_refused", BAD_SIGNATURE: "rx_bad_signature",
                    "replay": "rx_signature_replay", "stale": "rx_signature_replay"}
_MAGICS = (0xFD, 0xFE)  # MAVLink 2, MAVLink 1 (refused unless allowed, but counted as such)
_STATUS_SEVERITY = {"info": mavlink.MAV_SEVERITY_INFO, "warning": mavlink.MAV_SEVERITY_WARNING}


class Outgoing(NamedTuple):
    """One frame to send: to ``peer`` only, or to every peer when ``peer`` is ``None``."""

    peer: object
    frame: bytes


def _rx_error_kind(reason: str) -> str:
    text = reason.lower()
    if "prefix" in text:
        return "rx_garbage"
    if "crc" in text:
        return "rx_bad_crc"
    return "rx_bad_frame"


class VehicleCore:
    """MAVLink autopilot emulator around a :class:`~sim_bridge.api.Simulator`.

    Parameters
    ----------
    sim : Simulator
        The aircraft; reset on construction. Its ``dt_s`` is the control-loop period.
    recovery : callable, optional
        ``recovery(state) -> SurfaceCommand`` used in HOLD; default: ``sim_bridge.model.RecoveryController``.
    link_clock_s : callable, optional
        Clock (seconds) for the GCS-heartbeat timeout; default: simulated time. The real-time
        runner passes a wall clock so ``--speedup`` does not shorten the timeout.
    system_id, component_id : int
        Our MAVLink ids.
    allow_mavlink1 : bool
        Act on MAVLink 1 frames too. By default they are refused and counted
        (``rx_mavlink1``): the contract is MAVLink 2 only (docs/protocol.md).
    signing_key : bytes, optional
        A MAVLink 2 signing key the vehicle already holds (ArduPilot keeps its key in storage);
        SETUP_SIGNING sets, replaces or (all zeros) removes it at run time. While a key is set,
        everything the vehicle sends is signed and every frame that is not signed with the key
        (but RADIO_STATUS) is refused and counted: ``rx_unsigned_refused``,
        ``rx_bad_signature``, ``rx_signature_replay``.
    signing_clock_ns : callable
        UTC nanoseconds for signing timestamps (default ``time.time_ns``).

    Attributes
    ----------
    counters : collections.Counter
        ``rx_frames``, ``rx_garbage``, ``rx_bad_crc``, ``rx_bad_frame``, ``rx_unknown_id``,
        ``rx_other_target``, ``rx_peer_refused`` (valid frames from a sender the peer table
        had no room for), ``rx_mavlink1`` (MAVLink 1 frames refused), ``tx_frames``,
        ``gcs_heartbeats``.
    """

    def __init__(self, sim: Simulator, *, recovery: Callable[[AircraftState], SurfaceCommand] | None = None,
                 link_clock_s: Callable[[], float] | None = None, system_id: int = VEHICLE_SYSTEM_ID,
                 component_id: int = VEHICLE_COMPONENT_ID, allow_mavlink1: bool = False,
                 signing_key: bytes | None = None, signing_clock_ns: Callable[[], int] | None = None) -> None:
        self.sim = sim
        self.dt_s = float(sim.dt_s)
        self.system_id, self.component_id = system_id, component_id
        self.allow_mavlink1 = allow_mavlink1
        self._signing_clock_ns = signing_clock_ns or time.time_ns
        self.signing: MessageSigning | None = None
        if signing_key is not None:
            self.signing = MessageSigning(signing_key, clock_ns=self._signing_clock_ns)
        self.aircraft = sim.reset()
        self.params = ParameterTable()
        self.vfs = VirtualFilesystem()
        self.vfs.mkdir("/hapgs")
        arrays = list(sim.channel_map())
        self.vfs.write_file(CHANNEL_MAP_PATH, json.dumps(channel_map_json(arrays), indent=1).encode(), protected=True)
        self.ftp = FtpServer(self.vfs)
        self.builder = TelemetryBuilder(arrays)
        self.recovery = recovery or _default_recovery(sim)
        self.player = Player(self._recovery_command, dt_s=self.dt_s, on_hold=self._enter_hold)
        self.commands = CommandHandler(self)
        self.counters: Counter[str] = Counter()
        self.tick = 0
        self.command = SurfaceCommand()
        self._link_clock = link_clock_s or (lambda: self.aircraft.t_s)
        self._last_gcs_heartbeat_s: float | None = None
        self._codec = new_codec(system_id, component_id)
        self._parsers: dict[object, Any] = {}
        self._scratch = new_codec(system_id, component_id)  # for datagrams of senders not yet peers
        self._out: list[Outgoing] = []
        self._requester: object = None  # the peer whose message is being handled
        self._interval_us: dict[int, int] = {k: int(round(1e6 / v)) for k, v in DEFAULT_RATES_HZ.items()}
        self._next_due_us: dict[int, int] = dict.fromkeys(self._interval_us, 0)
        self._last_player_report: tuple[int, int] | None = None

    def _recovery_command(self, state: AircraftState) -> SurfaceCommand:
        if hasattr(self.recovery, "v_ref_m_s"):
            self.recovery.v_ref_m_s = self.params["HPG_TRIM_V"]
        return self.recovery(state)

    def _enter_hold(self) -> None:
        reset = getattr(self.recovery, "reset", None)
        if callable(reset):
            reset()  # hold the altitude where HOLD begins, not where the manoeuvre began

    # -- time -----------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulated vehicle time since boot, seconds."""
        return self.tick * self.dt_s

    # -- output ---------------------------------------------------------------------------
    def send(self, msg: Any, *, to: object = None) -> None:
        """Pack ``msg`` with our ids and queue it for the transports (``to``: one peer only)."""
        frame = pack_frame(msg, self._codec)
        self._codec.seq = (self._codec.seq + 1) % 256
        if self.signing is not None:
            frame = self.signing.sign(frame)
        self._out.append(Outgoing(to, frame))
        self.counters["tx_frames"] += 1

    @property
    def requester(self) -> object:
        """The peer whose message is being handled now (``None`` outside a handler)."""
        return self._requester

    def reply(self, msg: Any) -> None:
        """Send ``msg`` to the peer whose request is being handled only (everybody outside a handler)."""
        self.send(msg, to=self._requester)

    def take_output(self) -> list[Outgoing]:
        """Frames queued since the last call, each an :class:`Outgoing` (one MAVLink frame)."""
        out, self._out = self._out, []
        return out

    def status_text(self, text: str, *, severity: str = "info", reply: bool = False) -> None:
        """Send STATUSTEXT ``HPG: <text>`` (≤ 50 chars; longer texts are cut).

        ``reply``: only to the requester (a refusal is an answer, not news for everybody).
        """
        line = f"HPG: {text}"
        log.info(line) if severity == "info" else log.warning(line)
        msg = mavlink.MAVLink_statustext_message(_STATUS_SEVERITY[severity], line[:50].encode("utf-8", "replace"))
        self.send(msg, to=self._requester if reply else None)

    # -- input ----------------------------------------------------------------------------
    def receive(self, data: bytes, *, peer: object = None, admit: Callable[[object], bool] | None = None) -> None:
        """Consume bytes that arrived from ``peer`` (one parser per peer keeps streams apart).

        ``admit`` (UDP): called with ``peer`` for every datagram that holds valid MAVLink,
        before anything in it is acted on; when it refuses (the peer table is full), the
        datagram is dropped (``rx_peer_refused``). A sender that is not a peer yet is parsed
        datagram by datagram with a shared parser, and a datagram from it that does not start
        like a frame is garbage at once: strangers cost no per-sender state and little time.
        """
        parser = self._parsers.get(peer)
        stranger = parser is None and admit is not None
        if stranger:
            if not data or data[0] not in _MAGICS:
                self.counters["rx_garbage"] += 1
                return
            parser = self._scratch
            _reset_parser(parser)
        elif parser is None:
            parser = self._new_parser(peer)
        try:
            messages = parser.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - a parser bug must not take the vehicle down
            self.counters["rx_bad_frame"] += 1
            log.warning("MAVLink parse failure from %s: %s", peer, exc)
            _reset_parser(parser)
            return
        valid = [m for m in messages if self._valid(m)]
        if admit is not None and valid:
            if not admit(peer):
                self.counters["rx_peer_refused"] += len(valid)
                return
            if stranger:
                self._new_parser(peer)
        self._requester = peer
        try:
            for msg in valid:
                self._dispatch(msg)
        finally:
            self._requester = None

    def forget_peer(self, peer: object) -> None:
        """``peer`` has gone (expired, replaced, disconnected): drop what we kept for it."""
        self._parsers.pop(peer, None)
        self.ftp.forget(peer)

    def _new_parser(self, peer: object) -> Any:
        if len(self._parsers) >= _MAX_PEERS:
            self._parsers.pop(next(iter(self._parsers)))  # forget the oldest stream
        parser = self._parsers[peer] = new_codec(self.system_id, self.component_id)
        return parser

    def _valid(self, msg: Any) -> bool:
        """Count a bad frame and return False; True for a frame worth acting on."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters[_rx_error_kind(str(getattr(msg, "reason", "")))] += 1
            return False
        if kind.startswith("UNKNOWN_"):
            self.counters["rx_unknown_id"] += 1
            return False
        if msg._msgbuf[0] == 0xFE and not self.allow_mavlink1:
            self.counters["rx_mavlink1"] += 1  # the contract is MAVLink 2 only
            return False
        signing = self.signing
        if signing is not None:
            verdict = signing.check(msg._msgbuf)
            if verdict != OK and not (verdict == UNSIGNED and msg.get_msgId() in UNSIGNED_ALLOWED):
                self.counters[_REFUSAL_COUNTER[verdict]] += 1
                return False
        return True

    def _dispatch(self, msg: Any) -> None:
        kind = msg.get_type()
        self.counters["rx_frames"] += 1
        if msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == self.component_id:
            return  # our own echo
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if target_system not in (0, self.system_id) or target_component not in (0, self.component_id):
            self.counters["rx_other_target"] += 1
            return
        handler = self._handlers.get(kind)
        if handler is None:
            self.counters["rx_ignored"] += 1
            return
        try:
            handler(self, msg)
        except Exception:  # noqa: BLE001 - count and continue: bad input never crashes the vehicle
            self.counters["rx_handler_error"] += 1
            log.exception("handling %s failed", kind)

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.type == mavlink.MAV_TYPE_GCS:
            self.counters["gcs_heartbeats"] += 1
            self._last_gcs_heartbeat_s = self._link_clock()

    def _on_ftp(self, msg: Any) -> None:
        try:
            request = FtpPayload.unpack(msg.payload)
        except ValueError:
            self.counters["rx_bad_frame"] += 1
            return
        sender = (self._requester, msg.get_srcSystem(), msg.get_srcComponent())
        for reply in self.ftp.handle(request, client=sender, peer=self._requester):
            self.reply(mavlink.MAVLink_file_transfer_protocol_message(
                0, msg.get_srcSystem(), msg.get_srcComponent(), reply.pack()))

    def _on_setup_signing(self, msg: Any) -> None:
        """SETUP_SIGNING, as ArduPilot handles it: the new key at once (all zeros: signing off).

        Once a key is set, only a frame signed with it gets here (unsigned ones were refused),
        so nobody without the key can replace or remove it.
        """
        key = bytes(int(b) & 0xFF for b in msg.secret_key)
        if not any(key) and msg.initial_timestamp == 0:
            self.signing = None
            self.counters["signing_removed"] += 1
            self.status_text("signing off")
            return
        self.signing = MessageSigning(key, clock_ns=self._signing_clock_ns, initial_timestamp=int(msg.initial_timestamp))
        self.counters["signing_setups"] += 1
        log.info("MAVLink 2 signing on (key %s)", self.signing.fingerprint)
        self.status_text(f"signing on, key {self.signing.fingerprint[7:19]}")

    def _on_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:
            # tc1 == 0 is what marks a request: at boot (clock 0) answer with 1 ns, not with 0
            self.reply(mavlink.MAVLink_timesync_message(max(1, int(self.t_s * 1e9)), msg.ts1))

    def _param_value(self, name: str, *, reply: bool) -> None:
        msg = mavlink.MAVLink_param_value_message(
            name.encode("ascii"), self.params[name], mavlink.MAV_PARAM_TYPE_REAL32, len(self.params),
            self.params.index(name))
        self.send(msg, to=self._requester if reply else None)

    def _on_param_request_list(self, msg: Any) -> None:
        for name in self.params:
            self._param_value(name, reply=True)

    def _on_param_request_read(self, msg: Any) -> None:
        try:
            name = self.params.name_at(msg.param_index) if msg.param_index >= 0 else self.params.spec(msg.param_id).name
        except (IndexError, ParameterError) as exc:
            self.status_text(f"param read refused: {exc}", severity="warning", reply=True)
            return
        self._param_value(name, reply=True)

    def _on_param_set(self, msg: Any) -> None:
        name = str(msg.param_id)
        try:
            self.params.set(name, float(msg.param_value))
        except ParameterError as exc:
            self.status_text(str(exc), severity="warning", reply=True)
            if name not in self.params:
                return
            self._param_value(name, reply=True)  # refused: the unchanged value, for the one who asked
            return
        self._param_value(name, reply=False)  # changed: everybody sees the new value

    def _on_command_long(self, msg: Any) -> None:
        self.commands.handle(msg, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7))

    def _on_command_int(self, msg: Any) -> None:
        self.commands.handle(msg, (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z))

    _handlers: dict[str, Callable[["VehicleCore", Any], None]] = {
        "HEARTBEAT": _on_heartbeat,
        "FILE_TRANSFER_PROTOCOL": _on_ftp,
        "TIMESYNC": _on_timesync,
        "SETUP_SIGNING": _on_setup_signing,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
    }

    # -- streams --------------------------------------------------------------------------
    def set_message_interval(self, message_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 disables, 0 restores the default; False if unknown."""
        if message_id not in DEFAULT_RATES_HZ:
            return False
        if interval_us < 0:
            self._interval_us[message_id] = -1
        elif interval_us == 0:
            self._interval_us[message_id] = int(round(1e6 / DEFAULT_RATES_HZ[message_id]))
        else:
            self._interval_us[message_id] = max(int(interval_us), int(round(self.dt_s * 1e6)))
        self._next_due_us[message_id] = int(round(self.t_s * 1e6))
        return True

    def message_interval_us(self, message_id: int) -> int:
        """Current interval of a stream, µs (-1 disabled)."""
        return self._interval_us.get(message_id, -1)

    def can_emit(self, message_id: int) -> bool:
        """True if REQUEST_MESSAGE can be served for ``message_id``."""
        return message_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION or message_id in DEFAULT_RATES_HZ

    def emit(self, message_id: int) -> bool:
        """Send one instance of ``message_id`` now to the requester (REQUEST_MESSAGE); False if not available."""
        if message_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.reply(self.commands.autopilot_version())
            return True
        if message_id not in DEFAULT_RATES_HZ:
            return False
        self._emit_stream(message_id, self.sim.sensors(), to=self._requester)
        return True

    def _emit_stream(self, message_id: int, sensors: Any, *, to: object = None) -> None:
        s, b = self.aircraft, self.builder
        send = self.send
        if message_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            send(self.heartbeat(), to=to)
        elif message_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            bad = sum(self.counters[k] for k in ("rx_garbage", "rx_bad_crc", "rx_bad_frame", "rx_unknown_id"))
            send(b.sys_status(bad), to=to)
        elif message_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            send(b.attitude(s, sensors), to=to)
        elif message_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            send(b.global_position(s), to=to)
        elif message_id == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            send(b.vfr_hud(s, sensors), to=to)
        elif message_id == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU:
            send(b.highres_imu(s, sensors), to=to)
        elif message_id == mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE:
            send(b.scaled_pressure(s, sensors), to=to)
        elif message_id == mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            send(b.servo_output(s, self.surface_limits_deg()), to=to)
        elif message_id == mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY:
            for msg in b.debug_arrays(s, sensors, self.command):
                send(msg, to=to)
        elif message_id == mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT:
            self._player_report(to=to)

    def heartbeat(self) -> Any:
        """Our HEARTBEAT (fixed wing, custom_mode = flight mode)."""
        base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, base,
                                                 int(self.player.mode), mavlink.MAV_STATE_ACTIVE, 3)

    def _player_report(self, *, to: object = None) -> None:
        p, s, b = self.player, self.aircraft, self.builder
        for name, value in (("PLY_STATE", int(p.state)), ("PLY_IDX", p.index), ("PLY_CRC", p.table_crc),
                            ("PLY_ABRT", int(p.abort_reason))):
            self.send(b.named_int(s, name, value), to=to)
        if to is None:
            self._last_player_report = (int(p.state), int(p.mode))

    def surface_limits_deg(self) -> tuple[float, float, float]:
        """Position limits about trim (stabiliser, aileron, rudder), degrees."""
        return self.params["HPG_LIM_STAB"], self.params["HPG_LIM_AIL"], self.params["HPG_LIM_RUD"]

    # -- control loop ---------------------------------------------------------------------
    def envelope_reason(self) -> AbortReason:
        """NEAR_VS / NEAR_VNE when V_TAS is within HPG_OUT_MARG of V_S / V_NE, else NONE."""
        v, margin = self.aircraft.v_tas_m_s, self.params["HPG_OUT_MARG"]
        if v <= self.params["HPG_VS"] + margin:
            return AbortReason.NEAR_VS
        if v >= self.params["HPG_VNE"] - margin:
            return AbortReason.NEAR_VNE
        return AbortReason.NONE

    @property
    def last_gcs_heartbeat_s(self) -> float | None:
        """Link-clock time of the last GCS HEARTBEAT heard (None: never), seconds."""
        return self._last_gcs_heartbeat_s

    def gcs_lost(self) -> bool:
        """True when a GCS heartbeat was heard once and none for longer than HPG_GCS_TMO."""
        last = self._last_gcs_heartbeat_s
        return last is not None and self._link_clock() - last > self.params["HPG_GCS_TMO"]

    def abort(self, reason: AbortReason) -> bool:
        """Abort (ground command or onboard safety); reports the change at once."""
        aborted = self.player.abort(reason)
        self.report_player()
        return aborted

    def step(self) -> AircraftState:
        """Run one control-loop period: safety, player, model step, due telemetry."""
        if self.player.state in (PlayerState.RUNNING, PlayerState.ARMED):
            if self.gcs_lost():
                self.abort(AbortReason.GCS_HEARTBEAT_LOST)
                self.status_text("abort: GCS heartbeat lost", severity="warning")
            elif self.player.state == PlayerState.RUNNING and (reason := self.envelope_reason()) != AbortReason.NONE:
                self.abort(reason)
                self.status_text(f"abort: V_TAS {self.aircraft.v_tas_m_s:.2f} m/s {reason.name}", severity="warning")
        self.command = self.player.tick(self.aircraft, rate_limit_deg_s=self.params["HPG_RATE_LIM"],
                                       free_response_s=self.params["HPG_FREE_S"])
        self.aircraft = self.sim.step(self.command)
        self.tick += 1
        self.report_player()
        self._telemetry()
        return self.aircraft

    def report_player(self) -> None:
        """Send STATUSTEXT for each player transition and the PLY_* values if anything changed."""
        texts = self.player.pop_transitions()
        for text in texts:
            self.status_text(text)
        if texts or self._last_player_report not in (None, (int(self.player.state), int(self.player.mode))):
            self._player_report()

    def _telemetry(self) -> None:
        now_us = int(round(self.t_s * 1e6))
        sensors = None
        for message_id, interval in self._interval_us.items():
            if interval < 0 or now_us < self._next_due_us[message_id]:
                continue
            due = self._next_due_us[message_id] + interval
            self._next_due_us[message_id] = due if due > now_us else now_us + interval
            if sensors is None:
                sensors = self.sim.sensors()
            self._emit_stream(message_id, sensors)


def _reset_parser(codec: Any) -> None:
    codec.buf, codec.buf_index = bytearray(), 0
    codec.expected_length = mavlink.HEADER_LEN_V1 + 2
    codec.have_prefix_error = False


def _default_recovery(sim: Simulator) -> Any:
    from sim_bridge.model import RecoveryController  # noqa: PLC0415 - keeps the core importable without numpy models

    return RecoveryController(dt_s=sim.dt_s)
