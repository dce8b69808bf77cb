"""Budgets that shrink down the call chain: bridge > orchestrator > services.

A caller sends how long it will wait (`x-paca-timeout-s`, seconds, relative so clocks need not agree), a
little less than its own timeout; the callee works to the smaller of that and its own setting. So the
service that runs out answers its own 504, naming itself, before its caller stops listening, and no
work goes on that nobody waits for.
"""

from __future__ import annotations

import math

from fastapi import HTTPException, Request

TIMEOUT_HEADER = "x-paca-timeout-s"


def margin(budget_s: float) -> float:
    """How much sooner than its caller a callee must stop: room for the answer to travel back."""
    return min(1.0, 0.1 * budget_s)


def caller_timeout(request: Request, own_s: float) -> float:
    """This request's budget: the service's own, or less if its caller will not wait that long."""
    raw = request.headers.get(TIMEOUT_HEADER)
    if raw is None:
        return own_s
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0:
        raise HTTPException(400, f"header {TIMEOUT_HEADER}: must be a positive number of seconds, got {raw[:40]!r}")
    return min(own_s, value)
