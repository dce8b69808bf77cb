"""Recordings and the live view: every task the bridge runs as an MCAP file, and on a Foxglove WebSocket server.

The bridge tells this what happened (a task began, a frame was used, a plan made, a status sent, the task
ended); the Foxglove messages (`foxglove.py` beside this) are built and written by one worker thread, in order, so
PNG overlays and disk writes never hold up the bridge's loop. The queue is bounded: when the disk or the
viewer falls that far behind, events are dropped and counted, and the robots are served as before.

Files stay inside the recording folder (robot ids follow the id rule, and the path is checked once
resolved), and within a disk budget: the oldest recordings are deleted first; when the recordings still
being written fill it alone, the one growing stops, with a log line, and the robots are served as before.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path

from mcap_protobuf.writer import Writer

from paca.errors import InputError
from proto import convert
from proto import paca_pb2 as pb
from proto.http import RearrangeResponse
from services.robot_bridge import foxglove
from services.robot_bridge.live import LiveView

log = logging.getLogger("paca.robot_bridge.record")
QUEUE = 256  # events waiting for the worker; more are dropped


def task_file(directory: Path, robot_id: str, task_id: str) -> Path:
    """`{dir}/{robot}/{task}.mcap`, the task id made a safe file name; a second run of one id gets `-1`, ...

    The robot's folder must be a folder of `directory` once resolved: not `..`, not a link elsewhere."""
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", task_id)[:100] or "task"
    root = directory.resolve()
    folder = root / convert.check_robot_id(robot_id)
    if folder.resolve().parent != root:
        raise InputError("robot_id", f"{robot_id!r} names a folder outside the recordings ({folder.resolve()})")
    folder.mkdir(parents=True, exist_ok=True)
    path, n = folder / f"{stem}.mcap", 0
    while path.exists():
        n += 1
        path = folder / f"{stem}-{n}.mcap"
    return path


class Recorder:
    def __init__(self, record_dir: Path | None, live: LiveView | None = None, max_bytes: int | None = None) -> None:
        self.dir = record_dir
        self.live = live
        self.max_bytes = max_bytes
        self.dropped = 0
        self.files: list[Path] = []  # every recording made, in order
        self._writers: dict[tuple[str, str], tuple[Writer, Path]] = {}
        self._closed: list[tuple[Path, int]] = []  # finished recordings on disk (path, bytes), oldest first
        if record_dir is not None and max_bytes is not None and record_dir.is_dir():  # a folder's earlier files
            found = [(f.stat().st_mtime, f) for f in record_dir.glob("*/*.mcap") if f.is_file()]
            self._closed = [(f, f.stat().st_size) for _, f in sorted(found)]
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE)
        self._thread = threading.Thread(target=self._work, name="paca-bridge-record", daemon=True)
        self._thread.start()

    # -- from the bridge's loop ---------------------------------------------------------------------------
    def task_started(self, robot_id: str, task: pb.Task) -> None:
        self._put(self._open, robot_id, task)

    def frame_used(self, robot_id: str, task: pb.Task, frame: pb.RGBDFrame) -> None:
        self._put(self._write, robot_id, task.task_id, foxglove.frame_records, frame)

    def planned(self, robot_id: str, task: pb.Task, frame: pb.RGBDFrame, plan: pb.Plan,
                resp: RearrangeResponse) -> None:
        self._put(self._write, robot_id, task.task_id, lambda r, p, t: foxglove.plan_records(r, p, resp, frame, t),
                  plan)

    def status(self, robot_id: str, status: pb.Status) -> None:
        self._put(self._write, robot_id, status.task_id, foxglove.status_records, status)

    def task_ended(self, robot_id: str, task: pb.Task) -> None:
        self._put(self._close, robot_id, task.task_id)

    def robot_left(self, robot_id: str) -> None:
        """The robot is gone: its live channels go too (the viewer's list would otherwise grow with every id)."""
        if self.live is not None:
            self._put(self.live.forget, foxglove.topic(robot_id, ""))

    def close(self, timeout: float = 30.0) -> None:
        """Write what is queued, close every file and the server."""
        self._queue.put(None)
        self._thread.join(timeout)
        for writer, path in self._writers.values():
            self._finish(writer, path)
        self._writers.clear()
        if self.live is not None:
            self.live.close()

    def flush(self, timeout: float = 30.0) -> None:
        """Wait until everything queued so far is written (tests, shutdown)."""
        done = threading.Event()
        self._queue.put((done.set, ()))
        done.wait(timeout)

    def _put(self, fn: Callable, *args) -> None:
        try:
            self._queue.put_nowait((fn, args))
        except queue.Full:
            self.dropped += 1
            if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
                log.warning("recording falls behind: %d events dropped", self.dropped)

    # -- on the worker --------------------------------------------------------------------------------------
    def _work(self) -> None:
        while (item := self._queue.get()) is not None:
            fn, args = item
            try:
                fn(*args)
            except Exception:  # a recording that fails must not stop the next one, nor the robots
                log.exception("recording %s failed", getattr(fn, "__name__", fn))

    def _open(self, robot_id: str, task: pb.Task) -> None:
        if self.dir is not None and (robot_id, task.task_id) not in self._writers:
            path = task_file(self.dir, robot_id, task.task_id)
            self._writers[(robot_id, task.task_id)] = (Writer(str(path)), path)
            self.files.append(path)
        self._emit(robot_id, task.task_id, foxglove.task_records(robot_id, task, time.time_ns()))

    def _write(self, robot_id: str, task_id: str, make: Callable, message) -> None:
        if self.live is None and (robot_id, task_id) not in self._writers:
            return  # nothing would see it
        self._emit(robot_id, task_id, make(robot_id, message, time.time_ns()))
        self._keep_within_budget(robot_id, task_id)

    def _keep_within_budget(self, robot_id: str, task_id: str) -> None:
        """The oldest finished recordings go until every file fits `max_bytes`; if the ones still being written
        do not fit alone, this task's recording stops (its file is finished, so it stays readable)."""
        entry = self._writers.get((robot_id, task_id))
        if self.max_bytes is None or entry is None:
            return
        if self._make_room() > self.max_bytes:
            del self._writers[(robot_id, task_id)]
            self._finish(*entry)
            self._closed.append((entry[1], _size(entry[1])))  # the next to go, once the others are finished
            log.warning("recording of robot %r task %r stopped at %d bytes: the recordings being written fill "
                        "PACA_RECORD_MAX_BYTES (%d)", robot_id, task_id, _size(entry[1]), self.max_bytes)

    def _make_room(self) -> int:
        """Delete the oldest finished recordings while all of them are over the budget; the bytes left."""
        used = sum(size for _, size in self._closed) + sum(_size(path) for _, path in self._writers.values())
        while self.max_bytes is not None and used > self.max_bytes and self._closed:
            path, size = self._closed.pop(0)
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            log.info("recording %s deleted: the recordings were over PACA_RECORD_MAX_BYTES (%d)", path,
                     self.max_bytes)
            used -= size
        return used

    def _emit(self, robot_id: str, task_id: str, records: list[foxglove.Record]) -> None:
        entry = self._writers.get((robot_id, task_id))
        for record in records:
            if entry is not None:
                entry[0].write_message(record.topic, record.message, log_time=record.time_ns,
                                       publish_time=record.time_ns)
            if self.live is not None:
                self.live.log(record)

    def _close(self, robot_id: str, task_id: str) -> None:
        if self.live is not None:  # a task's words: the next task's are others
            self.live.forget(foxglove.topic(robot_id, "attention/"))
        entry = self._writers.pop((robot_id, task_id), None)
        if entry is not None:
            self._finish(*entry)
            self._closed.append((entry[1], _size(entry[1])))
            self._make_room()

    @staticmethod
    def _finish(writer: Writer, path: Path) -> None:
        with contextlib.suppress(Exception):
            writer.finish()
        log.info("recording written: %s", path)


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0
