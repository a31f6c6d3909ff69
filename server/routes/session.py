"""``/auth/whoami``: the role of the caller's token (the dashboard picks a token per action)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter
from pydantic import BaseModel

from ..deps import ALL_ROLES, PrincipalDep, allow

router = APIRouter(prefix="/auth", tags=["auth"])


class WhoamiPublic(BaseModel):
    role: Literal["mes", "operator", "viewer"]


@router.get("/whoami", **allow(*ALL_ROLES))
async def whoami(principal: PrincipalDep) -> WhoamiPublic:
    """The role of the bearer token (the token itself is never echoed)."""
    return WhoamiPublic(role=principal.role.value)
