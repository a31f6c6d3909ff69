"""Asyncio XML-RPC client for the FR5 command port (20003, ``POST /RPC2``, HTTP/1.1 keep-alive).

What it guarantees (the vendor SDK does none of these):

* every call has a timeout (``asyncio.wait_for`` over connect, write and read);
* one call at a time per connection (an :class:`asyncio.Lock`); the driver opens a second
  :class:`RpcConnection` for ``StopMotion`` so a stop never queues behind a blocking move;
* bounded reconnects with exponential back-off, never retrying forever. A request that may have
  reached the controller is re-sent only when it is idempotent (a getter); a command is re-sent
  only when the failure happened before its bytes were written;
* forbidden methods (:data:`FORBIDDEN_METHODS`, e.g. ``system.listMethods``, which powers a real
  controller off) are refused here, so no caller can route around it.

XML-RPC faults become :class:`~.errors.Fr5ProtocolError`; socket trouble
:class:`~.errors.Fr5TransportError` / :class:`~.errors.Fr5Timeout`. This module knows nothing of
units or of what the methods mean.
"""

from __future__ import annotations

import asyncio
import contextlib
import xml.parsers.expat
import xmlrpc.client
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .errors import Fr5CommandRefused, Fr5ProtocolError, Fr5Timeout, Fr5TransportError

__all__ = ["FORBIDDEN_METHODS", "RpcSettings", "RpcConnection"]

FORBIDDEN_METHODS: frozenset[str] = frozenset(
    {
        "system.listMethods",  # powers the controller off (fairino-fws)
        "system.methodHelp",
        "system.methodSignature",
        "system.multicall",
        "ShutDownRobotOS",  # halts the OS with no remote way back
        "GetLuaList",  # can wedge the RPC channel (fairino-python-sdk#21)
    }
)
"""Methods this client never sends."""

_MAX_BACKOFF_S = 2.0
_MAX_BODY = 1 << 20


@dataclass(frozen=True)
class RpcSettings:
    """Where and how patiently to talk XML-RPC.

    Attributes:
        host: controller address.
        port: XML-RPC port (20003).
        timeout_s: limit for one call (connect + request + reply) unless the call gives its own, s.
        connect_timeout_s: limit for opening the TCP connection, s.
        reconnect_attempts: reconnects tried after a failure before the error is raised.
        reconnect_backoff_s: first pause between reconnects, doubled each time (capped at 2 s).
    """

    host: str
    port: int
    timeout_s: float = 2.0
    connect_timeout_s: float = 2.0
    reconnect_attempts: int = 3
    reconnect_backoff_s: float = 0.2


class _ConnectFailed(Exception):
    """Raised inside the client when the failure happened before a request was written."""


class RpcConnection:
    """One keep-alive HTTP connection to ``/RPC2`` that serialises its calls."""

    def __init__(self, settings: RpcSettings, *, name: str = "command") -> None:
        self._s = settings
        self._name = name
        self._lock = asyncio.Lock()
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self.reconnects = 0
        """How many times this connection was re-opened after a failure."""

    @property
    def settings(self) -> RpcSettings:
        return self._s

    async def close(self) -> None:
        """Close the socket (idempotent)."""
        await self._drop()

    async def _drop(self) -> None:
        writer, self._writer, self._reader = self._writer, None, None
        if writer is not None:
            writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), 0.5)

    def _usable(self) -> bool:
        return (
            self._writer is not None
            and self._reader is not None
            and not self._writer.is_closing()
            and not self._reader.at_eof()
        )

    async def _ensure_open(self) -> None:
        if self._usable():
            return
        await self._drop()
        try:
            self._reader, self._writer = await asyncio.wait_for(
                asyncio.open_connection(self._s.host, self._s.port), self._s.connect_timeout_s
            )
        except (OSError, TimeoutError) as exc:
            raise _ConnectFailed(f"{self._s.host}:{self._s.port}: {exc or type(exc).__name__}") from exc

    async def call(
        self, method: str, params: Sequence[Any] = (), *, idempotent: bool, timeout_s: float | None = None
    ) -> Any:
        """Call ``method(*params)`` and return its decoded result.

        Args:
            method: controller method name.
            params: positional arguments (ints, floats, lists of them).
            idempotent: the call only reads (safe to re-send after a lost reply).
            timeout_s: limit for one attempt (default ``settings.timeout_s``), s.

        Raises:
            Fr5CommandRefused: ``method`` is forbidden (nothing is sent).
            Fr5ProtocolError: the controller answered with an XML-RPC fault.
            Fr5Timeout: no reply within the timeout (after the allowed retries).
            Fr5TransportError: the connection failed (after the allowed retries).
        """
        if method in FORBIDDEN_METHODS or method.startswith("system."):
            raise Fr5CommandRefused(f"method {method!r} is never sent to a controller")
        body = xmlrpc.client.dumps(tuple(params), method, allow_none=False).encode("utf-8")
        limit = self._s.timeout_s if timeout_s is None else timeout_s
        async with self._lock:
            attempt = 0
            backoff = self._s.reconnect_backoff_s
            while True:
                try:
                    return await self._attempt(method, body, limit)
                except _ConnectFailed as exc:
                    error: Fr5TransportError = Fr5TransportError(f"FR5 {self._name} connection failed: {exc}")
                    retryable = True
                except TimeoutError:
                    await self._drop()
                    error = Fr5Timeout(f"FR5 {method}: no reply within {limit} s")
                    retryable = idempotent
                except (OSError, EOFError, ValueError, xmlrpc.client.ResponseError) as exc:
                    await self._drop()
                    error = Fr5TransportError(f"FR5 {method}: connection lost or reply garbled ({exc})")
                    retryable = idempotent
                if not retryable or attempt >= self._s.reconnect_attempts:
                    raise error
                attempt += 1
                self.reconnects += 1
                await asyncio.sleep(backoff)
                backoff = min(max(backoff * 2.0, 0.01), _MAX_BACKOFF_S)

    async def _attempt(self, method: str, body: bytes, limit: float) -> Any:
        await self._ensure_open()
        assert self._writer is not None and self._reader is not None
        head = (
            f"POST /RPC2 HTTP/1.1\r\nHost: {self._s.host}:{self._s.port}\r\n"
            f"Content-Type: text/xml\r\nContent-Length: {len(body)}\r\nConnection: keep-alive\r\n\r\n"
        ).encode("ascii")
        self._writer.write(head + body)
        reply = await asyncio.wait_for(self._read_reply(), limit)
        try:
            values, _ = xmlrpc.client.loads(reply)
        except xmlrpc.client.Fault as fault:
            raise Fr5ProtocolError(method, int(fault.faultCode), detail=str(fault.faultString)) from None
        except xml.parsers.expat.ExpatError as exc:
            raise ValueError(f"reply is not XML-RPC ({exc})") from None
        return values[0] if values else None

    async def _read_reply(self) -> bytes:
        assert self._reader is not None
        status = await self._reader.readline()
        if not status:
            raise EOFError("connection closed before a reply")
        parts = status.decode("latin-1").split(None, 2)
        if len(parts) < 2 or not parts[0].startswith("HTTP/"):
            raise ValueError(f"not an HTTP reply: {status[:60]!r}")
        length = None
        close = False
        while True:
            line = await self._reader.readline()
            if not line:
                raise EOFError("connection closed inside the reply headers")
            if line in (b"\r\n", b"\n"):
                break
            key, _, value = line.decode("latin-1").partition(":")
            if key.strip().lower() == "content-length":
                length = int(value.strip())
            elif key.strip().lower() == "connection" and value.strip().lower() == "close":
                close = True
        if length is None or not 0 <= length <= _MAX_BODY:
            raise ValueError("reply without a usable Content-Length")
        data = await self._reader.readexactly(length)
        if parts[1] != "200":
            raise ValueError(f"HTTP status {parts[1]}")
        if close:
            await self._drop()
        return data
