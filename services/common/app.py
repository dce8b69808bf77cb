"""The parts of every service's app: health, readiness, metrics, request ids, error mapping.

Errors follow FastAPI's validation shape, `{"detail": [{"loc": [...], "msg": ..., "type": ...}]}`,
for 422; other failures answer `{"detail": "..."}` naming the part that failed.
"""

from __future__ import annotations

import asyncio
import hmac
import inspect
import json
import logging
import re
import time
import uuid
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

import httpx
from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    generate_latest,
)
from pydantic import BaseModel, Field
from starlette._utils import get_route_path  # what Starlette's router matches routes on
from starlette.datastructures import Headers, MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from paca.errors import InputError
from services.common.engine import DeadlineExceeded, NotReady, QueueFull, ResourceExhausted
from services.common.settings import ServiceSettings

log = logging.getLogger("paca.http")
REQUEST_ID = "X-Request-ID"
REQUEST_ID_CHARS = re.compile(r"[A-Za-z0-9._:-]{1,128}")  # a caller's id, kept only when it is this: it is logged
OPEN_ROUTES = ("/healthz", "/readyz")  # the routes that need no API key: probes, which say nothing of the work
DISCONNECT_POLL_S = 0.25
T = TypeVar("T")


class ClientGone(Exception):
    """The caller closed its connection; its work was stopped (499, which nobody reads)."""


async def unless_disconnected(request: Request, work: Awaitable[T], poll_s: float = DISCONNECT_POLL_S) -> T:
    """Await `work`, cancelling it when the client disconnects: nobody is left to want its result.

    Model services cancel the inference, so its rows leave the next batch; the orchestrator cancels
    its calls to them, which closes those connections and so stops their work in turn.
    """
    task = asyncio.ensure_future(work)
    try:
        while True:
            done, _ = await asyncio.wait({task}, timeout=poll_s)
            if done:
                return task.result()
            if await request.is_disconnected():
                raise ClientGone("the client closed the connection; its work was stopped")
    finally:
        if not task.done():
            task.cancel()


class ErrorOut(BaseModel):
    """Every refusal but a 422 (whose `detail` is a list of field errors)."""

    detail: str = Field(description="what failed, naming the part")
    service: str | None = Field(None, description="the orchestrator's dependency that failed, on its 503 and 504")


class ReadyOut(BaseModel):
    status: str = Field(description="'ready' or 'not ready'")
    service: str
    detail: str


# What `install` answers besides FastAPI's 422, as documented for every /v1 route.
REFUSALS = {
    400: "the body is not UTF-8 JSON, Content-Length is not a number, or x-paca-timeout-s is no positive number",
    401: "missing or wrong API key (Authorization: Bearer <key>)",
    413: "request body over PACA_MAX_BODY_BYTES",
    429: "the model's queue is full: retry later",
    503: "not ready, out of memory, or (orchestrator) a service it calls is unavailable",
    504: "no result within the deadline",
}


def document_refusals(app: FastAPI, codes: tuple[int, ...]) -> None:
    """Add the refusals to each /v1 operation of the app's OpenAPI, so clients and fuzzers know them.

    They come from the Guard and the exception handlers, which FastAPI cannot see from the routes.
    """
    build = app.openapi
    ref = {"$ref": "#/components/schemas/ErrorOut"}
    documented: list[dict] = []  # the schema object these were added to (ErrorOut may be there already: /metrics)

    def openapi() -> dict[str, Any]:
        schema = build()  # FastAPI's, cached until the routes change
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        if not any(d is schema for d in documented):
            documented[:] = [schema]
            components.setdefault("ErrorOut", ErrorOut.model_json_schema())
            for path, item in schema.get("paths", {}).items():
                if path.startswith("/v1/"):
                    for op in item.values():
                        op.setdefault("responses", {}).update(
                            {str(c): {"description": REFUSALS[c], "content": {"application/json": {"schema": ref}}}
                             for c in codes})
        return schema

    app.openapi = openapi


class Metrics:
    def __init__(self, service: str) -> None:
        self.registry = CollectorRegistry()
        self.service = service
        self.requests = Counter("paca_http_requests_total", "HTTP requests", ["service", "route", "status"],
                                registry=self.registry)
        self.latency = Histogram("paca_http_request_seconds", "HTTP request latency", ["service", "route"],
                                 registry=self.registry,
                                 buckets=(0.01, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300))
        self.queue = Gauge("paca_inference_queue_depth", "requests running or waiting for the model",
                           ["service"], registry=self.registry)
        self.failures = Counter("paca_failures_total", "requests refused or failed, by reason",
                                ["service", "reason"], registry=self.registry)

    def engine_metrics(self, engine) -> None:
        """The step scheduler's figures for a model service (the engine's, when two services share one)."""
        rows = Histogram("paca_unet_batch_rows", "rows in each UNet call of the step scheduler", ["service"],
                         registry=self.registry, buckets=(1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 64))
        tick = Histogram("paca_engine_tick_seconds", "time of one scheduler tick (one batched denoising step)",
                         ["service"], registry=self.registry,
                         buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5))
        wait = Histogram("paca_engine_queue_wait_seconds", "time from a request's arrival to its first step",
                         ["service"], registry=self.registry,
                         buckets=(0.001, 0.01, 0.05, 0.1, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300))
        flight = Gauge("paca_engine_jobs_in_flight", "requests whose denoising jobs the scheduler holds",
                       ["service"], registry=self.registry)
        flight.labels(self.service).set_function(lambda: engine.in_flight)
        rows_s, tick_s, wait_s = rows.labels(self.service), tick.labels(self.service), wait.labels(self.service)

        def ticked(stats) -> None:
            rows_s.observe(stats.rows)
            tick_s.observe(stats.seconds)

        engine.on_tick.append(ticked)
        engine.on_wait.append(wait_s.observe)


def response_detail(r: httpx.Response) -> Any:
    """What a PACA service said went wrong: FastAPI's `detail` (a list of field errors, or text)."""
    try:
        body = r.json()
    except ValueError:
        return r.text[:300]
    return body.get("detail", body) if isinstance(body, dict) else body


def describe_detail(detail: Any) -> str:
    """A `detail` as one line: field errors as `loc: msg`, joined."""
    if isinstance(detail, list):
        return "; ".join(f"{'.'.join(str(p) for p in e.get('loc', []))}: {e.get('msg')}" if isinstance(e, dict)
                         else str(e) for e in detail)
    return str(detail)


def field_errors(field: str, message: str, kind: str = "value_error") -> list[dict]:
    loc = ["body", *[int(p) if p.isdigit() else p for p in field.replace("[", ".").replace("]", "").split(".")]]
    return [{"loc": loc, "msg": message, "type": kind}]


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


class RequestIdAndMetrics:
    """Request ids, counts, latency and the access log, as plain ASGI middleware.

    Not `@app.middleware("http")`: Starlette's BaseHTTPMiddleware wraps `receive`, and behind it
    `request.is_disconnected()` never reports a client that left, so abandoned inference would run on.
    """

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        given = Headers(scope=scope).get(REQUEST_ID, "")
        rid = given if REQUEST_ID_CHARS.fullmatch(given) else uuid.uuid4().hex  # no caller text in the log as is
        scope.setdefault("state", {})["request_id"] = rid
        status = [500]

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
                MutableHeaders(scope=message).append(REQUEST_ID, rid)
            await send(message)

        m, t0 = self.metrics, time.perf_counter()
        try:
            await self.app(scope, receive, send_with_id)
        except Exception:
            path = getattr(scope.get("route"), "path", "unmatched")
            m.requests.labels(m.service, path, "500").inc()
            log.exception("%s %s %s 500 request_id=%s", m.service, scope["method"], path, rid)
            raise
        path = getattr(scope.get("route"), "path", "unmatched")
        elapsed = time.perf_counter() - t0
        m.requests.labels(m.service, path, str(status[0])).inc()
        m.latency.labels(m.service, path).observe(elapsed)
        if path.startswith("/v1/"):
            log.info("%s %s %s %d %.3fs request_id=%s", m.service, scope["method"], path, status[0], elapsed, rid)


def install(app: FastAPI, metrics: Metrics,
            ready: Callable[[], tuple[bool, str]] | Callable[[], Awaitable[tuple[bool, str]]],
            settings: ServiceSettings | None = None, refusals: tuple[int, ...] = (400, 401, 413, 504)) -> None:
    """Health routes, middleware and exception handlers shared by every service; `refusals`: the status
    codes its /v1 routes may answer besides 200 and 422 (see REFUSALS)."""
    app.state.metrics = metrics
    settings = settings or ServiceSettings()

    @app.get("/healthz", tags=["health"])
    async def healthz() -> dict:
        return {"status": "ok", "service": metrics.service}

    @app.get("/readyz", tags=["health"], response_model=ReadyOut,
             responses={503: {"model": ReadyOut, "description": "not ready yet (or no longer)"}})
    async def readyz() -> JSONResponse:
        ok, why = await ready() if inspect.iscoroutinefunction(ready) else ready()
        return JSONResponse({"status": "ready" if ok else "not ready", "service": metrics.service,
                             "detail": why}, status_code=200 if ok else 503)

    metrics_refusals = {401: {"model": ErrorOut, "description": REFUSALS[401]}} if settings.protect_metrics else None

    @app.get("/metrics", tags=["health"], response_class=PlainTextResponse, responses=metrics_refusals)
    async def metrics_route() -> Response:
        return PlainTextResponse(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    document_refusals(app, refusals)
    app.add_middleware(Guard, api_key=settings.api_key, max_body_bytes=settings.max_body_bytes,
                       protect_metrics=settings.protect_metrics)
    app.add_middleware(RequestIdAndMetrics, metrics=metrics)  # outermost: refusals are counted too

    def fail(reason: str, status: int, detail) -> JSONResponse:
        metrics.failures.labels(metrics.service, reason).inc()
        return JSONResponse({"detail": detail}, status_code=status)

    @app.exception_handler(InputError)
    async def on_input_error(request: Request, exc: InputError) -> JSONResponse:
        return fail("invalid_input", 422, field_errors(exc.field, exc.message))

    @app.exception_handler(RequestValidationError)
    async def on_validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{k: e[k] for k in ("loc", "msg", "type") if k in e} for e in exc.errors()]
        return fail("invalid_input", 422, errors)

    @app.exception_handler(QueueFull)
    async def on_queue_full(request: Request, exc: QueueFull) -> JSONResponse:
        return fail("queue_full", 429, f"{metrics.service} is busy: {exc}; retry later")

    @app.exception_handler(DeadlineExceeded)
    async def on_deadline(request: Request, exc: DeadlineExceeded) -> JSONResponse:
        return fail("deadline", 504, f"{metrics.service} inference: {exc}")

    @app.exception_handler(ClientGone)
    async def on_client_gone(request: Request, exc: ClientGone) -> JSONResponse:
        return fail("client_gone", 499, f"{metrics.service} inference: {exc}")

    @app.exception_handler(ResourceExhausted)
    async def on_oom(request: Request, exc: ResourceExhausted) -> JSONResponse:
        return fail("out_of_memory", 503, f"{metrics.service} inference: {exc}")

    @app.exception_handler(NotReady)
    async def on_not_ready(request: Request, exc: NotReady) -> JSONResponse:
        return fail("not_ready", 503, f"{metrics.service} model: {exc}")
