"""The live envelope monitor: an :class:`EnvelopeWatch` on a MAVLink link.

The receive thread of the link decodes each envelope packet into an :class:`EnvelopeSample`,
runs the watch and, when the watch says abort while a manoeuvre is armed or running, calls
``on_abort(status)`` right there: no queue, no thread hop between the violating packet and the
abort command. A small timer thread checks telemetry and heartbeat loss and feeds the slower
consumers (``on_status`` for the live stream, ``on_alert`` for the audit log / MCAP events).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .rules import Alert, EnvelopeRules, EnvelopeSample, EnvelopeStatus
from .sources import SourceDecoder, TelemetrySources
from .watch import EnvelopeWatch

__all__ = ["EnvelopeMonitor", "ChannelLocator", "ChannelMapError", "ENVELOPE_MESSAGE_TYPES"]

log = logging.getLogger(__name__)

#: The message types the default sources (the project's SITL) read.
ENVELOPE_MESSAGE_TYPES = TelemetrySources().message_types


class ChannelMapError(ValueError):
    """The vehicle's channel map is malformed (names the field)."""


@dataclass(frozen=True)
class ChannelLocator:
    """Where the envelope quantities sit in the vehicle's DEBUG_FLOAT_ARRAY arrays.

    Attributes
    ----------
    v_tas : (array_id, index) or None
        Five-hole-probe true airspeed (m/s), channel ``fhp.v_tas``.
    nz : (array_id, index) or None
        Vertical load factor at the c.g. (-), channel ``air.nz``.
    load_ratios : tuple of (array_id, index)
        Load / target-load ratio channels (``loads.*ratio*``); the largest one is monitored.
    """

    v_tas: tuple[int, int] | None = (1, 0)
    nz: tuple[int, int] | None = (5, 0)
    load_ratios: tuple[tuple[int, int], ...] = ()
    names: Mapping[str, tuple[int, int]] = field(default_factory=dict)

    @classmethod
    def from_channel_map(cls, channel_map: Mapping[str, Any] | str | bytes) -> "ChannelLocator":
        """Build from the vehicle's ``/hapgs/channel_map.json`` (a dict, or its JSON text).

        Raises
        ------
        ChannelMapError
            When a field is missing or has the wrong type.
        """
        if isinstance(channel_map, (str, bytes)):
            try:
                channel_map = json.loads(channel_map)
            except ValueError as exc:
                raise ChannelMapError(f"channel map is not JSON: {exc}") from exc
        if not isinstance(channel_map, Mapping) or not isinstance(channel_map.get("arrays"), list):
            raise ChannelMapError("channel map needs a list field 'arrays'")
        names: dict[str, tuple[int, int]] = {}
        for a, array in enumerate(channel_map["arrays"]):
            try:
                array_id = int(array["array_id"])
                for channel in array["channels"]:
                    names[str(channel["name"])] = (array_id, int(channel["index"]))
            except (KeyError, TypeError, ValueError) as exc:
                raise ChannelMapError(f"channel map arrays[{a}] malformed: {exc!r}") from exc
        ratios = tuple(loc for name, loc in sorted(names.items())
                       if name.startswith("loads.") and "ratio" in name and name != "loads.ratio_max")
        if "loads.ratio_max" in names:
            ratios = (names["loads.ratio_max"],)
        return cls(v_tas=names.get("fhp.v_tas"), nz=names.get("air.nz"), load_ratios=ratios, names=names)


class EnvelopeMonitor:
    """Run an :class:`EnvelopeWatch` on every envelope packet of ``link``.

    Parameters
    ----------
    link : telemetry.link.api.MessageLink
        The vehicle link (subscribed to at once; :meth:`close` unsubscribes).
    rules : EnvelopeRules
        Limits.
    on_abort : callable(EnvelopeStatus)
        Called once per arming, synchronously on the receive thread, with the first status
        that says abort. Must only *send* (e.g. ``VehicleClient.send_abort``), never wait for
        a reply: the reply arrives on this same thread.
    on_status : callable(EnvelopeStatus), optional
        Called from the monitor's timer thread at ``status_rate_hz`` and at once when the set
        of alerts changes.
    on_alert : callable(Alert, EnvelopeStatus), optional
        Called from the timer thread once for each newly raised alert (rule and severity).
    armed : bool
        Start armed (aborts) or disarmed (alerts only).
    channels : ChannelLocator, optional
        Where V_TAS, n_z and the load ratios live (default: the protocol's array layout).
    sources : TelemetrySources, optional
        Which messages feed each quantity, best first (default: the engineering channels, then
        VFR_HUD / HIGHRES_IMU; an aircraft profile names its own).
    target_system : int or None
        Only packets from this MAVLink system are envelope data; ``None`` takes every packet
        (for a link that already hears only the vehicle, ``groundstation.vehicle.identity``).
    status_rate_hz, tick_s : float
        Live-status rate (Hz) and the timeout-check period (s).
    clock : callable() -> float
        Monotonic seconds (tests replace it only to replay recordings).
    """

    def __init__(self, link: Any, rules: EnvelopeRules, *, on_abort: Callable[[EnvelopeStatus], Any],
                 on_status: Callable[[EnvelopeStatus], Any] | None = None,
                 on_alert: Callable[[Alert, EnvelopeStatus], Any] | None = None,
                 armed: bool = False, channels: ChannelLocator | None = None, target_system: int | None = 1,
                 status_rate_hz: float = 10.0, tick_s: float = 0.05,
                 clock: Callable[[], float] = time.monotonic, sources: TelemetrySources | None = None) -> None:
        self.rules = rules
        self.sources = sources or TelemetrySources()
        self._decoder = SourceDecoder(self.sources, channels or ChannelLocator())
        self._watch = EnvelopeWatch(rules)
        self._on_abort = on_abort
        self._on_status = on_status
        self._on_alert = on_alert
        self._target_system = target_system
        self._clock = clock
        self._lock = threading.Lock()
        self._armed = armed
        self._fired = False
        self._latest: EnvelopeStatus | None = None
        self._status_period_s = 1.0 / status_rate_hz
        self._tick_s = tick_s
        self._closed = threading.Event()
        #: Number of envelope packets processed, and of callback errors (logged, never raised).
        self.packets = 0
        self.callback_errors = 0
        #: Status that triggered the last ``on_abort`` call.
        self.abort_status: EnvelopeStatus | None = None
        #: The received message whose sample triggered the last ``on_abort`` (``None``: a timeout did).
        self.abort_trigger: Any = None
        self._seed_heartbeat(link)
        self._unsubscribe = link.subscribe(self._on_message, types=self.sources.message_types)
        self._thread = threading.Thread(target=self._run_timer, name="envelope-monitor", daemon=True)
        self._thread.start()

    def _seed_heartbeat(self, link: Any) -> None:
        """Start from the link's last vehicle heartbeat, if it keeps one (MavlinkLink.last)."""
        last = getattr(link, "last", None)
        received = last("HEARTBEAT") if callable(last) else None
        if received is None or (self._target_system is not None
                                and received.msg.get_srcSystem() != self._target_system):
            return
        age_s = max(0.0, (time.time_ns() - received.recv_time_ns) / 1e9)
        self._watch.note_heartbeat(self._clock() - age_s)

    # -- control ------------------------------------------------------------------------
    def arm(self) -> None:
        """Abort from now on (a manoeuvre is about to start or runs); re-arms the one-shot abort."""
        with self._lock:
            self._armed = True
            self._fired = False
        status = self._latest
        if status is not None and status.abort:
            self._fire(status)

    def disarm(self) -> None:
        """Stop aborting (alerts continue)."""
        with self._lock:
            self._armed = False
            self._fired = False

    @property
    def channels(self) -> ChannelLocator:
        """Where the engineering channels are (a new channel map may be set while running)."""
        return self._decoder.channels

    @channels.setter
    def channels(self, locator: ChannelLocator) -> None:
        self._decoder.channels = locator

    @property
    def armed(self) -> bool:
        """Whether an envelope violation now calls ``on_abort``."""
        return self._armed

    def latest(self) -> EnvelopeStatus | None:
        """Most recent status (from a packet or a timeout check)."""
        return self._latest

    @property
    def watch(self) -> EnvelopeWatch:
        """The underlying pure watch (counters, trends)."""
        return self._watch

    def close(self) -> None:
        """Unsubscribe and stop the timer thread (idempotent)."""
        if self._closed.is_set():
            return
        self._closed.set()
        try:
            self._unsubscribe()
        finally:
            if self._thread is not threading.current_thread():
                self._thread.join(timeout=2.0)

    def __enter__(self) -> "EnvelopeMonitor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- receive path -------------------------------------------------------------------
    def _on_message(self, received: Any) -> None:
        msg = received.msg
        if self._target_system is not None and msg.get_srcSystem() != self._target_system:
            return
        now = self._clock()
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            with self._lock:
                self._watch.note_heartbeat(now)
            return
        sample = self._decode(kind, msg, now)
        if sample is None:
            return
        with self._lock:
            status = self._watch.update(sample)
            self.packets += 1
        self._latest = status
        if status.abort and self._armed and not self._fired:
            self._fire(status, received)

    def _decode(self, kind: str, msg: Any, now: float) -> EnvelopeSample | None:
        return self._decoder.decode(kind, msg, now)

    def _fire(self, status: EnvelopeStatus, trigger: Any = None) -> None:
        with self._lock:
            if self._fired or not self._armed:
                return
            self._fired = True
        self.abort_status = status
        self.abort_trigger = trigger
        try:
            self._on_abort(status)
        except Exception:  # an abort path must never kill the receive thread
            self.callback_errors += 1
            log.exception("envelope on_abort callback failed")

    # -- timer thread -------------------------------------------------------------------
    def _run_timer(self) -> None:
        last_emit = -math.inf
        active: set[tuple[str, str]] = set()
        while not self._closed.wait(self._tick_s):
            now = self._clock()
            with self._lock:
                status = self._watch.check_timeouts(now)
            self._latest = status
            if status.abort and self._armed and not self._fired:
                self._fire(status)
            keys = {(a.rule, a.severity) for a in status.alerts}
            new = [a for a in status.alerts if (a.rule, a.severity) not in active]
            changed = keys != active
            active = keys
            for alert in new:
                self._call(self._on_alert, alert, status)
            if self._on_status is not None and (changed or now - last_emit >= self._status_period_s):
                last_emit = now
                self._call(self._on_status, status)

    def _call(self, callback: Callable[..., Any] | None, *args: Any) -> None:
        if callback is None:
            return
        try:
            callback(*args)
        except Exception:
            self.callback_errors += 1
            log.exception("envelope monitor callback failed")

