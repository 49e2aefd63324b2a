"""The channel map: raw MAVLink values → named engineering channels with units.

``DEBUG_FLOAT_ARRAY`` arrays are decoded with the vehicle's own map (JSON, served over MAVLink
FTP at ``/hapgs/channel_map.json``, format in docs/protocol.md "Channel map"). A fixed table
(:data:`STANDARD_CHANNELS`) turns standard messages into channels too, converting to SI
where MAVLink is not (hPa → Pa, cm/s → m/s, degE7 → deg, PWM → deg relative to trim).

Errors::

    ChannelMapError(ValueError)   the JSON is not a valid channel map (names the field)

Examples
--------
>>> cmap = ChannelMap.from_json(b'{"version": 1, "arrays": [{"array_id": 1, "name": "FHP",'
...     b' "channels": [{"index": 0, "name": "fhp.v_tas", "unit": "m/s"}]}]}')
>>> cmap.unit("fhp.v_tas")
'm/s'
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ChannelMapError",
    "ChannelDef",
    "ArrayDef",
    "ChannelMap",
    "ServoOutput",
    "STANDARD_CHANNELS",
    "eas_to_tas_isa",
]

_PWM_TRIM_US = 1500.0
_PWM_HALF_RANGE_US = 500.0


class ChannelMapError(ValueError):
    """A channel map that cannot be used; the message names the offending field."""


@dataclass(frozen=True, slots=True)
class ChannelDef:
    """One engineering channel: ``name`` (e.g. ``fhp.v_tas``), ``unit``, where it comes from."""

    name: str
    unit: str
    array_id: int | None = None
    index: int | None = None
    location_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    description: str = ""


@dataclass(frozen=True, slots=True)
class ArrayDef:
    """One ``DEBUG_FLOAT_ARRAY`` layout."""

    array_id: int
    name: str
    channels: tuple[ChannelDef, ...]


# message type -> (channel, field, scale, offset, unit); value = raw * scale + offset
STANDARD_CHANNELS: Mapping[str, tuple[tuple[str, str, float, float, str], ...]] = {
    "ATTITUDE": (
        ("att.phi", "roll", 1.0, 0.0, "rad"), ("att.theta", "pitch", 1.0, 0.0, "rad"),
        ("att.psi", "yaw", 1.0, 0.0, "rad"), ("att.p", "rollspeed", 1.0, 0.0, "rad/s"),
        ("att.q", "pitchspeed", 1.0, 0.0, "rad/s"), ("att.r", "yawspeed", 1.0, 0.0, "rad/s"),
    ),
    "VFR_HUD": (
        ("hud.airspeed", "airspeed", 1.0, 0.0, "m/s"), ("hud.groundspeed", "groundspeed", 1.0, 0.0, "m/s"),
        ("hud.heading", "heading", 1.0, 0.0, "deg"), ("hud.throttle", "throttle", 1.0, 0.0, "%"),
        ("hud.alt", "alt", 1.0, 0.0, "m"), ("hud.climb", "climb", 1.0, 0.0, "m/s"),
    ),
    "SCALED_IMU": (  # ArduPilot's first IMU: mG and mrad/s
        ("imu1.ax", "xacc", 9.80665e-3, 0.0, "m/s^2"), ("imu1.ay", "yacc", 9.80665e-3, 0.0, "m/s^2"),
        ("imu1.az", "zacc", 9.80665e-3, 0.0, "m/s^2"), ("imu1.p", "xgyro", 1e-3, 0.0, "rad/s"),
        ("imu1.q", "ygyro", 1e-3, 0.0, "rad/s"), ("imu1.r", "zgyro", 1e-3, 0.0, "rad/s"),
    ),
    "HIGHRES_IMU": (
        ("imu.ax", "xacc", 1.0, 0.0, "m/s^2"), ("imu.ay", "yacc", 1.0, 0.0, "m/s^2"),
        ("imu.az", "zacc", 1.0, 0.0, "m/s^2"), ("imu.p", "xgyro", 1.0, 0.0, "rad/s"),
        ("imu.q", "ygyro", 1.0, 0.0, "rad/s"), ("imu.r", "zgyro", 1.0, 0.0, "rad/s"),
        ("imu.p_abs", "abs_pressure", 100.0, 0.0, "Pa"), ("imu.p_diff", "diff_pressure", 100.0, 0.0, "Pa"),
    ),
    "SCALED_PRESSURE": (
        ("baro.p_static", "press_abs", 100.0, 0.0, "Pa"), ("baro.p_diff", "press_diff", 100.0, 0.0, "Pa"),
        ("baro.temperature", "temperature", 0.01, 0.0, "degC"),
    ),
    "SERVO_OUTPUT_RAW": (
        ("servo.stabiliser_pwm", "servo1_raw", 1.0, 0.0, "us"), ("servo.aileron_pwm", "servo2_raw", 1.0, 0.0, "us"),
        ("servo.rudder_pwm", "servo3_raw", 1.0, 0.0, "us"),
    ),
    "GLOBAL_POSITION_INT": (
        ("pos.lat", "lat", 1e-7, 0.0, "deg"), ("pos.lon", "lon", 1e-7, 0.0, "deg"),
        ("pos.alt", "alt", 1e-3, 0.0, "m"), ("pos.relative_alt", "relative_alt", 1e-3, 0.0, "m"),
        ("pos.vn", "vx", 0.01, 0.0, "m/s"), ("pos.ve", "vy", 0.01, 0.0, "m/s"),
        ("pos.vd", "vz", 0.01, 0.0, "m/s"), ("pos.heading", "hdg", 0.01, 0.0, "deg"),
    ),
}
# servo PWM → deflection relative to trim (deg), using the surface position limits
_SERVO_DEG = (("servo.stabiliser", "servo1_raw", "stabiliser"), ("servo.aileron", "servo2_raw", "aileron"),
              ("servo.rudder", "servo3_raw", "rudder"))

# The layout docs/protocol.md fixes; used only when the vehicle's own map is unavailable.
_PROTOCOL_ARRAYS = (
    (1, "FHP", (("fhp.v_tas", "m/s"), ("fhp.alpha", "deg"), ("fhp.beta", "deg"), ("fhp.p_static", "Pa"), ("fhp.p_total", "Pa"))),
    (2, "SURF", (("surf.cmd_stabiliser", "deg"), ("surf.cmd_aileron", "deg"), ("surf.cmd_rudder", "deg"),
                 ("surf.act_stabiliser", "deg"), ("surf.act_aileron", "deg"), ("surf.act_rudder", "deg"))),
    (5, "AIR", (("air.nz", "-"), ("air.v_tas", "m/s"), ("air.alpha", "deg"), ("air.beta", "deg"),
                ("air.ax", "m/s^2"), ("air.ay", "m/s^2"), ("air.az", "m/s^2"))),
)


_SURFACES = ("stabiliser", "aileron", "rudder")
_RHO0_KG_M3 = 1.225


def eas_to_tas_isa(eas_m_s: float, altitude_m: float) -> float:
    """True airspeed from equivalent airspeed by the ISA troposphere density at ``altitude_m`` (m AMSL).

    The same formula as ``groundstation.envelope.isa_eas_to_tas`` (this room imports no other;
    a test keeps them equal).

    >>> round(eas_to_tas_isa(22.0, 697.0), 2)
    22.75
    """
    h = min(max(float(altitude_m), 0.0), 11_000.0)
    return eas_m_s * math.sqrt(_RHO0_KG_M3 / (_RHO0_KG_M3 * (1.0 - 2.25577e-5 * h) ** 4.2559))


@dataclass(frozen=True, slots=True)
class ServoOutput:
    """Where one surface shows in SERVO_OUTPUT_RAW: ``servo<servo>_raw``, deflection =
    (PWM − ``pwm_trim``) / ``pwm_per_deg`` deg (an aircraft profile's ``[outputs]``)."""

    surface: str
    servo: int
    pwm_trim: float
    pwm_per_deg: float


class ChannelMap:
    """Decodes messages into ``{channel: value}``; build with :meth:`from_json`.

    Parameters
    ----------
    arrays : sequence of ArrayDef
        The vehicle's DEBUG_FLOAT_ARRAY layouts (none for an autopilot that publishes no
        engineering channels, e.g. ArduPilot: their channels are then absent, not empty).
    surface_limits_deg : mapping, optional
        Position limits of the project's SITL servo scaling (±500 µs at ± the limit).
    servo_outputs : sequence of ServoOutput, optional
        The aircraft's SERVO_OUTPUT_RAW mapping; default the project's SITL (servo1..3).
    airspeed : {"tas", "eas"}
        What VFR_HUD.airspeed is. ``"eas"`` (ArduPilot) adds the channel ``hud.v_tas``: true
        airspeed by the ISA density at VFR_HUD.alt.
    """

    def __init__(self, arrays: Sequence[ArrayDef], *, surface_limits_deg: Mapping[str, float] | None = None,
                 servo_outputs: Sequence[ServoOutput] | None = None, airspeed: str = "tas") -> None:
        self.arrays: dict[int, ArrayDef] = {a.array_id: a for a in arrays}
        self.surface_limits_deg = dict({"stabiliser": 15.0, "aileron": 15.0, "rudder": 15.0}, **(surface_limits_deg or {}))
        if airspeed not in ("tas", "eas"):
            raise ChannelMapError(f"channel map 'airspeed' must be 'tas' or 'eas', got {airspeed!r}")
        self.airspeed = airspeed
        self.servo_outputs: tuple[ServoOutput, ...] | None = None if servo_outputs is None else tuple(servo_outputs)
        self._array_index = {a.array_id: tuple((c.index, c.name) for c in a.channels) for a in arrays}
        self._units = {c.name: c.unit for a in arrays for c in a.channels}
        for kind, rows in STANDARD_CHANNELS.items():
            if kind == "SERVO_OUTPUT_RAW" and self.servo_outputs is not None:
                continue
            self._units.update({name: unit for name, _f, _s, _o, unit in rows})
        if self.servo_outputs is None:
            self._units.update({name: "deg" for name, _f, _s in _SERVO_DEG})
        else:
            for out in self.servo_outputs:
                self._units.update({f"servo.{out.surface}": "deg", f"servo.{out.surface}_pwm": "us"})
        if airspeed == "eas":
            self._units["hud.v_tas"] = "m/s"

    # ------------------------------------------------------------------ building
    @classmethod
    def from_json(cls, data: bytes | str) -> "ChannelMap":
        """Parse the vehicle's channel map JSON (raises :class:`ChannelMapError`).

        Besides the vehicle's ``arrays`` it may hold the ground station's additions from the
        aircraft profile: ``servo_outputs`` (a list of ``{"surface", "servo", "pwm_trim",
        "pwm_per_deg"}``) and ``airspeed`` (``"tas"`` or ``"eas"``).
        """
        try:
            doc = json.loads(data)
        except (ValueError, UnicodeDecodeError) as exc:
            raise ChannelMapError(f"channel map is not JSON: {exc}") from exc
        if not isinstance(doc, dict) or not isinstance(doc.get("arrays"), list):
            raise ChannelMapError("channel map needs an object with a list 'arrays'")
        if doc.get("version") != 1:
            raise ChannelMapError(f"channel map 'version' must be 1, got {doc.get('version')!r}")
        arrays = [_parse_array(i, raw) for i, raw in enumerate(doc["arrays"])]
        ids = [a.array_id for a in arrays]
        if len(set(ids)) != len(ids):
            raise ChannelMapError(f"channel map repeats an array_id: {ids}")
        names = [c.name for a in arrays for c in a.channels]
        if len(set(names)) != len(names):
            raise ChannelMapError("channel map repeats a channel name")
        servo_outputs = None
        if doc.get("servo_outputs") is not None:
            servo_outputs = _parse_servo_outputs(doc["servo_outputs"])
        return cls(arrays, servo_outputs=servo_outputs, airspeed=doc.get("airspeed", "tas"))

    @classmethod
    def for_autopilot(cls, servo_outputs: Sequence[ServoOutput], *, airspeed: str = "eas") -> "ChannelMap":
        """A map for an autopilot without engineering arrays (ArduPilot): standard messages only."""
        return cls([], servo_outputs=servo_outputs, airspeed=airspeed)

    @classmethod
    def from_arrays(cls, specs: Sequence[Any]) -> "ChannelMap":
        """Build from ``sim_bridge.api.ArraySpec``-like objects (``array_id``, ``name``, ``channels``)."""
        return cls([
            ArrayDef(s.array_id, s.name, tuple(ChannelDef(c.name, c.unit, s.array_id, c.index, tuple(c.location_m), c.description) for c in s.channels))
            for s in specs
        ])

    @classmethod
    def protocol_default(cls) -> "ChannelMap":
        """The FHP, SURF and AIR layout of docs/protocol.md (fallback when FTP is unavailable)."""
        return cls([
            ArrayDef(aid, name, tuple(ChannelDef(cname, unit, aid, i) for i, (cname, unit) in enumerate(chans)))
            for aid, name, chans in _PROTOCOL_ARRAYS
        ])

    def to_json(self) -> bytes:
        """Serialise back to the protocol's JSON format (with the ground station's additions, if any)."""
        doc: dict[str, Any] = {"version": 1, "arrays": [
            {"array_id": a.array_id, "name": a.name, "channels": [
                {"index": c.index, "name": c.name, "unit": c.unit, "location_m": list(c.location_m), "description": c.description}
                for c in a.channels]} for a in self.arrays.values()]}
        if self.servo_outputs is not None:
            doc["servo_outputs"] = [{"surface": o.surface, "servo": o.servo, "pwm_trim": o.pwm_trim,
                                     "pwm_per_deg": o.pwm_per_deg} for o in self.servo_outputs]
        if self.airspeed != "tas":
            doc["airspeed"] = self.airspeed
        return json.dumps(doc).encode()

    # ------------------------------------------------------------------ use
    def unit(self, channel: str) -> str:
        """Unit of ``channel``; raises ``KeyError`` naming it when unknown."""
        try:
            return self._units[channel]
        except KeyError:
            raise KeyError(f"unknown channel {channel!r}") from None

    @property
    def units(self) -> dict[str, str]:
        """Every known channel name → unit."""
        return dict(self._units)

    def array_channels(self, array_id: int) -> tuple[str, ...]:
        """Channel names of one array in index order (empty when unknown)."""
        array = self.arrays.get(array_id)
        return tuple(c.name for c in sorted(array.channels, key=lambda c: c.index or 0)) if array else ()

    def decode(self, msg: Any) -> dict[str, float] | None:
        """``{channel: value}`` for a decoded pymavlink message, or ``None`` if it carries none."""
        name = msg._type
        if name == "DEBUG_FLOAT_ARRAY":
            layout = self._array_index.get(msg.array_id)
            if layout is None:
                return None
            data = msg.data
            return {channel: float(data[index]) for index, channel in layout if index < len(data)}
        return self.standard_values(name, msg)

    def standard_values(self, name: str, msg: Any) -> dict[str, float] | None:
        """``{channel: value}`` of a standard message ``name`` (any object with its fields), or None."""
        rows = STANDARD_CHANNELS.get(name)
        if rows is None:
            return None
        if name == "SERVO_OUTPUT_RAW" and self.servo_outputs is not None:
            values = {}
            for out in self.servo_outputs:
                pwm = getattr(msg, f"servo{out.servo}_raw", 0)
                values[f"servo.{out.surface}_pwm"] = float(pwm) if pwm else math.nan
                values[f"servo.{out.surface}"] = (pwm - out.pwm_trim) / out.pwm_per_deg if pwm else math.nan
            return values
        values = {channel: getattr(msg, field) * scale + offset for channel, field, scale, offset, _u in rows}
        if name == "SERVO_OUTPUT_RAW":
            for channel, field, surface in _SERVO_DEG:
                pwm = getattr(msg, field)
                values[channel] = (pwm - _PWM_TRIM_US) / _PWM_HALF_RANGE_US * self.surface_limits_deg[surface] if pwm else math.nan
        elif name == "VFR_HUD" and self.airspeed == "eas":
            values["hud.v_tas"] = eas_to_tas_isa(float(msg.airspeed), float(msg.alt))
        return values

    @property
    def message_types(self) -> tuple[str, ...]:
        """The MAVLink message names this map turns into channels."""
        return ("DEBUG_FLOAT_ARRAY", *STANDARD_CHANNELS)


def _parse_servo_outputs(raw: Any) -> tuple[ServoOutput, ...]:
    if not isinstance(raw, list):
        raise ChannelMapError("channel map servo_outputs must be a list")
    outputs = []
    for i, item in enumerate(raw):
        where = f"servo_outputs[{i}]"
        if not isinstance(item, dict) or set(item) != {"surface", "servo", "pwm_trim", "pwm_per_deg"}:
            raise ChannelMapError(f"{where} must be an object with surface, servo, pwm_trim, pwm_per_deg")
        if item["surface"] not in _SURFACES:
            raise ChannelMapError(f"{where}.surface must be one of {', '.join(_SURFACES)}, got {item['surface']!r}")
        if not isinstance(item["servo"], int) or not 1 <= item["servo"] <= 16:
            raise ChannelMapError(f"{where}.servo must be an integer 1..16, got {item['servo']!r}")
        for key in ("pwm_trim", "pwm_per_deg"):
            value = item[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ChannelMapError(f"{where}.{key} must be a finite number, got {value!r}")
        if item["pwm_per_deg"] == 0:
            raise ChannelMapError(f"{where}.pwm_per_deg must not be 0")
        outputs.append(ServoOutput(item["surface"], item["servo"], float(item["pwm_trim"]), float(item["pwm_per_deg"])))
    return tuple(outputs)


def _parse_array(position: int, raw: Any) -> ArrayDef:
    where = f"arrays[{position}]"
    if not isinstance(raw, dict):
        raise ChannelMapError(f"{where} must be an object")
    array_id = raw.get("array_id")
    if not isinstance(array_id, int) or not 0 <= array_id <= 65535:
        raise ChannelMapError(f"{where}.array_id must be an integer 0..65535, got {array_id!r}")
    name = raw.get("name")
    if not isinstance(name, str) or not name:
        raise ChannelMapError(f"{where}.name must be a non-empty string")
    channels_raw = raw.get("channels")
    if not isinstance(channels_raw, list):
        raise ChannelMapError(f"{where}.channels must be a list")
    channels = []
    for j, ch in enumerate(channels_raw):
        cwhere = f"{where}.channels[{j}]"
        if not isinstance(ch, dict):
            raise ChannelMapError(f"{cwhere} must be an object")
        index = ch.get("index")
        if not isinstance(index, int) or not 0 <= index < 58:
            raise ChannelMapError(f"{cwhere}.index must be an integer 0..57 (DEBUG_FLOAT_ARRAY.data), got {index!r}")
        cname, unit = ch.get("name"), ch.get("unit", "")
        if not isinstance(cname, str) or not cname:
            raise ChannelMapError(f"{cwhere}.name must be a non-empty string")
        if not isinstance(unit, str):
            raise ChannelMapError(f"{cwhere}.unit must be a string")
        loc = ch.get("location_m", [0.0, 0.0, 0.0])
        if not (isinstance(loc, list) and len(loc) == 3 and all(isinstance(v, (int, float)) for v in loc)):
            raise ChannelMapError(f"{cwhere}.location_m must be three numbers")
        channels.append(ChannelDef(cname, unit, array_id, index, tuple(float(v) for v in loc), str(ch.get("description", ""))))
    indices = [c.index for c in channels]
    if len(set(indices)) != len(indices):
        raise ChannelMapError(f"{where}.channels repeat an index: {indices}")
    return ArrayDef(array_id, name, tuple(channels))
