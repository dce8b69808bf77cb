"""Reading another PACA service's answer, on the client side (the orchestrator's calls, the bridge's).

Every PACA service says what went wrong in `detail`: a list of field errors (FastAPI's 422 shape) or a
line of text (`services.common.errors`)."""

from __future__ import annotations

from typing import Any

import httpx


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
