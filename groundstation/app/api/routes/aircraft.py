"""The aircraft this service flies (``hapgs serve --aircraft``)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ..deps import ServicesDep, Viewer

router = APIRouter(tags=["aircraft"])


@router.get("/aircraft", summary="The aircraft profile in force: name, envelope, limits, start modes")
async def aircraft(services: ServicesDep, _operator: Viewer) -> dict[str, Any]:
    """The profile's summary with the envelope rules in force (the profile's under ``--envelope-rules``)."""
    settings = services.settings
    summary = settings.aircraft_profile().summary()
    vehicle = services.vehicle
    rules = getattr(vehicle, "rules", None) or settings.envelope_rules()
    summary["envelope"] = rules.to_dict()
    return summary
