"""Robot bridge service: zenoh robots in, orchestrator calls out; HTTP only for health and metrics.

Keys (see proto/paca.proto): `paca/robots/{id}/rgbd` and `/task` in, `/plan` and `/status` out, liveliness
token `/alive`. The app's lifespan runs the bridge, so `services.common.serve.serve` can host it beside
the other services in one process.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import httpx
from fastapi import FastAPI

from services.common.app import install
from services.common.metrics import Metrics
from services.robot_bridge.bridge import Bridge
from services.robot_bridge.link import ZenohLink
from services.robot_bridge.live import LiveView
from services.robot_bridge.record import Recorder
from services.robot_bridge.settings import BridgeSettings


def create_app(settings: BridgeSettings | None = None) -> FastAPI:
    settings = settings or BridgeSettings()
    metrics = Metrics("robot_bridge")

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        limits = httpx.Limits(max_connections=settings.max_inflight + 2)
        async with httpx.AsyncClient(limits=limits) as http:
            bridge = Bridge(settings, http, metrics)
            if settings.record_dir is not None or settings.foxglove_port is not None:
                live = None if settings.foxglove_port is None else LiveView(
                    settings.foxglove_host, settings.foxglove_port, settings.foxglove_token or settings.api_key,
                    settings.foxglove_origin_list(), settings.foxglove_certificate, settings.foxglove_private_key)
                bridge.recorder = Recorder(settings.record_dir, live, settings.record_max_bytes)
            link = ZenohLink(settings, bridge)
            app.state.bridge, app.state.link = bridge, link
            await bridge.start()
            await link.start()
            try:
                yield
            finally:
                link.closing = True  # no new messages in; cancelled tasks can still say so
                await bridge.stop()
                await link.stop()
                if bridge.recorder is not None:
                    await asyncio.to_thread(bridge.recorder.close)

    app = FastAPI(title="PACA robot bridge", version="0.1.0", lifespan=lifespan)
    app.state.settings = settings
    app.state.bridge = app.state.link = None

    def ready() -> tuple[bool, str]:
        link, bridge = app.state.link, app.state.bridge
        if link is None or bridge is None:
            return False, "starting"
        if not link.is_open or (settings.zenoh_mode == "client" and not link.connected):
            return False, link.error  # a client without its router reaches no robot
        ok, why = bridge.orchestrator
        return ok, f"{link.error}; {why}"

    install(app, metrics, ready, settings)
    return app
