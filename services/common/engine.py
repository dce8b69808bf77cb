"""One inference worker per loaded pipeline set, with a bounded queue and per-request deadlines.

Diffusers pipelines are not thread-safe (schedulers keep state between steps), so all work on one
set of models runs on a single thread. Services in one process that load the same weights share
one engine, hence one copy of the model and one queue.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import torch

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


class Engine:
    def __init__(self, spec: ModelSpec, queue_size: int = 4) -> None:
        self.spec = spec
        self.queue_size = queue_size
        self.models: Models | None = None
        self.error: str | None = None
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="paca-inference")
        self._lock = threading.Lock()
        self._pending = 0
        self._started = False
        self._want_depth = False
        self.on_queue_change: list[Callable[[int], None]] = []

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self, warmup: Callable[[Models], None] | None = None, depth: bool = False) -> None:
        """Load (and warm) on the worker thread, so the first request does not pay for it."""
        with self._lock:
            self._want_depth = self._want_depth or depth
            if self._started:
                return
            self._started = True
        self._executor.submit(self._load, warmup)

    def _load(self, warmup: Callable[[Models], None] | None) -> None:
        try:
            t0 = time.perf_counter()
            models = load_models(self.spec, depth=self._want_depth)
            if warmup is not None:
                warmup(models)
            self.models = models
            log.info("engine ready in %.1f s: %s", time.perf_counter() - t0, models.info)
        except Exception as exc:  # a failed load is reported by /readyz, not by crashing
            log.exception("model load failed")
            self.error = f"{type(exc).__name__}: {exc}"

    @property
    def ready(self) -> bool:
        return self.models is not None

    @property
    def queue_depth(self) -> int:
        """Requests running or waiting."""
        return self._pending

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)

    # -- work --------------------------------------------------------------------------------------
    async def run(self, fn: Callable[[Models], T], timeout_s: float) -> T:
        if self.models is None:
            raise NotReady(self.error or "models are still loading")
        with self._lock:
            if self._pending > self.queue_size:  # one running plus queue_size waiting
                raise QueueFull(f"{self._pending} requests in flight, queue size {self.queue_size}")
            self._pending += 1
        self._notify()
        deadline = time.monotonic() + timeout_s
        models = self.models

        def job() -> T:
            if time.monotonic() > deadline:
                raise DeadlineExceeded(f"waited in the queue past its {timeout_s:g} s deadline")
            try:
                # the denoising loops stop between steps once the deadline passes, freeing the worker
                with deadline_scope(deadline):
                    return fn(models)
            except LibraryDeadline as exc:
                raise DeadlineExceeded(f"ran past its {timeout_s:g} s deadline: {exc}") from exc
            except torch.OutOfMemoryError as exc:
                free_accelerator_memory()
                raise ResourceExhausted(f"accelerator out of memory: {exc}") from exc

        future = self._executor.submit(job)
        future.add_done_callback(lambda _: self._done())
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), timeout=timeout_s)
        except TimeoutError as exc:
            future.cancel()
            raise DeadlineExceeded(f"no result within the {timeout_s:g} s deadline") from exc

    def _done(self) -> None:
        with self._lock:
            self._pending -= 1
        self._notify()

    def _notify(self) -> None:
        for cb in self.on_queue_change:
            cb(self._pending)


_ENGINES: dict[ModelSpec, Engine] = {}
_ENGINES_LOCK = threading.Lock()


def shared_engine(spec: ModelSpec, queue_size: int) -> Engine:
    """The process-wide engine for these weights: generator and attention share it."""
    with _ENGINES_LOCK:
        engine = _ENGINES.get(spec)
        if engine is None:
            engine = _ENGINES[spec] = Engine(spec, queue_size)
        return engine
