"""The operator dashboard: plain HTML/CSS/JS served by FastAPI at ``/`` (no build step).

``GET /`` is ``static/index.html``; ``/static/*`` its script and style sheet. The page logs in
with an API token (kept in the tab's ``sessionStorage``), calls ``/api/v1`` and follows
``/api/v1/ws/status`` and ``/api/v1/ws/events`` live; the 3-D scene is embedded from ``/viser/``.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

__all__ = ["STATIC_DIR", "mount_dashboard"]

STATIC_DIR = Path(__file__).parent / "static"
"""The dashboard's files (package data of ``rog_cell.web``)."""


def mount_dashboard(app: FastAPI) -> None:
    """Serve the dashboard at ``/`` and its files at ``/static``."""

    @app.get("/", include_in_schema=False)
    async def dashboard() -> FileResponse:
        return FileResponse(
            STATIC_DIR / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"}
        )

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
