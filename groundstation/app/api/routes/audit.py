"""The audit log."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import Response

from ...schemas import AuditEntry
from ..deps import ServicesDep, Viewer, read_in_thread

router = APIRouter(tags=["audit"])


@router.get("/audit", response_model=list[AuditEntry], summary="Audit log, newest first")
async def list_audit(services: ServicesDep, _: Viewer,
               limit: Annotated[int, Query(ge=1, le=1000)] = 100,
               before_id: Annotated[int | None, Query(ge=1, le=2**53)] = None,
               actor: Annotated[str | None, Query(max_length=64)] = None,
               action: Annotated[str | None, Query(max_length=64)] = None) -> Any:
    def page() -> bytes:  # query and encoding in a thread: a 1000-entry page never holds the event loop
        return services.audit.page_json(limit=limit, before_id=before_id, actor=actor, action=action)

    return Response(content=await read_in_thread(page), media_type="application/json")
