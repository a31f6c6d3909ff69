"""WebSockets: ``/ws/status`` (fixed-rate cell status) and ``/ws/events`` (events with replay).

Both take the token as ``?token=`` or ``Authorization: Bearer``; an unknown token is refused
before the handshake completes (HTTP 403). Every handler sends from its bounded queue beside a
task that reads the socket, so a disconnect is noticed at once and the queue is released.

``/ws/events?after_seq=N`` (or a first message ``{"after_seq": N}`` within one second) first replays
every stored event with ``seq > N`` — from the database, so it reaches back past the bus's memory and
across restarts — then streams live events. Messages are ``{"type": "event", "seq", "kind", "time",
"data"}``; a replay longer than ``server.events_replay_max`` starts with ``{"type": "gap", ...}``. A
client that falls behind its queue is closed with code 1013 and catches up by reconnecting with its
last sequence number.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections import deque
from collections.abc import Awaitable, Callable

from fastapi import APIRouter, WebSocket
from starlette.websockets import WebSocketDisconnect, WebSocketState

from ..deps import websocket_principal
from ..service import CellService
from ..store.json import dumps
from ..streams import SlowClient

router = APIRouter(tags=["streams"])

_POLICY_VIOLATION = 1008
_TRY_AGAIN_LATER = 1013
_FIRST_MESSAGE_WAIT_S = 1.0


class _Behind(Exception):  # noqa: N818
    pass


async def _authorised(websocket: WebSocket) -> CellService | None:
    service: CellService | None = getattr(websocket.app.state, "service", None)
    if service is None or websocket_principal(websocket, service) is None:
        await websocket.close(code=_POLICY_VIOLATION, reason="a valid token is required")
        return None
    return service


async def _receive_until_closed(websocket: WebSocket) -> None:
    with contextlib.suppress(WebSocketDisconnect):
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return


async def _pump(
    websocket: WebSocket, next_message: Callable[[], Awaitable[str]], send_timeout_s: float
) -> None:
    """Send ``next_message()`` results until the client leaves, falls behind, or a send stalls."""

    async def send_loop() -> None:
        while True:
            text = await next_message()
            await asyncio.wait_for(websocket.send_text(text), send_timeout_s)

    sender = asyncio.create_task(send_loop())
    receiver = asyncio.create_task(_receive_until_closed(websocket))
    done, pending = await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
    for task in pending:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
    if sender in done and websocket.client_state is WebSocketState.CONNECTED:
        exc = sender.exception()
        code = _TRY_AGAIN_LATER if isinstance(exc, SlowClient | _Behind | TimeoutError) else 1011
        with contextlib.suppress(Exception):
            await websocket.close(code=code, reason=str(exc)[:100] if exc else "")


@router.websocket("/ws/status")
async def status_stream(websocket: WebSocket) -> None:
    """Cell state, pick phase and joints at ``server.status_rate_hz``."""
    service = await _authorised(websocket)
    if service is None:
        return
    await websocket.accept()
    client = service.status.subscribe()
    try:
        await _pump(websocket, client.get, service.config.server.slow_client_timeout_s)
    finally:
        service.status.unsubscribe(client)


def _parse_after_seq(raw: str | None) -> int | None:
    if raw is None or raw == "":
        return None
    value = int(raw)
    if value < 0:
        raise ValueError("after_seq must be >= 0")
    return value


@router.websocket("/ws/events")
async def event_stream(websocket: WebSocket) -> None:
    """Job and cell events with sequence numbers; replay with ``after_seq``."""
    service = await _authorised(websocket)
    if service is None:
        return
    try:
        after_seq = _parse_after_seq(websocket.query_params.get("after_seq"))
    except ValueError:
        await websocket.close(code=_POLICY_VIOLATION, reason="after_seq must be an integer >= 0")
        return
    await websocket.accept()
    bus = service.events
    cfg = service.config.server
    sub = bus.subscribe(maxsize=cfg.events_queue_size)
    upto = bus.last_seq  # everything up to here is stored; the subscription has what follows
    try:
        if after_seq is None:
            with contextlib.suppress(TimeoutError, WebSocketDisconnect, ValueError, KeyError, TypeError):
                first = await asyncio.wait_for(websocket.receive_text(), _FIRST_MESSAGE_WAIT_S)
                after_seq = _parse_after_seq(str(json.loads(first)["after_seq"]))
        backlog: deque[str] = deque()
        if after_seq is not None and after_seq < upto:
            start = after_seq
            if upto - after_seq > cfg.events_replay_max:
                start = upto - cfg.events_replay_max
                backlog.append(dumps({"type": "gap", "from_seq": after_seq + 1, "to_seq": start}))
            for e in bus.stored_since(start, until_seq=upto, limit=cfg.events_replay_max):
                backlog.append(dumps({"type": "event", **e.to_json()}))

        async def next_message() -> str:
            if backlog:
                return backlog.popleft()
            if sub.dropped:
                raise _Behind(f"fell behind by {sub.dropped} events; reconnect with after_seq")
            event = await sub.get()
            return dumps({"type": "event", **event.to_json()})

        await _pump(websocket, next_message, cfg.slow_client_timeout_s)
    finally:
        bus.unsubscribe(sub)
