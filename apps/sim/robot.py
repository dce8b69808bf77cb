"""A simulated robot: what a real one does on the wire, with a `Body` as its camera and its arm.

It holds its liveliness token, streams RGBDFrames of its table at `rate_hz` while it stands at its
observation pose, sends one Task (again if no status answers it, since zenoh keeps nothing for late
subscribers), and hands each Plan it receives to its body, which executes the moves; the next frames
show the result and say what it moved (`RGBDFrame.executed`). The body is the toy world's table moved
by the plans' transforms (`apps/sim/teleport.py`, the default) or an xArm 6 in pybullet that carries
the objects (`apps/sim/physics/`). A client tool, not the library: the only robot code that speaks zenoh.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from apps.sim.body import Body
from apps.sim.teleport import POLICIES, TeleportBody
from paca.scenes import Scene, objects_in_place
from paca.scenes.world import SIZE, world_prompt, world_scene
from paca.words import split_objects
from proto import convert
from proto import paca_pb2 as pb
from proto.session import zenoh_config

log = logging.getLogger("paca.sim")


@dataclass
class SimResult:
    robot_id: str
    task_id: str
    final_state: str | None  # DONE, INCOMPLETE, ERROR, CANCELLED; None when the timeout came first
    done: bool  # a plan said every object is at its goal
    plans: list[pb.Plan] = field(default_factory=list)
    statuses: list[pb.Status] = field(default_factory=list)
    moves: int = 0  # object moves executed
    repeated_plans: int = 0  # plans of its task received again (after a link break), not executed again
    frames: int = 0  # frames sent
    elapsed_s: float = 0.0
    judged: Scene | None = None  # the table as the latest plan saw it, before that plan was executed
    judgements: list[Scene | None] = field(default_factory=list)  # the table each plan saw (None: another task's)

    def objects_in_place(self, plan: int = -1) -> list[bool]:
        """Per object of the table a plan (default the latest) judged: is it within tolerance of its goal?"""
        if not self.plans or self.judgements[plan] is None:
            return []
        entries = [(o.word, np.array([o.pick.position.x, o.pick.position.y, o.pick.position.z]), o.within_tolerance)
                   for o in self.plans[plan].objects]
        return objects_in_place(self.judgements[plan], entries)

    @property
    def finished(self) -> bool:
        """The task ran to its end: every object in place, or the bridge's re-observation limit."""
        return self.final_state in ("DONE", "INCOMPLETE")

    @property
    def states(self) -> list[str]:
        return [convert.state_name(s.state) for s in self.statuses]


def sim_config(connect: str, retry_ms: int = 250, identity: str | Path | None = None) -> zenoh.Config:
    """A client of the router(s) in `connect` (comma-separated); `identity`: the robot's folder from `paca certs`."""
    return zenoh_config("client", connect, retry_ms=retry_ms, identity=identity)


DEFAULT_OBJECTS = ["apple", "orange", "plate"]


def default_scene(prompt: str | None, mode: str, seed: int, size: int,
                  frame: tuple[int, int] | None = None) -> Scene:
    """A messy table of the toy world: what the `toy` model was trained to see (`frame`: a real camera's frame)."""
    return world_scene(split_objects(prompt) if prompt else DEFAULT_OBJECTS, mode, seed, size, frame=frame)


class SimRobot:
    def __init__(self, robot_id: str, scene: Scene | None = None, connect: str = "tcp/127.0.0.1:7447",
                 prompt: str | None = None, mode: str = "3dof", seed: int = 0, rate_hz: float = 2.0, *,
                 objects: list[str] | None = None, size: int = SIZE, frame: tuple[int, int] | None = None,
                 task_id: str | None = None,
                 depth_encoding: str = "png", task_resend_s: float = 2.0, identity: str | Path | None = None,
                 policy: str = "named", report: bool = True, body: Body | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        convert.check_robot_id(robot_id)
        if rate_hz < 0:
            raise ValueError(f"rate_hz must be >= 0 (0: send no frames), got {rate_hz!r}")
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
        self.report = report  # say in later frames what it moved of each plan
        self._executed: pb.Executed | None = None
        self.robot_id = robot_id
        if body is None:
            body = TeleportBody(scene if scene is not None else default_scene(prompt, mode, seed, size, frame), policy)
        self.body = body
        self.connect = connect
        self.identity = identity
        # The prompt lists the objects; a 3-DoF task also asks for the top-down view, as the paper's prompts do.
        words = list(dict.fromkeys(objects or (split_objects(prompt) if prompt else body.judged().words)))
        self.task = convert.make_task(world_prompt(words, mode), objects=words, mode=mode, seed=seed,
                                      task_id=task_id or f"{robot_id}-task")
        self.rate_hz = rate_hz
        self.depth_encoding = depth_encoding
        self.task_resend_s = task_resend_s
        self.on_event = on_event or (lambda line: log.info("%s", line))
        self.result = SimResult(robot_id, self.task.task_id, None, False)
        self.session: zenoh.Session | None = None
        self._token = None
        self._subs: list = []
        self._plans: queue.Queue[pb.Plan] = queue.Queue()
        self._ended = threading.Event()
        self._stop = threading.Event()
        self._answered = threading.Event()  # some status of our task arrived
        self._lock = threading.Lock()  # the result
        self._arm = threading.Lock()  # plans in and frames out, so no frame predates a plan it has received
        self._thread: threading.Thread | None = None
        self._sequence = 0
        self._t0 = 0.0
        self._seen: set[tuple[str, int]] = set()  # (task, iteration) of the plans received
        self._pending = 0  # plan callbacks under way

    # -- lifecycle -------------------------------------------------------------------------------------
    def start(self, open_timeout_s: float = 30.0) -> SimRobot:
        """Open the session (waiting for the router up to `open_timeout_s`), declare the token, start sending."""
        self._t0 = time.monotonic()
        deadline = time.monotonic() + open_timeout_s
        while True:
            try:
                self.session = zenoh.open(sim_config(self.connect, identity=self.identity))
                break
            except zenoh.ZError as exc:
                if time.monotonic() > deadline:
                    raise ConnectionError(f"no zenoh router at {self.connect}: {exc}") from exc
                time.sleep(0.25)
        s = self.session
        self._subs = [s.declare_subscriber(convert.robot_key(self.robot_id, "plan"), self._on_plan),
                      s.declare_subscriber(convert.robot_key(self.robot_id, "status"), self._on_status)]
        self._token = s.liveliness().declare_token(convert.robot_key(self.robot_id, "alive"))
        self._thread = threading.Thread(target=self._loop, name=f"sim-robot-{self.robot_id}", daemon=True)
        self._thread.start()
        return self

    def wait(self, timeout_s: float) -> SimResult:
        self._ended.wait(timeout_s)
        deadline = time.monotonic() + 10.0  # a plan that came before the final status is in the result
        while time.monotonic() < deadline:
            with self._lock:
                if not self._pending:
                    break
            time.sleep(0.02)
        with self._lock:
            self.result.elapsed_s = time.monotonic() - self._t0
            return self.result

    def run(self, timeout_s: float = 120.0) -> SimResult:
        """Start, wait for the task's end (or the timeout), stop; the result says what happened."""
        self.start()
        try:
            return self.wait(timeout_s)
        finally:
            self.stop()

    def leave(self) -> None:
        """Withdraw the liveliness token (the robot is gone as far as the bridge knows); keep listening."""
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.leave()
        for sub in self._subs:
            sub.undeclare()
        self._subs = []
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> SimRobot:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- zenoh callbacks -------------------------------------------------------------------------------
    def _on_plan(self, sample: zenoh.Sample) -> None:
        try:
            plan = pb.Plan.FromString(sample.payload.to_bytes())
        except Exception as exc:
            self.on_event(f"{self.robot_id}: unreadable plan ({exc})")
            return
        ours = plan.task_id == self.task.task_id
        with self._lock:
            again = ours and (plan.task_id, plan.iteration) in self._seen
            if again:
                self.result.repeated_plans += 1
            self._seen.add((plan.task_id, plan.iteration))
            self._pending += 1  # wait() answers only once the plan is in the result
        if again:  # sent again after a link break that it did survive: executed once only
            with self._lock:
                self._pending -= 1
            self.on_event(f"{self.robot_id}: plan {plan.iteration} again, ignored")
            return
        moves = sum(1 for o in plan.objects if not o.within_tolerance)
        self.on_event(f"{self.robot_id}: plan {plan.iteration} for frame {plan.frame_sequence}: "
                      f"{len(plan.objects)} objects ({moves} to move), {len(plan.unmatched)} unmatched"
                      f"{', done' if plan.done else ''}")
        try:
            if ours:
                with self._arm:  # a frame sent after this line shows the plan executed
                    judged = self.body.judged()  # plans are executed in order: the table it saw
                    with self._lock:  # each plan beside the table it judged
                        self.result.plans.append(plan)
                        self.result.judgements.append(judged)
                        self.result.judged = judged
                    self._plans.put(plan)
            else:
                with self._lock:
                    self.result.plans.append(plan)
                    self.result.judgements.append(None)
        finally:
            with self._lock:
                self._pending -= 1
        if ours and plan.done:
            with self._lock:
                self.result.done = True
                self.result.final_state = "DONE"
            self._ended.set()

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            status = pb.Status.FromString(sample.payload.to_bytes())
        except Exception as exc:
            self.on_event(f"{self.robot_id}: unreadable status ({exc})")
            return
        with self._lock:
            self.result.statuses.append(status)
        self.on_event(f"{self.robot_id}: {convert.state_name(status.state)} {status.message}")
        if status.task_id != self.task.task_id:
            return
        self._answered.set()
        if status.final:
            with self._lock:
                if self.result.final_state is None:
                    self.result.final_state = convert.state_name(status.state)
                self.result.done = self.result.done or status.state == pb.STATE_DONE
            self._ended.set()

    # -- the robot's own thread: camera, task, arm -----------------------------------------------------
    def _loop(self) -> None:
        period = 1.0 / self.rate_hz if self.rate_hz > 0 else None
        next_frame = time.monotonic()
        task_sent_at: float | None = None
        while not self._stop.is_set():
            with self._arm:
                while True:
                    try:
                        self._execute(self._plans.get_nowait())
                    except queue.Empty:
                        break
                now = time.monotonic()
                if period is not None and now >= next_frame:
                    self._send_frame()
                    next_frame = max(next_frame + period, now)
            first_frame_out = period is None or self._sequence > 0
            resend = task_sent_at is not None and not self._answered.is_set() and \
                now - task_sent_at > self.task_resend_s
            if first_frame_out and (task_sent_at is None or resend) and not self._ended.is_set():
                self._put("task", self.task.SerializeToString())
                self.on_event(f"{self.robot_id}: task {self.task.task_id} sent: {self.task.prompt!r}")
                task_sent_at = now
            self._stop.wait(min(period or 0.05, 0.05))

    def _put(self, channel: str, data: bytes) -> None:
        session = self.session
        if session is not None:
            try:
                session.put(convert.robot_key(self.robot_id, channel), data)
            except zenoh.ZError as exc:
                self.on_event(f"{self.robot_id}: {channel} not sent ({exc})")

    def _send_frame(self) -> None:
        self._sequence += 1
        look = self.body.observe(self._sequence)
        frame = convert.make_frame(look.rgb, look.depth, look.camera.intrinsics, robot_id=self.robot_id,
                                   sequence=self._sequence, depth_encoding=self.depth_encoding,
                                   camera_to_base=look.camera_to_base)
        if self.report and self._executed is not None:
            frame.executed.CopyFrom(self._executed)
        self._put("rgbd", frame.SerializeToString())
        with self._lock:
            self.result.frames += 1

    def _execute(self, plan: pb.Plan) -> None:
        """The body moves what the plan says; later frames report the entries it moved."""
        said = self.body.execute(plan, lambda line: self.on_event(f"{self.robot_id}: {line}"))
        with self._lock:
            self.result.moves += len(said)
        if plan.task_id == self.task.task_id:  # what its next frames say (frames go out after this returns)
            self._executed = convert.executed(plan.iteration, said)
