"""Route dependencies: the service, the caller's principal and per-route role checks.

``ServiceDep`` and ``PrincipalDep`` keep handler signatures short; :func:`allow` gives the keyword
arguments that attach a role check to a route and document the roles in the OpenAPI operation
(``x-roles``).
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated, Any

from fastapi import Depends, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .auth import Principal, Role
from .problems import ApiError
from .service import CellService

__all__ = ["ALL_ROLES", "PrincipalDep", "ServiceDep", "allow", "get_service", "websocket_principal"]

ALL_ROLES = (Role.MES, Role.OPERATOR, Role.VIEWER)

_bearer = HTTPBearer(auto_error=False, description="Bearer token; its role is mes, operator or viewer")


def get_service(request: Request) -> CellService:
    service: CellService | None = getattr(request.app.state, "service", None)
    if service is None:
        raise ApiError(503, "Service not ready", "the cell service is not running")
    return service


ServiceDep = Annotated[CellService, Depends(get_service)]


def get_principal(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Principal:
    """The caller, from ``Authorization: Bearer <token>``.

    Raises:
        ApiError: 401 without a token or with an unknown one.
    """
    service = get_service(request)
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise ApiError(401, "Unauthorized", "a bearer token is required", field="Authorization")
    principal = service.tokens.authenticate(credentials.credentials)
    if principal is None:
        raise ApiError(401, "Unauthorized", "unknown token", field="Authorization")
    return principal


PrincipalDep = Annotated[Principal, Depends(get_principal)]


def _require(roles: tuple[Role, ...]) -> Callable[[Principal], Awaitable[Principal]]:
    async def check(principal: PrincipalDep) -> Principal:
        if principal.role not in roles:
            names = ", ".join(r.value for r in roles)
            raise ApiError(
                403, "Forbidden", f"role '{principal.role.value}' may not do this (needs: {names})"
            )
        return principal

    return check


def allow(*roles: Role) -> dict[str, Any]:
    """Route keyword arguments: the role check and its OpenAPI note."""
    return {
        "dependencies": [Depends(_require(tuple(roles)))],
        "openapi_extra": {"x-roles": [r.value for r in roles]},
    }


def websocket_principal(websocket: WebSocket, service: CellService) -> Principal | None:
    """The caller of a WebSocket: ``?token=`` or ``Authorization: Bearer``; ``None`` if unknown."""
    token = websocket.query_params.get("token")
    if not token:
        header = websocket.headers.get("authorization", "")
        scheme, _, value = header.partition(" ")
        if scheme.lower() == "bearer":
            token = value.strip()
    return service.tokens.authenticate(token)
