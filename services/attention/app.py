"""Attention service: POST /v1/invert (thread B of the method)."""

from __future__ import annotations

from fastapi import FastAPI

from services.attention.routes import include
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.common.model_app import model_app


def create_app(settings: AttentionSettings | None = None, engine: Engine | None = None) -> FastAPI:
    return model_app("attention", settings or AttentionSettings(), engine, depth=False, routes=include)
