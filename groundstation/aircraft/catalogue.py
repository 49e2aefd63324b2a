"""The aircraft's catalogue: the packaged Table 5, a scaled copy of it, or a file of its own.

A scaled definition is a new definition: its content hash differs from the original's, so the
original's approval does not carry over. It is flyable only with an approval given for the
scaled hash itself: one in the profile (``[[catalogue.approval]]``) or, in the service, an
approved proposal (author and approver two different people, as for every definition).

Every approved definition is checked against the profile: its largest deflection within the
surface's position limit and its rate limit within the profile's. Unapproved definitions are
not checked (they cannot fly; approving one in the service checks it then, see
:func:`check_spec`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import AircraftProfileError

__all__ = ["build_catalogue", "check_spec", "peak_deflection_deg"]


def peak_deflection_deg(spec: Any) -> float:
    """Largest |deflection| of the executed (rate-limited) signal of ``spec``, deg."""
    import numpy as np

    from manoeuvre_lib import design

    return float(np.max(np.abs(design(spec).executed.deflection_deg)))


def check_spec(profile: Any, spec: Any) -> None:
    """Refuse a definition the aircraft may not fly (position or rate limit of the profile).

    Raises
    ------
    AircraftProfileError
        Naming the manoeuvre, the field and the profile's limit.
    """
    surface = spec.surface.value if hasattr(spec.surface, "value") else str(spec.surface)
    limit = profile.surface_limits_deg[surface]
    peak = peak_deflection_deg(spec)
    if peak > limit + 1e-9:
        raise AircraftProfileError(
            f"{spec.id}: amplitude_deg {spec.amplitude_deg:g} gives a peak deflection of {peak:.3g} deg, beyond "
            f"the {surface} limit of aircraft {profile.name!r}, surfaces.{surface}.limit_deg = {limit:g} deg",
            field="amplitude_deg")
    if spec.rate_limit_deg_s > profile.rate_limit_deg_s + 1e-9:
        raise AircraftProfileError(
            f"{spec.id}: rate_limit_deg_s = {spec.rate_limit_deg_s:g} exceeds the rate limit of aircraft "
            f"{profile.name!r}, surfaces.rate_limit_deg_s = {profile.rate_limit_deg_s:g} deg/s", field="rate_limit_deg_s")


def build_catalogue(profile: Any) -> Any:
    """The catalogue of ``profile`` (see the module docstring)."""
    from manoeuvre_lib import Approval, CatalogueScale, ManoeuvreDefinitionError, load_catalogue, scaled_catalogue

    source = profile.catalogue_source
    where = f"aircraft {profile.name!r}"
    try:
        if source.path is not None:
            path = Path(source.path)
            if not path.is_absolute():
                if profile.base_dir is None:
                    raise AircraftProfileError(f"{where}: catalogue.path {source.path!r} is relative but the "
                                               "profile has no folder", field="catalogue.path")
                path = profile.base_dir / path
            if not path.is_file():
                raise AircraftProfileError(f"{where}: catalogue.path {source.path!r} does not exist ({path})",
                                           field="catalogue.path")
            catalogue = load_catalogue(path)
        else:
            catalogue = load_catalogue()
            if source.scale or source.approvals:
                scale = CatalogueScale(**dict(source.scale))
                approvals = {}
                for index, data in enumerate(source.approvals):
                    fields_ = {k: v for k, v in data.items() if k != "id"}
                    approvals[data["id"]] = Approval.from_dict(fields_, where=f"catalogue.approval[{index}] "
                                                                              f"({data['id']}): ")
                catalogue = scaled_catalogue(catalogue, scale, aircraft=profile.name, approvals=approvals)
    except ManoeuvreDefinitionError as exc:
        raise AircraftProfileError(f"{where}: catalogue: {exc}", field=exc.field or "catalogue") from exc
    for entry in catalogue.approved():
        check_spec(profile, entry.spec)
    return catalogue
