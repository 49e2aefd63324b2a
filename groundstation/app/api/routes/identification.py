"""Identification of a flight's recording: a background estimation, its status, table and plots."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Body, Path, Response
from fastapi.responses import FileResponse

from ...core.errors import InvalidInput
from ...schemas import ErrorBody, IdentificationCreate, IdentificationPublic
from ..deps import Engineer, ServicesDep, Viewer

router = APIRouter(prefix="/flights", tags=["identification"], responses={404: {"model": ErrorBody}})

FlightId = Annotated[int, Path(ge=1, le=2**53)]
IdentificationId = Annotated[int, Path(ge=1, le=2**53)]
PlotName = Annotated[str, Path(pattern=r"^[a-z0-9_]{1,40}\.png$")]
_shapes: dict[str, tuple[int, int]] = {}


def _model_shapes() -> dict[str, tuple[int, int]]:
    from sysid.structure import sitl_structure

    return dict(sitl_structure("sitl").shapes)


async def _check_elements(names: list[str]) -> None:
    """422 naming ``body.free.N`` for an element outside the SITL model's matrices."""
    if not _shapes:  # the first call imports the model: off the event loop
        _shapes.update(await asyncio.to_thread(_model_shapes))
    from sysid.structure import parse_parameter

    for index, name in enumerate(names):
        if name == "table6":
            continue
        try:
            parse_parameter(name, _shapes)
        except ValueError as exc:
            raise InvalidInput(str(exc), field=f"body.free.{index}") from exc


@router.post("/{flight_id}/identification", response_model=IdentificationPublic, status_code=202,
             summary="Start a full estimation of a closed flight's recording (background)",
             responses={200: {"model": IdentificationPublic, "description": "an estimation of this flight is "
                                                                             "already queued or running: that one"},
                        409: {"model": ErrorBody, "description": "`wrong_state`: the flight is still open"},
                        503: {"model": ErrorBody, "description": "`busy`: too many estimations queued or running"}})
async def start_identification(flight_id: FlightId, services: ServicesDep, operator: Engineer, response: Response,
                               body: Annotated[IdentificationCreate | None, Body()] = None) -> Any:
    options = (body or IdentificationCreate()).model_dump()
    await _check_elements(options["free"])
    identification = services.identification
    row, created = identification.request(operator, flight_id, options)
    if created:
        services.audit.record(operator, "identification.start", target=f"flight:{flight_id}",
                              identification_id=row["id"], options=options)
    else:
        response.status_code = 200
    return identification.public(row)


@router.get("/{flight_id}/identification", response_model=IdentificationPublic,
            summary="The newest estimation of a flight: state, then table rows, fit and plots")
async def latest_identification(flight_id: FlightId, services: ServicesDep, _: Viewer) -> Any:
    return services.identification.public(services.identification.latest(flight_id))


@router.get("/{flight_id}/identifications", response_model=list[IdentificationPublic],
            summary="Every estimation of a flight, newest first (without results)")
async def list_identifications(flight_id: FlightId, services: ServicesDep, _: Viewer) -> Any:
    return [services.identification.public(r, result=False) for r in services.identification.list(flight_id)]


@router.get("/{flight_id}/identification/{identification_id}", response_model=IdentificationPublic,
            summary="One estimation of a flight")
async def get_identification(flight_id: FlightId, identification_id: IdentificationId, services: ServicesDep,
                             _: Viewer) -> Any:
    row = services.identification.get(identification_id)
    if row["flight_id"] != flight_id:
        from ...core.errors import NotFound

        raise NotFound(f"identification {identification_id} is not of flight {flight_id}",
                       field="path.identification_id")
    return services.identification.public(row)


@router.get("/{flight_id}/identification/{identification_id}/plots/{name}", response_class=FileResponse,
            summary="A plot of an estimation (measured against the identified model, after Figures 11 and 12)",
            responses={200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
                             "description": "the PNG"}})
def identification_plot(flight_id: FlightId, identification_id: IdentificationId, name: PlotName,
                        services: ServicesDep, _: Viewer) -> FileResponse:
    path = services.identification.plot_path(flight_id, identification_id, name)
    return FileResponse(path, media_type="image/png")
