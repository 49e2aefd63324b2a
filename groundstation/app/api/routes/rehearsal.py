"""Rehearsal of a card in the lockstep SITL."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ...schemas import ErrorBody, RehearsalCreate, RehearsalResult
from ..deps import Engineer, ServicesDep

router = APIRouter(tags=["rehearsal"], responses={404: {"model": ErrorBody}, 422: {"model": ErrorBody}})


@router.post("/rehearsals", response_model=RehearsalResult, summary="Fly a card in the lockstep SITL, faster than real time")
def rehearse(body: RehearsalCreate, services: ServicesDep, operator: Engineer) -> Any:
    from ...services.rehearsal import run_rehearsal

    result = run_rehearsal(services, body)
    services.audit.record(operator, "rehearsal.run", target=f"card:{body.card_id}" if body.card_id else None,
                          manoeuvres=[r["manoeuvre_id"] for r in result["results"]],
                          would_abort=[r["manoeuvre_id"] for r in result["results"] if r["would_abort"]])
    return result
