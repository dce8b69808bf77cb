"""Step-level batching: many jobs' denoising steps in one UNet call (see `scheduler`)."""

from paca.batching.ddim import Schedule, ddim_update, forward_schedule, inverse_schedule, inverse_scheduler
from paca.batching.jobs import DenoiseJob
from paca.batching.scheduler import (
    MAX_BATCH,
    Cancelled,
    Program,
    StepScheduler,
    Task,
    TickStats,
    run_program,
    run_programs,
)

__all__ = [
    "MAX_BATCH",
    "Cancelled",
    "DenoiseJob",
    "Program",
    "Schedule",
    "StepScheduler",
    "Task",
    "TickStats",
    "ddim_update",
    "forward_schedule",
    "inverse_schedule",
    "inverse_scheduler",
    "run_program",
    "run_programs",
]
