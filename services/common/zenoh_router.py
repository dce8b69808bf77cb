"""An embedded zenoh router: the Python package runs as one, so `paca serve all` needs no zenohd."""

from __future__ import annotations

import json

import zenoh
from pydantic import Field

from services.common.settings import ServiceSettings


class RouterSettings(ServiceSettings):
    router_listen: str = Field("tcp/127.0.0.1:7447", description="comma-separated endpoints the router listens on")

    def endpoints(self) -> list[str]:
        return [e.strip() for e in self.router_listen.split(",") if e.strip()]


def open_router(listen: list[str]) -> zenoh.Session:
    """A router on explicit endpoints with multicast scouting off, as zenoh's own tests run one."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("router"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(listen))
    return zenoh.open(config)
