"""The aircraft profile: everything the ground station knows about one aircraft and its autopilot.

A profile is a TOML file (docs/aircraft.md), validated on load: every error names the field,
its value and the limit. It holds

- ``[aircraft]``: name, label, which autopilot flies it (``hapgs-sitl``: the project's SITL and
  its player; ``ardupilot``: a stock ArduPlane with the Lua player of ``onboard/ardupilot``),
- ``[envelope]``: the envelope rules (:class:`~groundstation.envelope.EnvelopeRules` fields:
  V_S, the V_O band, V_NE, bank, n_z, the load ratio, the pre-start limits),
- ``[surfaces]``: position limit per surface and the rate limit,
- ``[outputs.<surface>]``: the channel and PWM mapping (servo output, SERVOn_FUNCTION, PWM per
  degree, trim, min, max; and the RC input channel for the RC-override fallback),
- ``[modes]``: the autopilot's mode numbers by name, the modes in which the onboard player may
  start a manoeuvre and those in which ``hapgs stream`` may,
- ``[telemetry]``: which messages feed each envelope quantity
  (:class:`~groundstation.envelope.TelemetrySources`), where the executed surfaces are read,
  and the message rates the ground station asks for,
- ``[onboard]``: settings of the ArduPilot Lua player (its ``HPG_`` parameters follow from the
  whole profile: :meth:`AircraftProfile.player_parameters`),
- ``[catalogue]``: the aircraft's manoeuvres: the packaged Table 5 catalogue, a scaled copy of it
  (``[catalogue.scale]``) or a catalogue file of its own; approvals of scaled definitions
  (``[[catalogue.approval]]``).
"""

from __future__ import annotations

import hashlib
import json
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from groundstation.envelope import EnvelopeRuleError, EnvelopeRules, TelemetrySources

from .catalogue import build_catalogue
from .errors import AircraftProfileError

__all__ = ["AircraftProfile", "AircraftProfileError", "SurfaceOutput", "OnboardSettings", "SURFACES",
           "AUTOPILOTS", "SURFACE_SOURCES", "ARDUPLANE_MODES"]

SURFACES = ("stabiliser", "aileron", "rudder")
#: ``hapgs-sitl``: the project's SITL and its onboard player; ``ardupilot``: a stock ArduPlane
#: with the hapgs Lua player (docs/ardupilot.md).
AUTOPILOTS = ("hapgs-sitl", "ardupilot")
#: Where the executed surface deflections are read: the vehicle's engineering channels
#: (``surf.*`` of its channel map) or SERVO_OUTPUT_RAW through ``[outputs]``.
SURFACE_SOURCES = ("channels", "SERVO_OUTPUT_RAW")
#: SERVOn_FUNCTION numbers a surface may drive (docs/ardupilot.md: elevator 19, aileron 4,
#: rudder 21; elevons 77/78 and V-tail 79/80 mix two surfaces).
SERVO_FUNCTIONS = {"stabiliser": (19, 77, 78, 79, 80), "aileron": (4, 77, 78), "rudder": (21, 79, 80)}
#: ArduPlane 4.6 flight modes (``HEARTBEAT.custom_mode``), for profiles that name them.
ARDUPLANE_MODES = {
    "MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "TRAINING": 3, "ACRO": 4, "FBWA": 5, "FBWB": 6, "CRUISE": 7,
    "AUTOTUNE": 8, "AUTO": 10, "RTL": 11, "LOITER": 12, "TAKEOFF": 13, "AVOID_ADSB": 14, "GUIDED": 15,
    "QSTABILIZE": 17, "QHOVER": 18, "QLOITER": 19, "QLAND": 20, "QRTL": 21, "QAUTOTUNE": 22, "QACRO": 23,
    "THERMAL": 24, "LOITER_ALT_QLAND": 25, "AUTOLAND": 26,
}
#: Envelope fields a profile must give (the others default to the values of section 4.1).
REQUIRED_ENVELOPE = ("v_s_m_s", "v_o_min_m_s", "v_o_max_m_s", "v_ne_m_s", "bank_limit_deg", "nz_min", "nz_max")
#: The Lua player's HPG_ parameter ranges (``PARAMS`` in onboard/ardupilot/hapgs_player.lua, kept
#: equal by tests/aircraft): the script clamps a value into its range, so a profile whose value
#: lies outside is refused here instead, naming the profile field it comes from.
PLAYER_PARAMETER_RANGES = {
    "HPG_VS": (1, 60, "envelope.v_s_m_s"), "HPG_VOMIN": (1, 60, "envelope.v_o_min_m_s"),
    "HPG_VOMAX": (1, 60, "envelope.v_o_max_m_s"), "HPG_VNE": (1, 80, "envelope.v_ne_m_s"),
    "HPG_OUT_MARG": (0, 5, "onboard.outer_margin_m_s"), "HPG_GCS_TMO": (0.5, 60, "onboard.gcs_timeout_s"),
    "HPG_RATE_LIM": (1, 200, "surfaces.rate_limit_deg_s"), "HPG_LIM_STAB": (0, 45, "surfaces.stabiliser.limit_deg"),
    "HPG_LIM_AIL": (0, 45, "surfaces.aileron.limit_deg"), "HPG_LIM_RUD": (0, 45, "surfaces.rudder.limit_deg"),
    "HPG_LOOP_HZ": (10, 400, "onboard.loop_hz"), "HPG_TBL_MAXB": (64, 1048576, "onboard.table_max_bytes"),
    "HPG_FREE_S": (0, 60, "onboard.free_response_s"), "HPG_BANK_LIM": (5, 90, "onboard.bank_limit_deg"),
    "HPG_STAB_USD": (-200, 200, "outputs.stabiliser.pwm_per_deg"),
    "HPG_AIL_USD": (-200, 200, "outputs.aileron.pwm_per_deg"), "HPG_RUD_USD": (-200, 200, "outputs.rudder.pwm_per_deg"),
    "HPG_MODES": (0, 16777215, "modes.start"), "HPG_RCV_MODE": (-1, 30, "onboard.recovery_mode"),
    "HPG_REL_MS": (0, 5000, "onboard.release_ms"), "HPG_TRIM_MS": (0, 600, "onboard.trim_ms"),
}
_SECTIONS = ("aircraft", "envelope", "surfaces", "outputs", "modes", "telemetry", "onboard", "catalogue")


def _err(field_name: str, message: str) -> AircraftProfileError:
    return AircraftProfileError(f"{field_name} {message}", field=field_name)


def _number(data: Mapping[str, Any], key: str, where: str, *, low: float | None = None, high: float | None = None,
            integer: bool = False, default: Any = ..., low_open: bool = False) -> Any:
    name = f"{where}.{key}"
    if key not in data:
        if default is ...:
            raise _err(name, "is missing")
        return default
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _err(name, f"= {value!r} must be a finite number")
    if integer and value != int(value):
        raise _err(name, f"= {value!r} must be a whole number")
    if low is not None and (value <= low if low_open else value < low):
        raise _err(name, f"= {value!r} must be {'>' if low_open else '>='} {low:g}")
    if high is not None and value > high:
        raise _err(name, f"= {value!r} must be <= {high:g}")
    return int(value) if integer else float(value)


def _table(data: Mapping[str, Any], key: str, where: str, *, required: bool = False) -> Mapping[str, Any]:
    value = data.get(key)
    name = f"{where}.{key}" if where else key
    if value is None:
        if required:
            raise _err(name, "is missing")
        return {}
    if not isinstance(value, Mapping):
        raise _err(name, f"must be a table, not {type(value).__name__}")
    return value


def _known(data: Mapping[str, Any], where: str, known: tuple[str, ...]) -> None:
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise _err(f"{where}.{unknown[0]}" if where else unknown[0],
                   f"is not a known field (known: {', '.join(known)})")


@dataclass(frozen=True)
class SurfaceOutput:
    """How one surface reaches the aircraft: its servo output and, optionally, its RC input.

    Servo side (the onboard player and reading SERVO_OUTPUT_RAW back): PWM =
    ``pwm_trim + pwm_per_deg · deflection_deg`` (LN 9300 degrees; the sign carries the servo's
    sense in ArduPlane's convention for the function, before ``SERVOn_REVERSED``), within
    ``pwm_min .. pwm_max``. RC side (``hapgs stream``: RC_CHANNELS_OVERRIDE in a mode that
    passes the stick to the surface): the input PWM for the same deflection,
    ``rc_trim + rc_per_deg · deflection_deg`` within ``rc_min .. rc_max``.
    """

    surface: str
    servo: int
    function: int
    pwm_per_deg: float
    pwm_trim: float
    pwm_min: float
    pwm_max: float
    rc_channel: int | None = None
    rc_per_deg: float | None = None
    rc_trim: float | None = None
    rc_min: float | None = None
    rc_max: float | None = None

    _SERVO_KEYS = ("servo", "function", "pwm_per_deg", "pwm_trim", "pwm_min", "pwm_max")
    _RC_KEYS = ("rc_channel", "rc_per_deg", "rc_trim", "rc_min", "rc_max")

    @classmethod
    def from_dict(cls, surface: str, data: Mapping[str, Any]) -> "SurfaceOutput":
        """Validate one ``[outputs.<surface>]`` table."""
        where = f"outputs.{surface}"
        _known(data, where, cls._SERVO_KEYS + cls._RC_KEYS)
        servo = _number(data, "servo", where, low=1, high=32, integer=True)
        function = _number(data, "function", where, integer=True, low=0, high=255)
        if function not in SERVO_FUNCTIONS[surface]:
            raise _err(f"{where}.function", f"= {function} is not a servo function of the {surface} "
                       f"(one of {', '.join(map(str, SERVO_FUNCTIONS[surface]))})")
        per_deg = _number(data, "pwm_per_deg", where, low=-500, high=500)
        if per_deg == 0:
            raise _err(f"{where}.pwm_per_deg", "= 0 must not be zero")
        low = _number(data, "pwm_min", where, low=500, high=2500)
        high = _number(data, "pwm_max", where, low=500, high=2500)
        trim = _number(data, "pwm_trim", where, low=500, high=2500)
        if not low < trim < high:
            raise _err(f"{where}.pwm_trim", f"= {trim:g} must lie strictly between pwm_min {low:g} and pwm_max {high:g}")
        rc: dict[str, Any] = {}
        present = [k for k in cls._RC_KEYS if k in data]
        if present:
            missing = [k for k in cls._RC_KEYS if k not in data]
            if missing:
                raise _err(f"{where}.{missing[0]}", f"is missing (the RC side needs all of {', '.join(cls._RC_KEYS)})")
            rc["rc_channel"] = _number(data, "rc_channel", where, low=1, high=18, integer=True)
            rc["rc_per_deg"] = _number(data, "rc_per_deg", where, low=-500, high=500)
            if rc["rc_per_deg"] == 0:
                raise _err(f"{where}.rc_per_deg", "= 0 must not be zero")
            rc["rc_min"] = _number(data, "rc_min", where, low=800, high=2200)
            rc["rc_max"] = _number(data, "rc_max", where, low=800, high=2200)
            rc["rc_trim"] = _number(data, "rc_trim", where, low=800, high=2200)
            if not rc["rc_min"] < rc["rc_trim"] < rc["rc_max"]:
                raise _err(f"{where}.rc_trim", f"= {rc['rc_trim']:g} must lie strictly between rc_min "
                           f"{rc['rc_min']:g} and rc_max {rc['rc_max']:g}")
        return cls(surface, servo, function, per_deg, trim, low, high, **rc)

    def to_dict(self) -> dict[str, Any]:
        """The ``[outputs.<surface>]`` table (RC fields only when set)."""
        out = {k: getattr(self, k) for k in self._SERVO_KEYS}
        if self.rc_channel is not None:
            out.update({k: getattr(self, k) for k in self._RC_KEYS})
        return out

    def pwm(self, deflection_deg: float) -> float:
        """Servo PWM for a deflection about trim (deg), before clamping, µs."""
        return self.pwm_trim + self.pwm_per_deg * deflection_deg

    def deflection_deg(self, pwm: float, trim_pwm: float | None = None) -> float:
        """The deflection (deg about trim) a servo PWM stands for; ``trim_pwm`` = the trim in use."""
        return (pwm - (self.pwm_trim if trim_pwm is None else trim_pwm)) / self.pwm_per_deg


@dataclass(frozen=True)
class OnboardSettings:
    """Settings of the ArduPilot Lua player that are not envelope or mapping (docs/ardupilot.md).

    Attributes
    ----------
    gcs_timeout_s : float
        ``HPG_GCS_TMO``: heartbeat loss of the commanding GCS before an onboard abort, s.
    outer_margin_m_s : float
        ``HPG_OUT_MARG``: onboard abort this close to V_S or V_NE, m/s.
    bank_limit_deg : float
        ``HPG_BANK_LIM``: onboard bank abort, deg (a backstop beyond the ground's limit).
    recovery_mode : str or None
        ``HPG_RCV_MODE``: mode to hand back in after a manoeuvre (None: stay in its mode).
    release_ms, trim_ms : int
        ``HPG_REL_MS`` (blend at hand-back) and ``HPG_TRIM_MS`` (trim averaging), ms.
    free_response_s : float
        ``HPG_FREE_S``: surfaces held at trim after the last sample, s.
    loop_hz : int
        ``HPG_LOOP_HZ``: the table rate, Hz.
    table_max_bytes : int
        ``HPG_TBL_MAXB``: the largest table file, B.
    """

    gcs_timeout_s: float = 3.0
    outer_margin_m_s: float = 0.5
    bank_limit_deg: float = 45.0
    recovery_mode: str | None = None
    release_ms: int = 0
    trim_ms: int = 500
    free_response_s: float = 0.0
    loop_hz: int = 100
    table_max_bytes: int = 262144

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "OnboardSettings":
        """Validate ``[onboard]`` (the ranges are those the Lua player clamps to)."""
        names = tuple(f.name for f in fields(cls))
        _known(data, "onboard", names)
        recovery = data.get("recovery_mode")
        if recovery is not None and (not isinstance(recovery, str) or not recovery):
            raise _err("onboard.recovery_mode", f"= {recovery!r} must be a mode name")
        d = cls()
        return cls(
            gcs_timeout_s=_number(data, "gcs_timeout_s", "onboard", low=0.5, high=60, default=d.gcs_timeout_s),
            outer_margin_m_s=_number(data, "outer_margin_m_s", "onboard", low=0, high=20, default=d.outer_margin_m_s),
            bank_limit_deg=_number(data, "bank_limit_deg", "onboard", low=1, high=90, default=d.bank_limit_deg),
            recovery_mode=recovery,
            release_ms=_number(data, "release_ms", "onboard", low=0, high=5000, integer=True, default=d.release_ms),
            trim_ms=_number(data, "trim_ms", "onboard", low=0, high=600, integer=True, default=d.trim_ms),
            free_response_s=_number(data, "free_response_s", "onboard", low=0, high=60, default=d.free_response_s),
            loop_hz=_number(data, "loop_hz", "onboard", low=10, high=400, integer=True, default=d.loop_hz),
            table_max_bytes=_number(data, "table_max_bytes", "onboard", low=1024, high=16 * 1024 * 1024,
                                    integer=True, default=d.table_max_bytes),
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``[onboard]`` table (``recovery_mode`` only when set)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        if out["recovery_mode"] is None:
            del out["recovery_mode"]
        return out


@dataclass(frozen=True)
class CatalogueSource:
    """Where the aircraft's manoeuvres come from (``[catalogue]``).

    ``path`` (a catalogue TOML of the aircraft's own, relative to the profile file) or the
    packaged Table 5 catalogue, optionally scaled by ``scale`` (a
    :class:`manoeuvre_lib.CatalogueScale` as a plain dict); ``approvals`` approve scaled
    definitions (``manoeuvre_lib.Approval`` dicts with an ``id``).
    """

    path: str | None = None
    scale: Mapping[str, Any] = field(default_factory=dict)
    approvals: tuple[Mapping[str, str], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.path is not None:
            out["path"] = self.path
        if self.scale:
            out["scale"] = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in self.scale.items()}
        if self.approvals:
            out["approval"] = [dict(a) for a in self.approvals]
        return out


@dataclass(frozen=True, eq=False)
class AircraftProfile:
    """One aircraft: envelope, surfaces, mapping, modes, telemetry, onboard settings, catalogue.

    Build it with :func:`groundstation.aircraft.load_profile` (a packaged name or a file) or
    :meth:`from_dict`; both validate everything. Equality is by :attr:`content_hash`.
    """

    name: str
    label: str
    autopilot: str
    basis: str
    rules: EnvelopeRules
    surface_limits_deg: Mapping[str, float]
    rate_limit_deg_s: float
    outputs: tuple[SurfaceOutput, ...]
    mode_numbers: Mapping[str, int]
    start_modes: tuple[str, ...]
    stream_modes: tuple[str, ...]
    sources: TelemetrySources
    surface_source: str
    message_rates_hz: Mapping[str, float]
    onboard: OnboardSettings | None
    catalogue_source: CatalogueSource
    base_dir: Path | None = None
    origin: str = ""
    _cache: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    # -- building -----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, base_dir: Path | None = None,
                  origin: str = "") -> "AircraftProfile":
        """Validate a profile document (the parsed TOML); ``base_dir`` resolves a catalogue path.

        Raises
        ------
        AircraftProfileError
            Naming the field, its value and the limit.
        """
        if not isinstance(data, Mapping):
            raise AircraftProfileError(f"an aircraft profile must be a table, not {type(data).__name__}")
        _known(data, "", _SECTIONS)
        head = _table(data, "aircraft", "", required=True)
        _known(head, "aircraft", ("name", "label", "autopilot", "basis"))
        name = head.get("name")
        if not isinstance(name, str) or not name or not all(c.isalnum() or c in "-_." for c in name):
            raise _err("aircraft.name", f"= {name!r} must be a non-empty word of letters, digits, '-', '_', '.'")
        label = head.get("label", name)
        basis = head.get("basis", "")
        for key, value in (("label", label), ("basis", basis)):
            if not isinstance(value, str):
                raise _err(f"aircraft.{key}", f"= {value!r} must be a string")
        autopilot = head.get("autopilot")
        if autopilot not in AUTOPILOTS:
            raise _err("aircraft.autopilot", f"= {autopilot!r} must be one of {', '.join(AUTOPILOTS)}")

        envelope = _table(data, "envelope", "", required=True)
        for key in REQUIRED_ENVELOPE:
            if key not in envelope:
                raise _err(f"envelope.{key}", "is missing (a profile states its own speeds, bank and n_z limits)")
        try:
            rules = EnvelopeRules.from_dict(envelope)
        except EnvelopeRuleError as exc:
            raise AircraftProfileError(f"envelope: {exc}", field="envelope") from exc

        surfaces = _table(data, "surfaces", "", required=True)
        _known(surfaces, "surfaces", ("rate_limit_deg_s", *SURFACES))
        rate_limit = _number(surfaces, "rate_limit_deg_s", "surfaces", low=0, low_open=True, high=1000)
        limits = {}
        for surface in SURFACES:
            table = _table(surfaces, surface, "surfaces", required=True)
            _known(table, f"surfaces.{surface}", ("limit_deg",))
            limits[surface] = _number(table, "limit_deg", f"surfaces.{surface}", low=0, low_open=True, high=45)

        outputs_data = _table(data, "outputs", "")
        _known(outputs_data, "outputs", SURFACES)
        outputs = tuple(SurfaceOutput.from_dict(s, _table(outputs_data, s, "outputs"))
                        for s in SURFACES if s in outputs_data)
        servos = [o.servo for o in outputs]
        if len(set(servos)) != len(servos):
            raise _err("outputs", f"surfaces share a servo output: {servos}")
        rc = [o.rc_channel for o in outputs if o.rc_channel is not None]
        if len(set(rc)) != len(rc):
            raise _err("outputs", f"surfaces share an RC channel: {rc}")
        if autopilot == "ardupilot":
            missing = [s for s in SURFACES if s not in outputs_data]
            if missing:
                raise _err(f"outputs.{missing[0]}", "is missing (the ArduPilot player maps every surface "
                           "through the profile)")

        modes = _table(data, "modes", "", required=True)
        _known(modes, "modes", ("numbers", "start", "stream"))
        numbers_data = _table(modes, "numbers", "modes", required=True)
        numbers: dict[str, int] = {}
        for mode_name, number in numbers_data.items():
            numbers[str(mode_name)] = _number(numbers_data, mode_name, "modes.numbers", low=0, high=2**31 - 1,
                                              integer=True)
        if len(set(numbers.values())) != len(numbers):
            raise _err("modes.numbers", "gives two names the same number")
        start = _mode_list(modes, "start", numbers, required=True)
        stream = _mode_list(modes, "stream", numbers, required=False)
        if autopilot == "ardupilot" and any(numbers[m] > 31 for m in start):
            raise _err("modes.start", "holds a mode above 31 (the player's HPG_MODES bitmask has 32 bits)")

        telemetry = dict(_table(data, "telemetry", "", required=True))
        surface_source = telemetry.pop("surfaces", "channels")
        if surface_source not in SURFACE_SOURCES:
            raise _err("telemetry.surfaces", f"= {surface_source!r} must be one of {', '.join(SURFACE_SOURCES)}")
        if surface_source == "SERVO_OUTPUT_RAW" and len(outputs) != len(SURFACES):
            raise _err("telemetry.surfaces", "= 'SERVO_OUTPUT_RAW' needs [outputs] for every surface")
        rates_data = telemetry.pop("rates_hz", {})
        if not isinstance(rates_data, Mapping):
            raise _err("telemetry.rates_hz", "must be a table of MESSAGE = Hz")
        rates = {}
        from protocol.mavlink import mavlink

        for message, hz in rates_data.items():
            if not hasattr(mavlink, f"MAVLINK_MSG_ID_{message}"):
                raise _err(f"telemetry.rates_hz.{message}", "is not a MAVLink common message name")
            rates[str(message)] = _number(rates_data, message, "telemetry.rates_hz", low=0, low_open=True, high=500)
        try:
            sources = TelemetrySources.from_dict(telemetry)
        except (EnvelopeRuleError, TypeError) as exc:
            raise AircraftProfileError(str(exc), field="telemetry") from exc

        onboard_data = _table(data, "onboard", "")
        onboard = None
        if autopilot == "ardupilot":
            onboard = OnboardSettings.from_dict(onboard_data)
            if onboard.recovery_mode is not None and onboard.recovery_mode not in numbers:
                raise _err("onboard.recovery_mode", f"= {onboard.recovery_mode!r} is not in [modes.numbers]")
        elif onboard_data:
            raise _err("onboard", f"is only for autopilot 'ardupilot' (this profile's is {autopilot!r})")

        catalogue = _catalogue_source(_table(data, "catalogue", ""))
        profile = cls(name=name, label=label, autopilot=autopilot, basis=basis, rules=rules,
                      surface_limits_deg=limits, rate_limit_deg_s=rate_limit, outputs=outputs, mode_numbers=numbers,
                      start_modes=start, stream_modes=stream, sources=sources, surface_source=surface_source,
                      message_rates_hz=rates, onboard=onboard, catalogue_source=catalogue, base_dir=base_dir,
                      origin=origin)
        if autopilot == "ardupilot":
            for parameter, value in profile.player_parameters().items():
                low, high, source = PLAYER_PARAMETER_RANGES[parameter]
                if not low <= value <= high:
                    shown = f"mode number {int(value)}" if parameter == "HPG_RCV_MODE" else (
                        f"bitmask {int(value)} (modes up to {int(value).bit_length() - 1})"
                        if parameter == "HPG_MODES" else f"{value:g}")
                    raise _err(source, f"gives {parameter} = {shown}, outside the Lua player's range "
                               f"{low:g} .. {high:g} (it would clamp it)")
        return profile

    # -- reading ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The profile document as plain values (loading it again gives the same profile)."""
        telemetry: dict[str, Any] = self.sources.to_dict()
        telemetry["surfaces"] = self.surface_source
        if self.message_rates_hz:
            telemetry["rates_hz"] = dict(self.message_rates_hz)
        out: dict[str, Any] = {
            "aircraft": {"name": self.name, "label": self.label, "autopilot": self.autopilot, "basis": self.basis},
            "envelope": self.rules.to_dict(),
            "surfaces": {"rate_limit_deg_s": self.rate_limit_deg_s,
                         **{s: {"limit_deg": self.surface_limits_deg[s]} for s in SURFACES}},
            "modes": {"numbers": dict(self.mode_numbers), "start": list(self.start_modes),
                      "stream": list(self.stream_modes)},
            "telemetry": telemetry,
        }
        if self.outputs:
            out["outputs"] = {o.surface: o.to_dict() for o in self.outputs}
        if self.onboard is not None:
            out["onboard"] = self.onboard.to_dict()
        catalogue = self.catalogue_source.to_dict()
        if catalogue:
            out["catalogue"] = catalogue
        return out

    @property
    def content_hash(self) -> str:
        """``sha256:...`` of the canonical JSON of :meth:`to_dict` (recorded with every flight)."""
        cached = self._cache.get("hash")
        if cached is None:
            canonical = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
            cached = self._cache["hash"] = "sha256:" + hashlib.sha256(canonical.encode()).hexdigest()
        return cached

    def __eq__(self, other: object) -> bool:
        return isinstance(other, AircraftProfile) and other.content_hash == self.content_hash

    def __hash__(self) -> int:
        return hash(self.content_hash)

    def summary(self) -> dict[str, Any]:
        """What the service and its console show of the aircraft (``GET /api/v1/aircraft``).

        Name, label, autopilot, content hash, the envelope rules (m/s, deg, –, s), surface and
        rate limits (deg, deg/s), the start modes and every mode's number, and which telemetry
        feeds each envelope quantity.
        """
        telemetry = self.sources.to_dict()
        telemetry["surfaces"] = self.surface_source
        return {"name": self.name, "label": self.label, "autopilot": self.autopilot, "basis": self.basis,
                "content_hash": self.content_hash, "envelope": self.rules.to_dict(),
                "surface_limits_deg": dict(self.surface_limits_deg), "rate_limit_deg_s": self.rate_limit_deg_s,
                "start_modes": list(self.start_modes), "mode_numbers": dict(self.mode_numbers),
                "telemetry": telemetry}

    def mode_names(self) -> dict[int, str]:
        """``custom_mode`` number -> name."""
        return {n: name for name, n in self.mode_numbers.items()}

    def start_mode_table(self) -> dict[int, str]:
        """The modes in which the onboard player may start a manoeuvre, number -> name."""
        return {self.mode_numbers[m]: m for m in self.start_modes}

    def stream_mode_table(self) -> dict[int, str]:
        """The modes in which ``hapgs stream`` may start (number -> name; default: the start modes)."""
        return {self.mode_numbers[m]: m for m in (self.stream_modes or self.start_modes)}

    def output(self, surface: str) -> SurfaceOutput | None:
        """The ``[outputs]`` entry of ``surface`` (None when the profile has none)."""
        return next((o for o in self.outputs if o.surface == surface), None)

    def stream_map(self) -> dict[str, Any] | None:
        """The RC-override map of ``hapgs stream`` (a ``StreamMap`` dict), or None without RC fields."""
        surfaces = {o.surface: {"channel": o.rc_channel, "pwm_trim": o.rc_trim, "pwm_per_deg": o.rc_per_deg,
                                "pwm_min": o.rc_min, "pwm_max": o.rc_max}
                    for o in self.outputs if o.rc_channel is not None}
        if not surfaces:
            return None
        return {"mode": "rc_override", "surfaces": surfaces}

    def player_parameters(self) -> dict[str, float]:
        """The ArduPilot Lua player's ``HPG_`` parameters for this aircraft (docs/ardupilot.md).

        Raises
        ------
        AircraftProfileError
            The profile is not for autopilot ``ardupilot``.
        """
        if self.autopilot != "ardupilot" or self.onboard is None:
            raise AircraftProfileError(f"aircraft {self.name!r} is flown by {self.autopilot!r}, "
                                       "not by the ArduPilot Lua player", field="aircraft.autopilot")
        r, o = self.rules, self.onboard
        outputs = {x.surface: x for x in self.outputs}
        modes = 0
        for m in self.start_modes:
            modes |= 1 << self.mode_numbers[m]
        return {
            "HPG_VS": r.v_s_m_s, "HPG_VOMIN": r.v_o_min_m_s, "HPG_VOMAX": r.v_o_max_m_s, "HPG_VNE": r.v_ne_m_s,
            "HPG_OUT_MARG": o.outer_margin_m_s, "HPG_GCS_TMO": o.gcs_timeout_s,
            "HPG_RATE_LIM": self.rate_limit_deg_s,
            "HPG_LIM_STAB": self.surface_limits_deg["stabiliser"], "HPG_LIM_AIL": self.surface_limits_deg["aileron"],
            "HPG_LIM_RUD": self.surface_limits_deg["rudder"],
            "HPG_LOOP_HZ": float(o.loop_hz), "HPG_TBL_MAXB": float(o.table_max_bytes),
            "HPG_FREE_S": o.free_response_s, "HPG_BANK_LIM": o.bank_limit_deg,
            "HPG_STAB_USD": outputs["stabiliser"].pwm_per_deg, "HPG_AIL_USD": outputs["aileron"].pwm_per_deg,
            "HPG_RUD_USD": outputs["rudder"].pwm_per_deg,
            "HPG_MODES": float(modes),
            "HPG_RCV_MODE": float(self.mode_numbers[o.recovery_mode]) if o.recovery_mode else -1.0,
            "HPG_REL_MS": float(o.release_ms), "HPG_TRIM_MS": float(o.trim_ms),
        }

    def catalogue(self) -> Any:
        """The aircraft's catalogue (``manoeuvre_lib.Catalogue``), checked against the profile's limits.

        Raises
        ------
        AircraftProfileError
            The catalogue cannot be read, a scaled definition is invalid, or an approved
            definition exceeds the profile's position or rate limit.
        """
        with _CATALOGUE_LOCK:
            cached = self._cache.get("catalogue")
            if cached is None:
                cached = self._cache["catalogue"] = build_catalogue(self)
        return cached


_CATALOGUE_LOCK = threading.Lock()


def _mode_list(modes: Mapping[str, Any], key: str, numbers: Mapping[str, int], *, required: bool) -> tuple[str, ...]:
    value = modes.get(key)
    if value is None:
        if required:
            raise _err(f"modes.{key}", "is missing")
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value) or (required and not value):
        raise _err(f"modes.{key}", f"= {value!r} must be a {'non-empty ' if required else ''}list of mode names")
    for mode_name in value:
        if mode_name not in numbers:
            raise _err(f"modes.{key}", f"names {mode_name!r}, which is not in [modes.numbers] "
                       f"({', '.join(numbers)})")
    return tuple(value)


def _catalogue_source(data: Mapping[str, Any]) -> CatalogueSource:
    _known(data, "catalogue", ("path", "scale", "approval"))
    path = data.get("path")
    if path is not None and (not isinstance(path, str) or not path):
        raise _err("catalogue.path", f"= {path!r} must be a file name")
    scale = _table(data, "scale", "catalogue")
    _known(scale, "catalogue.scale", ("amplitude", "time", "rate_limit_deg_s"))
    if path is not None and scale:
        raise _err("catalogue.scale", "cannot be combined with catalogue.path (an own catalogue is not scaled)")
    approvals = data.get("approval", [])
    if not isinstance(approvals, list) or not all(isinstance(a, Mapping) for a in approvals):
        raise _err("catalogue.approval", "must be [[catalogue.approval]] tables")
    if approvals and path is not None:
        raise _err("catalogue.approval", "belongs in the aircraft's own catalogue file when catalogue.path is set")
    ids = [a.get("id") for a in approvals]
    for index, approval_id in enumerate(ids):
        if not isinstance(approval_id, str) or not approval_id:
            raise _err(f"catalogue.approval[{index}].id", f"= {approval_id!r} must be a manoeuvre id")
    if len(set(ids)) != len(ids):
        twice = next(i for i in ids if ids.count(i) > 1)
        raise _err("catalogue.approval", f"approves {twice!r} twice")
    return CatalogueSource(path=path, scale=dict(scale), approvals=tuple(dict(a) for a in approvals))
