"""Manoeuvre definitions: :class:`ManoeuvreSpec`, surfaces, limits and validation."""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from ._errors import ManoeuvreDefinitionError
from ._signals import SWEEP_LAWS, multistep_levels

__all__ = [
    "Surface",
    "SURFACE_LIMITS_DEG",
    "DEFAULT_RATE_LIMIT_DEG_S",
    "DEFAULT_TABLE_RATE_HZ",
    "KINDS",
    "ManoeuvreSpec",
    "validate_spec",
]


class Surface(str, enum.Enum):
    """A control surface. Deflections are degrees about trim, LN 9300 signs."""

    STABILISER = "stabiliser"
    AILERON = "aileron"
    RUDDER = "rudder"


#: Position limits about trim, deg. The paper gives none; its largest input is 10 deg
#: (stabiliser doublet, aileron 121, short rudder doublet), so 15 deg leaves a 5 deg margin
#: for trim offsets while refusing anything much larger than what the loads analysis cleared.
SURFACE_LIMITS_DEG: Mapping[Surface, float] = MappingProxyType(
    {Surface.STABILISER: 15.0, Surface.AILERON: 15.0, Surface.RUDDER: 15.0}
)
#: The paper's surface rate limit for every manoeuvre (section 4.1), deg/s.
DEFAULT_RATE_LIMIT_DEG_S = 30.0
#: Default table rate = the player's control-loop rate (docs/protocol.md), Hz.
DEFAULT_TABLE_RATE_HZ = 100.0

KINDS = ("multistep", "sine", "sweep")
_DIRECTIONS: Mapping[Surface, tuple[str, str]] = MappingProxyType(
    {  # (positive first, negative first)
        Surface.STABILISER: ("down", "up"),
        Surface.AILERON: ("left", "right"),
        Surface.RUDDER: ("left", "right"),
    }
)
_KIND_FIELDS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "multistep": ("pattern", "base_duration_s", "step_factors"),
        "sine": ("frequency_hz", "cycles"),
        "sweep": ("f_start_hz", "f_end_hz", "sweep_duration_s", "sweep_law", "fade_s"),
    }
)
_REQUIRED: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "multistep": ("pattern", "base_duration_s"),
        "sine": ("frequency_hz", "cycles"),
        "sweep": ("f_start_hz", "f_end_hz", "sweep_duration_s", "sweep_law"),
    }
)
_ID_RE = re.compile(r"^[a-z0-9]+(?:-[a-z0-9]+)*$")
_FLOAT_FIELDS = (
    "amplitude_deg", "rate_limit_deg_s", "base_duration_s", "frequency_hz",
    "f_start_hz", "f_end_hz", "sweep_duration_s", "fade_s",
)


@dataclass(frozen=True)
class ManoeuvreSpec:
    """Definition of one single-surface manoeuvre (one row of Table 5).

    Parameters
    ----------
    id : str
        Stable readable id, lowercase words joined by ``-`` (``stab-13211-long-down``).
    surface : Surface
    kind : {"multistep", "sine", "sweep"}
    amplitude_deg : float
        Nominal magnitude A, deg (> 0, within the surface position limit).
    direction : str
        ``"up"``/``"down"`` (stabiliser) or ``"left"``/``"right"`` (aileron, rudder): the
        direction of the first input.
    rate_limit_deg_s : float
        Surface rate limit, deg/s (> 0).
    pattern, base_duration_s, step_factors
        Multistep only: digit pattern, base duration Δt (s), optional signed step factors.
    frequency_hz, cycles
        Sine only: frequency (Hz) and whole number of cycles.
    f_start_hz, f_end_hz, sweep_duration_s, sweep_law, fade_s
        Sweep only: frequency range (Hz), sweep time (s), law, optional fade-in/out (s).
    label : str
        Human-readable name.
    """

    id: str
    surface: Surface
    kind: str
    amplitude_deg: float
    direction: str
    rate_limit_deg_s: float = DEFAULT_RATE_LIMIT_DEG_S
    pattern: str | None = None
    base_duration_s: float | None = None
    step_factors: tuple[float, ...] | None = None
    frequency_hz: float | None = None
    cycles: int | None = None
    f_start_hz: float | None = None
    f_end_hz: float | None = None
    sweep_duration_s: float | None = None
    sweep_law: str | None = None
    fade_s: float | None = None
    label: str = ""

    def __post_init__(self) -> None:
        # Normalise what is unambiguous (a surface name, a list of factors); everything else
        # is left for validate_spec to judge, so that a bad spec can still be built and named.
        try:
            object.__setattr__(self, "surface", Surface(self.surface))
        except ValueError:
            pass
        if isinstance(self.step_factors, list):
            object.__setattr__(self, "step_factors", tuple(self.step_factors))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict with every field (``None`` for unused ones), keys in field order."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Surface):
                value = value.value
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ManoeuvreSpec:
        """Build and validate a spec from a mapping (JSON or TOML); unused fields may be absent.

        Parameters
        ----------
        d : mapping
            Field name to value, as produced by :meth:`to_dict`.

        Raises
        ------
        ManoeuvreDefinitionError
            Naming the offending field, for unknown or missing fields, wrong types and every
            rule of :func:`validate_spec`.
        """
        if not isinstance(d, Mapping):
            raise ManoeuvreDefinitionError(f"a manoeuvre must be a mapping, not {type(d).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(names))
        where = f" of {d.get('id')!r}" if isinstance(d.get("id"), str) else ""
        if unknown:
            raise ManoeuvreDefinitionError(
                f"unknown field {unknown[0]!r}{where}; known fields are {', '.join(names)}",
                field=unknown[0],
            )
        for name in ("id", "surface", "kind", "amplitude_deg", "direction"):
            if d.get(name) is None:
                raise ManoeuvreDefinitionError(f"field {name!r}{where} is missing", field=name)
        kwargs: dict[str, Any] = {}
        for name in names:
            value = d.get(name)
            if value is None:
                continue
            kwargs[name] = _coerce(name, value, where)
        spec = cls(**kwargs)
        validate_spec(spec)
        return spec

    @property
    def content_hash(self) -> str:
        """``"sha256:<64 hex>"`` of the canonical JSON of :meth:`to_dict` (sorted keys)."""
        canonical = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return "sha256:" + hashlib.sha256(canonical.encode("utf-8")).hexdigest()

    @property
    def first_sign(self) -> int:
        """+1 for a first positive deflection ("down"/"left"), -1 for "up"/"right"."""
        return 1 if self.direction in ("down", "left") else -1

    @property
    def nominal_duration_s(self) -> float:
        """Duration of the ideal input, s: Σdigits·Δt, cycles/f, or the sweep time."""
        if self.kind == "multistep" and self.pattern and self.base_duration_s:
            return sum(int(c) for c in self.pattern if c.isdigit()) * self.base_duration_s
        if self.kind == "sine" and self.cycles and self.frequency_hz:
            return self.cycles / self.frequency_hz
        return float(self.sweep_duration_s or 0.0)

    @property
    def highest_frequency_hz(self) -> float | None:
        """Highest frequency of the ideal input (sine/sweep), Hz; ``None`` for multisteps."""
        if self.kind == "sine":
            return self.frequency_hz
        if self.kind == "sweep":
            return self.f_end_hz
        return None

    def mirrored(self, id: str | None = None) -> ManoeuvreSpec:
        """The same manoeuvre in the opposite direction (new id defaults to the mirrored word)."""
        pos, neg = _DIRECTIONS[Surface(self.surface)]
        other = neg if self.direction == pos else pos
        new_id = id if id is not None else re.sub(rf"(^|-){self.direction}($|-)", rf"\g<1>{other}\g<2>", self.id)
        label = re.sub(rf"\b{self.direction}\b", other, self.label)
        return dataclasses.replace(self, id=new_id, direction=other, label=label)


def _coerce(name: str, value: Any, where: str) -> Any:
    try:
        if name == "surface":
            return Surface(value)
        if name in _FLOAT_FIELDS:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError
            return float(value)
        if name == "cycles":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
                raise TypeError
            return int(value)
        if name == "step_factors":
            if isinstance(value, (str, bytes)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
            ):
                raise TypeError
            return tuple(float(v) for v in value)
        if not isinstance(value, str):
            raise TypeError
        return value
    except (TypeError, ValueError) as exc:
        expected = {
            "surface": "one of " + ", ".join(s.value for s in Surface),
            "cycles": "a whole number",
            "step_factors": "a list of numbers",
        }.get(name, "a number" if name in _FLOAT_FIELDS else "a string")
        raise ManoeuvreDefinitionError(
            f"field {name!r}{where} = {value!r} must be {expected}", field=name
        ) from exc


def _fail(spec: ManoeuvreSpec, field: str, message: str) -> ManoeuvreDefinitionError:
    return ManoeuvreDefinitionError(f"{spec.id or '<no id>'}: {field} = {message}", field=field)


def validate_spec(spec: ManoeuvreSpec) -> None:
    """Check every rule for a manoeuvre definition; raise on the first broken one.

    Rules: readable id; known surface, kind and direction; amplitude > 0 and (times the
    largest step factor) within the surface position limit; rate limit > 0; the kind's
    required fields present and the other kinds' fields absent; digits 1-9 only in a
    pattern; durations > 0; step factors alternating in sign; positive, increasing
    frequency range; whole number of cycles >= 1; fade within half the sweep.

    Parameters
    ----------
    spec : ManoeuvreSpec
        The definition to check.

    Raises
    ------
    ManoeuvreDefinitionError
        Message names the field, the value and the limit.
    """
    if not isinstance(spec.id, str) or not _ID_RE.match(spec.id):
        raise ManoeuvreDefinitionError(
            f"id = {spec.id!r} must be lowercase letters/digits joined by '-'", field="id"
        )
    try:
        surface = Surface(spec.surface)
    except ValueError as exc:
        raise _fail(spec, "surface", f"{spec.surface!r} is not one of "
                    + ", ".join(s.value for s in Surface)) from exc
    if spec.kind not in KINDS:
        raise _fail(spec, "kind", f"{spec.kind!r} is not one of {', '.join(KINDS)}")
    allowed = _DIRECTIONS[surface]
    if spec.direction not in allowed:
        raise _fail(spec, "direction", f"{spec.direction!r} is not valid for the {surface.value}; "
                    f"use {allowed[0]!r} or {allowed[1]!r}")
    _positive(spec, "amplitude_deg", spec.amplitude_deg, "deg")
    _positive(spec, "rate_limit_deg_s", spec.rate_limit_deg_s, "deg/s")
    for kind, fields in _KIND_FIELDS.items():
        for name in fields:
            value = getattr(spec, name)
            if kind != spec.kind and value is not None:
                raise _fail(spec, name, f"{value!r} is not used by kind {spec.kind!r}; remove it")
    for name in _REQUIRED[spec.kind]:
        if getattr(spec, name) is None:
            raise _fail(spec, name, f"None: kind {spec.kind!r} needs it")
    peak_factor = 1.0
    if spec.kind == "multistep":
        assert spec.pattern is not None and spec.base_duration_s is not None
        _positive(spec, "base_duration_s", spec.base_duration_s, "s")
        try:
            _, levels = multistep_levels(spec.pattern, 1.0, step_factors=spec.step_factors)
        except ManoeuvreDefinitionError as exc:
            raise ManoeuvreDefinitionError(f"{spec.id}: {exc}", field=exc.field) from exc
        peak_factor = max(abs(x) for x in levels)
    elif spec.kind == "sine":
        assert spec.frequency_hz is not None and spec.cycles is not None
        _positive(spec, "frequency_hz", spec.frequency_hz, "Hz")
        if not isinstance(spec.cycles, int) or isinstance(spec.cycles, bool) or spec.cycles < 1:
            raise _fail(spec, "cycles", f"{spec.cycles!r} must be a whole number >= 1")
    else:
        assert spec.f_start_hz is not None and spec.f_end_hz is not None
        assert spec.sweep_duration_s is not None
        _positive(spec, "f_start_hz", spec.f_start_hz, "Hz")
        _positive(spec, "f_end_hz", spec.f_end_hz, "Hz")
        if not spec.f_end_hz > spec.f_start_hz:
            raise _fail(spec, "f_end_hz", f"{spec.f_end_hz!r} must be greater than "
                        f"f_start_hz = {spec.f_start_hz!r} Hz")
        _positive(spec, "sweep_duration_s", spec.sweep_duration_s, "s")
        if spec.sweep_law not in SWEEP_LAWS:
            raise _fail(spec, "sweep_law", f"{spec.sweep_law!r} is not one of {', '.join(SWEEP_LAWS)}")
        if spec.fade_s is not None:
            if not (math.isfinite(spec.fade_s) and spec.fade_s >= 0.0):
                raise _fail(spec, "fade_s", f"{spec.fade_s!r} must be >= 0 s")
            if 2.0 * spec.fade_s > spec.sweep_duration_s:
                raise _fail(spec, "fade_s", f"{spec.fade_s!r} exceeds half the sweep duration "
                            f"({spec.sweep_duration_s / 2:g} s)")
    limit = SURFACE_LIMITS_DEG[surface]
    peak = spec.amplitude_deg * peak_factor
    if peak > limit:
        what = "amplitude_deg" if peak_factor == 1.0 else "amplitude_deg × largest step factor"
        raise _fail(spec, "amplitude_deg", f"{spec.amplitude_deg!r} ({what} = {peak:g} deg) exceeds "
                    f"the {surface.value} position limit of {limit:g} deg")


def _positive(spec: ManoeuvreSpec, name: str, value: Any, unit: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise _fail(spec, name, f"{value!r} must be a finite number > 0 {unit}")
