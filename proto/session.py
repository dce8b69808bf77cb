"""How every PACA zenoh participant configures its session: robots, the bridge and the router.

Explicit endpoints and multicast scouting off (as zenoh's own examples and tests do), and quick
reconnection, so a restarted router is found again within seconds. zenoh itself is imported when a
configuration is made, so the rest of the contract imports without it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from proto.identity import MAX_MESSAGE_BYTES, check_identity, transport

if TYPE_CHECKING:
    import zenoh


def endpoints(value: str | list[str] | None) -> list[str]:
    """Comma-separated endpoints (as the settings and CLIs take them) as a list."""
    if value is None:
        return []
    items = value.split(",") if isinstance(value, str) else value
    return [e.strip() for e in items if e.strip()]


def zenoh_config(mode: str, connect: str | list[str] | None = None, listen: str | list[str] | None = None,
                 retry_ms: int = 500, identity: str | Path | None = None,
                 max_message_bytes: int = MAX_MESSAGE_BYTES) -> zenoh.Config:
    """`identity`: this participant's folder from `paca certs`. With the site's `ca.pem` and its own `cert.pem`
    and `key.pem`, only mutual-TLS links are made and endpoints must be `tls/host:port`; with a `login.json`,
    the user name and password are presented on `tcp/host:port` links. A message larger than
    `max_message_bytes` is dropped by zenoh before it is reassembled (its default allows 1 GiB)."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("transport/link/rx/max_message_size", json.dumps(int(max_message_bytes)))
    # Zenoh's shared memory maps each same-host sender's 16 MiB segments into every receiver and keeps them: a
    # bridge serving robots (or clients) that come and go on its host grew by a segment per session, and
    # /dev/shm filled. PACA's messages are a few MB at most; plain links carry them.
    config.insert_json5("transport/shared_memory/enabled", "false")
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    if endpoints(connect):
        config.insert_json5("connect/endpoints", json.dumps(endpoints(connect)))
        retry = {"period_init_ms": retry_ms, "period_max_ms": 4 * retry_ms, "period_increase_factor": 2}
        config.insert_json5("connect/retry", json.dumps(retry))
    if endpoints(listen):
        config.insert_json5("listen/endpoints", json.dumps(endpoints(listen)))
    if identity:
        ident = check_identity(identity, endpoints(connect) + endpoints(listen))
        for section, values in transport(ident, listen=mode == "router").items():
            for key, value in values.items():
                config.insert_json5(f"transport/{section}/{key}", json.dumps(value))
    if mode == "peer":
        config.insert_json5("connect/exit_on_failure", "false")  # start alone; peers and router may come later
    return config
