"""The step scheduler: every job in flight advances one denoising step per tick, in one UNet call.

A request's work is a *program*: a generator that prepares its inputs, yields a `DenoiseJob`, gets
it back finished, and goes on (decode, maps, the next job) until it returns its result. The scheduler
holds the programs of many requests (goal generations, inversions, reconstructions; 3-DoF and 6-DoF;
of many robots) and, per tick, puts the rows of as many of their jobs as `max_batch` allows into one
UNet call (and one ControlNet call for the rows that carry a condition), each row at its own
timestep with its own text, then steps every row with its own DDIM update. Jobs join and leave
between ticks. The oldest program always runs, so none starves; a program whose deadline passes or
whose caller cancels it leaves at the next tick and frees its rows.

A job's result does not depend on its company: rows never mix, capture reads each job's own rows
(`CrossAttentionCapture` recorders), and `max_batch=1` runs one job at a time, oldest first, which
is the serial engine. Not thread-safe: one thread submits and ticks (the services' worker thread).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Generator, Iterable
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Any, TypeVar

import torch

from paca import deadline as deadlines
from paca.attention.capture import capture_cross_attention
from paca.batching.ddim import ddim_update
from paca.batching.jobs import DenoiseJob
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
class Task:
    """One program in flight. `cancel` may be called from any thread; the scheduler acts at its next tick."""

    program: Program
    order: int
    deadline: float | None = None  # time.monotonic()
    started: float | None = None  # when its first job first ran
    job: DenoiseJob | None = None
    result: Any = None
    error: BaseException | None = None
    finished: bool = False
    on_done: Callable[[Task], None] | None = None
    _cancelled: str | None = None

    def cancel(self, why: str = "cancelled by its caller") -> None:
        self._cancelled = why


class StepScheduler:
    def __init__(self, models: Models, max_batch: int = MAX_BATCH, compile_backend: str | None = None,
                 on_tick: Callable[[TickStats], None] | None = None) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        self.models = models
        self.max_batch = max_batch
        self.on_tick = on_tick
        self.tasks: list[Task] = []
        self._order = 0
        self.unet = models.sd.unet
        # Ticks that record run the eager module with capture processors swapped in; the others run the
        # compiled one at padded batch sizes (powers of two), so it compiles once per size.
        self.fast_unet = torch.compile(self.unet, backend=compile_backend, dynamic=False) if compile_backend else None

    # -- programs --------------------------------------------------------------------------------
    def submit(self, program: Program, deadline: float | None = None, on_done: Callable[[Task], None] | None = None,
               order: int | None = None) -> Task:
        """Run `program` up to its first job. `order` (default: arrival) decides who is oldest."""
        if order is None:
            order = self._order
        self._order = max(self._order, order) + 1
        task = Task(program=program, order=order, deadline=deadline, on_done=on_done)
        self._resume(task, None)
        if not task.finished:
            self.tasks.append(task)
            self.tasks.sort(key=lambda t: t.order)
        return task

    def _resume(self, task: Task, value: DenoiseJob | None) -> None:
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

    def _finish(self, task: Task, result: Any = None, error: BaseException | None = None) -> None:
        if task.job is not None:
            task.job.finish()
        task.job, task.result, task.error, task.finished = None, result, error, True
        if task in self.tasks:
            self.tasks.remove(task)
        if task.on_done is not None:
            task.on_done(task)

    def _drop(self, task: Task, error: BaseException) -> None:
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
    def choose(self) -> list[Task]:
        """The oldest task's job, then the oldest others of its shape group, up to `max_batch` rows."""
        if not self.tasks:
            return []
        first = self.tasks[0]
        chosen, rows = [first], first.job.rows
        for task in self.tasks[1:]:
            job = task.job
            if job.group == first.job.group and rows + job.rows <= self.max_batch:
                chosen.append(task)
                rows += job.rows
        return chosen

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
                recorded = self._step(jobs)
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

    # -- one batched step ------------------------------------------------------------------------
    def _step(self, jobs: list[DenoiseJob]) -> bool:
        device = self.models.device
        starts, n = [], 0
        for job in jobs:
            starts.append(n)
            n += job.rows
        spans = list(zip(jobs, starts, strict=True))
        latents = torch.cat([j.latents.expand(j.rows, *j.latents.shape[1:]) for j in jobs])
        timesteps = torch.tensor([j.timestep for j in jobs for _ in range(j.rows)], device=device)
        embeds = torch.cat([j.embeds for j in jobs])
        recorders = [(j.store, slice(s, s + j.rows)) for j, s in spans if j.records_now]
        controlled = [r for j, s in spans if j.control is not None for r in range(s, s + j.rows)]
        controls = [j.control.expand(j.rows, *j.control.shape[1:]) for j in jobs if j.control is not None]
        if recorders or self.fast_unet is None:
            residuals = self._residuals(latents, timesteps, embeds, controlled, controls)
            with capture_cross_attention(self.unet, recorders) if recorders else nullcontext():
                out = self.unet(latents, timesteps, encoder_hidden_states=embeds, return_dict=False, **residuals)[0]
        else:
            out = self._compiled(latents, timesteps, embeds, controlled, controls)
        for job, s in spans:
            job.steps_batched.append(n)
            eps = out[s:s + job.rows]
            if job.cfg:
                uncond, cond = eps.chunk(2)
                eps = uncond + job.guidance_scale * (cond - uncond)
            sched, i = job.schedule, job.step
            job.latents = ddim_update(job.latents, eps, torch.tensor([sched.alpha_from[i]]),
                                      torch.tensor([sched.alpha_to[i]]), sched.prediction_type, sched.clip_range)
            if job.store is not None:
                job.store.end_step(i)
            job.step += 1
        return bool(recorders)

    def _residuals(self, latents: torch.Tensor, timesteps: torch.Tensor, embeds: torch.Tensor,
                   controlled: list[int], controls: list[torch.Tensor]) -> dict:
        """ControlNet residuals for the controlled rows, zeros for the rest (adding zero changes nothing)."""
        if not controlled:
            return {}
        cn = self.models.controlnet.controlnet
        control = torch.cat(controls)
        if len(controlled) == latents.shape[0]:
            down, mid = cn(latents, timesteps, encoder_hidden_states=embeds, controlnet_cond=control,
                           conditioning_scale=1.0, return_dict=False)
        else:
            idx = torch.tensor(controlled, device=latents.device)
            d, m = cn(latents[idx], timesteps[idx], encoder_hidden_states=embeds[idx], controlnet_cond=control,
                      conditioning_scale=1.0, return_dict=False)
            down = [r.new_zeros((latents.shape[0], *r.shape[1:])).index_copy_(0, idx, r) for r in d]
            mid = m.new_zeros((latents.shape[0], *m.shape[1:])).index_copy_(0, idx, m)
        return dict(down_block_additional_residuals=down, mid_block_additional_residual=mid)

    def bucket(self, rows: int) -> int:
        """The padded batch size the compiled UNet runs `rows` rows at."""
        size = 1
        while size < rows:
            size *= 2
        return max(rows, min(size, max(self.max_batch, rows)))

    def _compiled(self, latents, timesteps, embeds, controlled, controls) -> torch.Tensor:
        n = latents.shape[0]
        pad = self.bucket(n) - n
        if pad:  # repeat the first row; its outputs are dropped
            latents = torch.cat([latents, latents[:1].expand(pad, *latents.shape[1:])])
            timesteps = torch.cat([timesteps, timesteps[:1].expand(pad)])
            embeds = torch.cat([embeds, embeds[:1].expand(pad, *embeds.shape[1:])])
        residuals = self._residuals(latents, timesteps, embeds, controlled, controls)
        if hasattr(torch, "compiler") and latents.is_cuda:
            torch.compiler.cudagraph_mark_step_begin()
        return self.fast_unet(latents, timesteps, encoder_hidden_states=embeds, return_dict=False, **residuals)[0][:n]

    def warm_sizes(self) -> list[int]:
        """Every padded size when compiled (each is a graph); else the common ones (1, a CFG pair, full)."""
        if self.fast_unet is not None:
            return sorted({self.bucket(r) for r in range(1, self.max_batch + 1)})
        return sorted({1, min(2, self.max_batch), self.max_batch})

    def warm(self, latent_size: tuple[int, int], control: bool) -> list[int]:
        """One call at every batch size ticks will use, so none meets a cold kernel (or a compile) later."""
        sizes = self.warm_sizes()
        m = self.models
        dim = self.unet.config.cross_attention_dim
        with torch.inference_mode():
            for rows in sizes:
                latents = torch.zeros(rows, self.unet.config.in_channels, *latent_size, device=m.device, dtype=m.dtype)
                t = torch.full((rows,), 1, device=m.device)
                emb = torch.zeros(rows, 77, dim, device=m.device, dtype=m.dtype)
                for with_control in (False, True) if control else (False,):
                    f = m.vae_scale_factor
                    ctrl = [torch.zeros(rows, 3, latent_size[0] * f, latent_size[1] * f, device=m.device,
                                        dtype=m.dtype)] if with_control else []
                    rows_ctrl = list(range(rows)) if with_control else []
                    if self.fast_unet is not None:
                        self._compiled(latents, t, emb, rows_ctrl, ctrl)
                    res = self._residuals(latents, t, emb, rows_ctrl, ctrl)
                    self.unet(latents, t, encoder_hidden_states=emb, return_dict=False, **res)
        return sizes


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
