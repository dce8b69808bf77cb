"""A service's Prometheus figures, request ids and access log (one plain ASGI middleware)."""

from __future__ import annotations

import logging
import re
import time
import uuid

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from starlette.datastructures import Headers, MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

log = logging.getLogger("paca.http")
REQUEST_ID = "X-Request-ID"
REQUEST_ID_CHARS = re.compile(r"[A-Za-z0-9._:-]{1,128}")  # a caller's id, kept only when it is this: it is logged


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
