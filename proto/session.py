"""How every PACA zenoh participant configures its session: robots, the bridge and the router.

Explicit endpoints and multicast scouting off (as zenoh's own examples and tests do), and quick
reconnection, so a restarted router is found again within seconds.
"""

from __future__ import annotations

import json

import zenoh


def endpoints(value: str | list[str] | None) -> list[str]:
    """Comma-separated endpoints (as the settings and CLIs take them) as a list."""
    if value is None:
        return []
    items = value.split(",") if isinstance(value, str) else value
    return [e.strip() for e in items if e.strip()]


def zenoh_config(mode: str, connect: str | list[str] | None = None, listen: str | list[str] | None = None,
                 retry_ms: int = 500) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    if endpoints(connect):
        config.insert_json5("connect/endpoints", json.dumps(endpoints(connect)))
        retry = {"period_init_ms": retry_ms, "period_max_ms": 4 * retry_ms, "period_increase_factor": 2}
        config.insert_json5("connect/retry", json.dumps(retry))
    if endpoints(listen):
        config.insert_json5("listen/endpoints", json.dumps(endpoints(listen)))
    if mode == "peer":
        config.insert_json5("connect/exit_on_failure", "false")  # start alone; peers and router may come later
    return config
