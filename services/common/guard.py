"""Where the API key and the body size are checked: before a byte of the body is read."""

from __future__ import annotations

import hmac
import json

from fastapi import HTTPException
from starlette._utils import get_route_path  # what Starlette's router matches routes on
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

OPEN_ROUTES = ("/healthz", "/readyz")  # the routes that need no API key: probes, which say nothing of the work


class BodyTooLarge(HTTPException):
    """Raised from `receive` while the body streams in; an HTTPException so FastAPI passes it through as is."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body over the limit of {limit} bytes (PACA_MAX_BODY_BYTES)")


class Guard:
    """The API key and the body size, checked before a byte of the body is read (plain ASGI).

    FastAPI dependencies run after the body is parsed, so a key checked there still lets anyone make
    the service buffer a body of any size. The key is required on every route but `OPEN_ROUTES` (and
    `/metrics` when `protect_metrics` is off), judged on the route path: the path with the ASGI
    `root_path` stripped, as the router matches it, so a service mounted under a prefix (Ray Serve's
    route prefix, the `model` application's `/generator`) is guarded as it is on its own port. The key
    is compared in constant time; a body is refused by its Content-Length, or as it streams in past the
    limit (chunked uploads have no length).
    """

    def __init__(self, app: ASGIApp, api_key: str | None, max_body_bytes: int, protect_metrics: bool) -> None:
        self.app = app
        self.expected = f"Bearer {api_key}".encode() if api_key else None
        self.limit = max_body_bytes
        self.open = OPEN_ROUTES if protect_metrics else (*OPEN_ROUTES, "/metrics")

    def guarded(self, scope: Scope) -> bool:
        return get_route_path(scope) not in self.open

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        if self.expected is not None and self.guarded(scope):
            given = headers.get("authorization", "").encode()
            if not hmac.compare_digest(given, self.expected):
                if scope["type"] == "websocket":
                    await send({"type": "websocket.close", "code": 1008})
                else:
                    await refuse(send, 401, "missing or wrong API key (Authorization: Bearer <key>)",
                                 [(b"www-authenticate", b"Bearer")])
                return
        if scope["type"] == "websocket":
            await self.app(scope, receive, send)
            return
        length = headers.get("content-length")
        if length is not None:
            if not length.isdigit():
                await refuse(send, 400, f"Content-Length {length[:32]!r} is not a number of bytes")
                return
            if int(length) > self.limit:
                await refuse(send, 413, f"request body of {length} bytes is over the limit of {self.limit} bytes "
                                        "(PACA_MAX_BODY_BYTES)")
                return
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise BodyTooLarge(self.limit)
            return message

        await self.app(scope, counted, send)


async def refuse(send: Send, status: int, detail: str, headers: list[tuple[bytes, bytes]] | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *(headers or [])]})
    await send({"type": "http.response.body", "body": body})
