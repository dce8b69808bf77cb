"""Generator service: POST /v1/generate (thread A of the method)."""

from __future__ import annotations

from fastapi import FastAPI

from services.common.engine import Engine
from services.common.model_app import model_app
from services.generator.routes import include
from services.generator.settings import GeneratorSettings


def create_app(settings: GeneratorSettings | None = None, engine: Engine | None = None) -> FastAPI:
    return model_app("generator", settings or GeneratorSettings(), engine, depth=True, routes=include)
