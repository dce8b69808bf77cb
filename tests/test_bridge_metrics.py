"""The bridge's per-robot metrics stay bounded however many robot ids a client invents."""

from __future__ import annotations

import httpx
from prometheus_client import generate_latest

from services.common.metrics import Metrics
from services.robot_bridge.bridge import OTHER_ROBOTS, Bridge, Robot
from services.robot_bridge.settings import BridgeSettings


def _series(metrics: Metrics, name: str) -> list[str]:
    return [line for line in generate_latest(metrics.registry).decode().splitlines() if line.startswith(name + "{")]


def test_invented_robot_ids_do_not_grow_metrics_without_bound() -> None:
    metrics = Metrics("robot-bridge")
    bridge = Bridge(BridgeSettings(max_robots=3), httpx.AsyncClient(), metrics)
    for i in range(50):
        bridge.on_frame(f"junk{i}", b"\x00not a frame")
    frames, malformed = _series(metrics, "paca_bridge_frames_total"), _series(metrics, "paca_bridge_malformed_total")
    assert len(frames) <= 3 and len(malformed) <= 3, (frames, malformed)
    # Every message is still counted: the ids that are not tracked gave their series up in turn.
    assert sum(float(line.rsplit(" ", 1)[1]) for line in frames) >= 3
    # A robot the bridge tracks keeps its series; once all slots are tracked robots, the rest is "_other".
    for i in range(3):
        bridge.on_task(f"r{i}", b"\x00not a task")
        bridge.robots.setdefault(f"r{i}", Robot(f"r{i}"))  # as liveliness would make it tracked
    bridge.on_frame("late", b"\x00")  # counted, refused for room, never parsed
    robots = {series: {line.split('robot="')[1].split('"')[0] for line in _series(metrics, series)}
              for series in ("paca_bridge_malformed_total", "paca_bridge_frames_total")}
    assert {"r0", "r1", "r2"} <= robots["paca_bridge_malformed_total"] and OTHER_ROBOTS in robots[
        "paca_bridge_frames_total"]
    assert all("late" not in names for names in robots.values()), robots
