"""Streaming mode: fly a table from the ground, sample by sample, for autopilots with no onboard player.

The ground station sends each table row in real time as ``RC_CHANNELS_OVERRIDE`` (PWM per
surface from a channel map) or ``SET_ACTUATOR_CONTROL_TARGET`` (normalised controls), with the
same envelope monitor as the onboard player. An abort (envelope, operator, link) stops the
stream, sends trim at once from the thread that saw the violation, holds trim for
``trim_hold_s`` and then releases the override. Every row's lateness is measured; see
docs/envelope.md for the latency limits of this mode.

Error tree::

    ValueError
     └── StreamMapError        the channel/PWM map is malformed or a row maps out of range

Channel map file (JSON)::

    {"mode": "rc_override",            # or "actuator_control"
     "surfaces": {
        "stabiliser": {"channel": 2, "pwm_trim": 1500, "pwm_per_deg": 20.0,
                       "pwm_min": 1100, "pwm_max": 1900},
        "aileron":    {"channel": 1, ...}, "rudder": {"channel": 4, ...}}}

    {"mode": "actuator_control", "group": 0,
     "surfaces": {"stabiliser": {"index": 1, "per_deg": 0.0667, "trim": 0.0}, ...}}

``pwm_per_deg`` carries the sign: a negative value reverses the servo. Surfaces that the map
leaves out must stay at zero in the table.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.mavlink import mavlink

from ..envelope import EnvelopeMonitor, EnvelopeRules, EnvelopeStatus

__all__ = ["StreamMap", "SurfaceOutput", "StreamMapError", "StreamPlan", "StreamResult",
           "StreamingSession", "plan_stream", "load_stream_map", "SURFACES", "ServoEcho", "EchoServo",
           "EchoResult"]

log = logging.getLogger(__name__)

SURFACES = ("stabiliser", "aileron", "rudder")
_IGNORE = 65535          # RC_CHANNELS_OVERRIDE: leave this channel alone
_RELEASE_LOW = 0         # channels 1-8: back to the RC radio
_RELEASE_HIGH = 65534    # channels 9-18: back to the RC radio
_RC_CHANNELS = 18


class StreamMapError(ValueError):
    """The stream map is malformed, or a table row would leave its PWM/control range."""


@dataclass(frozen=True)
class SurfaceOutput:
    """Where one surface goes: an RC channel (1..18) with PWM scaling, or an actuator index (0..7).

    ``scale_per_deg`` is µs per degree (RC) or normalised units per degree (actuator);
    ``trim`` is the output at zero deflection; ``minimum``/``maximum`` bound the output.
    """

    surface: str
    slot: int
    trim: float
    scale_per_deg: float
    minimum: float
    maximum: float

    def output(self, deflection_deg: np.ndarray) -> np.ndarray:
        """Output for deflections about trim (deg)."""
        return self.trim + self.scale_per_deg * np.asarray(deflection_deg, dtype=float)


@dataclass(frozen=True)
class StreamMap:
    """A validated stream map: ``mode`` (``rc_override``/``actuator_control``) and per-surface outputs."""

    mode: str
    outputs: tuple[SurfaceOutput, ...]
    group: int = 0

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "StreamMap":
        """Validate a map (see module docstring); errors name the field and its limit."""
        if not isinstance(data, Mapping):
            raise StreamMapError("stream map must be a JSON object")
        mode = data.get("mode", "rc_override")
        if mode not in ("rc_override", "actuator_control"):
            raise StreamMapError(f"mode={mode!r} must be 'rc_override' or 'actuator_control'")
        surfaces = data.get("surfaces")
        if not isinstance(surfaces, Mapping) or not surfaces:
            raise StreamMapError("surfaces must be an object with at least one of " + ", ".join(SURFACES))
        outputs = []
        for name, spec in surfaces.items():
            where = f"surfaces.{name}"
            if name not in SURFACES:
                raise StreamMapError(f"{where}: unknown surface (known: {', '.join(SURFACES)})")
            if not isinstance(spec, Mapping):
                raise StreamMapError(f"{where} must be an object")
            if mode == "rc_override":
                keys = ("channel", "pwm_trim", "pwm_per_deg", "pwm_min", "pwm_max")
                slot = _number(spec, "channel", where, integer=True, low=1, high=_RC_CHANNELS)
                trim = _number(spec, "pwm_trim", where, low=800, high=2200)
                scale = _number(spec, "pwm_per_deg", where)
                low = _number(spec, "pwm_min", where, low=800, high=2200)
                high = _number(spec, "pwm_max", where, low=800, high=2200)
            else:
                keys = ("index", "per_deg", "trim", "min", "max")
                slot = _number(spec, "index", where, integer=True, low=0, high=7)
                trim = _number(spec, "trim", where, low=-1, high=1, default=0.0)
                scale = _number(spec, "per_deg", where)
                low = _number(spec, "min", where, low=-1, high=1, default=-1.0)
                high = _number(spec, "max", where, low=-1, high=1, default=1.0)
            unknown = sorted(set(spec) - set(keys))
            if unknown:
                raise StreamMapError(f"{where}: unknown field {unknown[0]!r} (known: {', '.join(keys)})")
            if scale == 0:
                raise StreamMapError(f"{where}: scale per degree must not be 0")
            if not low < high or not low <= trim <= high:
                raise StreamMapError(f"{where}: need min < max and trim {trim} within [{low}, {high}]")
            outputs.append(SurfaceOutput(name, int(slot), trim, scale, low, high))
        slots = [o.slot for o in outputs]
        if len(set(slots)) != len(slots):
            raise StreamMapError(f"surfaces share an output channel: {slots}")
        group = int(_number(data, "group", "map", integer=True, low=0, high=255, default=0))
        return cls(mode, tuple(outputs), group)


def _number(spec: Mapping[str, Any], key: str, where: str, *, integer: bool = False, low: float | None = None,
            high: float | None = None, default: float | None = None) -> float:
    if key not in spec:
        if default is not None:
            return default
        raise StreamMapError(f"{where}.{key} is missing")
    value = spec[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise StreamMapError(f"{where}.{key}={value!r} must be a finite number")
    if integer and value != int(value):
        raise StreamMapError(f"{where}.{key}={value!r} must be an integer")
    if (low is not None and value < low) or (high is not None and value > high):
        raise StreamMapError(f"{where}.{key}={value} outside [{low}, {high}]")
    return float(value)


def load_stream_map(path: str | os.PathLike[str]) -> StreamMap:
    """Read and validate a stream map JSON file."""
    with open(path, "rb") as handle:
        raw = handle.read()
    try:
        data = json.loads(raw)
    except ValueError as exc:
        raise StreamMapError(f"{os.fspath(path)} is not JSON: {exc}") from exc
    return StreamMap.from_dict(data)


@dataclass(frozen=True)
class StreamPlan:
    """Every output row of a table: ``outputs`` has shape (n_samples, n_surfaces) in map order."""

    stream_map: StreamMap
    rate_hz: float
    outputs: np.ndarray
    manoeuvre_id: str | None

    @property
    def n_samples(self) -> int:
        """Rows to send."""
        return int(self.outputs.shape[0])

    @property
    def duration_s(self) -> float:
        """Stream length (s)."""
        return self.n_samples / self.rate_hz

    def trim_row(self) -> np.ndarray:
        """The outputs at zero deflection."""
        return np.array([o.trim for o in self.stream_map.outputs])

    def message(self, row: np.ndarray, *, target_system: int, target_component: int, time_usec: int = 0) -> Any:
        """The MAVLink message that commands ``row``."""
        m = self.stream_map
        if m.mode == "rc_override":
            channels = [_IGNORE] * _RC_CHANNELS
            for out, value in zip(m.outputs, row):
                channels[out.slot - 1] = int(round(value))
            return mavlink.MAVLink_rc_channels_override_message(target_system, target_component, *channels)
        controls = [0.0] * 8
        for out, value in zip(m.outputs, row):
            controls[out.slot] = float(value)
        return mavlink.MAVLink_set_actuator_control_target_message(
            time_usec, m.group, target_system, target_component, controls)

    def release_message(self, *, target_system: int, target_component: int) -> Any | None:
        """RC override release of our channels (``None`` for actuator control: trim is the release)."""
        if self.stream_map.mode != "rc_override":
            return None
        channels = [_IGNORE] * _RC_CHANNELS
        for out in self.stream_map.outputs:
            channels[out.slot - 1] = _RELEASE_LOW if out.slot <= 8 else _RELEASE_HIGH
        return mavlink.MAVLink_rc_channels_override_message(target_system, target_component, *channels)


def plan_stream(table: Any, stream_map: StreamMap) -> StreamPlan:
    """Turn a table (``manoeuvre_lib.Table`` or anything with ``rate_hz`` and ``*_deg`` columns) into outputs.

    Raises
    ------
    StreamMapError
        A row maps outside a surface's output range, or the table moves a surface the map lacks.
    """
    columns = []
    mapped = {o.surface for o in stream_map.outputs}
    for surface in SURFACES:
        values = np.asarray(getattr(table, f"{surface}_deg"), dtype=float)
        if surface not in mapped and np.any(np.abs(values) > 1e-9):
            raise StreamMapError(f"table moves the {surface} but the stream map has no surfaces.{surface}")
    for out in stream_map.outputs:
        values = out.output(getattr(table, f"{out.surface}_deg"))
        worst = int(np.argmax(np.maximum(values - out.maximum, out.minimum - values)))
        if values[worst] > out.maximum + 1e-9 or values[worst] < out.minimum - 1e-9:
            raise StreamMapError(
                f"surfaces.{out.surface}: row {worst} maps to {values[worst]:.1f}, outside "
                f"[{out.minimum:g}, {out.maximum:g}]")
        columns.append(values)
    rate_hz = float(table.rate_hz)
    if not rate_hz > 0:
        raise StreamMapError(f"table rate_hz={rate_hz} must be > 0")
    return StreamPlan(stream_map, rate_hz, np.column_stack(columns), getattr(table, "manoeuvre_id", None))


@dataclass
class StreamResult:
    """How a stream went. Lateness: send time minus the row's due time (s).

    ``rows_skipped`` counts rows not sent because the loop woke more than a period late.
    """

    completed: bool = False
    aborted: bool = False
    abort_reason: str | None = None
    rows_sent: int = 0
    n_samples: int = 0
    lateness_p50_s: float = 0.0
    lateness_p99_s: float = 0.0
    lateness_max_s: float = 0.0
    abort_to_trim_s: float | None = None
    rows_skipped: int = 0
    lateness_s: list[float] = field(default_factory=list, repr=False)
    #: (row index, monotonic ns when it was handed to the link) of every row sent, in order.
    sent_ns: list[tuple[int, int]] = field(default_factory=list, repr=False)


class StreamingSession:
    """Send a :class:`StreamPlan` in real time with the envelope watch on.

    Parameters
    ----------
    link : telemetry.link.api.MessageLink
        The autopilot link.
    plan : StreamPlan
        Rows to send.
    rules : EnvelopeRules
        Envelope limits.
    target_system, target_component : int
        The autopilot's ids.
    monitor_factory : callable, optional
        Builds the envelope monitor (default :class:`EnvelopeMonitor`), e.g. with a channel map.
    trim_hold_s : float
        How long trim is commanded after the end or an abort before the override is released (s).
    on_status : callable(EnvelopeStatus), optional
        Live envelope status.
    audit : callable(event: str, **fields), optional
        ``stream_start``, ``stream_abort``, ``stream_end``.
    """

    def __init__(self, link: Any, plan: StreamPlan, rules: EnvelopeRules, *, target_system: int = 1,
                 target_component: int = 1, monitor_factory: Callable[..., EnvelopeMonitor] | None = None,
                 trim_hold_s: float = 0.5, on_status: Callable[[EnvelopeStatus], Any] | None = None,
                 audit: Callable[..., Any] | None = None) -> None:
        self._link = link
        self.plan = plan
        self.rules = rules
        self._ids = {"target_system": target_system, "target_component": target_component}
        self.trim_hold_s = trim_hold_s
        self._audit = audit
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._abort_reason: str | None = None
        self._abort_ns: int | None = None
        self._trim_ns: int | None = None
        self._trim_message = plan.message(plan.trim_row(), **self._ids)
        factory = monitor_factory or EnvelopeMonitor
        self.monitor = factory(link, rules, on_abort=self._on_envelope_abort, on_status=on_status,
                               target_system=target_system)

    def close(self) -> None:
        """Stop watching (``run`` does this itself when it ends)."""
        self.monitor.close()

    def __enter__(self) -> "StreamingSession":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_envelope_abort(self, status: EnvelopeStatus) -> None:
        self.abort(f"envelope: {status.abort_reason}")

    def abort(self, reason: str = "operator abort") -> None:
        """Stop the stream now and command trim (safe from any thread, returns at once)."""
        if self._stop.is_set():
            return
        self._abort_ns = time.monotonic_ns()
        self._abort_reason = reason
        self._stop.set()
        with self._send_lock:  # after this no stream row can follow the trim
            self._link.send(self._trim_message)
            self._trim_ns = time.monotonic_ns()

    def run(self) -> StreamResult:
        """Stream every row at ``plan.rate_hz``; returns when done or aborted (then trim, release)."""
        plan = self.plan
        period_ns = int(round(1e9 / plan.rate_hz))
        result = StreamResult(n_samples=plan.n_samples)
        self._emit("stream_start", manoeuvre_id=plan.manoeuvre_id, mode=plan.stream_map.mode,
                   samples=plan.n_samples, rate_hz=plan.rate_hz)
        messages = [plan.message(row, **self._ids) for row in plan.outputs]
        # a fresh monitor seeds its heartbeat from the link's newest HEARTBEAT, which on a shared
        # link may be another ground station's (ArduPilot forwards them): wait for the vehicle's
        # own, or arming would abort at once with "no vehicle heartbeat received"
        deadline = time.monotonic() + self.rules.heartbeat_timeout_s
        while self.monitor.watch.last_heartbeat_s is None and time.monotonic() < deadline:
            if self._stop.wait(0.02):
                break
        self.monitor.arm()
        t0 = time.monotonic_ns() + period_ns
        lateness = result.lateness_s
        try:
            index, last = 0, len(messages) - 1
            while index <= last:
                due = t0 + index * period_ns
                if _sleep_until(due, self._stop):
                    break
                if index == 0:
                    # the table's time base starts when its first row goes out: a start that
                    # was itself late (a loaded machine) must not skip the first row
                    t0 = due = time.monotonic_ns()
                # A row more than one period late is stale: jump to the row due now, so the
                # surfaces follow the table's time base instead of replaying a burst.
                now_index = min(last, (time.monotonic_ns() - t0) // period_ns)
                if now_index > index:
                    result.rows_skipped += now_index - index
                    index = now_index
                    due = t0 + index * period_ns
                with self._send_lock:
                    if self._stop.is_set():
                        break
                    self._link.send(messages[index])
                    sent_at = time.monotonic_ns()
                    lateness.append((sent_at - due) / 1e9)
                    result.sent_ns.append((index, sent_at))
                result.rows_sent += 1
                index += 1
            else:
                result.completed = True
        finally:
            self.monitor.disarm()
            if not result.completed and not self._stop.is_set():
                self.abort("stream interrupted")
            self._hold_trim_and_release(period_ns)
            self.monitor.close()
        if self._stop.is_set() and not result.completed:
            result.aborted = True
            result.abort_reason = self._abort_reason
            if self._abort_ns is not None and self._trim_ns is not None:
                result.abort_to_trim_s = (self._trim_ns - self._abort_ns) / 1e9
            self._emit("stream_abort", reason=self._abort_reason, rows_sent=result.rows_sent)
        if lateness:
            values = np.asarray(lateness)
            result.lateness_p50_s = float(np.percentile(values, 50))
            result.lateness_p99_s = float(np.percentile(values, 99))
            result.lateness_max_s = float(values.max())
        self._emit("stream_end", completed=result.completed, rows_sent=result.rows_sent,
                   lateness_p99_s=result.lateness_p99_s)
        return result

    def _hold_trim_and_release(self, period_ns: int) -> None:
        hold_rows = max(1, int(self.trim_hold_s * 1e9 / period_ns))
        start = time.monotonic_ns()
        for k in range(hold_rows):
            _sleep_until(start + k * period_ns, None)
            self._link.send(self._trim_message)
        release = self.plan.release_message(**self._ids)
        if release is not None:
            for _ in range(3):  # a lost release would leave the channel overridden at trim
                self._link.send(release)

    def _emit(self, event: str, **fields: Any) -> None:
        if self._audit is not None:
            try:
                self._audit(event, **fields)
            except Exception:
                log.exception("stream audit callback failed for %s", event)


def _sleep_until(deadline_ns: int, stop: threading.Event | None) -> bool:
    """Sleep until ``deadline_ns`` (monotonic); spin the last 0.5 ms. True when ``stop`` was set."""
    while True:
        remaining = deadline_ns - time.monotonic_ns()
        if stop is not None and stop.is_set():
            return True
        if remaining <= 0:
            return False
        if remaining > 1_500_000:
            if stop is not None:
                if stop.wait((remaining - 1_000_000) / 1e9):
                    return True
            else:
                time.sleep((remaining - 1_000_000) / 1e9)
        elif remaining > 500_000:
            time.sleep(0.0002)


@dataclass(frozen=True)
class EchoServo:
    """Where the autopilot shows one streamed surface: SERVO_OUTPUT_RAW ``servo<n>_raw``.

    ``pwm_trim + pwm_per_deg · deflection_deg`` is the servo PWM the autopilot should output
    for a deflection (an aircraft profile's ``[outputs]`` servo side).
    """

    surface: str
    servo: int
    pwm_trim: float
    pwm_per_deg: float


@dataclass
class EchoResult:
    """RC_CHANNELS_OVERRIDE sent → SERVO_OUTPUT_RAW received showing it, per commanded step (s).

    A step is a row that moves a servo by more than twice the tolerance and is then held (within
    the tolerance) for at least ``hold_s`` (the plateaus of a multistep, not the rows of a ramp,
    which a 100 Hz SERVO_OUTPUT_RAW stream may never show). ``steps`` counts them, ``matched``
    those whose value was seen, ``latency_s`` holds one value per matched step.
    """

    steps: int = 0
    matched: int = 0
    latency_s: list[float] = field(default_factory=list)
    servo_messages: int = 0
    hold_s: float = 0.03

    def percentile_ms(self, q: float) -> float | None:
        """The ``q``-th percentile of the latencies, ms (None without matches)."""
        if not self.latency_s:
            return None
        return float(np.percentile(np.asarray(self.latency_s), q)) * 1e3


class ServoEcho:
    """Watch SERVO_OUTPUT_RAW while a stream runs, to measure how soon each row reaches the servos.

    Subscribe before :meth:`StreamingSession.run`, call :meth:`result` after it. A step's
    latency is from the moment its row was handed to the link to the first SERVO_OUTPUT_RAW
    received (monotonic time of this machine) whose servo is within ``tolerance_us`` of the
    expected PWM; it includes the uplink, the autopilot's loop, the SERVO_OUTPUT_RAW stream
    period and the downlink, so it is an upper bound of the command-to-servo delay by up to one
    stream period.

    Parameters
    ----------
    link : MessageLink
    servos : sequence of EchoServo
        The streamed surfaces as the autopilot's servo outputs show them.
    target_system : int
        The autopilot's system id.
    tolerance_us : float
        A servo value within this of the expected PWM shows the row (integer µs rounding of the
        RC input and of the servo mixing: ±2 µs).
    """

    def __init__(self, link: Any, servos: "list[EchoServo] | tuple[EchoServo, ...]", *, target_system: int = 1,
                 tolerance_us: float = 2.0) -> None:
        self.servos = tuple(servos)
        self.tolerance_us = tolerance_us
        self._target_system = target_system
        self._frames: list[tuple[int, tuple[int, ...]]] = []
        self._lock = threading.Lock()
        self._unsubscribe = link.subscribe(self._on_message, types=("SERVO_OUTPUT_RAW",))

    def _on_message(self, received: Any) -> None:
        msg = received.msg
        if msg.get_srcSystem() != self._target_system or getattr(msg, "port", 0) != 0:
            return
        values = tuple(int(getattr(msg, f"servo{s.servo}_raw", 0) or 0) for s in self.servos)
        with self._lock:
            self._frames.append((time.monotonic_ns(), values))

    def close(self) -> None:
        """Stop listening (idempotent)."""
        unsubscribe, self._unsubscribe = self._unsubscribe, None
        if unsubscribe is not None:
            unsubscribe()

    def expected_pwm(self, plan: StreamPlan) -> np.ndarray:
        """The servo PWM each plan row should produce, shape (n_samples, len(servos))."""
        columns = []
        outputs = {o.surface: (k, o) for k, o in enumerate(plan.stream_map.outputs)}
        for servo in self.servos:
            if servo.surface not in outputs:
                raise StreamMapError(f"echo servo of the {servo.surface}, which the stream map does not move")
            k, out = outputs[servo.surface]
            deflection = (plan.outputs[:, k] - out.trim) / out.scale_per_deg
            columns.append(servo.pwm_trim + servo.pwm_per_deg * deflection)
        return np.column_stack(columns)

    def result(self, plan: StreamPlan, stream: StreamResult, *, hold_s: float = 0.03,
               window_s: float = 0.1) -> EchoResult:
        """Latency of every step of ``stream`` (a finished run of ``plan``).

        A step's value is looked for from its send until ``window_s`` after the row that ends
        its hold was sent (a later row changes the servo again).
        """
        self.close()
        with self._lock:
            frames = list(self._frames)
        expected = self.expected_pwm(plan)
        out = EchoResult(servo_messages=len(frames), hold_s=hold_s)
        times = [t for t, _ in frames]
        sends = stream.sent_ns
        tol = self.tolerance_us
        end_ns = sends[-1][1] + int(window_s * 1e9) if sends else 0
        for position in range(1, len(sends)):
            index, sent_at = sends[position]
            row, previous = expected[index], expected[sends[position - 1][0]]
            moved = np.abs(row - previous) > 2 * tol
            if not moved.any():
                continue
            until = next((t for i, t in sends[position + 1:] if np.any(np.abs(expected[i] - row) > tol)), end_ns)
            if (until - sent_at) / 1e9 < hold_s:
                continue  # a ramp row: on the servos for less than hold_s
            out.steps += 1
            horizon = until + int(window_s * 1e9)
            for t, values in frames[int(np.searchsorted(times, sent_at)):]:
                if t > horizon:
                    break
                if all(abs(values[j] - row[j]) <= tol for j in np.flatnonzero(moved)):
                    out.matched += 1
                    out.latency_s.append((t - sent_at) / 1e9)
                    break
        return out
