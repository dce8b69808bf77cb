"""A global limit on orchestrator calls, handed out first come, first served across robots.

Each robot has at most one call in flight (one worker per robot) and so at most one place in the queue:
a robot that sends frames fast still waits behind every robot that asked before it, and goes to the back
after its call. No robot is starved however chatty another is.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Hashable


class FairSlots:
    def __init__(self, limit: int) -> None:
        if limit < 1:
            raise ValueError(f"limit must be at least 1, got {limit!r}")
        self.limit = limit
        self.active: set[Hashable] = set()
        self._waiting: deque[tuple[Hashable, asyncio.Future[None]]] = deque()

    @property
    def waiting(self) -> list[Hashable]:
        return [robot for robot, fut in self._waiting if not fut.done()]

    async def acquire(self, robot: Hashable) -> None:
        """Wait for a slot; `robot` names the holder (the bridge uses (robot id, task id): one per worker)."""
        if robot in self.active or robot in self.waiting:
            raise RuntimeError(f"{robot!r} already holds or awaits a slot")
        if len(self.active) < self.limit and not self.waiting:
            self.active.add(robot)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiting.append((robot, fut))
        try:
            await fut
        except asyncio.CancelledError:
            if fut.done() and not fut.cancelled():  # handed a slot just as we were cancelled: pass it on
                self.release(robot)
            raise

    def release(self, robot: Hashable) -> None:
        self.active.discard(robot)
        while self._waiting and len(self.active) < self.limit:
            nxt, fut = self._waiting.popleft()
            if not fut.done():
                self.active.add(nxt)
                fut.set_result(None)
