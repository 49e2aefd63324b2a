"""ASGI middleware that writes one audit entry per state-changing HTTP request."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

__all__ = ["AuditRequestsMiddleware"]

logger = logging.getLogger(__name__)

_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})


class AuditRequestsMiddleware:
    """Record ``who``, ``what`` (method and path), ``when`` and ``result`` of every change request.

    ``record(actor, action, target=..., result=..., **detail)`` is the audit log's method; the
    actor comes from ``request.state.operator`` (set by the auth dependency), the result is
    ``ok`` or the error code the handlers put in ``request.state.error_code``.
    """

    def __init__(self, app: Any, *, record: Callable[..., Any]) -> None:
        self.app = app
        self.record = record

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope.get("method") not in _CHANGING:
            await self.app(scope, receive, send)
            return
        state = scope.setdefault("state", {})
        status: dict[str, int] = {}

        async def send_wrapper(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                status["code"] = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            code = status.get("code", 500)
            operator = state.get("operator")
            actor = operator if operator is not None else "anonymous"
            result = "ok" if code < 400 else str(state.get("error_code", f"http_{code}"))
            try:
                self.record(actor, f"http.{scope['method']}", target=scope.get("path"), result=result, status=code)
            except Exception:
                logger.exception("audit of request failed")
