"""httpx requests answered through Ray Serve deployment handles instead of Serve's HTTP proxy.

The orchestrator keeps its httpx clients (timeouts, retries, the 503/504 mapping naming the service,
request ids); only the transport under them changes. A request goes from the orchestrator's replica to
a replica of the target application as one handle call (`forward`), which runs it on that replica's
own FastAPI app in-process: no second trip through the proxy, and Serve's router picks the replica by
its queue. Ray's failures become the transport errors the clients already map.
"""

from __future__ import annotations

import asyncio
from typing import Any

import httpx
from ray import serve
from ray.exceptions import RayActorError
from ray.serve.exceptions import BackPressureError, RayServeException

Forwarded = tuple[int, list[tuple[bytes, bytes]], bytes]
_BODY_HEADERS = {b"content-length", b"content-encoding", b"transfer-encoding"}  # of the body as it was sent


class Forwarding:
    """The replica side: a Serve ingress class's `forward`, callable through its handle."""

    app: Any  # the ingress' ASGI app (Serve's ASGIAppReplicaWrapper.app)
    _local: httpx.AsyncClient | None = None

    async def forward(self, method: str, path: str, headers: list[tuple[bytes, bytes]], body: bytes) -> Forwarded:
        if self._local is None:
            self._local = httpx.AsyncClient(transport=httpx.ASGITransport(app=self.app, raise_app_exceptions=False),
                                            base_url="http://replica", timeout=None)
        r = await self._local.request(method, path, headers=headers, content=body)
        return r.status_code, [(k, v) for k, v in r.headers.raw if k.lower() not in _BODY_HEADERS], r.content


class HandleTransport(httpx.AsyncBaseTransport):
    """Requests to `http://{app}/...` sent to Serve application `app`'s ingress through its handle."""

    def __init__(self, app: str) -> None:
        self.app_name = app
        self._handle: serve.handle.DeploymentHandle | None = None

    async def _get(self, request: httpx.Request) -> serve.handle.DeploymentHandle:
        if self._handle is None:
            try:  # asks the controller (a blocking call): off the event loop
                self._handle = await asyncio.to_thread(serve.get_app_handle, self.app_name)
            except RayServeException as exc:
                raise httpx.ConnectError(f"no Serve application {self.app_name!r}: {exc}", request=request) from exc
        return self._handle

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        handle = await self._get(request)
        timeout = (request.extensions.get("timeout") or {}).get("read")
        body = await request.aread()
        response = handle.forward.remote(request.method, request.url.raw_path.decode("ascii"),
                                         list(request.headers.raw), body)
        try:
            status, headers, content = await asyncio.wait_for(response, timeout)
        except (TimeoutError, asyncio.CancelledError) as exc:
            response.cancel()  # the replica stops working on it, as a dropped HTTP connection does
            if isinstance(exc, TimeoutError):
                raise httpx.ReadTimeout(f"{self.app_name}: no answer within {timeout} s", request=request) from exc
            raise
        except BackPressureError:  # the application's queue is full: what a busy service answers
            return httpx.Response(429, json={"detail": f"{self.app_name}: every replica's queue is full"},
                                  request=request)
        except (RayActorError, RayServeException) as exc:  # DeploymentUnavailableError is one of the latter
            # The replica died under the request or none is up: retried, then reported 503 naming the service.
            raise httpx.ConnectError(f"{self.app_name}: {type(exc).__name__}: {exc}", request=request) from exc
        return httpx.Response(status, headers=headers, content=content, request=request)
