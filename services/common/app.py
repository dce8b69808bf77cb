"""The app factory's shared part: what `install` puts on every service's FastAPI app.

Probes and metrics routes (`/healthz`, `/readyz`, `/metrics`), the refusals in the OpenAPI
(`services.common.openapi`), the API key and body-size guard (`services.common.guard`), request ids and
metrics (`services.common.metrics`) and the exception handlers (`services.common.errors`).
"""

from __future__ import annotations

import inspect
from collections.abc import Awaitable, Callable

from fastapi import FastAPI
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import BaseModel, Field

from services.common.errors import map_errors
from services.common.guard import Guard
from services.common.metrics import Metrics, RequestIdAndMetrics
from services.common.openapi import REFUSALS, ErrorOut, document_refusals
from services.common.settings import ServiceSettings

Ready = Callable[[], tuple[bool, str]] | Callable[[], Awaitable[tuple[bool, str]]]


class ReadyOut(BaseModel):
    status: str = Field(description="'ready' or 'not ready'")
    service: str
    detail: str


def install(app: FastAPI, metrics: Metrics, ready: Ready, settings: ServiceSettings | None = None,
            refusals: tuple[int, ...] = (400, 401, 413, 504)) -> None:
    """Health routes, middleware and exception handlers shared by every service; `refusals`: the status
    codes its /v1 routes may answer besides 200 and 422 (see REFUSALS)."""
    app.state.metrics = metrics
    settings = settings or ServiceSettings()
    add_probes(app, metrics, ready, settings.protect_metrics)
    document_refusals(app, refusals)
    app.add_middleware(Guard, api_key=settings.api_key, max_body_bytes=settings.max_body_bytes,
                       protect_metrics=settings.protect_metrics)
    app.add_middleware(RequestIdAndMetrics, metrics=metrics)  # outermost: refusals are counted too
    map_errors(app, metrics)


def add_probes(app: FastAPI, metrics: Metrics, ready: Ready, protect_metrics: bool) -> None:
    """`/healthz` (alive), `/readyz` (503 until `ready` says so) and `/metrics` (Prometheus)."""

    @app.get("/healthz", tags=["health"])
    async def healthz() -> dict:
        return {"status": "ok", "service": metrics.service}

    @app.get("/readyz", tags=["health"], response_model=ReadyOut,
             responses={503: {"model": ReadyOut, "description": "not ready yet (or no longer)"}})
    async def readyz() -> JSONResponse:
        ok, why = await ready() if inspect.iscoroutinefunction(ready) else ready()
        return JSONResponse({"status": "ready" if ok else "not ready", "service": metrics.service,
                             "detail": why}, status_code=200 if ok else 503)

    metrics_refusals = {401: {"model": ErrorOut, "description": REFUSALS[401]}} if protect_metrics else None

    @app.get("/metrics", tags=["health"], response_class=PlainTextResponse, responses=metrics_refusals)
    async def metrics_route() -> Response:
        return PlainTextResponse(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
