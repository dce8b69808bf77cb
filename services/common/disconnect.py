"""Work a route awaits is stopped when its caller hangs up: nobody is left to want its result."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import TypeVar

from fastapi import Request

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
