"""The safety core: the vehicle link and everything that must never wait, in one object.

:class:`SafetyCore` owns, in the safety process (:mod:`groundstation.safety.child`):

- the MAVLink link (``telemetry.link.open_link``, its receive threads and the GCS heartbeat),
- the vehicle identity (:class:`~groundstation.vehicle.identity.VehicleIdentity`): vehicle
  state comes only from the vehicle's (system, component); foreign senders are counted and
  reported, never acted on,
- the command client with its abort sender (resent until acked),
- the envelope monitor, whose abort leaves from the receive thread,
- the player-state tracking, and
- the flight recorder (:class:`~telemetry.recording.process.RecorderProcess`, a child of this
  process) attached to the raw link, so it gets every frame received and sent.

Everything it has to tell the service goes through ``emit(record)`` (records of
:mod:`groundstation.safety.wire`), which must queue and return at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable

from protocol.mavlink import mavlink
from protocol.player import PLAYER_STATES

from ..envelope import EnvelopeMonitor, EnvelopeRules
from ..vehicle import CommandRefused, LinkLost, VehicleClient, VehicleError, failed_checks, prestart_checks
from ..vehicle.identity import ForeignSender, VehicleIdentity, VehicleOnlyLink
from .config import SafetyConfig

__all__ = ["SafetyCore", "CommandFailed", "REFUSAL_CHECKS", "ABORT_NAMES"]

log = logging.getLogger(__name__)

#: Names of the verify refusals (docs/protocol.md reason codes), used as ``check`` in errors.
REFUSAL_CHECKS = {1: "table_missing", 2: "crc32", 3: "content_hash", 4: "table_format", 5: "rate_limit",
                  6: "position_limit", 7: "table_size", 8: "player_state", 9: "manoeuvre_running",
                  10: "not_verified", 11: "vehicle_envelope", 12: "unknown_command"}
#: Player abort codes (``PLY_ABRT``) as the run's reason says them.
ABORT_NAMES = {0: None, 20: "ground command", 21: "GCS heartbeat lost", 22: "near V_S", 23: "near V_NE"}
_TERMINAL = ("COMPLETED", "ABORTED", "FAILED")


class CommandFailed(RuntimeError):
    """A vehicle step was refused or not answered; ``check`` names what failed."""

    def __init__(self, message: str, *, check: str) -> None:
        super().__init__(message)
        self.check = check


class SafetyCore:
    """The vehicle-facing safety path of the ground station (see the module docstring).

    Parameters
    ----------
    config : SafetyConfig
        Connection, identity, rules, abort timing.
    emit : callable(tuple)
        Queues one event record for the service; called from any thread, must not block.
    link : MessageLink, optional
        An open link to use instead of ``open_link(config.connection, ...)`` (tests).
    """

    def __init__(self, config: SafetyConfig, emit: Callable[[tuple[Any, ...]], None], *, link: Any = None) -> None:
        self.config = config
        self._emit = emit
        self.rules = EnvelopeRules.from_dict(config.rules)
        from .aircraft import load_aircraft

        self.aircraft = load_aircraft(config.aircraft, config.aircraft_hash)  # before the link: a bad one opens nothing
        sources = None if self.aircraft is None else self.aircraft.sources
        if link is None:
            from telemetry.link import open_link

            options = dict(config.link_options)
            if config.signing_key_file is not None:
                from protocol.signing import load_key_file

                options["signing_key"] = load_key_file(config.signing_key_file)
            link = open_link(config.connection, heartbeat=True, **options)
        self.link = link
        self._rejected_seen: set[tuple[tuple[int, int], str]] = set()
        if hasattr(link, "subscribe_rejected"):
            link.subscribe_rejected(self._on_signature_rejected)
        # a heartbeat can pin the vehicle before the client below exists (a TCP autopilot speaks the
        # moment the link opens: seen on ArduPlane); such a pin is finished at the end of __init__
        self._built = False
        self._early_pin: tuple[int, int] | None = None
        self._pin_lock = threading.Lock()
        self.identity = VehicleIdentity(config.system_id, config.component_id, on_pinned=self._on_pinned,
                                        on_foreign=self._on_foreign)
        self._unsubscribe_identity = self.identity.attach(link)  # the first subscriber: sorts every message
        self.vehicle = VehicleOnlyLink(link, self.identity)
        system_id, component_id = self.identity.target()
        self._actor = "system"  # who caused the vehicle traffic now being audited
        self.client = VehicleClient(self.vehicle, target_system=system_id, target_component=component_id,
                                    audit=self._vehicle_audit, abort_resend_s=config.abort_resend_s,
                                    command_timeout_s=config.command_timeout_s, sources=sources)
        self.monitor = EnvelopeMonitor(self.vehicle, self.rules, on_abort=self._on_envelope_abort,
                                       on_alert=self._on_alert, target_system=None, sources=sources)
        # an autopilot with standard messages only: the profile's map, nothing to download
        self.channel_map: Any = None if self.aircraft is None else self.aircraft.channel_map
        self._reads_channel_map = config.read_channel_map and (self.aircraft is None
                                                               or self.aircraft.reads_channel_map)
        self.message_rates: dict[str, bool] = {}
        self.forwarder: Any = None
        self.forward_thread_ids: set[int | None] = set()
        if config.forward:
            from protocol.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID
            from telemetry.link import Forwarder

            options = dict(config.link_options)
            own = (int(options.get("source_system", GCS_SYSTEM_ID)), int(options.get("source_component", GCS_COMPONENT_ID)))
            before = {t.ident for t in threading.enumerate()}
            try:
                self.forwarder = Forwarder(link, list(config.forward), own_ids=own)
            except BaseException:
                link.close()
                raise
            # the other ground stations' links: not the vehicle's receive path, never real time
            self.forward_thread_ids = {t.native_id for t in threading.enumerate() if t.ident not in before}
        self._ftp_lock = threading.Lock()
        self._recorder: Any = None
        self._recorder_lock = threading.Lock()
        self._arrays: dict[int, tuple[float, ...]] = {}
        self._player_state: int | None = None
        self._pending_player: tuple[int, float] | None = None  # a state edge waiting for its PLY_ABRT
        self._player_lock = threading.Lock()
        self._loaded_manoeuvre_id: str | None = None
        self._abort_seq = 0
        # an abort's outcome (the player's terminal edge, the abort command's report) is waited
        # for, bounded, before a recording is closed: a flight closed right after an abort
        # would otherwise lose the vehicle's answer to it
        self._outcome = threading.Condition(threading.RLock())  # _player_edge may run inside its wait
        self._abort_answered_seq = 0  # _abort_seq when the player last reported a terminal edge
        self._abort_reports_open = 0
        self._closed = False
        self._closing = threading.Event()
        self._unsubscribe_named = self.vehicle.subscribe(self._on_named, types=("NAMED_VALUE_INT", "DEBUG_FLOAT_ARRAY"))
        with self._pin_lock:
            self._built = True
            early, self._early_pin = self._early_pin, None
        if early is not None:
            self._on_pinned(*early)
        elif config.system_id is not None and config.component_id is not None:
            self._vehicle_known()  # a configured identity is known from the start

    # -- aborts ---------------------------------------------------------------------------
    def abort(self, abort_id: int, actor: str, reason_code: int = 20) -> None:
        """Send ABORT now (the first packet leaves on this thread), then report sent and done."""
        self._actor = actor
        handle = self.client.send_abort(reason_code=reason_code, timeout_s=self.config.abort_timeout_s)
        self._abort_seq += 1
        self.monitor.disarm()
        self._emit(("abort_sent", abort_id, handle.first_send_ns))
        with self._outcome:
            self._abort_reports_open += 1
        threading.Thread(target=self._report_abort, args=(abort_id, handle, actor), name="abort-report",
                         daemon=True).start()

    def _report_abort(self, abort_id: int, handle: Any, actor: str) -> None:
        acked = handle.wait(self.config.abort_timeout_s + 1.0)
        latency = handle.ack_latency_s
        # recorded before the service hears of it (as _player_edge does): the service's next step
        # may be closing the flight, and with it the recording
        self._event("warning", "manoeuvre.abort", "abort command", actor=actor, acked=acked, sends=handle.sends,
                    manoeuvre_id=self._loaded_manoeuvre_id)
        with self._outcome:
            self._abort_reports_open -= 1
            self._outcome.notify_all()
        self._emit(("abort_done", abort_id, acked, handle.sends, None if latency is None else latency * 1e3))

    def _on_envelope_abort(self, status: Any) -> None:
        # receive thread: the abort leaves first, the report follows
        decided_ns = time.time_ns()
        self._actor = "envelope"
        self.client.send_abort(reason_code=20, timeout_s=self.config.abort_timeout_s)
        self._abort_seq += 1
        data = _clean(status.to_dict())
        data["t_ns"] = decided_ns
        trigger = self.monitor.abort_trigger  # the packet decided on (None: a telemetry/heartbeat timeout)
        if trigger is not None:
            data["trigger"] = {"type": trigger.msg.get_type(), "recv_ns": trigger.recv_time_ns,
                               "vehicle_time_ns": trigger.vehicle_time_ns}
        # recorded before the service hears of it: it marks the run aborted at once, and a flight
        # closed right after stops the recording (seen: the envelope.abort event missing from it)
        self._event("error", "envelope.abort", status.abort_reason or "envelope",
                    **{f"margin_{k}": float(v) for k, v in status.margins.items() if isinstance(v, (int, float))})
        self._emit(("envelope_abort", data))

    # -- commands (the command thread of the safety process) ----------------------------------
    def upload(self, table: bytes, content_hash: str, actor: str) -> dict[str, Any]:
        """Upload over MAVLink FTP, compare CRCs, then LOAD/VERIFY unless an abort came in meanwhile."""
        self._actor = actor
        seq = self._abort_seq
        self._ensure_channel_map()
        try:
            with self._ftp_lock:
                report = self.client.upload_table(bytes(table))
        except LinkLost as exc:
            raise CommandFailed(str(exc), check="link") from exc
        except (VehicleError, ValueError) as exc:
            raise CommandFailed(str(exc), check="upload") from exc
        if report.content_hash != content_hash:
            raise CommandFailed(f"table header content hash {report.content_hash} is not the approved {content_hash}",
                                check="content_hash")
        if not report.verified:
            raise CommandFailed(f"CRC32 mismatch: sent 0x{report.crc32:08x}, vehicle has 0x{report.remote_crc32:08x}",
                                check="crc32")
        if self._abort_seq != seq:
            raise CommandFailed("run aborted during the upload; not verified", check="aborted")
        try:
            self.client.verify(report)
        except CommandRefused as exc:
            raise CommandFailed(exc.reason, check=REFUSAL_CHECKS.get(exc.reason_code, "verify")) from exc
        except LinkLost as exc:
            raise CommandFailed(str(exc), check="link") from exc
        except VehicleError as exc:
            raise CommandFailed(str(exc), check="verify") from exc
        self._loaded_manoeuvre_id = report.manoeuvre_id
        self._event("info", "upload.done", f"verified {report.manoeuvre_id}", remote_path=report.remote_path,
                    crc32=report.crc32, content_hash=report.content_hash)
        return {"remote_path": report.remote_path, "bytes": report.size_bytes, "crc32": f"0x{report.crc32:08x}",
                "remote_crc32": f"0x{report.remote_crc32:08x}", "crc_verified": bool(report.verified),
                "crc_algorithm": report.crc_algorithm, "table_sha256": report.table_sha256,
                "content_hash": report.content_hash, "manoeuvre_id": report.manoeuvre_id,
                "duration_s": report.duration_s}

    def _command(self, name: str, call: Callable[[], Any]) -> None:
        try:
            call()
        except CommandRefused as exc:
            raise CommandFailed(exc.reason, check=REFUSAL_CHECKS.get(exc.reason_code, name)) from exc
        except LinkLost as exc:
            raise CommandFailed(str(exc), check="link") from exc

    def arm(self, actor: str) -> None:
        """ARM the player (VERIFIED → ARMED)."""
        self._actor = actor
        self._command("arm", self.client.arm)

    def start(self, actor: str) -> None:
        """Arm the envelope watch, then START the player (ARMED → RUNNING)."""
        self._actor = actor
        self.monitor.arm()  # watch from the first sample on
        try:
            self._command("start", self.client.start)
        except CommandFailed:
            self.monitor.disarm()
            raise
        self._event("info", "manoeuvre.start", "start acknowledged", actor=actor,
                    manoeuvre_id=self._loaded_manoeuvre_id)

    def arm_watch(self) -> None:
        """Arm the envelope watch (aborts on the next violation) without a player command."""
        self.monitor.arm()

    def disarm_watch(self) -> None:
        """Disarm the envelope watch (alerts continue)."""
        self.monitor.disarm()

    def prestart(self) -> list[dict[str, str]]:
        """Failed vehicle pre-start checks, each ``{"check", "detail"}``; empty when all pass."""
        status = self.monitor.latest()
        active = list(status.alerts) if status is not None else []
        aircraft = self.aircraft
        results = prestart_checks(self.client.snapshot(), self.rules, active_alerts=active,
                                  start_modes=None if aircraft is None else aircraft.start_modes,
                                  mode_names=None if aircraft is None else aircraft.mode_names)
        return [{"check": r.name, "detail": r.detail} for r in failed_checks(results)]

    def set_param(self, name: str, value: float, timeout_s: float = 1.0, tries: int = 3) -> bool:
        """PARAM_SET ``name`` = ``value`` on the vehicle; True once a PARAM_VALUE confirms it."""
        target = self.identity.target()
        for _ in range(tries):
            since = time.time_ns()
            self.link.send(mavlink.MAVLink_param_set_message(target[0], target[1], name.encode(), float(value),
                                                             mavlink.MAV_PARAM_TYPE_REAL32))
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                last = self.vehicle.last("PARAM_VALUE")
                if last is not None and last.recv_time_ns >= since and last.msg.param_id == name \
                        and abs(last.msg.param_value - value) < 1e-6:
                    return True
                time.sleep(0.01)
        return False

    # -- recording ------------------------------------------------------------------------
    def start_recording(self, path: str, metadata: dict[str, str]) -> None:
        """Record everything the link receives and sends into ``path`` (a child process)."""
        from telemetry.recording.process import RecorderProcess

        with self._recorder_lock:
            if self._recorder is not None:
                self._recorder.close()
            with _ordinary_priority(self.config.ordinary_nice):  # the recorder is not urgent work
                meta = {"flight": metadata}
                if self.aircraft is not None:
                    meta["aircraft"] = self.aircraft.recording_metadata()
                recorder = RecorderProcess(Path(path), channel_map=self.channel_map, metadata=meta,
                                           on_error=self._on_recorder_error)
            recorder.attach(self.link)
            self._recorder = recorder

    def stop_recording(self) -> dict[str, Any]:
        """Finish the file; its stats (``messages``, ``events``, ``error``, ``dropped``, ``path``).

        After an abort the vehicle has not answered yet (its player still ARMED or RUNNING, or
        the abort command's report still waiting for its ack), the file is finished only once
        the answer is recorded, or after ``abort_timeout_s`` + 1 s; then the recording says so
        with a ``recording.abort_unconfirmed`` event.
        """
        bound_s = self.config.abort_timeout_s + 1.0
        with self._outcome:
            if self._abort_outcome_pending():
                log.info("recording: waiting up to %.1f s for the vehicle's answer to the abort", bound_s)
                started = time.monotonic()
                while self._abort_outcome_pending() and time.monotonic() - started < bound_s:
                    self._outcome.wait(0.05)
                    # the status loop reports an edge whose PLY_ABRT never came, but not while the core closes
                    self._flush_player_edge()
                if self._abort_outcome_pending():
                    self._event("warning", "recording.abort_unconfirmed",
                                "recording closed before the vehicle confirmed the abort",
                                waited_s=round(time.monotonic() - started, 3), player_state=self.player_state,
                                abort_reports_open=self._abort_reports_open)
        with self._recorder_lock:
            recorder, self._recorder = self._recorder, None
        if recorder is None:
            return {}
        recorder.close()
        stats = recorder.stats()
        return {"messages": stats.raw_frames, "events": stats.events, "error": stats.error,
                "dropped": stats.dropped, "path": str(recorder.path)}

    def _abort_outcome_pending(self) -> bool:
        # caller holds self._outcome
        if self._abort_reports_open:
            return True
        if self._abort_seq == self._abort_answered_seq:
            return False
        with self._player_lock:
            edge_waiting = self._pending_player is not None  # an edge waiting for its PLY_ABRT
        return edge_waiting or self.player_state in ("ARMED", "RUNNING")

    def log_event(self, level: str, name: str, text: str, fields: dict[str, Any] | None = None) -> None:
        """Record a ground-station event on the recording's ``/events``."""
        self._event(level, name, text, **(fields or {}))

    def _on_recorder_error(self, error: str) -> None:
        self._emit(("recorder", error))

    def _event(self, level: str, name: str, text: str, /, **fields: Any) -> None:
        recorder = self._recorder
        if recorder is not None:
            try:
                recorder.log_event(level, name, text, **{k: v for k, v in fields.items()
                                                         if k not in ("time_ns", "level", "name", "message")})
            except Exception:
                log.exception("could not record event %s", name)

    # -- the vehicle's channel map ----------------------------------------------------------
    def _read_channel_map(self) -> bool:
        from groundstation.envelope import ChannelLocator
        from telemetry.channels import ChannelMap
        from telemetry.ftp import FtpClient

        system_id, component_id = self.identity.target()
        try:
            with self._ftp_lock, FtpClient(self.vehicle, target_system=system_id, target_component=component_id) as ftp:
                data = ftp.download("/hapgs/channel_map.json")
            locator = ChannelLocator.from_channel_map(data)
            channel_map = ChannelMap.from_json(data)
        except Exception as exc:  # a vehicle without a channel map still flies on the defaults
            log.warning("no channel map from the vehicle (%s); using the protocol defaults", exc)
            return False
        self.client.channels = locator
        self.monitor.channels = locator  # load ratios are watched from now on
        self.channel_map = channel_map
        recorder = self._recorder
        if recorder is not None:
            recorder.set_channel_map(channel_map)
        return True

    def _ensure_channel_map(self) -> None:
        if self.channel_map is None and self._reads_channel_map:
            self._read_channel_map()

    def _fetch_channel_map_later(self) -> None:
        def fetch() -> None:
            _time_shared()  # started from the (real-time) receive thread; an FTP download is not urgent
            for _ in range(3):
                if self._closed or self.channel_map is not None or self._read_channel_map():
                    return
                time.sleep(1.0)

        threading.Thread(target=fetch, name="channel-map", daemon=True).start()

    # -- receive path (link thread: quick, no I/O) -----------------------------------------------
    def _on_pinned(self, system_id: int, component_id: int) -> None:
        with self._pin_lock:
            if not self._built:
                self._early_pin = (system_id, component_id)
                return
        self.client.set_target(system_id, component_id)
        self._emit(("pinned", system_id, component_id))
        self._vehicle_known()

    def _vehicle_known(self) -> None:
        """The vehicle's ids are known: fetch its channel map, ask for the profile's message rates."""
        if self._reads_channel_map:
            self._fetch_channel_map_later()
        if self.aircraft is not None and self.aircraft.message_rates_hz:
            def request() -> None:
                _time_shared()  # started from the (real-time) receive thread; waiting for acks is not urgent
                self.message_rates = self.aircraft.request_rates(self.client, closed=self._closing)
                refused = [name for name, ok in self.message_rates.items() if not ok]
                if refused:
                    self._emit(("log", "warning", f"the vehicle did not accept the message rates of {', '.join(refused)}"))

            threading.Thread(target=request, name="message-rates", daemon=True).start()

    def _on_signature_rejected(self, source: tuple[int, int], verdict: str) -> None:
        # counted by the link for every frame; raised once per sender and verdict, never acted on
        key = (tuple(source), verdict)
        if key in self._rejected_seen or len(self._rejected_seen) >= 256:
            return
        self._rejected_seen.add(key)
        self._emit(("signature", [int(source[0]), int(source[1])], str(verdict)))

    def _on_foreign(self, sender: ForeignSender) -> None:
        self._emit(("foreign", sender.to_dict()))

    def _on_named(self, received: Any) -> None:
        msg = received.msg
        if msg.get_type() == "DEBUG_FLOAT_ARRAY":
            self._arrays[int(msg.array_id)] = tuple(msg.data)
            return
        name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else bytes(msg.name).rstrip(b"\x00").decode()
        if name == "PLY_ABRT":
            with self._player_lock:
                pending, self._pending_player = self._pending_player, None
            if pending is not None:  # the same report's abort code follows its state: now it is known
                self._player_edge(pending[0], int(msg.value))
            return
        if name != "PLY_STATE":
            return
        state = int(msg.value)
        if state == self._player_state:
            return
        self._player_state = state
        if self.player_state in _TERMINAL:
            self.monitor.disarm()  # at once; the report (with its abort code) follows
        with self._player_lock:
            previous, self._pending_player = self._pending_player, (state, time.monotonic())
        if previous is not None:
            self._player_edge(previous[0], self.client.snapshot().last_abort_code)

    def _flush_player_edge(self, older_than_s: float = 0.2) -> None:
        """Report a state edge whose PLY_ABRT never came (a vehicle that does not send it)."""
        with self._player_lock:
            pending = self._pending_player
            if pending is None or time.monotonic() - pending[1] < older_than_s:
                return
            self._pending_player = None
        self._player_edge(pending[0], self.client.snapshot().last_abort_code)

    def _player_edge(self, state: int, code: int | None) -> None:
        name = PLAYER_STATES[state] if 0 <= state < len(PLAYER_STATES) else f"STATE_{state}"
        if name in _TERMINAL:
            # export pairs start with end (completed) or abort (aborted/failed)
            self._event("info" if name == "COMPLETED" else "warning",
                        "manoeuvre.end" if name == "COMPLETED" else "manoeuvre.abort", name, abort_code=code,
                        manoeuvre_id=self._loaded_manoeuvre_id)
            with self._outcome:
                self._abort_answered_seq = self._abort_seq
                self._outcome.notify_all()
        self._emit(("player", name, code))

    def _on_alert(self, alert: Any, status: Any) -> None:
        data = _clean(alert.to_dict())
        self._emit(("alert", data))
        self._event("warning" if alert.severity != "abort" else "error", "envelope.alert", alert.message,
                    **{k: v for k, v in data.items() if _plain(v)})

    def _vehicle_audit(self, event: str, **fields: Any) -> None:
        # the client's audit worker thread
        self._emit(("audit", self._actor, event, {k: v for k, v in fields.items() if _plain(v) or _plain_list(v)}))
        self._event("info", f"command.{event}", event, **{k: v for k, v in fields.items() if _plain(v)})

    # -- status ---------------------------------------------------------------------------------
    @property
    def player_state(self) -> str | None:
        """The player's state as last reported (``RUNNING``, ...), or ``None``."""
        state = self._player_state
        if state is None:
            return None
        return PLAYER_STATES[state] if 0 <= state < len(PLAYER_STATES) else f"STATE_{state}"

    def link_alive(self) -> bool:
        """Whether the vehicle's heartbeat is fresh (within the rules' heartbeat timeout)."""
        age = self.client.snapshot().heartbeat_age_s
        return age is not None and age <= self.rules.heartbeat_timeout_s

    def status(self) -> dict[str, Any]:
        """Everything the service shows of the vehicle (one status record)."""
        self._flush_player_edge()
        now_ns = time.time_ns()
        snap = self.client.snapshot()
        env = self.monitor.latest()
        values = dict(env.values) if env is not None else {}
        att = self.vehicle.last("ATTITUDE")
        hud = self.vehicle.last("VFR_HUD")
        surf = self._arrays.get(2)  # SURF: commanded and actual deflections
        aircraft = self.aircraft
        surfaces = None if surf is None else {"stabiliser": surf[3], "aileron": surf[4], "rudder": surf[5]}
        if surfaces is None and aircraft is not None:
            servo = self.vehicle.last("SERVO_OUTPUT_RAW")
            surfaces = aircraft.surfaces_deg(None if servo is None else servo.msg)
        telemetry = _clean({
            "type": "telemetry", "t_ns": now_ns,
            "v_tas_m_s": values.get("v_tas_m_s", hud.msg.airspeed if hud is not None else None),
            "phi_deg": math.degrees(att.msg.roll) if att is not None else None,
            "theta_deg": math.degrees(att.msg.pitch) if att is not None else None,
            "psi_deg": math.degrees(att.msg.yaw) if att is not None else None,
            "nz": values.get("nz"), "alt_m": float(hud.msg.alt) if hud is not None else None,
            "surfaces_deg": surfaces,
            "load_ratio_max": values.get("load_ratio"),
        })
        envelope = None
        if env is not None:
            ttl = {k: v for k, v in env.time_to_limit_s.items() if v is not None}
            nearest = min(ttl.items(), key=lambda kv: kv[1]) if ttl else (None, None)
            level = "abort" if env.abort else ("warn" if env.alerts else "ok")
            envelope = _clean({"type": "envelope", "t_ns": now_ns, "status": level, "margins": dict(env.margins),
                               "time_to_limit_s": nearest[1], "limit": nearest[0],
                               "time_to_limit_by_rule_s": dict(env.time_to_limit_s),
                               "alerts": [a.to_dict() for a in env.alerts], "armed": self.monitor.armed})
        alive = snap.heartbeat_age_s is not None and snap.heartbeat_age_s <= self.rules.heartbeat_timeout_s
        identity = self.identity.to_dict()
        mode = snap.mode_name if aircraft is None else aircraft.mode_name(snap.custom_mode)
        vehicle = _clean({"type": "vehicle", "link_alive": alive, "mode": mode,
                          "player_state": snap.player_state, "heartbeat_age_s": snap.heartbeat_age_s,
                          "player_index": snap.player_index,
                          "silent": not alive,
                          "identity": {k: identity[k] for k in ("system_id", "component_id", "source")},
                          "foreign_messages": identity["foreign_messages"],
                          "foreign_senders": len(identity["foreign_senders"])})
        recorder = self._recorder
        rec = None
        if recorder is not None:
            stats = recorder.stats()
            try:
                size = recorder.path.stat().st_size
            except OSError:
                size = None
            rec = {"path": str(recorder.path), "messages": stats.raw_frames, "events": stats.events,
                   "dropped": stats.dropped, "error": stats.error, "bytes": size, "pid": recorder.pid}
        link_stats = self.link.stats() if hasattr(self.link, "stats") else None
        failure = getattr(self.link, "failure", None)
        return {"t_ns": now_ns, "link_alive": alive, "heartbeat_age_s": snap.heartbeat_age_s,
                "player_state": snap.player_state, "monitor_armed": self.monitor.armed,
                "telemetry": telemetry, "envelope": envelope, "vehicle": vehicle, "identity": identity,
                "recorder": rec, "channel_map": self.channel_map is not None,
                "aircraft": None if aircraft is None else aircraft.name,
                "message_rates": dict(self.message_rates),
                "forward": None if self.forwarder is None else [dataclasses.asdict(s) for s in self.forwarder.stats()],
                "link": None if link_stats is None else {"packets": link_stats.packets, "sent": link_stats.sent,
                                                         "seq_lost": link_stats.seq_lost,
                                                         "dropped": link_stats.dropped,
                                                         "malformed": link_stats.malformed + link_stats.bad_crc,
                                                         "signing": self.link.signing is not None
                                                         if hasattr(self.link, "signing") else False,
                                                         "signed_ok": link_stats.signed_ok,
                                                         "signature_rejected": link_stats.signature_rejected,
                                                         "failure": None if failure is None else str(failure)}}

    def close(self) -> None:
        """Finish the recording, stop the monitor, the client and the link."""
        self._closed = True
        self._closing.set()
        try:
            self.stop_recording()
        finally:
            self._unsubscribe_named()
            if self.forwarder is not None:
                self.forwarder.close()
            self.monitor.close()
            self.client.close()
            self._unsubscribe_identity()
            self.link.close()


def _time_shared() -> None:
    """Put the calling thread back on the ordinary time-shared scheduler (it inherited real time)."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def _ordinary_priority(nice: int | None):
    """Run the block (a process start: the child inherits it) at niceness ``nice``, then restore."""
    if nice is None:
        yield
        return
    tid = threading.get_native_id()
    try:
        before = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, nice)
    except (OSError, AttributeError):
        yield
        return
    try:
        yield
    finally:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, before)
        except OSError:
            pass


def _plain(value: Any) -> bool:
    return isinstance(value, (str, int, float, bool)) or value is None


def _plain_list(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and all(_plain(v) for v in value)


def _clean(data: Any) -> Any:
    """Replace non-finite floats (JSON cannot carry them) with None, recursively."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: _clean(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_clean(v) for v in data]
    return data
