"""What the bridge does with robots' messages, whatever carries them (zenoh in `link.py`).

Per robot: the latest frame only, one task, one worker. A worker runs its task on the latest frame, then
re-observes each frame that arrives after its last plan, sending the kept goal back, until the plan says
done or `max_iterations` re-observations have run (frames arriving within `settle_s` of a plan are
skipped: the robot is still acting on it). Orchestrator calls go through `FairSlots`; an outage
is retried with backoff, a refusal (4xx) ends the task. Everything runs on one asyncio loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
import uuid
from collections import OrderedDict, deque
from collections.abc import Callable

import httpx
from prometheus_client import Counter, Gauge, Histogram
from pydantic import ValidationError

from paca.errors import InputError
from proto import convert
from proto import paca_pb2 as pb
from proto.http import Frame, Goal, RearrangeResponse, Track
from services.common.clients import describe_detail, response_detail
from services.common.metrics import Metrics
from services.common.timeouts import TIMEOUT_HEADER, margin
from services.robot_bridge import frames
from services.robot_bridge.record import Recorder
from services.robot_bridge.settings import BridgeSettings
from services.robot_bridge.slots import FairSlots

log = logging.getLogger("paca.robot_bridge")
UNTRACKED_ERRORS = 1024  # (robot id, problem) pairs whose last error time is kept for untracked robots
WAITING_TASKS = 64  # tasks kept while their robot's token is on its way; the oldest is refused first
Publish = Callable[[str, bytes], None]


OTHER_ROBOTS = "_other"  # the robot label once max_robots ids have series of their own
INVALID_ID = "_invalid"  # the robot label of messages whose key's id breaks the id rule (convert.check_robot_id)
UNREAD = bytearray()  # a frame a transport did not copy (its robot was not tracked): never parsed, never answered


class BridgeMetrics:
    """The bridge's counters, in the service's registry (so /metrics shows them beside the HTTP ones).

    Per-robot series exist for at most `max_robots` ids: a client sending under ever new robot ids
    would otherwise grow /metrics (and the bridge's memory) without bound. When full, an id the
    bridge no longer tracks gives up its series; if none can, the message counts as `_other`.
    """

    def __init__(self, metrics: Metrics, max_robots: int) -> None:
        reg = metrics.registry
        self.max_robots = max_robots
        self._labelled: set[str] = set()
        self.frames = Counter("paca_bridge_frames_total", "RGBD frames received", ["robot"], registry=reg)
        self.stale = Counter("paca_bridge_frames_stale_total", "frames replaced by a newer one before any use",
                             ["robot"], registry=reg)
        self.tasks = Counter("paca_bridge_tasks_total", "task messages received", ["robot"], registry=reg)
        self.malformed = Counter("paca_bridge_malformed_total", "messages refused as malformed",
                                 ["robot", "channel"], registry=reg)
        self.plans = Counter("paca_bridge_plans_total", "plans published", ["robot"], registry=reg)
        self.outcomes = Counter("paca_bridge_task_outcomes_total", "tasks ended, by final state", ["state"],
                                registry=reg)
        self.orchestrator_errors = Counter("paca_bridge_orchestrator_errors_total",
                                           "orchestrator calls that failed, by reason", ["reason"], registry=reg)
        self.inflight = Gauge("paca_bridge_inflight", "orchestrator calls running", registry=reg)
        self.waiting = Gauge("paca_bridge_waiting_robots", "robots waiting for an orchestrator slot", registry=reg)
        self.robots = Gauge("paca_bridge_robots_present", "robots whose liveliness token is up", registry=reg)
        self.call_seconds = Histogram("paca_bridge_orchestrator_seconds", "orchestrator call latency",
                                      registry=reg, buckets=(0.1, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600))

    def robot(self, robot_id: str, tracked: dict) -> str:
        """The label to count `robot_id` under; `tracked` are the robots the bridge holds state for."""
        if robot_id in self._labelled:
            return robot_id
        if len(self._labelled) >= self.max_robots:
            gone = next((r for r in self._labelled if r not in tracked), None)
            if gone is None:
                return OTHER_ROBOTS
            self.forget(gone)
        self._labelled.add(robot_id)
        return robot_id

    def forget(self, robot_id: str) -> None:
        """Drop a robot's series (it left, or its id made room for another)."""
        self._labelled.discard(robot_id)
        for counter in (self.frames, self.stale, self.tasks, self.plans):
            with contextlib.suppress(KeyError):
                counter.remove(robot_id)
        for channel in ("rgbd", "task", "alive"):
            with contextlib.suppress(KeyError):
                self.malformed.remove(robot_id, channel)


class TaskFailed(Exception):
    """The orchestrator refused the task or answered nonsense: the task ends with STATE_ERROR."""


class Robot:
    def __init__(self, robot_id: str) -> None:
        self.id = robot_id
        self.frame: pb.RGBDFrame | None = None
        self.frame_no = 0  # frames accepted so far; `frame` is number frame_no
        self.used_no = 0  # the newest frame number a call has used
        self.changed = asyncio.Event()
        self.task: pb.Task | None = None
        self.worker: asyncio.Task | None = None
        self.present: bool | None = None  # None: no liveliness token seen yet
        self.absent_since: float | None = None
        self.last_status: pb.Status | None = None
        self.ended: deque[str] = deque(maxlen=32)  # task ids that reached a final state
        self.last_error: dict[str, float] = {}
        self.last_seen = time.monotonic()  # its last frame, task or token change
        self.unsent_plan: bytes | None = None  # the latest plan, while the robot may not have received it

    @property
    def busy(self) -> bool:
        return self.worker is not None and not self.worker.done()

    async def frame_after(self, number: int) -> tuple[int, pb.RGBDFrame]:
        while self.frame is None or self.frame_no <= number:
            self.changed.clear()
            await self.changed.wait()
        self.used_no = self.frame_no
        return self.frame_no, self.frame


class Bridge:
    def __init__(self, settings: BridgeSettings, http: httpx.AsyncClient, metrics: Metrics,
                 publish: Publish | None = None) -> None:
        self.settings = settings
        self.http = http
        self.metrics = BridgeMetrics(metrics, settings.max_robots)
        self.publish: Publish = publish or (lambda key, data: None)
        self.robots: dict[str, Robot] = {}
        # When each error was last sent to a robot the bridge does not track (refused, or only ever malformed):
        # bounded, oldest first out, so one-off ids can neither flood the status keys nor grow this.
        self._untracked_errors: OrderedDict[tuple[str, str], float] = OrderedDict()
        # The latest task of each robot whose token has not arrived yet (bounded; see `token_wait_s`).
        self._waiting: OrderedDict[str, pb.Task] = OrderedDict()
        self._tokenless: OrderedDict[str, float] = OrderedDict()  # when each untracked robot's first frame came
        self.slots = FairSlots(settings.max_inflight)
        self.recorder: Recorder | None = None  # recordings and the live view, when asked for
        self.link_up_since: float | None = None
        self.orchestrator: tuple[bool, str] = (False, "orchestrator not asked yet")
        self._poller: asyncio.Task | None = None
        self._sweeper: asyncio.Task | None = None
        self._invalid_logged = -1e9  # when a message under an id that breaks the id rule was last logged
        self._timeout = httpx.Timeout(settings.request_timeout_s, connect=settings.connect_timeout_s)
        budget = settings.request_timeout_s
        self._headers = {"content-type": "application/json", TIMEOUT_HEADER: f"{budget - margin(budget):.3f}"}
        if settings.orchestrator_api_key:
            self._headers["authorization"] = f"Bearer {settings.orchestrator_api_key}"

    # -- lifecycle -------------------------------------------------------------------------------------
    async def start(self) -> None:
        self._poller = asyncio.create_task(self._poll_orchestrator())
        self._sweeper = asyncio.create_task(self._sweep())

    async def _sweep(self) -> None:
        while True:
            await asyncio.sleep(min(self.settings.idle_s / 4, 30.0))
            if freed := self.evict_idle():
                log.info("let go of the kept frames of %d idle robots", freed)

    async def stop(self) -> None:
        for robot in list(self.robots.values()):
            self._cancel(robot, "bridge shutting down")
        workers = [r.worker for r in self.robots.values() if r.worker is not None]
        for background in (self._poller, self._sweeper):
            if background is not None:
                background.cancel()
                workers.append(background)
        await asyncio.gather(*workers, return_exceptions=True)

    async def _poll_orchestrator(self) -> None:
        url = self.settings.orchestrator_url.rstrip("/") + "/readyz"
        while True:
            try:
                r = await self.http.get(url, timeout=httpx.Timeout(2.0))
                ok = r.status_code == 200
                said = "ready" if ok else describe_detail(response_detail(r))
                self.orchestrator = (ok, f"orchestrator {said}" if ok else f"orchestrator: {said}")
            except httpx.HTTPError as exc:
                self.orchestrator = (False, f"orchestrator unreachable at {url} ({type(exc).__name__})")
            await asyncio.sleep(self.settings.ready_poll_s)

    # -- inputs (called on the loop) ---------------------------------------------------------------------
    def on_link(self, up: bool) -> None:
        """The zenoh link to the router (or peers) came up or went down."""
        self.link_up_since = time.monotonic() if up else None

    def on_invalid_id(self, robot_id: str, channel: str) -> None:
        """A message or token under a key whose robot id breaks the id rule (`..`, a newline, 1 MB): it gets no
        state and no answer (its key is the sender's own invention; no site can enrol it), only a count and a log
        line at most once per `error_interval_s`."""
        self.metrics.malformed.labels(INVALID_ID, channel).inc()
        now = time.monotonic()
        if now - self._invalid_logged >= self.settings.error_interval_s:
            self._invalid_logged = now
            log.warning("dropped a %s message of robot id %s: ids are %s", channel, convert.shown(robot_id),
                        convert.ID_RULE.format(n=convert.MAX_ROBOT_ID))

    def _valid(self, robot_id: str, channel: str) -> bool:
        if convert.valid_robot_id(robot_id):
            return True
        self.on_invalid_id(robot_id, channel)
        return False

    def on_alive(self, robot_id: str, alive: bool) -> None:
        if not self._valid(robot_id, "alive"):
            return
        robot = self._robot(robot_id) if alive else self.robots.get(robot_id)
        if robot is None:
            return
        was = robot.present
        robot.present = alive
        robot.last_seen = time.monotonic()
        if alive:
            robot.absent_since = None
            self._tokenless.pop(robot_id, None)  # a robot that leaves and comes back gets its grace again
            if (waiting := self._waiting.pop(robot_id, None)) is not None:
                self._take(robot, waiting)
            if was is False:  # back after a break: what it may have missed, the plan before its status
                if robot.unsent_plan is not None:
                    self._publish(robot.id, "plan", robot.unsent_plan)
                    robot.unsent_plan = None
                if robot.last_status is not None:
                    self._send(robot, robot.last_status)
        elif was is not False:
            robot.absent_since = time.monotonic()
            asyncio.get_running_loop().call_later(self.settings.liveliness_grace_s, self._check_absent, robot_id)
        self.metrics.robots.set(sum(1 for r in self.robots.values() if r.present))

    def _check_absent(self, robot_id: str) -> None:
        robot = self.robots.get(robot_id)
        if robot is None or robot.present is not False or robot.absent_since is None:
            return
        grace, now = self.settings.liveliness_grace_s, time.monotonic()
        if self.link_up_since is None:  # we cannot see anyone: not evidence that the robot left
            asyncio.get_running_loop().call_later(max(grace, 0.2), self._check_absent, robot_id)
            return
        remaining = max(robot.absent_since, self.link_up_since) + grace - now
        if remaining > 0:
            asyncio.get_running_loop().call_later(remaining, self._check_absent, robot_id)
            return
        log.info("robot %r left (liveliness token gone)", robot_id)
        self._cancel(robot, "robot left: its liveliness token is gone")
        del self.robots[robot_id]
        self.metrics.forget(robot_id)
        if self.recorder is not None:
            self.recorder.robot_left(robot_id)
        self.metrics.robots.set(sum(1 for r in self.robots.values() if r.present))

    def _label(self, robot_id: str) -> str:
        return self.metrics.robot(robot_id, self.robots)

    def on_frame(self, robot_id: str, payload: bytes | bytearray) -> None:
        if not self._valid(robot_id, "rgbd"):
            return
        self.metrics.frames.labels(self._label(robot_id)).inc()
        robot = self._known(robot_id, "rgbd")  # first: a frame of an id without a token is never parsed
        if robot is None:
            return
        if payload is UNREAD:  # its token came while it travelled: the next frame is read
            self.metrics.stale.labels(self._label(robot_id)).inc()
            return
        try:
            frame = convert.parse_frame(payload)
            if frame.robot_id and frame.robot_id != robot_id:
                raise InputError("rgbd.robot_id", f"is {convert.shown(frame.robot_id)} on the key of robot "
                                                  f"{robot_id!r}")
        except InputError as exc:
            self._malformed(robot_id, "rgbd", exc)
            return
        robot.last_seen = time.monotonic()
        if robot.frame is not None and robot.frame_no > robot.used_no:
            self.metrics.stale.labels(self._label(robot_id)).inc()
        robot.frame, robot.frame_no = frame, robot.frame_no + 1
        robot.changed.set()

    def on_oversize(self, robot_id: str, channel: str, size: int, limit: int | None = None,
                    name: str = "PACA_MAX_PAYLOAD_BYTES") -> None:
        """A message the link dropped unread for its size: the robot hears why, at the rate of any refusal."""
        if not self._valid(robot_id, channel):
            return
        limit = self.settings.max_payload_bytes if limit is None else limit
        self._malformed(robot_id, channel, InputError(channel, f"is {size} bytes, over the bridge's limit of "
                                                               f"{limit} ({name})"))

    def refuse(self, robot_id: str, channel: str, exc: InputError, task_id: str = "") -> None:
        """A message a transport adapter could not turn into a frame or task (a ROS 2 robot's CDR, say)."""
        self._malformed(robot_id, channel, exc, task_id)

    def evict_idle(self) -> int:
        """Robots with no running task that said nothing for `idle_s` let go of their kept frame: a frame that
        old is no view of the table to plan on, and 256 kept 4K frames would be gigabytes. Returns how many."""
        cutoff, freed = time.monotonic() - self.settings.idle_s, 0
        for robot in self.robots.values():
            if robot.frame is not None and not robot.busy and robot.last_seen < cutoff:
                robot.frame, freed = None, freed + 1
        return freed

    def on_stale(self, robot_id: str, channel: str) -> None:
        """A message the transport dropped because a newer one of the same robot and channel came first."""
        label = self._label(robot_id)
        if channel == "rgbd":
            self.metrics.frames.labels(label).inc()
            self.metrics.stale.labels(label).inc()
        else:
            self.metrics.tasks.labels(label).inc()

    def on_task(self, robot_id: str, payload: bytes) -> None:
        if not self._valid(robot_id, "task"):
            return
        self.metrics.tasks.labels(self._label(robot_id)).inc()
        try:
            task = convert.parse_task(payload)
        except InputError as exc:
            self._malformed(robot_id, "task", exc, task_id=_task_id_of(payload))
            return
        if robot_id not in self.robots and len(self.robots) < self.settings.max_robots and self.settings.token_wait_s:
            self._wait_for_token(robot_id, task)
            return
        robot = self._known(robot_id, "task", task.task_id)
        if robot is not None:
            self._take(robot, task)

    def _wait_for_token(self, robot_id: str, task: pb.Task) -> None:
        """Keep the task `token_wait_s` for its robot's token (latest task only); refused if none comes."""
        self._waiting[robot_id] = task
        self._waiting.move_to_end(robot_id)
        while len(self._waiting) > WAITING_TASKS:
            old_id, old = self._waiting.popitem(last=False)
            self._known(old_id, "task", old.task_id)
        asyncio.get_running_loop().call_later(self.settings.token_wait_s, self._no_token, robot_id, task)

    def _no_token(self, robot_id: str, task: pb.Task) -> None:
        if self._waiting.get(robot_id) is task:
            del self._waiting[robot_id]
            self._known(robot_id, "task", task.task_id)

    def _take(self, robot: Robot, task: pb.Task) -> None:
        robot.last_seen = time.monotonic()
        task.task_id = task.task_id or f"{robot.id}-{uuid.uuid4().hex[:8]}"
        current = robot.task.task_id if robot.task is not None else None
        if task.task_id in robot.ended or (task.task_id == current and robot.busy):
            if robot.last_status is not None and robot.last_status.task_id == task.task_id:
                self._send(robot, robot.last_status)  # a resent task: say again where it stands
            return
        if robot.busy:
            self._cancel(robot, f"replaced by task {task.task_id}")
        robot.task, robot.unsent_plan = task, None
        robot.worker = asyncio.create_task(self._run(robot, task), name=f"paca-bridge-{robot.id}")

    # -- helpers -----------------------------------------------------------------------------------------
    def _robot(self, robot_id: str) -> Robot | None:
        robot = self.robots.get(robot_id)
        if robot is None:
            if len(self.robots) >= self.settings.max_robots:
                self._error_once(robot_id, "capacity", "",
                                 f"the bridge serves at most {self.settings.max_robots} robots; message ignored",
                                 final=True)
                return None
            robot = self.robots[robot_id] = Robot(robot_id)
        return robot

    def _known(self, robot_id: str, channel: str, task_id: str = "") -> Robot | None:
        """The robot, if its liveliness token is (or was, within the grace) up: only those get state, so one-off
        ids cannot fill the table. Others hear one error per interval, naming what to do."""
        robot = self.robots.get(robot_id)
        if robot is not None:
            return robot
        if len(self.robots) >= self.settings.max_robots:
            return self._robot(robot_id)  # refused for room, whether or not its token is up: it says so
        if channel == "rgbd" and self.settings.token_wait_s:
            # a robot's token and its first frames reach the bridge in either order: frames are dropped
            # quietly for token_wait_s after the first one, then answered
            first = self._tokenless.setdefault(robot_id, time.monotonic())
            self._tokenless.move_to_end(robot_id)
            while len(self._tokenless) > UNTRACKED_ERRORS:
                self._tokenless.popitem(last=False)
            if time.monotonic() - first < self.settings.token_wait_s:
                return None
        what = "frames" if channel == "rgbd" else f"task {task_id}" if task_id else "a task"
        self._error_once(robot_id, "token", task_id if channel == "task" else "",
                         f"no liveliness token from robot {robot_id}: declare {convert.robot_key(robot_id, 'alive')} "
                         f"before sending {what}; message ignored", final=channel == "task" and bool(task_id))
        return None

    def _malformed(self, robot_id: str, channel: str, exc: InputError, task_id: str = "") -> None:
        self.metrics.malformed.labels(self._label(robot_id), channel).inc()
        log.warning("robot %r: malformed %s message: %s", robot_id, channel, exc)
        robot = self.robots.get(robot_id)
        running = robot.task.task_id if robot is not None and robot.busy and robot.task is not None else None
        if channel == "rgbd":  # the robot's task, if any, goes on with its next frame
            task_id, final = running or "", False
            message = f"malformed {channel} message: {exc}; waiting for the next frame"
        else:  # the refused task is over before it began; a running task of the same id is not
            final = task_id != running
            message = f"malformed {channel} message: {exc}; task ignored"
        self._error_once(robot_id, channel, task_id, message, final=final)

    def _error_once(self, robot_id: str, what: str, task_id: str, message: str, *, final: bool) -> None:
        """An error status, at most once per `error_interval_s` for the same problem, so floods stay small."""
        robot = self.robots.get(robot_id)
        now = time.monotonic()
        if robot is not None:
            # the same problem answered while the robot was untracked (its token on the way) counts too
            last = max(robot.last_error.get(what, -1e9), self._untracked_errors.get((robot_id, what), -1e9))
            if now - last < self.settings.error_interval_s:
                return
            robot.last_error[what] = now
            if len(robot.last_error) > 64:
                robot.last_error.clear()
        else:
            key = (robot_id, what)
            if now - self._untracked_errors.get(key, -1e9) < self.settings.error_interval_s:
                return
            self._untracked_errors[key] = now
            self._untracked_errors.move_to_end(key)
            while len(self._untracked_errors) > UNTRACKED_ERRORS:
                self._untracked_errors.popitem(last=False)
        status = convert.make_status(robot_id, task_id, pb.STATE_ERROR, message, final=final)
        self._publish(robot_id, "status", status.SerializeToString())
        if self.recorder is not None:
            self.recorder.status(robot_id, status)

    def _publish(self, robot_id: str, channel: str, data: bytes) -> None:
        try:
            self.publish(convert.robot_key(robot_id, channel), data)
        except Exception:  # a transport failure must not end a task; the next status will try again
            log.exception("publishing %s of robot %r failed", channel, robot_id)

    def _send(self, robot: Robot, status: pb.Status) -> None:
        self._publish(robot.id, "status", status.SerializeToString())
        if self.recorder is not None:
            self.recorder.status(robot.id, status)

    def _status(self, robot: Robot, task: pb.Task, state: int, message: str, progress: float = 0.0, *,
                final: bool | None = None) -> None:
        status = convert.make_status(robot.id, task.task_id, state, message, progress, final=final)
        if robot.task is task:
            robot.last_status = status
        log.info("robot %r task %r: %s %s", robot.id, task.task_id, convert.state_name(state), message)
        self._send(robot, status)

    def _end(self, robot: Robot, task: pb.Task, state: int, message: str) -> None:
        self._status(robot, task, state, message, progress=1.0, final=True)
        if self.recorder is not None:
            self.recorder.task_ended(robot.id, task)
        robot.ended.append(task.task_id)
        self.metrics.outcomes.labels(convert.state_name(state)).inc()

    def _cancel(self, robot: Robot, reason: str) -> None:
        if robot.busy and robot.task is not None:
            robot.worker.cancel()
            self._end(robot, robot.task, pb.STATE_CANCELLED, reason)

    # -- one task --------------------------------------------------------------------------------------
    async def _run(self, robot: Robot, task: pb.Task) -> None:
        """The task's loop: a plan for the latest frame, then one per frame after it, until done or given up."""
        s = self.settings
        goal: Goal | None = None
        track: Track | None = None
        answered = 0  # frames up to this number were sent before the last plan
        iteration = 0
        waiting = "waiting for a frame" if robot.frame is None else "starting on the latest frame"
        if self.recorder is not None:
            self.recorder.task_started(robot.id, task)
        self._status(robot, task, pb.STATE_ACCEPTED, waiting)
        try:
            while True:
                number, frame = await robot.frame_after(answered)
                http_frame = await self._read_frame(robot, task, frame)
                if http_frame is None:
                    answered = number
                    continue
                body = convert.rearrange_request(task, http_frame, goal=goal, steps=s.steps,
                                                 goal_attempts=s.goal_attempts, track=track,
                                                 moved=convert.executed_moves(frame, iteration - 1, track))
                resp = await self._call(robot, task, body.model_dump_json(exclude_none=True), iteration, frame)
                plan = convert.plan_from_response(resp, task_id=task.task_id, robot_id=robot.id, frame=frame,
                                                  iteration=iteration, last=iteration >= s.max_iterations)
                answered = robot.frame_no
                self._publish_plan(robot, task, frame, plan, resp)
                goal, track = resp.goal, resp.track
                if self._ended(robot, task, resp, iteration):
                    return
                if s.settle_s > 0:  # frames of the robot still acting on the plan are not re-observed
                    await asyncio.sleep(s.settle_s)
                    answered = robot.frame_no
                iteration += 1
        except TaskFailed as exc:
            self._end(robot, task, pb.STATE_ERROR, str(exc))
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # a bug must end this task, not the bridge
            log.exception("robot %r task %r failed", robot.id, task.task_id)
            self._end(robot, task, pb.STATE_ERROR, f"bridge error: {type(exc).__name__}: {exc}")

    async def _read_frame(self, robot: Robot, task: pb.Task, frame: pb.RGBDFrame) -> Frame | None:
        """The frame as the orchestrator takes it (decoded off the loop), or None when it is malformed: the
        robot is told, and the task waits for the next frame."""
        try:
            http_frame = await asyncio.to_thread(frames.frame_to_http, frame)
        except InputError as exc:
            self.metrics.malformed.labels(self._label(robot.id), "rgbd").inc()
            self._status(robot, task, pb.STATE_ERROR, f"malformed rgbd message: {exc}; "
                         "waiting for the next frame", final=False)
            return None
        if self.recorder is not None:
            self.recorder.frame_used(robot.id, task, frame)
        return http_frame

    def _publish_plan(self, robot: Robot, task: pb.Task, frame: pb.RGBDFrame, plan: pb.Plan,
                      resp: RearrangeResponse) -> None:
        data = plan.SerializeToString()
        self._publish(robot.id, "plan", data)
        if self.recorder is not None:
            self.recorder.planned(robot.id, task, frame, plan, resp)
        # Zenoh keeps nothing: a plan put while the robot (or our link) is away is lost, so it is sent
        # again when the robot's token is back. Only then: a robot that got it would execute it twice.
        reachable = self.link_up_since is not None and robot.present is not False
        robot.unsent_plan = None if reachable else data
        self.metrics.plans.labels(self._label(robot.id)).inc()

    def _ended(self, robot: Robot, task: pb.Task, resp: RearrangeResponse, iteration: int) -> bool:
        """Whether plan `iteration` ends the task (every object at its goal, or no re-observation left); the
        robot is told either way."""
        s = self.settings
        moves = sum(1 for o in resp.objects if not o.within_tolerance)
        summary = f"plan {iteration}: {moves} to move, {len(resp.objects) - moves} in place, " \
                  f"{len(resp.unmatched)} unmatched"
        if resp.done:
            self._end(robot, task, pb.STATE_DONE, f"{summary}; every object is at its goal")
            return True
        if iteration >= s.max_iterations:
            self._end(robot, task, pb.STATE_INCOMPLETE, f"{summary}; gave up after {s.max_iterations} re-observations")
            return True
        self._status(robot, task, pb.STATE_PLANNED, f"{summary}; waiting for a new frame",
                     progress=(iteration + 1) / (s.max_iterations + 1))
        return False

    # -- one orchestrator answer -----------------------------------------------------------------------
    async def _call(self, robot: Robot, task: pb.Task, body: str, iteration: int,
                    frame: pb.RGBDFrame) -> RearrangeResponse:
        """One orchestrator answer for this body: outages wait and retry, refusals raise TaskFailed."""
        s = self.settings
        url = s.orchestrator_url.rstrip("/") + "/v1/rearrange"
        delay = s.retry_initial_s
        give_up = time.monotonic() + s.retry_budget_s
        holder = (robot.id, task.task_id)  # a replaced task's worker may still be letting go of its slot
        while True:
            await self._take_slot(robot, task, holder)
            try:
                self._announce(robot, task, iteration, frame)
                resp, why, reason = await self._post(url, body)
                if resp is not None:
                    return resp
            finally:
                self.slots.release(holder)
            self.metrics.orchestrator_errors.labels(reason).inc()
            if time.monotonic() + delay > give_up:
                raise TaskFailed(f"orchestrator unavailable for {s.retry_budget_s:g} s (PACA_RETRY_BUDGET_S), "
                                 f"last: {why}; giving up")
            self._status(robot, task, pb.STATE_ERROR,
                         f"orchestrator unavailable: {why} (next try in {delay:.1f} s), retrying", final=False)
            await asyncio.sleep(delay)
            delay = min(delay * 2, s.retry_max_s)

    async def _take_slot(self, robot: Robot, task: pb.Task, holder: tuple[str, str]) -> None:
        """Wait for an orchestrator slot (FairSlots), telling the robot when others are ahead of it."""
        if len(self.slots.active) >= self.slots.limit:
            self._status(robot, task, pb.STATE_ACCEPTED,
                         f"waiting for an orchestrator slot ({len(self.slots.waiting)} robots ahead)")
        self.metrics.waiting.inc()
        try:
            await self.slots.acquire(holder)
        finally:
            self.metrics.waiting.dec()

    def _announce(self, robot: Robot, task: pb.Task, iteration: int, frame: pb.RGBDFrame) -> None:
        s = self.settings
        if iteration == 0:
            self._status(robot, task, pb.STATE_PLANNING, f"imagining the goal and reading frame {frame.sequence}")
        else:
            self._status(robot, task, pb.STATE_OBSERVING, f"re-observing frame {frame.sequence} against "
                         f"the kept goal (iteration {iteration})", progress=iteration / (s.max_iterations + 1))

    async def _post(self, url: str, body: str) -> tuple[RearrangeResponse | None, str, str]:
        """One POST: the orchestrator's plan, or (None, why, reason) for an outage worth retrying (no answer,
        429, 502, 503, 504); any other refusal, or an unreadable plan, raises TaskFailed."""
        self.metrics.inflight.inc()
        t0 = time.perf_counter()
        try:
            try:
                r = await self.http.post(url, content=body, headers=self._headers, timeout=self._timeout)
            except httpx.TransportError as exc:
                return None, f"{type(exc).__name__}: {exc or 'no answer'}", type(exc).__name__
            self.metrics.call_seconds.observe(time.perf_counter() - t0)
            if r.status_code == 200:
                try:
                    return RearrangeResponse.model_validate_json(r.content), "", ""
                except ValidationError as exc:
                    self.metrics.orchestrator_errors.labels("bad_response").inc()
                    raise TaskFailed(f"orchestrator answered an unreadable plan: {exc}") from exc
            said = describe_detail(response_detail(r))
            if r.status_code not in (429, 502, 503, 504):
                self.metrics.orchestrator_errors.labels(f"http_{r.status_code}").inc()
                raise TaskFailed(f"orchestrator refused the task (HTTP {r.status_code}): {said}")
            return None, f"HTTP {r.status_code}: {said}", f"http_{r.status_code}"
        finally:
            self.metrics.inflight.dec()


def _task_id_of(payload: bytes) -> str:
    """The task id of a Task that parsed but was refused, so its error names it; '' if it did not parse or the id
    breaks the id rule (a refusal does not echo a hostile id into a status)."""
    if len(payload) > convert.MAX_TASK_BYTES:
        return ""
    try:
        task_id = pb.Task.FromString(bytes(payload)).task_id
    except Exception:
        return ""
    return task_id if convert.valid_id(task_id, convert.MAX_TASK_ID) else ""
