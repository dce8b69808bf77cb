"""The whole method in-process: goal, real scene, matching, and whether the table is done.

The orchestrator service runs the same steps through the generator, attention and matcher
services; `within_tolerance` is shared so both decide "done" the same way.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from paca.attention.tokens import split_objects
from paca.errors import InputError
from paca.goal import GoalResult, generate_goal
from paca.matching import NO_REAL_INSTANCE, MatchResult, Unmatched, match
from paca.models import Models
from paca.real import RealResult, invert_real

TRANSLATION_M = 0.02
TRANSLATION_PX = 6.0
ROTATION_DEG = 10.0
MATCH_REFUSED = "match_refused"  # the matcher could not use the representations (e.g. no table left)


@dataclass(frozen=True)
class Tolerance:
    translation_m: float = TRANSLATION_M
    translation_px: float = TRANSLATION_PX
    rotation_deg: float = ROTATION_DEG


def within_tolerance(delta: dict[str, float], units: str, tol: Tolerance) -> bool:
    """An object is at its goal when its remaining move on the table is below both tolerances.

    The move along the table normal (`z`) does not count: an object resting on the table cannot be
    moved along it, so what remains there is the goal depth's error (the place pose keeps it, for
    the release height), and a robot judged by it would never see the object in place.
    """
    limit = tol.translation_m if units == "m" else tol.translation_px
    moved = math.hypot(delta.get("x", 0.0), delta.get("y", 0.0))
    return moved <= limit and abs(math.degrees(delta.get("theta", 0.0))) <= tol.rotation_deg


def is_done(flags: list[bool], unmatched_reasons: list[str]) -> bool:
    """Every real object matched and in place. A goal instance with no real counterpart (the goal drew
    two oranges for one) does not block: no robot can supply the object it shows."""
    return bool(flags) and all(flags) and all(r == NO_REAL_INSTANCE for r in unmatched_reasons)


def refused(objects: list[str], mode: str, detail: str) -> MatchResult:
    return MatchResult(mode=mode, unmatched=[Unmatched(w, "real", None, MATCH_REFUSED, detail) for w in objects])


def match_or_refuse(goal: dict, real: dict, objects: list[str], **kwargs) -> MatchResult:
    """Matching that reports representations it cannot use as unmatched objects, not as an error.

    Call it after the caller's own inputs (depth, intrinsics) are checked: what is left to refuse
    is the representations, which are the method's output, not the client's fault.
    """
    try:
        return match(goal, real, **kwargs)
    except InputError as exc:
        return refused(objects, kwargs.get("mode", "3dof"), str(exc))


@dataclass
class Rearrangement:
    goal: GoalResult
    real: RealResult
    match: MatchResult
    within: list[bool]
    done: bool
    timings: dict[str, float] = field(default_factory=dict)


def rearrange(models: Models, prompt: str, rgb: np.ndarray, *, objects: list[str] | None = None,
              depth: np.ndarray | None = None, intrinsics: tuple[float, float, float, float] | None = None,
              mode: str = "3dof", seed: int = 0, steps: int = 50, goal: GoalResult | None = None,
              tolerance: Tolerance = Tolerance()) -> Rearrangement:
    """One plan for one frame; pass the previous `goal` to re-observe without regenerating."""
    objects = objects or split_objects(prompt)
    if mode == "6dof" and (depth is None or intrinsics is None):
        raise InputError("depth" if depth is None else "intrinsics", "is required for mode '6dof'")
    if depth is not None and intrinsics is None:
        raise InputError("intrinsics", "is required to use depth")
    t0 = time.perf_counter()
    if goal is None:
        goal = generate_goal(models, prompt, objects, seed=seed, mode=mode, image=rgb, steps=steps,
                             height=rgb.shape[0], width=rgb.shape[1], depth=mode == "6dof")
    t1 = time.perf_counter()
    real = invert_real(models, rgb, prompt, objects, mode=mode, steps=steps)
    t2 = time.perf_counter()
    side = {"goal": goal.objects, "real": real.objects}
    reps = {s: {w: {"region": r.region, "core": r.core} for w, r in v.items()} for s, v in side.items()}
    result = match_or_refuse(reps["goal"], reps["real"], objects, mode=mode, real_depth=depth,
                             goal_depth=goal.depth, intrinsics=intrinsics)
    t3 = time.perf_counter()
    within = [within_tolerance(m.delta, m.units, tolerance) for m in result.objects]
    return Rearrangement(goal=goal, real=real, match=result, within=within,
                         done=is_done(within, [u.reason for u in result.unmatched]),
                         timings={"generate": t1 - t0, "invert": t2 - t1, "match": t3 - t2, "total": t3 - t0})
