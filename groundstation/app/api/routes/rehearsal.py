"""Rehearsal of a card in the lockstep SITL (CPU-heavy: runs in a worker process, bounded)."""

from __future__ import annotations

import json
from typing import Any

import anyio.to_thread
from fastapi import APIRouter
from fastapi.responses import Response

from ...schemas import ErrorBody, RehearsalCreate, RehearsalResult
from ..deps import Engineer, ServicesDep

router = APIRouter(tags=["rehearsal"], responses={404: {"model": ErrorBody}, 422: {"model": ErrorBody},
                                                  503: {"model": ErrorBody, "description": "`busy`: too many heavy "
                                                        "requests at once (`retry_after_s`)"}})


@router.post("/rehearsals", response_model=RehearsalResult, summary="Fly a card in the lockstep SITL, faster than real time")
async def rehearse(body: RehearsalCreate, services: ServicesDep, operator: Engineer) -> Any:
    from ...services.heavy_jobs import rehearsal_job
    from ...services.rehearsal import rehearsal_entries, rehearsal_rules

    profile = services.settings.aircraft_profile()
    if profile.autopilot != "hapgs-sitl":
        from ...core.errors import Conflict

        raise Conflict(f"aircraft {profile.name!r} is flown by {profile.autopilot!r}: the rehearsal model is the "
                       "project's SITL of HAP-alpha, which says nothing about that aircraft", code="not_rehearsable")
    entries = await anyio.to_thread.run_sync(rehearsal_entries, services, body)
    rules = rehearsal_rules(services).to_dict()
    key = ("rehearsal", json.dumps([entries, rules, body.card_id, body.turbulence, body.seed, body.plots],
                                   sort_keys=True))
    data = await services.heavy.run(key, rehearsal_job, entries, rules, body.card_id, body.turbulence, body.seed,
                                    body.plots)
    results = json.loads(data)["results"]
    await anyio.to_thread.run_sync(lambda: services.audit.record(
        operator, "rehearsal.run", target=f"card:{body.card_id}" if body.card_id else None,
        manoeuvres=[r["manoeuvre_id"] for r in results],
        would_abort=[r["manoeuvre_id"] for r in results if r["would_abort"]]))
    return Response(content=data, media_type="application/json")
