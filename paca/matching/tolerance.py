"""When an object counts as at its goal: one rule for the matcher's tracking, the orchestrator and the library."""

from __future__ import annotations

import math
from dataclasses import dataclass

from paca.matching.symmetry import NONE, fold_turn

TRANSLATION_M = 0.02
TRANSLATION_PX = 6.0
ROTATION_DEG = 10.0


@dataclass(frozen=True)
class Tolerance:
    translation_m: float = TRANSLATION_M
    translation_px: float = TRANSLATION_PX
    rotation_deg: float = ROTATION_DEG

    def translation(self, units: str) -> float:
        """The translation tolerance in `units` ("m", or "px" for pixel plans)."""
        return self.translation_m if units == "m" else self.translation_px


def within_tolerance(delta: dict[str, float], units: str, tol: Tolerance, symmetry: int = NONE) -> bool:
    """An object is at its goal when its remaining move on the table is below both tolerances.

    The move along the table normal (`z`) does not count: an object resting on the table cannot be
    moved along it, so what remains there is the goal depth's error (the place pose keeps it, for
    the release height), and a robot judged by it would never see the object in place. The turn is
    judged by the match's measured `symmetry` (paca.matching.symmetry), as the matcher built it: a
    round object's (0) never counts, a twofold one's (2) modulo a half turn (179 degrees is 1).
    """
    moved = math.hypot(delta.get("x", 0.0), delta.get("y", 0.0))
    turn = fold_turn(delta.get("theta", 0.0), symmetry)
    return moved <= tol.translation(units) and abs(math.degrees(turn)) <= tol.rotation_deg
