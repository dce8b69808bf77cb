"""App factory pieces for the two GPU services (generator and attention)."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Annotated

import numpy as np
from fastapi import Depends, FastAPI, Request

from paca.goal import generate_goal
from paca.models import Models
from services.common.app import install
from services.common.engine import Engine, shared_engine
from services.common.metrics import Metrics
from services.common.settings import ModelServiceSettings


def warm(models: Models) -> None:
    """One tiny pass through every pipeline so the first request meets compiled, allocated kernels."""
    size = 8 * models.vae_scale_factor
    modes = ["3dof"] + (["6dof"] if models.controlnet is not None else [])
    blank = np.zeros((size, size, 3), dtype=np.uint8)
    for mode in modes:
        generate_goal(models, "table", ["table"], mode=mode, image=blank, steps=2, height=size, width=size)


def model_app(name: str, settings: ModelServiceSettings, engine: Engine | None, depth: bool,
              routes: Callable[[FastAPI], None], version: str = "0.1.0") -> FastAPI:
    engine = engine or shared_engine(settings.model_spec(), settings.queue_size, settings.max_batch,
                                     settings.compile_backend if settings.compile else None)
    metrics = Metrics(name)
    engine.on_queue_change.append(lambda n: metrics.queue.labels(name).set(n))
    metrics.engine_metrics(engine)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine.start(warm if settings.warmup else None, depth=depth)
        yield

    app = FastAPI(title=f"PACA {name}", version=version, lifespan=lifespan)
    app.state.settings = settings
    app.state.engine = engine

    def ready() -> tuple[bool, str]:
        if engine.ready:
            return True, f"model {engine.models.info['model']} loaded on {engine.models.info['device']}"
        return False, engine.error or "model loading"

    install(app, metrics, ready, settings, refusals=(400, 401, 413, 429, 503, 504))
    routes(app)
    return app


def get_engine(request: Request) -> Engine:
    return request.app.state.engine


def get_settings(request: Request) -> ModelServiceSettings:
    return request.app.state.settings


EngineDep = Annotated[Engine, Depends(get_engine)]
SettingsDep = Annotated[ModelServiceSettings, Depends(get_settings)]
