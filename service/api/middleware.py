"""ASGI middleware: the request-body size cap (413)."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

__all__ = ["BodySizeLimit"]

Scope = dict[str, Any]


class _TooLarge(Exception):
    pass


class BodySizeLimit:
    """Refuse request bodies larger than ``limit()`` bytes with 413, by header or while streaming.

    A body with a ``Content-Length`` is refused from the header alone.  A body without one (``Transfer-Encoding:
    chunked``) is read here first, up to the limit: one byte more and the answer is 413 naming the limit, before the
    application sees anything (inside the application's body parsing the error would surface as a 400 "error parsing
    the body"); a body within the limit is handed on as one message.  ``limit`` is called per request so the value
    comes from the settings the app was started with.
    """

    def __init__(self, app: Any, limit: Callable[[Scope], int]) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.limit(scope)
        has_length = False
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared < 0:
                    await _reply(send, 400, "the Content-Length header is not a non-negative integer")
                    return
                if declared > limit:
                    await _reply(send, 413, _too_large(limit))
                    return
                has_length = True
        if not has_length and scope.get("method") in ("POST", "PUT", "PATCH"):
            chunks: list[bytes] = []
            size = 0
            more = True
            while more:
                message = await receive()
                if message["type"] == "http.disconnect":
                    return
                chunk = message.get("body", b"")
                size += len(chunk)
                if size > limit:
                    await _reply(send, 413, _too_large(limit))
                    return
                chunks.append(chunk)
                more = bool(message.get("more_body", False))
            buffered = {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            replayed = False

            async def replay() -> dict[str, Any]:
                nonlocal replayed
                if not replayed:
                    replayed = True
                    return buffered
                return await receive()

            await self.app(scope, replay, send)
            return
        received = 0
        started = False

        async def limited_receive() -> dict[str, Any]:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise _TooLarge
            return message

        async def tracking_send(message: dict[str, Any]) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except _TooLarge:
            if not started:
                await _reply(send, 413, _too_large(limit))


def _too_large(limit: int) -> str:
    return (
        f"the request body is larger than {limit} bytes (CADENCE_MAX_BODY_BYTES); send fewer or shorter demonstrations"
    )


async def _reply(send: Callable, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": body})
