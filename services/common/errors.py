"""How failures become answers: every service's exception handlers, and FastAPI's 422 shape for ours.

Errors follow FastAPI's validation shape, `{"detail": [{"loc": [...], "msg": ..., "type": ...}]}`,
for 422; other failures answer `{"detail": "..."}` naming the part that failed. Each is counted in
`paca_failures_total` by its reason.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from paca.errors import InputError
from services.common.disconnect import ClientGone
from services.common.engine import DeadlineExceeded, NotReady, QueueFull, ResourceExhausted
from services.common.metrics import Metrics


def field_errors(field: str, message: str, kind: str = "value_error") -> list[dict]:
    loc = ["body", *[int(p) if p.isdigit() else p for p in field.replace("[", ".").replace("]", "").split(".")]]
    return [{"loc": loc, "msg": message, "type": kind}]


def map_errors(app: FastAPI, metrics: Metrics) -> None:
    """The exception handlers: bad input 422, a full queue 429, a deadline 504, a caller gone 499, out of
    memory or not ready 503, each counted by its reason."""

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

    for kind, reason, status, text in SERVICE_FAILURES:
        app.add_exception_handler(kind, _answer(fail, reason, status, text, metrics))


# The service's own failures: (exception, reason counted, status, detail with {service} and {exc}).
SERVICE_FAILURES: tuple[tuple[type[Exception], str, int, str], ...] = (
    (QueueFull, "queue_full", 429, "{service} is busy: {exc}; retry later"),
    (DeadlineExceeded, "deadline", 504, "{service} inference: {exc}"),
    (ClientGone, "client_gone", 499, "{service} inference: {exc}"),
    (ResourceExhausted, "out_of_memory", 503, "{service} inference: {exc}"),
    (NotReady, "not_ready", 503, "{service} model: {exc}"),
)


def _answer(fail: Callable[[str, int, Any], JSONResponse], reason: str, status: int, text: str,
            metrics: Metrics) -> Callable[[Request, Exception], Awaitable[JSONResponse]]:
    async def handler(request: Request, exc: Exception) -> JSONResponse:
        return fail(reason, status, text.format(service=metrics.service, exc=exc))

    return handler
