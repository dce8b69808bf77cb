"""Which jobs' rows go into the next UNet call: the scheduling decision, apart from the runner.

The step scheduler asks its policy once per tick. A policy sees the programs in flight in arrival
order (each with `order`, and its waiting `job`'s `rows` and shape `group`) and the call's row
budget, and returns the ones whose jobs join the call. It touches no tensor and no model, so it is
tested on its own and replaced by passing another to `StepScheduler(policy=...)`.

What every policy keeps, because the runner relies on it: the jobs it returns share one shape group
(one UNet call), their rows fit `max_batch`, except that a job of more rows than that runs alone, and
it returns at least one job whenever one waits, so a tick always makes progress.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, TypeVar


class Job(Protocol):
    """What a policy reads of a waiting job (`paca.batching.jobs.DenoiseJob`)."""

    @property
    def rows(self) -> int: ...

    @property
    def group(self) -> tuple: ...


class Waiting(Protocol):
    """What a policy reads of a program in flight (`paca.batching.scheduler.RunningProgram`)."""

    order: int

    @property
    def job(self) -> Job | None: ...


W = TypeVar("W", bound=Waiting)


class SchedulingPolicy(Protocol):
    def choose(self, waiting: Sequence[W], max_batch: int) -> list[W]:
        """The programs whose jobs run in the next call; `waiting` is in arrival order, oldest first."""
        ...


def fill(lead: W, others: Sequence[W], max_batch: int) -> list[W]:
    """`lead`, then each of `others` in turn whose job shares its shape group and still fits `max_batch` rows."""
    chosen, rows = [lead], lead.job.rows
    for other in others:
        job = other.job
        if job.group == lead.job.group and rows + job.rows <= max_batch:
            chosen.append(other)
            rows += job.rows
    return chosen


class OldestFirst:
    """The oldest program's job, then the oldest others of its shape group: the oldest always runs, so none
    starves, and with `max_batch=1` this is the serial engine (one job at a time, to its end)."""

    def choose(self, waiting: Sequence[W], max_batch: int) -> list[W]:
        if not waiting:
            return []
        return fill(waiting[0], waiting[1:], max_batch)


class RoundRobin:
    """Each program leads a call in turn, by arrival, then the next ones after it of its shape group.

    Jobs of rows that never fit together (two groups, or a full batch each) then share the calls
    instead of the oldest running to its end first: more latency for the oldest, less for the rest.
    A program waits at most one turn of the programs in flight before it leads.
    """

    def __init__(self) -> None:
        self.last: int | None = None  # `order` of the program that led the last call

    def choose(self, waiting: Sequence[W], max_batch: int) -> list[W]:
        if not waiting:
            return []
        start = next((i for i, w in enumerate(waiting) if self.last is not None and w.order > self.last), 0)
        turn = [*waiting[start:], *waiting[:start]]
        self.last = turn[0].order
        return fill(turn[0], turn[1:], max_batch)
