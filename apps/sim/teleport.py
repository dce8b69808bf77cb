"""The toy world's table as a robot body with no arm: each plan entry moves an object by its transform.

Its `policy` says what it takes: `named`, the object of the entry's word at the pick position; `pick-point`,
whatever lies under the pick position, as a gripper does. Nothing falls, slips or collides: the table is
drawn again with the object at its new pose (`paca.scenes`). Fast and exact, for tests and for
measuring the method apart from an arm's physics (`apps/sim/physics/` is the arm that carries them).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from apps.sim.body import Counts, Observation, moves
from paca.scenes import Scene, apply_camera_transform, object_under, pick_and_place
from proto import convert
from proto import paca_pb2 as pb

POLICIES = ("named", "pick-point")


class TeleportBody:
    def __init__(self, scene: Scene, policy: str = "named") -> None:
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
        self.scene = scene
        self.policy = policy
        self.counts = Counts()

    def observe(self, sequence: int) -> Observation:
        s = self.scene
        return Observation(s.rgb, s.depth, s.camera, s.table_from_camera)

    def judged(self) -> Scene:
        return self.scene

    def execute(self, plan: pb.Plan, say: Callable[[str], None]) -> list[tuple[str, int]]:
        """Move each object the plan says is not in place; pixel-unit plans are not executable."""
        moved: dict[tuple[str, int], tuple[str, int]] = {}  # object -> the entry that moved it
        said: list[tuple[str, int]] = []  # the plan's entries it executed, as the plan names them
        for obj in moves(plan, say):
            pick = np.array([obj.pick.position.x, obj.pick.position.y, obj.pick.position.z])
            self.counts.picks += 1
            try:
                if self.policy == "named":
                    self.scene, target = pick_and_place(self.scene, obj.word, pick, convert.transform_matrix(obj),
                                                        moved, (obj.word, obj.instance))
                else:
                    target = self._take_under(pick, obj, moved, say)
                if target is None:
                    say(f"{obj.word} {obj.instance}: already moved, skipped")
                    continue
            except (KeyError, ValueError) as exc:
                self.counts.took_nothing += 1
                say(f"cannot move {obj.word} {obj.instance}: {exc}")
                continue
            said.append((obj.word, obj.instance))
            say(f"moved {obj.word} {obj.instance} by dx={obj.dx:+.3f} dy={obj.dy:+.3f} theta={obj.theta:+.2f}")
        return said

    def _take_under(self, pick: np.ndarray, obj: pb.ObjectPlan, taken: dict[tuple[str, int], tuple[str, int]],
                    say: Callable[[str], None]) -> int | None:
        """Close the gripper at the pick position and move what it holds, whichever object that is."""
        under, entry = object_under(self.scene, pick), (obj.word, obj.instance)
        if under is None:
            raise KeyError(f"nothing under the pick position {np.round(pick, 3).tolist()}")
        if taken.setdefault(under, entry) != entry:
            return None  # another entry moved it: the matcher saw it as two instances
        if under[0] != obj.word:
            self.counts.took_wrong += 1
            say(f"the pick for {obj.word} {obj.instance} took {under[0]} {under[1]}")
        self.scene = apply_camera_transform(self.scene, under[0], under[1], convert.transform_matrix(obj))
        return under[1]

    def close(self) -> None:
        pass
