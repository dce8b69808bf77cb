"""Typed httpx clients of the three services the orchestrator calls.

Retries only where a retry is safe: a request that never reached its service (connection
refused) or that the service refused before working on it (429). A read timeout is not retried:
the service may still be computing, and asking again would double its load.
"""

from __future__ import annotations

import asyncio
import time
from typing import TypeVar

import httpx
from pydantic import BaseModel

from paca import deadline as paca_deadline
from proto.http import (
    GenerateRequest,
    GenerateResponse,
    InvertRequest,
    InvertResponse,
    MatchRequest,
    MatchResponse,
)
from services.common.clients import response_detail
from services.common.metrics import REQUEST_ID
from services.common.timeouts import TIMEOUT_HEADER, margin

R = TypeVar("R", bound=BaseModel)


class DependencyError(Exception):
    def __init__(self, service: str, detail: str) -> None:
        super().__init__(f"{service}: {detail}")
        self.service = service
        self.detail = detail


class DependencyUnavailable(DependencyError):
    """503: the service is down, not ready, busy or failed."""


class DependencyTimeout(DependencyError):
    """504: the service did not answer in time."""


class PlanTimeout(DependencyTimeout):
    """504: the plan's own budget ran out between two calls."""

    def __init__(self, detail: str) -> None:
        super().__init__("orchestrator", detail)


class DependencyRejected(DependencyError):
    """The service answered 422: the request built from the client's input was invalid."""

    def __init__(self, service: str, errors: list[dict]) -> None:
        super().__init__(service, "; ".join(f"{'.'.join(map(str, e.get('loc', [])))}: {e.get('msg')}" for e in errors))
        self.errors = errors


class ServiceClient:
    def __init__(self, name: str, base_url: str, http: httpx.AsyncClient, timeout_s: float,
                 connect_timeout_s: float, retries: int, backoff_s: float = 0.2, api_key: str | None = None) -> None:
        self.name = name
        self.auth = {"authorization": f"Bearer {api_key}"} if api_key else {}
        self.base_url = base_url.rstrip("/")
        self.http = http
        self.timeout = httpx.Timeout(timeout_s, connect=connect_timeout_s)
        self.retries = retries
        self.backoff_s = backoff_s

    def _budget(self) -> float:
        """Seconds this call may take: its own timeout, or what is left of the plan's (`paca.deadline.scope`)."""
        deadline = paca_deadline.current()
        left = self.timeout.read if deadline is None else min(self.timeout.read, deadline - time.monotonic())
        if left <= 0:
            raise PlanTimeout(f"the plan's time ran out before the {self.name} was asked (PACA_PLAN_TIMEOUT_S, "
                              f"or the caller's {TIMEOUT_HEADER})")
        return left

    async def _post(self, path: str, body: BaseModel, out: type[R], request_id: str) -> R:
        content = body.model_dump_json(exclude_none=True)
        for attempt in range(self.retries + 1):
            last = attempt == self.retries
            budget = self._budget()
            # The service works to a little less than we wait, so its own 504 (naming it) comes back in time.
            headers = {"content-type": "application/json", REQUEST_ID: request_id, **self.auth,
                       TIMEOUT_HEADER: f"{budget - margin(budget):.3f}"}
            timeout = httpx.Timeout(budget, connect=min(self.timeout.connect, budget))
            try:
                r = await self.http.post(self.base_url + path, content=content, headers=headers, timeout=timeout)
            except (httpx.ConnectError, httpx.ConnectTimeout) as exc:
                if last:
                    raise DependencyUnavailable(self.name, f"unreachable at {self.base_url} ({exc!r})") from exc
                await asyncio.sleep(self.backoff_s * 2**attempt)
                continue
            except httpx.TimeoutException as exc:
                raise DependencyTimeout(self.name, f"no answer within {budget:g} s") from exc
            except httpx.TransportError as exc:
                raise DependencyUnavailable(self.name, f"connection failed ({exc!r})") from exc
            if r.status_code == 429 and not last:
                await asyncio.sleep(self.backoff_s * 2**attempt)
                continue
            if r.status_code == 200:
                return out.model_validate_json(r.content)
            detail = response_detail(r)
            if r.status_code == 422 and isinstance(detail, list):
                raise DependencyRejected(self.name, detail)
            if r.status_code == 504:
                raise DependencyTimeout(self.name, str(detail))
            raise DependencyUnavailable(self.name, f"HTTP {r.status_code}: {detail}")
        raise AssertionError("unreachable")

    async def ready(self) -> tuple[bool, str]:
        try:
            r = await self.http.get(self.base_url + "/readyz", timeout=httpx.Timeout(2.0))
        except httpx.HTTPError as exc:
            return False, f"{self.name} unreachable at {self.base_url} ({type(exc).__name__})"
        return r.status_code == 200, f"{self.name}: {response_detail(r) if r.status_code != 200 else 'ready'}"


class GeneratorClient(ServiceClient):
    async def generate(self, req: GenerateRequest, request_id: str) -> GenerateResponse:
        return await self._post("/v1/generate", req, GenerateResponse, request_id)


class AttentionClient(ServiceClient):
    async def invert(self, req: InvertRequest, request_id: str) -> InvertResponse:
        return await self._post("/v1/invert", req, InvertResponse, request_id)


class MatcherClient(ServiceClient):
    async def match(self, req: MatchRequest, request_id: str) -> MatchResponse:
        return await self._post("/v1/match", req, MatchResponse, request_id)
