"""A simulated robot on zenoh: a synthetic messy table that sends frames and a task, and executes plans.

`SimRobot` and `SimResult` load on first use, so `apps.sim.cli` (argument parsing) stays cheap to import.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from apps.sim.robot import SimResult, SimRobot

__all__ = ["SimResult", "SimRobot"]


def __getattr__(name: str):
    if name in __all__:
        from apps.sim import robot

        return getattr(robot, name)
    raise AttributeError(f"module 'apps.sim' has no attribute {name!r}")
