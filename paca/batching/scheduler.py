"""The step scheduler: every job in flight advances one denoising step per tick, in one UNet call.

A request's work is a *program*: a generator that prepares its inputs, yields a `DenoiseJob`, gets
it back finished, and goes on (decode, maps, the next job) until it returns its result. The scheduler
holds the programs of many requests (goal generations, inversions, reconstructions; 3-DoF and 6-DoF;
of many robots) and, per tick, puts the rows of as many of their jobs as `max_batch` allows into one
UNet call (and one ControlNet call for the rows that carry a condition), each row at its own
timestep with its own text, then steps every row with its own DDIM update. Jobs join and leave
between ticks. A program whose deadline passes or whose caller cancels it leaves at the next tick and
frees its rows.

Three parts, as vLLM keeps them: this module holds the programs (submit, resume, finish, expire,
tick); the *policy* (`paca.batching.policy`) decides which jobs' rows go into a call, by default
`OldestFirst`, under which the oldest program always runs, so none starves; the *runner*
(`paca.batching.runner`) assembles and runs the tensors of the chosen jobs.

A job's result does not depend on its company: rows never mix, capture reads each job's own rows
(`CrossAttentionCapture` recorders), and `max_batch=1` under `OldestFirst` runs one job at a time,
which is the serial engine. Not thread-safe: one thread submits and ticks (the services' worker thread).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass
from typing import Any, TypeVar

import torch

from paca import deadline as deadlines
from paca.batching.jobs import DenoiseJob
from paca.batching.policy import OldestFirst, SchedulingPolicy
from paca.batching.runner import UNetRunner
from paca.models import Models

log = logging.getLogger(__name__)
T = TypeVar("T")
Program = Generator[DenoiseJob, DenoiseJob, T]
MAX_BATCH = 8  # rows per UNet call; see bench/RESULTS.md ("Serving") for how it was chosen


class Cancelled(Exception):
    """The caller no longer wants the result (it went away, or gave up waiting)."""


@dataclass
class TickStats:
    rows: int  # rows in the UNet call, padding left out
    jobs: int
    seconds: float
    recorded: bool  # whether capture ran in this call (the eager UNet)
    waiting: int  # jobs left out of this call by max_batch or by shape


@dataclass(eq=False)
class RunningProgram:
    """One program in flight, with the job it waits on. `cancel` may be called from any thread; the scheduler
    acts at its next tick."""

    program: Program
    order: int
    deadline: float | None = None  # time.monotonic()
    started: float | None = None  # when its first job first ran
    job: DenoiseJob | None = None
    result: Any = None
    error: BaseException | None = None
    finished: bool = False
    on_done: Callable[[RunningProgram], None] | None = None
    _cancelled: str | None = None

    def cancel(self, why: str = "cancelled by its caller") -> None:
        self._cancelled = why


class StepScheduler:
    def __init__(self, models: Models, max_batch: int = MAX_BATCH, compile_backend: str | None = None,
                 on_tick: Callable[[TickStats], None] | None = None, policy: SchedulingPolicy | None = None) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        self.models = models
        self.max_batch = max_batch
        self.on_tick = on_tick
        self.policy: SchedulingPolicy = policy or OldestFirst()
        self.runner = UNetRunner(models, max_batch, compile_backend)
        self.tasks: list[RunningProgram] = []  # in arrival order (`order`), oldest first
        self._order = 0

    # -- the runner's, as the scheduler's callers know them ----------------------------------------
    @property
    def fast_unet(self) -> Any:
        """The compiled UNet the runner calls on ticks that do not record (None when not compiling)."""
        return self.runner.fast_unet

    @fast_unet.setter
    def fast_unet(self, module: Any) -> None:
        self.runner.fast_unet = module

    def bucket(self, rows: int) -> int:
        """The padded batch size the compiled UNet runs `rows` rows at."""
        return self.runner.bucket(rows)

    def warm_sizes(self) -> list[int]:
        """The batch sizes `warm` runs (see `UNetRunner.warm_sizes`)."""
        return self.runner.warm_sizes()

    def warm(self, latent_size: tuple[int, int], control: bool) -> list[int]:
        """One call at every batch size ticks will use, so none meets a cold kernel (or a compile) later."""
        return self.runner.warm(latent_size, control)

    # -- programs --------------------------------------------------------------------------------
    def submit(self, program: Program, deadline: float | None = None,
               on_done: Callable[[RunningProgram], None] | None = None, order: int | None = None) -> RunningProgram:
        """Run `program` up to its first job. `order` (default: arrival) decides who is oldest."""
        if order is None:
            order = self._order
        self._order = max(self._order, order) + 1
        task = RunningProgram(program=program, order=order, deadline=deadline, on_done=on_done)
        self._resume(task, None)
        if not task.finished:
            self.tasks.append(task)
            self.tasks.sort(key=lambda t: t.order)
        return task

    def _resume(self, task: RunningProgram, value: DenoiseJob | None) -> None:
        try:
            job = task.program.send(value)
        except StopIteration as stop:
            self._finish(task, result=stop.value)
            return
        except Exception as exc:  # the program's own code failed: this task only
            self._finish(task, error=exc)
            return
        if not isinstance(job, DenoiseJob):
            task.program.close()
            self._finish(task, error=TypeError(f"a program yields DenoiseJob, got {type(job).__name__}"))
            return
        task.job = job

    def _finish(self, task: RunningProgram, result: Any = None, error: BaseException | None = None) -> None:
        if task.job is not None:
            task.job.finish()
        task.job, task.result, task.error, task.finished = None, result, error, True
        if task in self.tasks:
            self.tasks.remove(task)
        if task.on_done is not None:
            task.on_done(task)

    def _drop(self, task: RunningProgram, error: BaseException) -> None:
        task.program.close()
        self._finish(task, error=error)

    def _expire(self) -> None:
        now = time.monotonic()
        for task in list(self.tasks):
            if task._cancelled is not None:
                self._drop(task, Cancelled(task._cancelled))
            elif task.deadline is not None and now > task.deadline:
                self._drop(task, deadlines.DeadlineExceeded(
                    f"stopped at step {task.job.step} of {len(task.job.schedule)} of its {task.job.kind} job, "
                    f"{now - task.deadline:.1f} s past its deadline"))

    @property
    def in_flight(self) -> int:
        return len(self.tasks)

    # -- ticks -----------------------------------------------------------------------------------
    def choose(self) -> list[RunningProgram]:
        """The programs whose jobs run in the next call, as the policy decides (up to `max_batch` rows)."""
        return self.policy.choose(self.tasks, self.max_batch)

    def tick(self) -> TickStats | None:
        """One UNet call for the chosen jobs, one DDIM step each; finished jobs go back to their programs."""
        self._expire()
        chosen = self.choose()
        if not chosen:
            return None
        t0 = time.perf_counter()
        now = time.monotonic()
        for task in chosen:
            task.started = task.started or now
        jobs = [task.job for task in chosen]
        try:
            with torch.inference_mode():
                recorded = self.runner.step(jobs)
        except Exception as exc:  # one call holds every chosen row: all of them fail with it
            for task in chosen:
                self._drop(task, exc)
            if isinstance(exc, torch.OutOfMemoryError) and torch.cuda.is_available():
                torch.cuda.empty_cache()
            return None
        stats = TickStats(rows=sum(j.rows for j in jobs), jobs=len(jobs), seconds=time.perf_counter() - t0,
                          recorded=recorded, waiting=len(self.tasks) - len(chosen))
        for task, job in zip(chosen, jobs, strict=True):
            if job.done:
                job.finish()
                task.job = None
                self._resume(task, job)
        if self.on_tick is not None:
            self.on_tick(stats)
        return stats

    def run(self) -> None:
        """Tick until every program has returned (the in-process path)."""
        while self.tasks:
            self.tick()


def run_programs(models: Models, programs: Iterable[Program], max_batch: int = MAX_BATCH) -> list[Any]:
    """Run programs together to the end on this thread; their results in order, or the first error.

    The in-process path (notebooks, the CLI, `paca.rearrange`): the two threads of a plan are two
    programs of one scheduler. A deadline set with `paca.deadline.scope` applies to each.
    """
    scheduler = StepScheduler(models, max_batch=max_batch)
    tasks = [scheduler.submit(p, deadline=deadlines.current()) for p in programs]
    scheduler.run()
    for task in tasks:
        if task.error is not None:
            raise task.error
    return [task.result for task in tasks]


def run_program(models: Models, program: Program[T]) -> T:
    return run_programs(models, [program])[0]
