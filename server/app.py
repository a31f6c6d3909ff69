"""The FastAPI app factory.

Everything the service holds is built inside :func:`create_app` (no import-time singletons), so
each test gets its own app and cell.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from rog_cell import __version__
from rog_cell.cell.config import CellConfig

from .routes import health

__all__ = ["create_app", "API_PREFIX"]

API_PREFIX = "/api/v1"


def create_app(config: CellConfig) -> FastAPI:
    """Build the service for one cell configuration."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        yield

    app = FastAPI(
        title="ROG-Cell",
        version=__version__,
        description="Cell controller for orientation-aware produce pick-and-place (ROG-Grasp).",
        lifespan=lifespan,
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url=f"{API_PREFIX}/docs",
        redoc_url=None,
        generate_unique_id_function=lambda route: (
            f"{route.tags[0]}-{route.name}" if route.tags else route.name
        ),
    )
    app.state.config = config
    app.include_router(health.router, prefix=API_PREFIX)
    return app
