"""Dependencies of the routes, as ``Annotated`` aliases (full-stack-fastapi-template style)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from ..core.config import Settings, get_settings
from ..core.errors import Forbidden
from ..core.security import Role
from ..models import Operator
from ..services.container import Services

__all__ = [
    "SettingsDep", "ServicesDep", "CurrentOperator", "Viewer", "Engineer", "Approver", "Director",
    "require_role",
]

_bearer = HTTPBearer(auto_error=False, description="token from `hapgs token create`")


async def get_services(request: Request) -> Services:
    return request.app.state.services


SettingsDep = Annotated[Settings, Depends(get_settings)]
# the dependencies are async on purpose: each is a few microseconds (one indexed SQLite read),
# far cheaper than the thread-pool hop FastAPI makes for a sync dependency
ServicesDep = Annotated[Services, Depends(get_services)]


async def get_operator(
    request: Request,
    services: ServicesDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Operator:
    token = credentials.credentials if credentials is not None else None
    operator = services.tokens.authenticate(token)
    request.state.operator = operator
    return operator


CurrentOperator = Annotated[Operator, Depends(get_operator)]


def require_role(role: Role):
    """A dependency that lets ``role`` and higher through; ``403 forbidden`` otherwise."""

    async def dependency(operator: CurrentOperator) -> Operator:
        if operator.role < role:
            raise Forbidden(f"{operator.name!r} is {operator.role.name}; this needs {role.name} or higher")
        return operator

    dependency.__name__ = f"require_{role.name}"
    return dependency


Viewer = Annotated[Operator, Depends(require_role(Role.viewer))]
Engineer = Annotated[Operator, Depends(require_role(Role.engineer))]
Approver = Annotated[Operator, Depends(require_role(Role.approver))]
Director = Annotated[Operator, Depends(require_role(Role.director))]
