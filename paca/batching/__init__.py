"""Step-level batching: many jobs' denoising steps in one UNet call (see `scheduler`)."""

from paca.batching.ddim import Schedule, ddim_update, forward_schedule, inverse_schedule, inverse_scheduler
from paca.batching.jobs import DenoiseJob
from paca.batching.policy import OldestFirst, RoundRobin, SchedulingPolicy
from paca.batching.runner import UNetRunner
from paca.batching.scheduler import (
    MAX_BATCH,
    Cancelled,
    Program,
    RunningProgram,
    StepScheduler,
    TickStats,
    run_program,
    run_programs,
)

__all__ = [
    "MAX_BATCH",
    "Cancelled",
    "DenoiseJob",
    "OldestFirst",
    "Program",
    "RoundRobin",
    "RunningProgram",
    "Schedule",
    "SchedulingPolicy",
    "StepScheduler",
    "TickStats",
    "UNetRunner",
    "ddim_update",
    "forward_schedule",
    "inverse_schedule",
    "inverse_scheduler",
    "run_program",
    "run_programs",
]
