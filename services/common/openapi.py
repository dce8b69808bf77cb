"""What every /v1 route may answer besides 200 and 422, written into the app's OpenAPI.

The refusals come from the guard and the exception handlers, which FastAPI cannot see from the routes;
clients and fuzzers (schemathesis) read them from `/openapi.json`."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from pydantic import BaseModel, Field


class ErrorOut(BaseModel):
    """Every refusal but a 422 (whose `detail` is a list of field errors)."""

    detail: str = Field(description="what failed, naming the part")
    service: str | None = Field(None, description="the orchestrator's dependency that failed, on its 503 and 504")


# What a service answers besides FastAPI's 422, as documented for every /v1 route.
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
