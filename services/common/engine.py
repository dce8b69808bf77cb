"""One inference worker per loaded pipeline set: a bounded queue, per-request deadlines, step batching.

Diffusers pipelines are not thread-safe, so all work on one set of models runs on one thread. That
thread drives a `paca.batching.StepScheduler`: a request's work is a program (goal generation,
inversion + reconstruction) whose denoising steps share UNet calls with every other request in
flight, up to `max_batch` rows a call (1 = one request at a time, oldest first). Services in one
process that load the same weights share one engine, hence one copy of the model and one batch.
"""

from __future__ import annotations

import asyncio
import gc
import inspect
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, InvalidStateError
from dataclasses import dataclass, field
from typing import Any, TypeVar

import torch

from paca.batching import MAX_BATCH, Cancelled, RunningProgram, StepScheduler, TickStats
from paca.deadline import DeadlineExceeded as LibraryDeadline
from paca.deadline import scope as deadline_scope
from paca.models import Models, ModelSpec, load_models

log = logging.getLogger(__name__)
T = TypeVar("T")


class QueueFull(Exception):
    """The service already holds as much work as it accepts (429)."""


class DeadlineExceeded(LibraryDeadline):
    """The request ran or waited past its deadline (504)."""


class ResourceExhausted(Exception):
    """The accelerator ran out of memory for this request (503); the process carries on."""


class NotReady(Exception):
    """The models are still loading, or failed to load (503)."""


def free_accelerator_memory() -> None:
    gc.collect()
    if torch.cuda.is_available():
        torch.cuda.empty_cache()


@dataclass(eq=False)
class Work:
    """A request on its way to the worker thread, and back."""

    fn: Callable[[Models], Any]
    deadline: float
    timeout_s: float
    order: int
    arrived: float = field(default_factory=time.monotonic)
    future: Future = field(default_factory=Future)
    task: RunningProgram | None = None
    cancelled: str | None = None

    def cancel(self, why: str) -> None:
        self.cancelled = why
        if self.task is not None:
            self.task.cancel(why)


class Engine:
    def __init__(self, spec: ModelSpec, queue_size: int = 4, max_batch: int = MAX_BATCH,
                 compile_backend: str | None = None) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        self.spec = spec
        self.queue_size = queue_size
        self.max_batch = max_batch
        self.compile_backend = compile_backend
        self.models: Models | None = None
        self.scheduler: StepScheduler | None = None
        self.error: str | None = None
        self.warm_batches: list[int] = []
        self._inbox: queue.SimpleQueue[Work | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._pending = 0
        self._order = 0
        self._groups: dict[str, list[int]] = {}  # group -> [order, requests in flight]
        self._want_depth = False
        self._stopping = False
        self.on_queue_change: list[Callable[[int], None]] = []
        self.on_tick: list[Callable[[TickStats], None]] = []
        self.on_wait: list[Callable[[float], None]] = []

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self, warmup: Callable[[Models], None] | None = None, depth: bool = False) -> None:
        """Load (and warm) on the worker thread, so the first request does not pay for it."""
        with self._lock:
            self._want_depth = self._want_depth or depth
            if self._thread is not None:
                return
            self._thread = threading.Thread(target=self._main, args=(warmup,), name="paca-inference", daemon=True)
        self._thread.start()

    def _load(self, warmup: Callable[[Models], None] | None) -> None:
        try:
            t0 = time.perf_counter()
            models = load_models(self.spec, depth=self._want_depth)
            scheduler = StepScheduler(models, self.max_batch, self.compile_backend, on_tick=self._ticked)
            if warmup is not None:
                warmup(models)
                side = models.native_size // models.vae_scale_factor
                self.warm_batches = scheduler.warm((side, side), control=models.controlnet is not None)
            self.scheduler = scheduler
            self.models = models
            log.info("engine ready in %.1f s (max batch %d, compile %s, warm batches %s): %s",
                     time.perf_counter() - t0, self.max_batch, self.compile_backend, self.warm_batches, models.info)
        except Exception as exc:  # a failed load is reported by /readyz, not by crashing
            log.exception("model load failed")
            self.error = f"{type(exc).__name__}: {exc}"

    def _main(self, warmup: Callable[[Models], None] | None) -> None:
        self._load(warmup)
        while not self._stopping:
            try:
                self._turn()
            except Exception:  # never leave requests waiting on a dead thread
                log.exception("inference worker turn failed")

    def _turn(self) -> None:
        """Take what arrived, then one tick."""
        busy = self.scheduler is not None and bool(self.scheduler.tasks)
        try:
            item = self._inbox.get(block=not busy, timeout=None if busy else 1.0)
        except queue.Empty:
            item = None
        while item is not None:
            self._admit(item)
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                item = None
        if self.scheduler is not None and self.scheduler.tasks:
            self.scheduler.tick()

    @property
    def ready(self) -> bool:
        return self.models is not None

    @property
    def queue_depth(self) -> int:
        """Requests running or waiting."""
        return self._pending

    @property
    def capacity(self) -> int:
        """Requests accepted at once: a full batch's worth running plus `queue_size` waiting."""
        return self.max_batch + self.queue_size

    @property
    def in_flight(self) -> int:
        """Programs in the scheduler (running or waiting for rows)."""
        return 0 if self.scheduler is None else self.scheduler.in_flight

    def shutdown(self) -> None:
        self._stopping = True
        self._inbox.put(None)

    # -- the worker side -------------------------------------------------------------------------
    def _admit(self, work: Work) -> None:
        if work.cancelled is not None:
            self._settle(work, error=Cancelled(work.cancelled))
            return
        if time.monotonic() > work.deadline:
            self._settle(work, error=DeadlineExceeded(f"waited in the queue past its {work.timeout_s:g} s deadline"))
            return
        try:
            with deadline_scope(work.deadline):  # plain functions check it between their own steps
                out = work.fn(self.models)
        except Exception as exc:
            self._settle(work, error=exc)
            return
        if inspect.isgenerator(out):
            work.task = self.scheduler.submit(out, deadline=work.deadline, order=work.order,
                                              on_done=lambda task: self._settle(work, task.result, task.error, task))
            if work.cancelled is not None:
                work.task.cancel(work.cancelled)
        else:
            self._settle(work, out)

    def _settle(self, work: Work, result: Any = None, error: BaseException | None = None,
                task: RunningProgram | None = None) -> None:
        if task is not None and task.started is not None:
            for cb in self.on_wait:
                cb(task.started - work.arrived)
        if isinstance(error, LibraryDeadline) and not isinstance(error, DeadlineExceeded):
            error = DeadlineExceeded(f"ran past its {work.timeout_s:g} s deadline: {error}")
        elif isinstance(error, torch.OutOfMemoryError):
            free_accelerator_memory()
            error = ResourceExhausted(f"accelerator out of memory: {error}")
        try:
            if error is not None:
                work.future.set_exception(error)
            else:
                work.future.set_result(result)
        except InvalidStateError:  # the caller already gave up on it
            pass

    def _ticked(self, stats: TickStats) -> None:
        for cb in self.on_tick:
            cb(stats)

    # -- the caller side -------------------------------------------------------------------------
    async def run(self, fn: Callable[[Models], Any], timeout_s: float, group: str | None = None) -> Any:
        """`fn(models)` on the worker thread; a program it returns runs batched with the others.

        Oldest first decides who gets rows; requests of one `group` (the orchestrator's request id, which
        its generate and invert calls share) count as old as the group's first, so one plan's two
        threads are served together rather than behind another plan's. Cancelling the awaiting task (its
        caller went away: see `services.common.disconnect.unless_disconnected`) stops the work at the next tick.
        """
        if self.models is None:
            raise NotReady(self.error or "models are still loading")
        with self._lock:
            if self._pending >= self.capacity:
                raise QueueFull(f"{self._pending} requests in flight, at most {self.max_batch} batched and "
                                f"{self.queue_size} waiting")
            self._pending += 1
            entry = self._groups.get(group) if group is not None else None
            if entry is None:
                self._order += 1
                entry = [self._order, 0]
                if group is not None:
                    self._groups[group] = entry
            entry[1] += 1
            work = Work(fn=fn, deadline=time.monotonic() + timeout_s, timeout_s=timeout_s, order=entry[0])
        self._notify()
        work.future.add_done_callback(lambda _: self._done(group))
        self._inbox.put(work)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(work.future), timeout=timeout_s)
        except TimeoutError as exc:
            work.cancel("past its deadline")
            raise DeadlineExceeded(f"no result within the {timeout_s:g} s deadline") from exc
        except asyncio.CancelledError:
            work.cancel("its caller went away")
            raise

    def _done(self, group: str | None) -> None:
        with self._lock:
            self._pending -= 1
            entry = self._groups.get(group) if group is not None else None
            if entry is not None:
                entry[1] -= 1
                if entry[1] == 0:
                    del self._groups[group]
        self._notify()

    def _notify(self) -> None:
        for cb in self.on_queue_change:
            cb(self._pending)


_ENGINES: dict[ModelSpec, Engine] = {}
_ENGINES_LOCK = threading.Lock()


def shared_engine(spec: ModelSpec, queue_size: int, max_batch: int = MAX_BATCH,
                  compile_backend: str | None = None) -> Engine:
    """The process-wide engine for these weights: generator and attention share it."""
    with _ENGINES_LOCK:
        engine = _ENGINES.get(spec)
        if engine is None:
            engine = _ENGINES[spec] = Engine(spec, queue_size, max_batch, compile_backend)
        return engine
