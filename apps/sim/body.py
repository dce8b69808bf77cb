"""What a simulated robot's body is to its wire: a camera that looks and an arm that executes plans.

`apps/sim/robot.py` speaks the zenoh contract and leaves the table to a `Body`: `TeleportBody`
(`apps/sim/teleport.py`) moves objects of the toy world by the plan's transforms and draws the table
again; `PhysicsBody` (`apps/sim/physics/robot.py`) is an xArm 6 in pybullet that carries them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from paca.scenes import Camera, Scene
from proto import paca_pb2 as pb


@dataclass
class Observation:
    """One look: colour, depth (metres, 0 = no reading), the camera that took them, and its pose on the base."""

    rgb: np.ndarray
    depth: np.ndarray | None
    camera: Camera
    camera_to_base: np.ndarray | None = None


@dataclass
class Counts:
    """What the arm did, by the engine's ground truth where it has one."""

    picks: int = 0
    took_nothing: int = 0  # the gripper closed on air (or on the table)
    took_wrong: int = 0  # it took an object of another word than the entry's
    dropped: int = 0  # the object left the gripper before its place, or fell from it once set down
    knocked: int = 0  # other objects moved more than 1 cm during a move
    unreachable: int = 0  # no joint angles put the tool at the pick or the place
    events: list[str] = field(default_factory=list)


def moves(plan: pb.Plan, say: Callable[[str], None]) -> Iterator[pb.ObjectPlan]:
    """The entries a body carries out, in the plan's order: those not in place, in metres (a pixel plan
    needs the robot's own pixel-to-table mapping, which no simulated body has)."""
    for entry in plan.objects:
        if entry.within_tolerance:
            continue
        if entry.units != "m":
            say(f"{entry.word} {entry.instance}: plan in {entry.units!r}, not executed")
            continue
        yield entry


class Body(Protocol):
    counts: Counts

    def observe(self, sequence: int) -> Observation:
        """The frame a robot at its observation pose sends now (`sequence` draws its sensor noise)."""
        ...

    def execute(self, plan: pb.Plan, say: Callable[[str], None]) -> list[tuple[str, int]]:
        """Carry out the plan's moves; the entries (word, instance as the plan names them) it moved."""
        ...

    def judged(self) -> Scene:
        """The table as it is now, as a toy-world scene (ground truth for judging what a plan saw)."""
        ...

    def close(self) -> None:
        ...
