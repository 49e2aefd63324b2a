"""Domain errors of the service and their JSON shape.

Every error leaves the API as ``{"error": code, "detail": sentence, "field": path | None}``
plus optional extra keys. See the package docstring for the tree.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ServiceError",
    "InvalidInput",
    "NotFound",
    "Unauthenticated",
    "Forbidden",
    "Conflict",
]


class ServiceError(Exception):
    """Base of all service errors; carries the HTTP status and the JSON body."""

    status_code = 400
    code = "bad_request"

    def __init__(self, detail: str, *, field: str | None = None, code: str | None = None, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.field = field
        if code is not None:
            self.code = code
        self.extra = extra

    def body(self) -> dict[str, Any]:
        """The JSON error body."""
        return {"error": self.code, "detail": self.detail, "field": self.field, **self.extra}


class InvalidInput(ServiceError, ValueError):
    """A value out of range or of the wrong type (422)."""

    status_code = 422
    code = "invalid"


class NotFound(ServiceError, LookupError):
    """An unknown id (404)."""

    status_code = 404
    code = "not_found"


class Unauthenticated(ServiceError, PermissionError):
    """No token or an unknown one (401)."""

    status_code = 401
    code = "unauthenticated"


class Forbidden(ServiceError, PermissionError):
    """The caller's role or identity does not allow this (403)."""

    status_code = 403
    code = "forbidden"


class Conflict(ServiceError):
    """The request is well formed but the current state forbids it (409)."""

    status_code = 409
    code = "wrong_state"
