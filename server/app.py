"""The FastAPI app factory.

Everything the service holds is built inside :func:`create_app` (no import-time singletons), so
each test gets its own app and cell. The lifespan opens the :class:`~.service.CellService`
(database, recovery, the simulated cell, streams) and closes it on shutdown — the controller stops
the robot first.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from rog_cell import __version__
from rog_cell.cell.config import CellConfig

from .problems import PROBLEM_RESPONSES, BodySizeLimit, install_problem_handlers
from .routes import cell, events, health, holders, jobs, robot, ws
from .service import CellService

__all__ = ["create_app", "API_PREFIX"]

API_PREFIX = "/api/v1"


def create_app(config: CellConfig) -> FastAPI:
    """Build the service for one cell configuration."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        service = await CellService.open(config)
        app.state.service = service
        try:
            yield
        finally:
            app.state.service = None
            await service.close()

    app = FastAPI(
        title="ROG-Cell",
        version=__version__,
        description=(
            "Cell controller for orientation-aware produce pick-and-place (ROG-Grasp). "
            "Bearer tokens with roles mes, operator and viewer (each operation lists its roles in "
            "`x-roles`); errors are application/problem+json. WebSockets: `/api/v1/ws/status` and "
            "`/api/v1/ws/events?after_seq=N` (token as `?token=` or a bearer header)."
        ),
        lifespan=lifespan,
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url=f"{API_PREFIX}/docs",
        redoc_url=None,
        responses=PROBLEM_RESPONSES,
        generate_unique_id_function=lambda route: (
            f"{route.tags[0]}-{route.name}" if route.tags else route.name
        ),
    )
    app.state.config = config
    app.state.service = None
    install_problem_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=config.server.max_body_bytes)
    app.include_router(health.router, prefix=API_PREFIX)
    for router in (
        jobs.router,
        cell.router,
        holders.router,
        robot.router,
        events.router,
        events.metrics_router,
    ):
        app.include_router(router, prefix=API_PREFIX)
    app.include_router(ws.router, prefix=API_PREFIX)
    return app
