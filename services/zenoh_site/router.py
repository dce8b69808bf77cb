"""An embedded zenoh router: the Python package runs as one, so `paca serve all` needs no zenohd."""

from __future__ import annotations

import json
from pathlib import Path

import zenoh
from pydantic import Field

from proto.session import endpoints, zenoh_config
from services.common.settings import ServiceSettings
from services.zenoh_site.access import router_config


class RouterSettings(ServiceSettings):
    router_listen: str = Field("tcp/127.0.0.1:7447", description="comma-separated endpoints the router listens on")
    router_site: Path | None = Field(None, description="a site folder from `paca certs`: mutual TLS (endpoints "
                                     "tls/host:port) or passwords (tcp/host:port), and access by robot identity")

    def endpoints(self) -> list[str]:
        return endpoints(self.router_listen)


def open_router(listen: list[str], site: Path | None = None) -> zenoh.Session:
    """A router on explicit endpoints with multicast scouting off, as zenoh's own tests run one.

    With `site`, the router compose runs: only participants of the site, each robot saying only its own keys.
    """
    if site is None:
        return zenoh.open(zenoh_config("router", listen=listen))
    return zenoh.open(zenoh.Config.from_json5(json.dumps(router_config(Path(site), listen))))
