"""The parts of every service's app: health, readiness, metrics, request ids, error mapping.

Errors follow FastAPI's validation shape, `{"detail": [{"loc": [...], "msg": ..., "type": ...}]}`,
for 422; other failures answer `{"detail": "..."}` naming the part that failed.
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import Awaitable, Callable
from typing import Any

import httpx
from fastapi import FastAPI, Request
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

from paca.errors import InputError
from services.common.engine import DeadlineExceeded, NotReady, QueueFull, ResourceExhausted

log = logging.getLogger("paca.http")
REQUEST_ID = "X-Request-ID"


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


def install(app: FastAPI, metrics: Metrics, ready: Callable[[], tuple[bool, str]]) -> None:
    """Health routes, middleware and exception handlers shared by every service."""
    app.state.metrics = metrics

    @app.get("/healthz", tags=["health"])
    async def healthz() -> dict:
        return {"status": "ok", "service": metrics.service}

    @app.get("/readyz", tags=["health"])
    async def readyz() -> JSONResponse:
        ok, why = ready()
        return JSONResponse({"status": "ready" if ok else "not ready", "service": metrics.service,
                             "detail": why}, status_code=200 if ok else 503)

    @app.get("/metrics", tags=["health"])
    async def metrics_route() -> Response:
        return PlainTextResponse(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    @app.middleware("http")
    async def request_id_and_metrics(request: Request, call_next: Callable[[Request], Awaitable[Response]]):
        rid = request.headers.get(REQUEST_ID) or uuid.uuid4().hex
        request.state.request_id = rid
        t0 = time.perf_counter()
        try:
            response = await call_next(request)
        except Exception:
            path = getattr(request.scope.get("route"), "path", "unmatched")
            metrics.requests.labels(metrics.service, path, "500").inc()
            log.exception("%s %s %s 500 request_id=%s", metrics.service, request.method, path, rid)
            raise
        route = request.scope.get("route")
        path = getattr(route, "path", "unmatched")
        elapsed = time.perf_counter() - t0
        metrics.requests.labels(metrics.service, path, str(response.status_code)).inc()
        metrics.latency.labels(metrics.service, path).observe(elapsed)
        response.headers[REQUEST_ID] = rid
        if path.startswith("/v1/"):
            log.info("%s %s %s %d %.3fs request_id=%s", metrics.service, request.method, path,
                     response.status_code, elapsed, rid)
        return response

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

    @app.exception_handler(ResourceExhausted)
    async def on_oom(request: Request, exc: ResourceExhausted) -> JSONResponse:
        return fail("out_of_memory", 503, f"{metrics.service} inference: {exc}")

    @app.exception_handler(NotReady)
    async def on_not_ready(request: Request, exc: NotReady) -> JSONResponse:
        return fail("not_ready", 503, f"{metrics.service} model: {exc}")
