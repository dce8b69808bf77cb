"""A per-thread deadline that long loops check between steps, so work past its deadline stops.

Services set it around a request's work (`scope`); the denoising and inversion loops call `check`
once per step, the matcher before each footprint, word and pair. Without a scope nothing is checked:
notebooks and the CLI run to the end.
"""

from __future__ import annotations

import contextvars
import time
from collections.abc import Iterator
from contextlib import contextmanager

_DEADLINE: contextvars.ContextVar[float | None] = contextvars.ContextVar("paca_deadline", default=None)


class DeadlineExceeded(TimeoutError):
    """The work ran past its deadline and was stopped between two steps."""


@contextmanager
def scope(deadline: float | None) -> Iterator[None]:
    """`deadline` is a `time.monotonic()` value."""
    token = _DEADLINE.set(deadline)
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def current() -> float | None:
    """The deadline of this context, if any (`time.monotonic()`)."""
    return _DEADLINE.get()


def check() -> None:
    deadline = _DEADLINE.get()
    if deadline is not None and time.monotonic() > deadline:
        raise DeadlineExceeded(f"stopped {time.monotonic() - deadline:.1f} s past its deadline")
