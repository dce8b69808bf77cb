"""An embedded zenoh router: the Python package runs as one, so `paca serve all` needs no zenohd."""

from __future__ import annotations

import zenoh
from pydantic import Field

from proto.session import endpoints, zenoh_config
from services.common.settings import ServiceSettings


class RouterSettings(ServiceSettings):
    router_listen: str = Field("tcp/127.0.0.1:7447", description="comma-separated endpoints the router listens on")

    def endpoints(self) -> list[str]:
        return endpoints(self.router_listen)


def open_router(listen: list[str]) -> zenoh.Session:
    """A router on explicit endpoints with multicast scouting off, as zenoh's own tests run one."""
    return zenoh.open(zenoh_config("router", listen=listen))
