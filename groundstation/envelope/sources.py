"""Which MAVLink telemetry feeds each envelope quantity, in order of preference.

An autopilot publishes V_TAS, n_z and loads in different messages: the project's SITL (the
HAP-alpha vehicle) sends its five-hole-probe V_TAS, n_z and load ratios as DEBUG_FLOAT_ARRAY
engineering channels (located by its channel map), ArduPilot sends only its standard messages
(VFR_HUD airspeed, SCALED_IMU accelerations). :class:`TelemetrySources` names, per quantity, the
sources to read, best first; :class:`SourceDecoder` turns a message into an
:class:`~.rules.EnvelopeSample` with them. A later source is used only while every earlier one
of the same quantity has been silent for ``fallback_after_s`` (the default sources are exactly
the rule the monitor had before: the engineering array, then VFR_HUD / HIGHRES_IMU after 1 s).

Sources (``SOURCE_UNITS`` lists them with their units):

``channel:fhp.v_tas``, ``channel:air.nz``, ``channel:loads``
    The vehicle's DEBUG_FLOAT_ARRAY channels (``loads``: the largest ``loads.*ratio*`` channel).
``VFR_HUD.airspeed``
    Taken as true airspeed, m/s.
``VFR_HUD.airspeed_eas``
    Equivalent airspeed (what ArduPilot reports: its airspeed sensor or estimate), converted
    to true airspeed with the ISA density at ``VFR_HUD.alt`` (m above mean sea level).
``HIGHRES_IMU.zacc``
    Body z specific force, m/s²: n_z = −zacc / g.
``SCALED_IMU.zacc``, ``SCALED_IMU2.zacc``
    Body z specific force, mG: n_z = −zacc / 1000.
``ATTITUDE.roll``
    Bank angle (rad, reported in deg).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from .rules import EnvelopeRuleError, EnvelopeSample

__all__ = ["TelemetrySources", "SourceDecoder", "SOURCE_UNITS", "QUANTITY_SOURCES", "isa_eas_to_tas"]

GRAVITY_M_S2 = 9.80665
_RHO0_KG_M3 = 1.225

#: Every source a profile may name, per envelope quantity, with its unit and meaning.
QUANTITY_SOURCES: Mapping[str, Mapping[str, str]] = {
    "v_tas": {
        "channel:fhp.v_tas": "m/s, DEBUG_FLOAT_ARRAY channel fhp.v_tas of the vehicle's channel map",
        "VFR_HUD.airspeed": "m/s, taken as true airspeed",
        "VFR_HUD.airspeed_eas": "m/s equivalent airspeed, converted to true airspeed by the ISA density at VFR_HUD.alt",
    },
    "nz": {
        "channel:air.nz": "-, DEBUG_FLOAT_ARRAY channel air.nz",
        "HIGHRES_IMU.zacc": "m/s^2 body z specific force, n_z = -zacc / g",
        "SCALED_IMU.zacc": "mG body z specific force, n_z = -zacc / 1000",
        "SCALED_IMU2.zacc": "mG body z specific force of the second IMU, n_z = -zacc / 1000",
    },
    "load_ratio": {
        "channel:loads": "-, the largest DEBUG_FLOAT_ARRAY loads.*ratio* channel",
    },
    "bank": {
        "ATTITUDE.roll": "rad, reported in deg",
    },
}
SOURCE_UNITS = {name: unit for sources in QUANTITY_SOURCES.values() for name, unit in sources.items()}
_MESSAGE_OF = {name: ("DEBUG_FLOAT_ARRAY" if name.startswith("channel:") else name.split(".")[0])
               for name in SOURCE_UNITS}


def isa_eas_to_tas(eas_m_s: float, altitude_m: float) -> float:
    """True airspeed from equivalent airspeed at a pressure altitude in the ISA troposphere.

    Parameters
    ----------
    eas_m_s : float
        Equivalent airspeed, m/s.
    altitude_m : float
        Altitude above mean sea level, m (clamped to 0 ... 11,000 m).

    >>> round(isa_eas_to_tas(22.0, 600.0), 3)
    22.665
    """
    h = min(max(float(altitude_m), 0.0), 11_000.0)
    density = _RHO0_KG_M3 * (1.0 - 2.25577e-5 * h) ** 4.2559
    return eas_m_s * math.sqrt(_RHO0_KG_M3 / density)


@dataclass(frozen=True)
class TelemetrySources:
    """Per envelope quantity, the telemetry sources to read, best first (see the module docstring).

    The defaults are the project's SITL (HAP-alpha): engineering channels first, the standard
    messages after ``fallback_after_s`` without them. An empty tuple means the vehicle does not
    publish that quantity (e.g. no load channels on ArduPilot): its rules are then not evaluated
    and a timeout never counts it.

    Attributes
    ----------
    v_tas, nz, load_ratio, bank : tuple of str
        Source names of :data:`QUANTITY_SOURCES`.
    fallback_after_s : float
        A later source is used when the earlier ones have been silent this long, s.
    """

    v_tas: tuple[str, ...] = ("channel:fhp.v_tas", "VFR_HUD.airspeed")
    nz: tuple[str, ...] = ("channel:air.nz", "HIGHRES_IMU.zacc")
    load_ratio: tuple[str, ...] = ("channel:loads",)
    bank: tuple[str, ...] = ("ATTITUDE.roll",)
    fallback_after_s: float = field(default=1.0)

    def __post_init__(self) -> None:
        for quantity, allowed in QUANTITY_SOURCES.items():
            value = getattr(self, quantity)
            if isinstance(value, str) or not isinstance(value, Sequence):
                raise EnvelopeRuleError(f"telemetry.{quantity} = {value!r} must be a list of source names")
            value = tuple(value)
            object.__setattr__(self, quantity, value)
            for name in value:
                if name not in allowed:
                    raise EnvelopeRuleError(f"telemetry.{quantity}: unknown source {name!r} "
                                            f"(known: {', '.join(allowed)})")
            if len(set(value)) != len(value):
                raise EnvelopeRuleError(f"telemetry.{quantity} = {list(value)} names a source twice")
        if not self.bank:
            raise EnvelopeRuleError("telemetry.bank must name a source (the bank rule and the pre-start "
                                    "wings-level check need it)")
        if not self.v_tas:
            raise EnvelopeRuleError("telemetry.v_tas must name a source (the speed rules need it)")
        limit = self.fallback_after_s
        if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not 0 < limit <= 10:
            raise EnvelopeRuleError(f"telemetry.fallback_after_s = {limit!r} must be in (0, 10] s")

    @property
    def message_types(self) -> tuple[str, ...]:
        """The MAVLink message types the sources read (HEARTBEAT first), without duplicates."""
        out = ["HEARTBEAT"]
        for quantity in QUANTITY_SOURCES:
            for name in getattr(self, quantity):
                kind = _MESSAGE_OF[name]
                if kind not in out:
                    out.append(kind)
        return tuple(out)

    @property
    def uses_channels(self) -> bool:
        """Whether any source is a DEBUG_FLOAT_ARRAY channel (the vehicle's channel map is needed)."""
        return any(n.startswith("channel:") for q in QUANTITY_SOURCES for n in getattr(self, q))

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists of names), the inverse of :meth:`from_dict`."""
        return {f.name: (list(getattr(self, f.name)) if f.name != "fallback_after_s" else self.fallback_after_s)
                for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TelemetrySources":
        """Build from plain values; missing quantities keep their defaults, unknown keys are refused."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise EnvelopeRuleError(f"telemetry: unknown field {unknown[0]!r} (known: {', '.join(sorted(known))})")
        return cls(**dict(data))


class SourceDecoder:
    """Turn telemetry messages into :class:`EnvelopeSample` objects by :class:`TelemetrySources`.

    Not thread-safe: call it from one thread (the link's receive thread).

    Parameters
    ----------
    sources : TelemetrySources
    channels : ChannelLocator-like
        Has ``v_tas``, ``nz`` (``(array_id, index)`` or None) and ``load_ratios``; read at every
        call, so a channel map that arrives later is used from then on.
    """

    def __init__(self, sources: TelemetrySources, channels: Any) -> None:
        self.sources = sources
        self.channels = channels
        self._rank = {q: {name: i for i, name in enumerate(getattr(sources, q))} for q in QUANTITY_SOURCES}
        self._last = {q: [-math.inf] * len(getattr(sources, q)) for q in QUANTITY_SOURCES}

    def _accept(self, quantity: str, name: str, now: float) -> bool:
        rank = self._rank[quantity].get(name)
        if rank is None:
            return False
        last = self._last[quantity]
        last[rank] = now
        wait = self.sources.fallback_after_s
        return all(now - last[i] >= wait for i in range(rank))

    def decode(self, kind: str, msg: Any, now: float) -> EnvelopeSample | None:
        """The sample in ``msg`` (a pymavlink message of type ``kind``), or None when it has none."""
        values: dict[str, float] = {}
        if kind == "DEBUG_FLOAT_ARRAY":
            ch, array_id, data = self.channels, msg.array_id, msg.data
            if ch.v_tas is not None and ch.v_tas[0] == array_id and self._accept("v_tas", "channel:fhp.v_tas", now):
                values["v_tas_m_s"] = float(data[ch.v_tas[1]])
            if ch.nz is not None and ch.nz[0] == array_id and self._accept("nz", "channel:air.nz", now):
                values["nz"] = float(data[ch.nz[1]])
            ratios = [float(data[i]) for a, i in ch.load_ratios if a == array_id]
            if ratios and self._accept("load_ratio", "channel:loads", now):
                values["load_ratio"] = max(ratios)
        elif kind == "ATTITUDE":
            if self._accept("bank", "ATTITUDE.roll", now):
                values["phi_deg"] = math.degrees(msg.roll)
        elif kind == "VFR_HUD":
            if self._accept("v_tas", "VFR_HUD.airspeed", now):
                values["v_tas_m_s"] = float(msg.airspeed)
            elif self._accept("v_tas", "VFR_HUD.airspeed_eas", now):
                values["v_tas_m_s"] = isa_eas_to_tas(float(msg.airspeed), float(msg.alt))
        elif kind == "HIGHRES_IMU":
            if self._accept("nz", "HIGHRES_IMU.zacc", now):
                values["nz"] = -float(msg.zacc) / GRAVITY_M_S2
        elif kind in ("SCALED_IMU", "SCALED_IMU2"):
            if self._accept("nz", f"{kind}.zacc", now):
                values["nz"] = -float(msg.zacc) / 1000.0
        if not values:
            return None
        return EnvelopeSample(t_s=now, **values)
