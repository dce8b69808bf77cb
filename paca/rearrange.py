"""The whole method in-process: goal, real scene, matching, and whether the table is done.

The orchestrator service runs the same steps through the generator, attention and matcher
services; `in_place` is shared so both decide "done" the same way.
"""

from __future__ import annotations

import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from paca.batching import run_programs
from paca.errors import InputError
from paca.framing import FIT
from paca.goal import GoalResult, generate_goal, goal_program
from paca.limits import GOAL_ATTEMPTS, MAX_GOAL_ATTEMPTS
from paca.matching import (
    DEPTH_UNALIGNED,
    NO_GOAL_INSTANCE,
    NO_REAL_INSTANCE,
    OFF_TABLE,
    PLACE_TAKEN,
    SHARED_PICK,
    SPLIT_INSTANCE,
    WORD_NOT_IN_GOAL,
    MatchResult,
    Tracks,
    Unmatched,
    check_moved,
    check_words,
    match,
)
from paca.matching.tolerance import Tolerance, within_tolerance
from paca.models import Models
from paca.real import RealResult, real_program
from paca.words import split_objects

MATCH_REFUSED = "match_refused"  # the matcher could not use the representations (e.g. no table left)


def in_place(entry: Any, tolerance: Tolerance) -> bool:
    """An entry (the matcher's `ObjectMatch` or its HTTP form) is at its goal: within tolerance, and not an
    object that tipped over or came to rest on another since the task's first look (`disturbed`)."""
    return within_tolerance(entry.delta, entry.units, tolerance, entry.symmetry) and not entry.disturbed


def is_done(flags: list[bool], unmatched_reasons: list[str]) -> bool:
    """Every real object matched and in place. A goal instance with no real counterpart (the goal drew
    two oranges for one) does not block: no robot can supply the object it shows; nor does an entry
    whose pick is another entry's object (`shared_pick`): that entry's move is the object's; nor a piece of
    an in-place object's region that a re-observation split off (`split_instance`)."""
    return bool(flags) and all(flags) and all(r in NOT_BLOCKING for r in unmatched_reasons)


NOT_BLOCKING = (NO_REAL_INSTANCE, SHARED_PICK, SPLIT_INSTANCE)


# What a goal image gets wrong, as the matcher sees it: a real object it gives no place (left out, merged
# with another, drawn beyond the table, seen from another view), not a fault of the real frame.
GOAL_FAULTS = (NO_GOAL_INSTANCE, OFF_TABLE, DEPTH_UNALIGNED, WORD_NOT_IN_GOAL, PLACE_TAKEN)


def goal_score(unmatched: Sequence, objects: int, plans: Sequence = ()) -> tuple[int, int, int]:
    """Lower is better: real objects the goal gives no place, then places kept a little on another object
    (`overlaps` of the plan's entries, `plans`), then goal instances no real object takes.

    Text-to-image models leave objects out, draw them twice, put them past the table's edge, or draw two
    touching where an arm would set one partly on the other; another seed usually draws a goal the robot
    can reach. `unmatched` holds entries with `side` and `reason` (the matcher's or the HTTP model's); a
    match refused outright is worse than any result.
    """
    if any(u.reason == MATCH_REFUSED for u in unmatched):
        return (objects + 1, 0, 0)
    faults = sum(u.side == "real" and u.reason in GOAL_FAULTS for u in unmatched)
    return (faults, sum(bool(getattr(p, "overlaps", "")) for p in plans),
            sum(u.reason == NO_REAL_INSTANCE for u in unmatched))


def check_goal_attempts(value: int) -> None:
    if not 1 <= value <= MAX_GOAL_ATTEMPTS:
        raise InputError("goal_attempts", f"must be between 1 and {MAX_GOAL_ATTEMPTS}, got {value}")


class GoalSearch:
    """Goals from `seed`, `seed + 1`, ... until one gives every real object a place, at most `attempts`.

    The one policy of both paths: the in-process loop below and the orchestrator, which generates
    over HTTP, drive it the same way, so both keep the same goal. `best` is what `offer` was given
    with the best `goal_score` (the first of equals).
    """

    def __init__(self, seed: int, attempts: int, objects: int) -> None:
        check_goal_attempts(attempts)
        self.seed, self.attempts, self.objects = seed, attempts, objects
        self.generated = 0
        self.best: Any = None
        self.best_score: tuple[int, int, int] | None = None
        self.warnings: list[str] = []

    @property
    def next_seed(self) -> int:
        return (self.seed + self.generated) % 2**63

    def offer(self, seed: int, candidate: Any, unmatched: Sequence, plans: Sequence = ()) -> bool:
        """Score one generated goal by its match's `unmatched` and entries; True when no further goal is wanted."""
        self.generated += 1
        score = goal_score(unmatched, self.objects, plans)
        if self.best_score is None or score < self.best_score:
            self.best, self.best_score = candidate, score
        if self.best_score == (0, 0, 0) or self.generated >= self.attempts:
            return True
        self.warnings.append(f"goal from seed {seed} leaves {score[0]} object(s) without a place, sets {score[1]} "
                             f"partly on another and draws {score[2]} extra; generating one from seed {self.next_seed}")
        return False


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
        out = refused(objects, kwargs.get("mode", "3dof"), str(exc))
        out.track = kwargs.get("track")  # nothing seen: the next look follows the last one that was
        return out


@dataclass
class Rearrangement:
    goal: GoalResult
    real: RealResult
    match: MatchResult
    within: list[bool]
    done: bool
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)  # the seeds passed over, and why


def rearrange(models: Models, prompt: str, rgb: np.ndarray, *, objects: list[str] | None = None,
              depth: np.ndarray | None = None, intrinsics: tuple[float, float, float, float] | None = None,
              mode: str = "3dof", seed: int = 0, steps: int = 50, goal: GoalResult | None = None,
              tolerance: Tolerance = Tolerance(), goal_attempts: int = GOAL_ATTEMPTS, work_size: int | None = None,
              fit: str = FIT, track: Tracks | None = None,
              moved: Collection[tuple[str, int]] | None = None) -> Rearrangement:
    """One plan for one frame of any size; pass the previous `goal` to re-observe without regenerating.

    Re-observing, pass the previous plan's `match.track` too (and `moved`, the (word, instance) pairs
    the robot moved since), so instances keep their ids and still readings are averaged.

    The model runs at `work_size` (default: its native size) on the frame fitted by `fit` (see
    `paca.framing`); masks, depth and poses are on the frame's own pixels, with its intrinsics.

    A new goal is generated from `seed`, then `seed + 1`, ... (at most `goal_attempts` goals) until
    one gives every real object a place; the best of them is kept (see `goal_score`).
    """
    objects = objects or split_objects(prompt)
    if mode == "6dof" and (depth is None or intrinsics is None):
        raise InputError("depth" if depth is None else "intrinsics", "is required for mode '6dof'")
    if depth is not None and intrinsics is None:
        raise InputError("intrinsics", "is required to use depth")
    check_goal_attempts(goal_attempts)
    if track is not None and goal is None:
        raise InputError("track", "is for re-observing a kept goal: pass it with `goal`")
    check_words(track, objects)
    moved = check_moved(None if moved is None else list(moved), track)
    if goal is not None and goal.image.shape[:2] != rgb.shape[:2]:
        raise InputError("rgb", f"is {rgb.shape[1]}x{rgb.shape[0]}, the kept goal's frame "
                                f"{goal.image.shape[1]}x{goal.image.shape[0]}: re-observe with the same camera")
    t0 = time.perf_counter()
    goal_args = dict(mode=mode, image=rgb, steps=steps, depth=mode == "6dof", work_size=work_size, fit=fit)
    search = GoalSearch(seed, goal_attempts, len(objects)) if goal is None else None
    # Thread A's first goal and thread B run as two programs of one scheduler, sharing UNet calls.
    programs = [real_program(models, rgb, prompt, objects, mode=mode, steps=steps, work_size=work_size, fit=fit)]
    if search is not None:
        programs.append(goal_program(models, prompt, objects, seed=search.next_seed, **goal_args))
    real, *first = run_programs(models, programs)
    timings = {"invert": sum(real.timings.values()), "generate": 0.0, "match": 0.0}
    real_reps = {w: {"region": r.region, "core": r.core} for w, r in real.objects.items()}

    def matched(g: GoalResult) -> MatchResult:
        s = time.perf_counter()
        reps = {w: {"region": r.region, "core": r.core} for w, r in g.objects.items()}
        out = match_or_refuse(reps, real_reps, objects, mode=mode, real_depth=depth, goal_depth=g.depth,
                              intrinsics=intrinsics, track=track, moved=moved, tolerance=tolerance,
                              region_scale=real.framing.scale if real.framing else 1.0)
        timings["match"] += time.perf_counter() - s
        return out

    warnings: list[str] = []
    if search is None:
        result = matched(goal)
    else:
        finished = False
        while not finished:
            g = first.pop() if first else generate_goal(models, prompt, objects, seed=search.next_seed, **goal_args)
            timings["generate"] += sum(g.timings.values())
            m = matched(g)
            finished = search.offer(g.seed, (g, m), m.unmatched, m.objects)
        goal, result = search.best
        warnings = search.warnings
    within = [in_place(m, tolerance) for m in result.objects]
    timings["total"] = time.perf_counter() - t0
    return Rearrangement(goal=goal, real=real, match=result, within=within,
                         done=is_done(within, [u.reason for u in result.unmatched]), timings=timings,
                         warnings=warnings)
