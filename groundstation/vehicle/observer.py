"""What the ground station knows of the vehicle from its telemetry (no commands are sent here).

:class:`VehicleObserver` is fed every message from the vehicle and keeps what the pre-start
checks, the player-state waits and the refusal texts need: heartbeat age and mode, V_TAS and
its steadiness, bank, rates, the player's NAMED_VALUE_INT state and the recent STATUSTEXTs.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Iterable
from typing import Any

from protocol.mavlink import mavlink
from protocol.player import NAMED_ABORT, NAMED_CRC, NAMED_INDEX, NAMED_STATE, PLAYER_STATES

from ..envelope.monitor import ChannelLocator
from ..envelope.sources import SourceDecoder, TelemetrySources
from .errors import LinkLost
from .reports import VehicleSnapshot

__all__ = ["VehicleObserver", "STEADY_WINDOW_S"]

#: V_TAS steadiness is judged over this window (s).
STEADY_WINDOW_S = 2.0


class VehicleObserver:
    """The vehicle as last heard, from the messages of one (sysid, compid).

    Parameters
    ----------
    target_component : int
        The autopilot's component id (HEARTBEATs of other components are not the vehicle's).
    channels : ChannelLocator, optional
        Where V_TAS lives in DEBUG_FLOAT_ARRAY (default: the protocol's layout).
    sources : TelemetrySources, optional
        Where V_TAS comes from (default: the project's SITL; an aircraft profile names its own).
    """

    def __init__(self, *, target_component: int = 1, channels: ChannelLocator | None = None,
                 sources: TelemetrySources | None = None) -> None:
        self.target_component = target_component
        self._decoder = SourceDecoder(sources or TelemetrySources(), channels or ChannelLocator())
        self._hb_t: float | None = None
        self._custom_mode: int | None = None
        self._motors_armed: bool | None = None
        self._v_tas: deque[tuple[float, float]] = deque()
        self._phi_deg: float | None = None
        self._rates_deg_s: tuple[float, float, float] | None = None
        self._telemetry_t: float | None = None
        self._named: dict[str, int] = {}
        self._statustext: deque[tuple[float, str]] = deque(maxlen=32)
        self._state_changed = threading.Condition()

    def observe(self, msg: Any, kind: str, now: float) -> None:
        """Take one message from the vehicle (``kind`` = its type, ``now`` = ``time.monotonic()``)."""
        if kind == "HEARTBEAT":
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
        elif kind in ("DEBUG_FLOAT_ARRAY", "VFR_HUD"):
            sample = self._decoder.decode(kind, msg, now)
            if sample is not None and sample.v_tas_m_s is not None:
                self._add_v_tas(now, sample.v_tas_m_s)

    @property
    def channels(self) -> ChannelLocator:
        """Where the engineering channels are (the vehicle's channel map, once read)."""
        return self._decoder.channels

    @channels.setter
    def channels(self, locator: ChannelLocator) -> None:
        self._decoder.channels = locator

    @property
    def sources(self) -> TelemetrySources:
        """Where V_TAS comes from."""
        return self._decoder.sources

    @sources.setter
    def sources(self, sources: TelemetrySources) -> None:
        self._decoder = SourceDecoder(sources, self._decoder.channels)

    def _add_v_tas(self, now: float, v: float) -> None:
        if not math.isfinite(v):
            return
        self._v_tas.append((now, v))
        self._telemetry_t = now
        while self._v_tas and self._v_tas[0][0] < now - STEADY_WINDOW_S:
            self._v_tas.popleft()

    def recent_refusal_text(self, *, since: float) -> str | None:
        """The text of the newest ``HPG: ...`` STATUSTEXT heard at or after ``since`` (monotonic s)."""
        for t, text in reversed(self._statustext):
            if t >= since and text.startswith("HPG:"):
                return text[4:].strip()
        return None

    def snapshot(self) -> VehicleSnapshot:
        """The vehicle as last heard (see :class:`VehicleSnapshot`)."""
        now = time.monotonic()
        samples = [v for t, v in list(self._v_tas) if t >= now - STEADY_WINDOW_S]
        v_now = samples[-1] if samples else None
        std = None
        if len(samples) >= 2:
            mean = sum(samples) / len(samples)
            std = math.sqrt(sum((v - mean) ** 2 for v in samples) / len(samples))
        named = dict(self._named)
        state = named.get(NAMED_STATE)
        crc = named.get(NAMED_CRC)
        return VehicleSnapshot(
            heartbeat_age_s=None if self._hb_t is None else now - self._hb_t,
            custom_mode=self._custom_mode,
            v_tas_m_s=v_now, v_tas_std_m_s=std, phi_deg=self._phi_deg,
            player_state=None if state is None else (PLAYER_STATES[state] if 0 <= state < len(PLAYER_STATES)
                                                     else f"STATE_{state}"),
            player_index=named.get(NAMED_INDEX),
            telemetry_age_s=None if self._telemetry_t is None else now - self._telemetry_t,
            player_crc32=None if crc is None else crc & 0xFFFFFFFF,
            last_abort_code=named.get(NAMED_ABORT),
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
            while self._named.get(NAMED_STATE) not in indices:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    current = self._named.get(NAMED_STATE)
                    raise LinkLost(f"player state {sorted(wanted)} not reached in {timeout_s:.1f} s "
                                   f"(now {PLAYER_STATES[current] if current is not None else 'unknown'})")
                self._state_changed.wait(remaining)
            return PLAYER_STATES[self._named[NAMED_STATE]]


def _text(value: Any) -> str:
    if isinstance(value, (bytes, bytearray)):
        value = value.decode("utf-8", errors="replace")
    return str(value).split("\x00", 1)[0]
