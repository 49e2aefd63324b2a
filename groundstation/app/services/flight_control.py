"""The vehicle behind one small object: the service's side of the safety process.

:class:`FlightControl` is everything of the service that touches the aircraft. The aircraft
itself is reached only by the **safety process** (:mod:`groundstation.safety`): it owns the
MAVLink link, the envelope monitor, the abort sender, the player-state tracking, the vehicle
identity and the flight recorder. This object

- starts it (and, with ``vehicle_mode="embedded"``, the SITL in a process of its own) in the
  background, so the service answers at once while the vehicle is silent (finding A-12),
- hands an abort over before anything else (:meth:`send_abort`: one pipe write),
- turns the service's vehicle steps (upload, arm, start, pre-start checks, recording) into
  calls, and the safety process's events (player state, envelope aborts and alerts, foreign
  senders, recorder failures, vehicle audit events) into run transitions, audit entries and
  live alerts, on a worker thread of its own,
- notices a dead or hung safety process within its stall limit (a death at once), reports
  it, has it restarted with the link re-established, aborts a run that was in flight and
  starts a new recording segment.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any

from ..core.config import Settings
from .run_control import AbortOutcome, VehicleRefused

__all__ = ["FlightControl", "REFUSAL_CHECKS"]

logger = logging.getLogger(__name__)

from groundstation.safety.core import ABORT_NAMES, REFUSAL_CHECKS  # noqa: E402 - re-exported names


class FlightControl:
    """Vehicle-facing operations of the service, through the safety process.

    Parameters
    ----------
    settings : Settings
        Vehicle mode, connection, identity, link options, rules, abort timing.
    connection : str, optional
        Connect to this instead of what ``settings`` say (tests with a vehicle of their own).
    """

    def __init__(self, settings: Settings, *, connection: str | None = None) -> None:
        self.settings = settings
        self.rules = settings.envelope_rules()  # a bad rules file is refused before anything starts
        self.abort_timeout_s = settings.abort_timeout_s
        self._connection = connection
        self.sitl: Any = None
        from groundstation.safety import SafetyProcess

        # made now, started once the connection is known: an abort handed to it meanwhile
        # waits in it and goes out the moment the safety process runs
        self.safety = SafetyProcess(None, on_event=self._on_safety_event,  # type: ignore[arg-type]
                                    on_down=lambda reason: self._events.put(("_down", reason)),
                                    on_up=lambda info: self._events.put(("_up", info)),
                                    stall_s=settings.safety_stall_s)
        self.state = "starting"  # starting | running | failed
        self.start_error: str | None = None
        self._control: Any = None
        self._audit_sink: Any = None
        self._hub: Any = None
        self._flights: Any = None
        self._events: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._alerts: list[dict[str, Any]] = []
        self._live_t_ns: int | None = None
        self._player_state: str | None = None
        self._recording: tuple[str, dict[str, str]] | None = None
        self._recording_generation: int | None = None  # the safety process recording it
        self._recording_lock = threading.Lock()
        self.recorder_error: str | None = None
        self.safety_down_reason: str | None = None
        self._ready = threading.Event()
        self._closed = False
        self._ordinary_nice = _niceness()  # of the thread that builds the service: its ordinary work
        self._worker = threading.Thread(target=self._run_events, name="flight-control-events", daemon=True)
        self._worker.start()

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def from_settings(cls, settings: Settings) -> "FlightControl":
        """Start the vehicle side as the settings say; returns at once (it connects in the background)."""
        if settings.vehicle_mode == "connect" and not settings.mavlink:
            raise ValueError("vehicle_mode 'connect' needs a mavlink connection string")
        settings.signing_key()  # a bad key file is refused here, not in the background
        control = cls(settings)
        control.launch()
        return control

    def launch(self) -> None:
        """Start the SITL (embedded mode) and the safety process in a background thread."""
        threading.Thread(target=self._start, name="flight-control-start", daemon=True).start()

    def _start(self) -> None:
        from groundstation.safety import SafetyConfig

        settings = self.settings
        try:
            connection = self._connection
            if connection is None and settings.vehicle_mode == "embedded":
                from groundstation.embedded_sitl import SitlProcess

                self.sitl = SitlProcess(speedup=settings.sitl_speed, signing_key_file=settings.signing_key_file)
                host, port = self.sitl.local_address
                connection = f"udpout:{host}:{port}"
            elif connection is None:
                connection = settings.mavlink
            key_file = None if settings.signing_key_file is None else str(settings.signing_key_file)
            config = SafetyConfig(connection=connection, link_options=dict(settings.link_options),
                                  signing_key_file=key_file,
                                  system_id=settings.vehicle_system_id, component_id=settings.vehicle_component_id,
                                  rules=self.rules.to_dict(), abort_timeout_s=settings.abort_timeout_s,
                                  ordinary_nice=self._ordinary_nice, aircraft=settings.aircraft_reference(),
                                  aircraft_hash=settings.aircraft_profile().content_hash if settings.aircraft else None,
                                  forward=tuple(settings.forward))
            self.safety.config = config
            if self._closed:
                return
            self.safety.start()
            self.state = "running"
        except Exception as exc:  # the service keeps answering and says why there is no vehicle
            logger.exception("the vehicle side could not start")
            self.state = "failed"
            self.start_error = f"{type(exc).__name__}: {exc}"
        finally:
            self._ready.set()

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until the safety process has come up (tests; the service never waits)."""
        if not self._ready.wait(timeout_s):
            return False
        return self.safety is not None and self.safety.wait_ready(timeout_s)

    def wait_link(self, *, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until the vehicle's heartbeat is heard."""
        deadline = time.monotonic() + timeout_s
        while not self.link_alive():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)
        return True

    def attach(self, control: Any, audit: Any, hub: Any, flights: Any = None) -> None:
        """Connect the run control, the audit log, the live hub and the flight service."""
        self._control = control
        self._audit_sink = audit
        self._hub = hub
        self._flights = flights

    # -- status -----------------------------------------------------------------------------
    @property
    def status(self) -> dict[str, Any] | None:
        """The safety process's last status record (``None`` before the first)."""
        safety = self.safety
        return None if safety is None else safety.status

    def safety_alive(self) -> bool:
        """Whether the safety process runs and reports."""
        safety = self.safety
        if safety is None or not safety.alive or safety.status_at_s is None:
            return False
        return time.monotonic() - safety.status_at_s <= self.settings.safety_stall_s

    def link_alive(self) -> bool:
        """Whether the vehicle's heartbeat is fresh, as the (live) safety process last said."""
        status = self.status
        return bool(self.safety_alive() and status is not None and status.get("link_alive"))

    def health(self) -> dict[str, Any]:
        """What ``GET /health`` says about the vehicle side."""
        status = self.status if self.safety_alive() else None
        safety = self.safety
        vehicle_state = "starting" if self.state == "starting" else self.state
        if self.state == "running":
            if status is None:
                vehicle_state = "safety_down" if safety is not None and safety.generation else "starting"
            elif status.get("link_alive"):
                vehicle_state = "ok"
            else:
                vehicle_state = "silent"
        identity = (status or {}).get("identity") or {}
        recorder = (status or {}).get("recorder")
        return {
            "state": vehicle_state,
            "heartbeat_age_s": (status or {}).get("heartbeat_age_s"),
            "identity": {k: identity.get(k) for k in ("system_id", "component_id", "source")},
            "foreign_messages": identity.get("foreign_messages", 0),
            "link": (status or {}).get("link"),
            "foreign_senders": [{k: s[k] for k in ("system_id", "component_id", "messages")}
                                for s in identity.get("foreign_senders", [])[:8]],
            "error": self.start_error,
            "safety_process": {"alive": self.safety_alive(), "pid": None if safety is None else safety.pid,
                               "restarts": 0 if safety is None else safety.restarts,
                               "last_down": self.safety_down_reason},
            "recorder": {"recording": recorder is not None, "error": self.recorder_error,
                         "pid": None if recorder is None else recorder.get("pid")},
        }

    # -- VehicleControl protocol ------------------------------------------------------------
    def _call(self, method: str, *, timeout_s: float, **kwargs: Any) -> Any:
        from groundstation.safety import SafetyCallError, SafetyUnavailable

        if self.state != "running":
            raise VehicleRefused(self.start_error or "the vehicle side is still starting", check="safety_process")
        try:
            return self.safety.call(method, timeout_s=timeout_s, **kwargs)
        except SafetyCallError as exc:
            raise VehicleRefused(str(exc), check=exc.check) from exc
        except SafetyUnavailable as exc:
            raise VehicleRefused(str(exc), check="safety_process") from exc

    def upload(self, table: Any, *, content_hash: str, actor: str, cancelled: Any = None) -> dict[str, Any]:
        """Upload over MAVLink FTP, compare CRCs, then LOAD/VERIFY on the player.

        An abort that arrives during the transfer stops the upload before the vehicle is told to
        load anything (the safety process sees the abort itself; ``cancelled()`` is asked too).
        """
        if getattr(table, "content_hash", content_hash) != content_hash:
            raise VehicleRefused("table content hash differs from the approved definition", check="content_hash")
        data = bytes(table) if isinstance(table, (bytes, bytearray)) else table.to_file_bytes()
        if cancelled is not None and cancelled():
            raise VehicleRefused("run aborted before the upload", check="aborted")
        return self._call("upload", timeout_s=300.0, table=data, content_hash=content_hash, actor=actor)

    def arm(self, *, actor: str) -> None:
        self._call("arm", timeout_s=30.0, actor=actor)

    def start(self, *, actor: str) -> None:
        self._call("start", timeout_s=30.0, actor=actor)

    def send_abort(self, *, actor: str, reason_code: int = 20) -> Any:
        """Hand an ABORT to the safety process now (an :class:`~groundstation.safety.AbortTicket`).

        Nothing else happens first. While the safety process is starting or restarting the
        ticket waits and the next one sends it the moment it runs.
        """
        return self.safety.abort(actor, reason_code)

    def abort(self, reason: str, *, actor: str) -> AbortOutcome:
        """Send ABORT and wait for the vehicle's ack (or the resend timeout)."""
        ticket = self.send_abort(actor=actor)
        return self.abort_outcome(ticket, reason=reason, actor=actor)

    def abort_outcome(self, ticket: Any, *, reason: str, actor: str, wait: bool = True) -> AbortOutcome:
        """Wait for ``ticket`` (up to the resend timeout) and log the abort on the recording."""
        if ticket is None:
            return AbortOutcome(acked=False, attempts=0, latency_ms=None)
        if wait:
            ticket.wait(self.abort_timeout_s + 1.5)
        self.log_event("warning", "abort.request", reason, actor=actor)
        return AbortOutcome(acked=ticket.acked, attempts=ticket.sends, latency_ms=ticket.latency_ms)

    def prestart_failures(self) -> list[dict[str, str]]:
        failures: list[dict[str, str]] = []
        if not self.safety_alive():
            failures.append({"check": "safety_process",
                             "detail": "the safety process (link, envelope watch, abort) is not running: "
                                       + (self.safety_down_reason or self.start_error or "starting")})
            return failures
        if self._recording is not None and self.recorder_error is not None:
            failures.append({"check": "recorder", "detail": f"the flight recorder has stopped: {self.recorder_error}"})
        try:
            failures.extend(self._call("prestart", timeout_s=5.0))
        except VehicleRefused as exc:
            failures.append({"check": "safety_process", "detail": str(exc)})
        return failures

    def set_param(self, name: str, value: float) -> bool:
        """PARAM_SET on the vehicle, confirmed by PARAM_VALUE."""
        return bool(self._call("set_param", timeout_s=10.0, name=name, value=float(value)))

    def arm_watch(self) -> None:
        """Arm the envelope watch without a player command (benchmarks)."""
        self._call("arm_watch", timeout_s=5.0)

    def log_event(self, level: str, name: str, text: str, **fields: Any) -> None:
        """Record a ground-station event on the flight recording (best effort, never raises)."""
        safety = self.safety
        if safety is None or self._recording is None or not safety.alive:
            return
        try:
            safety.call("log_event", timeout_s=2.0, level=level, name=name, text=text,
                        fields={k: v for k, v in fields.items() if _plain(v)})
        except Exception:  # noqa: BLE001
            logger.warning("could not record event %s", name)

    # -- recording (flights) -----------------------------------------------------------------
    def start_recording(self, path: Path, metadata: dict[str, str]) -> None:
        """Start writing all telemetry to ``path`` (the recorder runs under the safety process).

        Never raises: while the safety process is starting the recording starts when it is up;
        a recorder that cannot start (no disk space) is reported like one that failed later.
        """
        with self._recording_lock:
            self._recording = (str(path), dict(metadata))
            self._recording_generation = None
        self.recorder_error = None
        if self.safety.alive:
            self._begin_recording()

    def _begin_recording(self) -> None:
        with self._recording_lock:  # once per file and safety process (a second open would truncate it)
            recording = self._recording
            generation = self.safety.generation
            if recording is None or self._recording_generation == generation:
                return
            self._recording_generation = generation
        try:
            self._call("start_recording", timeout_s=30.0, path=recording[0], metadata=recording[1])
        except VehicleRefused as exc:
            self._events.put(("recorder", f"recording {Path(recording[0]).name} could not start: {exc}"))

    def recording_failure(self) -> str | None:
        """Why the flight's recording is not running now, or ``None`` while it runs.

        No recording wanted, one that stopped (disk, a dead recorder process), or one that has
        not started yet (the safety process, which records, is starting or restarting).
        """
        if self._recording is None:
            return "no recording is running"
        if self.recorder_error is not None:
            return self.recorder_error
        if self._recording_generation is None or not self.safety.alive:
            return "the recording has not started yet: the safety process (which records) is starting"
        return None

    def stop_recording(self) -> dict[str, Any]:
        """Finish the file; return its stats (``messages``, ``events``, ``error``)."""
        if self._recording is None:
            return {}
        self._recording = None
        error = self.recorder_error
        try:
            stats = self._call("stop_recording", timeout_s=120.0)
        except VehicleRefused as exc:
            stats = {"error": error or f"recorder state unknown: {exc}"}
        if error and not stats.get("error"):
            stats["error"] = error
        return stats

    @property
    def recording(self) -> bool:
        """Whether a flight recording is wanted (a flight is open)."""
        return self._recording is not None

    # -- live stream -------------------------------------------------------------------------
    def live_messages(self, slow: bool) -> list[dict[str, Any]]:
        """Telemetry and envelope messages (each tick), vehicle status (``slow`` ticks)."""
        status = self.status if self.safety_alive() else None
        out: list[dict[str, Any]] = []
        if status is not None and status.get("t_ns") != self._live_t_ns:
            self._live_t_ns = status.get("t_ns")  # each status once, at most at the sampler's rate
            if status.get("telemetry"):
                out.append(status["telemetry"])
            if status.get("envelope"):
                out.append(status["envelope"])
        if slow:
            if status is not None:
                vehicle = dict(status["vehicle"])
                vehicle["link_alive"] = self.link_alive()
            else:
                vehicle = {"type": "vehicle", "link_alive": False, "mode": None, "player_state": None,
                           "heartbeat_age_s": None, "player_index": None, "silent": True}
            vehicle["safety_process"] = self.safety_alive()
            vehicle["recorder_error"] = self.recorder_error
            out.append(vehicle)
        return out

    # -- events (worker thread: SQLite, audit, hub) -------------------------------------------
    def _publish_alert(self, rule: str, severity: str, message: str, **extra: Any) -> None:
        alert = {"rule": rule, "severity": severity, "message": message, "value": None, "limit": None,
                 "time_to_limit_s": None, **extra}
        self._alerts = [alert, *self._alerts][:20]
        if self._hub is not None:
            self._hub.publish({"type": "alert", "alert": {**alert, "t_ns": time.time_ns(), "active": True}})

    def _audit(self, actor: str, action: str, **fields: Any) -> None:
        if self._audit_sink is None:
            return
        try:
            self._audit_sink.record(actor, action, **fields)
        except Exception:  # the audit (a full disk) must never stop the safety bookkeeping
            logger.exception("audit write failed for %s", action)

    def _on_safety_event(self, record: tuple[Any, ...]) -> None:
        # the safety process's reader thread: note the newest player state, queue the rest
        if record[0] == "player":
            self._player_state = record[1]
        self._events.put(record)

    def _run_events(self) -> None:
        while True:
            item = self._events.get()
            if item is None:
                return
            kind = item[0]
            try:
                self._handle(kind, item)
            except Exception:
                logger.exception("vehicle event %s failed", kind)

    def _handle(self, kind: str, item: tuple[Any, ...]) -> None:
        if kind == "player":
            _, state, code = item
            # act only on what the player says *now*: a stale edge queued behind a slow
            # database write must not end the next run
            if self._control is not None and self._player_state == state:
                self._control.on_player_state(state, abort_reason=ABORT_NAMES.get(code, str(code)))
        elif kind == "envelope_abort":
            status = item[1]
            reason = status.get("abort_reason") or "envelope"
            self._audit("envelope", "envelope.abort", target="vehicle", result="sent", reason=reason,
                        margins=dict(status.get("margins") or {}), values=dict(status.get("values") or {}),
                        t_ns=status.get("t_ns"), trigger=status.get("trigger"))
            if self._control is not None:
                self._control.on_envelope_abort(reason)
        elif kind == "alert":
            data = item[1]
            self._alerts = [data, *self._alerts][:20]
            self._audit("envelope", "envelope.alert", target="vehicle", result=data.get("severity", "warning"),
                        **{k: v for k, v in data.items() if _plain(v)})
            if self._hub is not None:
                self._hub.publish({"type": "alert", "alert": {**data, "t_ns": time.time_ns(), "active": True}})
        elif kind == "audit":
            _, actor, event, fields = item
            if self._audit_sink is not None:
                self._audit_sink.vehicle_callback(actor)(event, **fields)
        elif kind == "signature":
            _, (system_id, component_id), verdict = item
            self._audit("link", "link.signature_rejected", target="vehicle", result="ignored",
                        system_id=system_id, component_id=component_id, verdict=verdict)
            self._publish_alert("signature", "warning",
                                f"MAVLink from {system_id}/{component_id} refused ({verdict}): signing is on; "
                                f"counted, never acted on", sender=f"{system_id}/{component_id}")
        elif kind == "foreign":
            sender = item[1]
            if sender["system_id"] < 0:
                text = "more than 64 foreign MAVLink senders; the rest are counted together"
            else:
                kinds = ", ".join(sorted(sender.get("types") or {}))
                text = (f"MAVLink from {sender['system_id']}/{sender['component_id']}, not the vehicle "
                        f"({kinds}): counted, ignored")
            self._audit("link", "link.foreign_sender", target="vehicle", result="ignored", **{
                k: v for k, v in sender.items() if _plain(v)})
            self._publish_alert("foreign_sender", "warning", text, sender=f"{sender['system_id']}/{sender['component_id']}")
        elif kind == "pinned":
            _, system_id, component_id = item
            self._audit("link", "link.vehicle_pinned", target="vehicle", system_id=system_id,
                        component_id=component_id)
        elif kind == "recorder":
            self._on_recorder_error(item[1])
        elif kind == "log":
            _, level, text = item
            logger.log(logging.ERROR if level == "error" else logging.INFO, "%s", text)
            if level == "error":
                self.start_error = text
        elif kind == "_down":
            self._on_safety_down(item[1])
        elif kind == "_up":
            self._on_safety_up(item[1])

    def _on_recorder_error(self, error: str) -> None:
        if self._recording is None:
            return
        self.recorder_error = error
        logger.error("flight recorder: %s", error)
        self._audit("system", "recorder.error", target="recording", result="failed", error=error,
                    file=Path(self._recording[0]).name)
        if self._flights is not None:
            self._flights.note_recording_error(error)
        self._publish_alert("recording", "abort", f"RECORDING STOPPED: {error}")

    def _on_safety_down(self, reason: str) -> None:
        self.safety_down_reason = reason
        self._publish_alert("safety_process", "abort", f"SAFETY PROCESS DOWN: {reason}; restarting")
        self._audit("system", "safety.down", target="safety_process", result="restarting", reason=reason)
        run = self._control.runs.current() if self._control is not None else None
        if run is not None and run.state in ("uploading", "verified", "armed", "running"):
            # the envelope watch was blind: the new safety process aborts as its first act
            self.send_abort(actor="system")
            self._control.runs.try_transition(run.id, "aborted", "system",
                                              reason=f"safety process stopped ({reason}); aborted on restart")

    def _on_safety_up(self, info: dict[str, Any]) -> None:
        if info.get("generation", 0) == 0:
            if self._recording is not None:  # a flight was opened (or resumed) before we were up
                self._begin_recording()
            return
        self._audit("system", "safety.restart", target="safety_process", result="ok", pid=info.get("pid"),
                    generation=info.get("generation"))
        self.safety_down_reason = None
        if self._recording is not None and self._flights is not None:
            # the old recorder finished its segment when its parent died; a new one continues
            threading.Thread(target=self._new_segment, name="recording-segment", daemon=True).start()

    def _new_segment(self) -> None:
        try:
            flight, repaired = self._flights.resume_after_restart()
            self._audit("system", "recorder.segment", target=f"flight:{flight.id}" if flight else None,
                        files=flight.recording_files if flight else [], repaired_recordings=repaired)
        except Exception:
            logger.exception("could not start a new recording segment after the safety restart")

    def close(self) -> None:
        """Stop recording, the safety process and the embedded SITL."""
        self._closed = True
        self._ready.wait(30.0)
        if self.state == "running":
            try:
                if self._recording is not None:
                    self.stop_recording()
            except Exception:  # noqa: BLE001
                logger.exception("stopping the recording failed")
            self.safety.close()
        self._events.put(None)
        self._worker.join(timeout=5.0)
        if self.sitl is not None:
            self.sitl.close()


def _plain(value: Any) -> bool:
    return isinstance(value, (str, int, float, bool)) or value is None


def _niceness() -> int | None:
    try:
        import os

        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    except (OSError, AttributeError):
        return None
