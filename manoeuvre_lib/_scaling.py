"""Scaling a catalogue to another aircraft: amplitudes per surface, step times, rate limit.

The Table 5 catalogue is HAP-alpha's: its amplitudes (2-10 deg) and step times (0.5-2 s) were
designed for a slow, flexible 27 m span aircraft. Another aircraft flies the same manoeuvre
types with smaller or larger inputs and faster or slower steps. :func:`scaled_spec` makes the
definition for that aircraft; it is a *new* definition with its own content hash, so an approval
of the original never carries over (:func:`scaled_catalogue` attaches only approvals given for
the scaled definitions themselves).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

from ._catalogue import Approval, Catalogue, CatalogueEntry
from ._errors import ManoeuvreDefinitionError
from ._spec import ManoeuvreSpec, Surface, validate_spec

__all__ = ["CatalogueScale", "scaled_spec", "scaled_catalogue"]


@dataclasses.dataclass(frozen=True)
class CatalogueScale:
    """How an aircraft scales the catalogue.

    Attributes
    ----------
    amplitude : mapping surface name -> factor
        Amplitude factor per surface (``stabiliser``, ``aileron``, ``rudder``; missing: 1), > 0.
    time : float or mapping surface name -> factor
        Factor on every duration (multistep step time, sweep time, fade); frequencies are
        divided by it, so a sine keeps its number of cycles. One factor for every surface, or
        one per surface (missing: 1). > 0.
    rate_limit_deg_s : float or None
        Surface rate limit of the scaled definitions, deg/s (None keeps each definition's).
    """

    amplitude: Mapping[str, float] = dataclasses.field(default_factory=dict)
    time: float | Mapping[str, float] = 1.0
    rate_limit_deg_s: float | None = None

    def __post_init__(self) -> None:
        known = {s.value for s in Surface}
        for field_name in ("amplitude", "time"):
            value = getattr(self, field_name)
            if isinstance(value, Mapping):
                for name, factor in value.items():
                    if name not in known:
                        raise ManoeuvreDefinitionError(
                            f"scale.{field_name}: unknown surface {name!r} (known: {', '.join(sorted(known))})",
                            field=field_name)
                    _check_factor(f"scale.{field_name}.{name}", factor)
                object.__setattr__(self, field_name, dict(value))
            elif field_name == "amplitude":
                raise ManoeuvreDefinitionError(f"scale.amplitude = {value!r} must be a table of surface = factor",
                                               field="amplitude")
            else:
                _check_factor("scale.time", value)
        if self.rate_limit_deg_s is not None:
            _check_factor("scale.rate_limit_deg_s", self.rate_limit_deg_s, unit="deg/s", high=1000.0)

    def factor(self, surface: Surface | str) -> float:
        """The amplitude factor of ``surface``."""
        name = surface.value if isinstance(surface, Surface) else str(surface)
        return float(self.amplitude.get(name, 1.0))

    def time_factor(self, surface: Surface | str) -> float:
        """The time factor of ``surface``."""
        if not isinstance(self.time, Mapping):
            return float(self.time)
        name = surface.value if isinstance(surface, Surface) else str(surface)
        return float(self.time.get(name, 1.0))

    @property
    def is_identity(self) -> bool:
        """True when scaling changes nothing."""
        times = self.time.values() if isinstance(self.time, Mapping) else (self.time,)
        return (all(t == 1.0 for t in times) and self.rate_limit_deg_s is None
                and all(f == 1.0 for f in self.amplitude.values()))


def _check_factor(name: str, value: object, *, unit: str = "", high: float = 100.0) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not 0.0 < value <= high:
        raise ManoeuvreDefinitionError(f"{name} = {value!r} must be a number in (0, {high:g}]{' ' + unit if unit else ''}",
                                       field=name.rsplit(".", 1)[-1])


def _round(value: float) -> float:
    # 12 significant digits: a scaled 0.4 s stays 0.4, not 0.39999999999999997, so the
    # definition (and its hash) reads as the number a reviewer would write down
    return float(f"{value:.12g}")


def scaled_spec(spec: ManoeuvreSpec, scale: CatalogueScale, *, aircraft: str = "") -> ManoeuvreSpec:
    """The definition of ``spec`` for another aircraft (same id, own content hash).

    Parameters
    ----------
    spec : ManoeuvreSpec
        The original definition.
    scale : CatalogueScale
        Amplitude factors, time factor, rate limit.
    aircraft : str
        Named in the new label (``"... [arduplane-sitl: amplitude x0.2, time x0.5]"``).

    Raises
    ------
    ManoeuvreDefinitionError
        The scaled definition breaks a rule (e.g. an amplitude beyond the position limit).

    Examples
    --------
    >>> from manoeuvre_lib import load_catalogue
    >>> spec = load_catalogue()["stab-13211-long-up"].spec
    >>> small = scaled_spec(spec, CatalogueScale({"stabiliser": 0.25}, time=0.5))
    >>> small.amplitude_deg, small.base_duration_s, small.content_hash == spec.content_hash
    (0.5, 0.5, False)
    """
    if scale.is_identity:
        return spec
    k, t = scale.factor(spec.surface), scale.time_factor(spec.surface)
    changes: dict[str, object] = {"amplitude_deg": _round(spec.amplitude_deg * k)}
    if scale.rate_limit_deg_s is not None:
        changes["rate_limit_deg_s"] = float(scale.rate_limit_deg_s)
    for name in ("base_duration_s", "sweep_duration_s", "fade_s"):
        value = getattr(spec, name)
        if value is not None:
            changes[name] = _round(value * t)
    for name in ("frequency_hz", "f_start_hz", "f_end_hz"):
        value = getattr(spec, name)
        if value is not None:
            changes[name] = _round(value / t)
    what = [f"amplitude x{k:g}"] if k != 1.0 else []
    if t != 1.0:
        what.append(f"time x{t:g}")
    if scale.rate_limit_deg_s is not None:
        what.append(f"rate limit {scale.rate_limit_deg_s:g} deg/s")
    tag = ", ".join(what) or "unscaled"
    changes["label"] = f"{spec.label} [{aircraft + ': ' if aircraft else ''}{tag}]".strip()
    scaled = dataclasses.replace(spec, **changes)
    try:
        validate_spec(scaled)
    except ManoeuvreDefinitionError as exc:
        raise ManoeuvreDefinitionError(f"scaled {exc}", field=exc.field) from exc
    return scaled


def scaled_catalogue(catalogue: Catalogue, scale: CatalogueScale, *, aircraft: str,
                     approvals: Mapping[str, Approval] | None = None) -> Catalogue:
    """Every definition of ``catalogue`` scaled; each carries an approval only if one was given for it.

    Parameters
    ----------
    catalogue : Catalogue
        The original (e.g. the packaged Table 5 catalogue).
    scale : CatalogueScale
    aircraft : str
        Goes into the version (``<version>+<aircraft>``) and the labels.
    approvals : mapping id -> Approval, optional
        Approvals of the *scaled* definitions. One whose ``content_hash`` is not the scaled
        definition's is kept (so the entry shows as changed since approval) but approves nothing.

    Raises
    ------
    ManoeuvreDefinitionError
        An approval names an id the catalogue does not have, or a scaled definition is invalid.
    """
    approvals = dict(approvals or {})
    unknown = sorted(set(approvals) - set(catalogue))
    if unknown:
        raise ManoeuvreDefinitionError(f"approval for unknown manoeuvre id {unknown[0]!r}", field="id")
    if scale.is_identity and not approvals:
        return catalogue
    entries = []
    for entry in catalogue.values():
        spec = scaled_spec(entry.spec, scale, aircraft=aircraft)
        approval = approvals.get(spec.id) if not scale.is_identity else approvals.get(spec.id, entry.approval)
        entries.append(CatalogueEntry(spec, approval))
    return Catalogue(entries, version=f"{catalogue.version}+{aircraft}", source=catalogue.source,
                     identification=catalogue.identification)
