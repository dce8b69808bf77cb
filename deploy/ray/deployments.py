"""PACA's services as Ray Serve deployments: the same FastAPI apps, from the same factories, as replicas.

Three Serve applications, each behind Serve's HTTP proxy under its own prefix (`serve.yaml`):
- `model` (`/model`): generator and attention of one model in one replica, sharing one inference
  engine as `paca serve generator attention` does (`/model/generator/...`, `/model/attention/...`);
  `num_gpus` is the config's, fractional to share a card;
- `matcher` (`/matcher`): CPU replicas;
- `orchestrator` (`/`): the ingress; it reaches the others through their deployment handles, under
  its usual httpx clients (`handles.HandleTransport`), so timeouts, retries, error mapping (503/504
  naming the service) and request ids are the ones of the compose path.
Every response names the replica that answered (`x-paca-replica`), so a test (or an operator) can see
the load spread. Settings come from the applications' `args` (field names of the services' settings)
over the `PACA_*` environment of the replica.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from ray import serve
from ray.serve import Application

from deploy.ray.handles import Forwarding, HandleTransport

REPLICA_HEADER = "x-paca-replica"
APPS = ("model", "matcher")  # the applications the orchestrator calls, by their names in serve.yaml
URLS = {"generator_url": "http://model/generator", "attention_url": "http://model/attention",
        "matcher_url": "http://matcher"}


def _replica_header(app: FastAPI) -> FastAPI:
    replica = serve.get_replica_context().replica_id.to_full_id_str()  # its actor name, in namespace "serve"

    @app.middleware("http")
    async def name_replica(request: Request, call_next):
        response = await call_next(request)
        response.headers[REPLICA_HEADER] = replica
        return response

    return app


def model_services(settings: dict[str, Any] | None = None) -> FastAPI:
    """Generator and attention of one model on one engine, under `/generator` and `/attention`."""
    from services.attention.app import create_app as attention_app
    from services.attention.settings import AttentionSettings
    from services.generator.app import create_app as generator_app
    from services.generator.settings import GeneratorSettings

    generator = generator_app(GeneratorSettings(**(settings or {})))
    attention = attention_app(AttentionSettings(**(settings or {})), generator.state.engine)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with AsyncExitStack() as stack:  # mounted apps' own lifespans (the engine's start)
            for sub in (generator, attention):
                await stack.enter_async_context(sub.router.lifespan_context(sub))
            yield

    # No routes of its own (no docs): every path is one of the two services', each guarded by its API key.
    app = FastAPI(title="PACA model (generator + attention)", lifespan=lifespan, docs_url=None, redoc_url=None,
                  openapi_url=None)
    app.mount("/generator", generator)
    app.mount("/attention", attention)

    return app


class _Service(Forwarding):
    def __init__(self, settings: dict[str, Any] | None = None) -> None:
        self.settings = settings or {}


@serve.deployment(name="model", max_ongoing_requests=64)
@serve.ingress()
class ModelService(_Service):
    def __serve_build_asgi_app__(self) -> FastAPI:
        return _replica_header(model_services(self.settings))


@serve.deployment(name="matcher", max_ongoing_requests=16)
@serve.ingress()
class MatcherService(_Service):
    def __serve_build_asgi_app__(self) -> FastAPI:
        from services.matcher.app import create_app
        from services.matcher.settings import MatcherSettings

        return _replica_header(create_app(MatcherSettings(**self.settings)))


@serve.deployment(name="orchestrator", max_ongoing_requests=256)
@serve.ingress()
class OrchestratorService(_Service):
    def __serve_build_asgi_app__(self) -> FastAPI:
        from services.orchestrator.app import create_app
        from services.orchestrator.settings import OrchestratorSettings

        mounts = {f"http://{name}": HandleTransport(name) for name in APPS}
        return _replica_header(create_app(OrchestratorSettings(**self.settings), mounts))


def _settings(args: dict[str, Any] | None) -> dict[str, Any]:
    return dict((args or {}).get("settings") or {})


def model(args: dict[str, Any] | None = None) -> Application:
    """`import_path: deploy.ray.deployments:model`; `args: {settings: {model: toy, ...}}`."""
    return ModelService.bind(_settings(args))


def matcher(args: dict[str, Any] | None = None) -> Application:
    return MatcherService.bind(_settings(args))


def orchestrator(args: dict[str, Any] | None = None) -> Application:
    """The ingress, reaching the `model` and `matcher` applications of its cluster through their handles."""
    return OrchestratorService.bind(URLS | _settings(args))
