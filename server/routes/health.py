"""``GET /api/v1/health``: liveness, version and the configured drivers."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request
from pydantic import BaseModel

from rog_cell import __version__

router = APIRouter(tags=["health"])


class DriversPublic(BaseModel):
    robot: str
    gripper: str
    camera: str


class HealthPublic(BaseModel):
    status: Literal["ok"]
    version: str
    cell: str
    drivers: DriversPublic


@router.get("/health", response_model=HealthPublic)
async def get_health(request: Request) -> HealthPublic:
    """The service is up; which version runs and which drivers the cell is configured with."""
    cfg = request.app.state.config
    return HealthPublic(
        status="ok", version=__version__, cell=cfg.name, drivers=DriversPublic(**cfg.drivers())
    )
