"""The audit log."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any

from fastapi import APIRouter, Query

from ...schemas import AuditEntry
from ..deps import ServicesDep, Viewer

router = APIRouter(tags=["audit"])


@router.get("/audit", response_model=list[AuditEntry], summary="Audit log, newest first")
async def list_audit(services: ServicesDep, _: Viewer,
               limit: Annotated[int, Query(ge=1, le=1000)] = 100,
               before_id: Annotated[int | None, Query(ge=1, le=2**53)] = None,
               actor: Annotated[str | None, Query(max_length=64)] = None,
               action: Annotated[str | None, Query(max_length=64)] = None) -> Any:
    rows = services.audit.list(limit=limit, before_id=before_id, actor=actor, action=action)
    return [dataclasses.asdict(r) for r in rows]
