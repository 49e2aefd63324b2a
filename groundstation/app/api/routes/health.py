"""Health and identity."""

from __future__ import annotations

from fastapi import APIRouter

from importlib.metadata import PackageNotFoundError, version as _dist_version

from ...schemas import Health, Me
from ..deps import ServicesDep, Viewer

router = APIRouter(tags=["health"])


def _version() -> str:
    try:
        return _dist_version("hapgs")
    except PackageNotFoundError:
        return "0.0.0"


@router.get("/health", response_model=Health, summary="Service health (no auth)")
async def health(services: ServicesDep) -> Health:
    vehicle = services.vehicle
    alive = bool(vehicle is not None and vehicle.link_alive())
    return Health(status="ok", version=_version(), vehicle_link=alive)


@router.get("/me", response_model=Me, summary="Who the token belongs to")
async def me(operator: Viewer) -> Me:
    return Me(name=operator.name, role=operator.role.name)
