"""`paca replay FILE.mcap --robot ID`: a recorded task played back to a bridge, and its plans compared.

A recording (`PACA_RECORD_DIR`) holds the task and every frame a plan was made from, as the robot sent
them (`/{robot}/task`, `/{robot}/rgbd`). Played back as robot ID, frame k is sent (again at `rate_hz`,
since zenoh keeps nothing) until plan k answers it, then frame k+1, until the task's final status. With
the same model, seed and steps the plans should be the recorded ones: `--check` says where they are not,
so a real robot's session becomes a regression test.
"""

from __future__ import annotations

import argparse
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from mcap.exceptions import McapError
from mcap.reader import make_reader

from proto import convert
from proto import paca_pb2 as pb
from proto.session import zenoh_config

LAST_PLAN_WAIT_S = 5.0  # a final status that came before its plan waits this long for it


@dataclass
class Recording:
    robot_id: str
    task: pb.Task
    frames: list[pb.RGBDFrame]
    plans: list[pb.Plan]
    statuses: list[pb.Status]


def read_recording(path: str | Path, robot_id: str | None = None) -> Recording:
    """The task, frames, plans and statuses of a bridge's recording (of `robot_id`, if it holds several)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        topics = [c.topic for c in reader.get_summary().channels.values()]
        robots = sorted({t.split("/")[1] for t in topics if t.endswith("/task") and t.count("/") == 2})
        if robot_id is None and len(robots) != 1:
            raise ValueError(f"{path}: holds the tasks of {robots or 'no robot'}; name one")
        rid = robot_id or robots[0]
        if rid not in robots:
            raise ValueError(f"{path}: holds no task of robot {rid!r} (it has {robots})")
        kinds = {f"/{rid}/task": pb.Task, f"/{rid}/rgbd": pb.RGBDFrame, f"/{rid}/plan": pb.Plan,
                 f"/{rid}/status": pb.Status}
        found: dict[str, list] = {t: [] for t in kinds}
        for _, channel, message in reader.iter_messages(topics=list(kinds), log_time_order=True):
            found[channel.topic].append(kinds[channel.topic].FromString(message.data))
    if not found[f"/{rid}/task"]:
        raise ValueError(f"{path}: no task message of robot {rid!r}")
    return Recording(rid, found[f"/{rid}/task"][0], found[f"/{rid}/rgbd"], found[f"/{rid}/plan"],
                     found[f"/{rid}/status"])


@dataclass
class Replay:
    task_id: str
    plans: list[pb.Plan] = field(default_factory=list)
    statuses: list[pb.Status] = field(default_factory=list)

    @property
    def final(self) -> pb.Status | None:
        return next((s for s in self.statuses if s.final), None)


def replay(recording: Recording, connect: str, robot_id: str, *, task_id: str | None = None, rate_hz: float = 2.0,
           timeout_s: float = 600.0, identity: str | None = None) -> Replay:
    """Play `recording` back as robot `robot_id` and collect what the bridge answers."""
    out = Replay(task_id or f"replay-{uuid.uuid4().hex[:8]}")
    task = pb.Task()
    task.CopyFrom(recording.task)
    task.task_id = out.task_id
    changed = threading.Condition()

    def collect(kind: type, into: list):
        def callback(sample: zenoh.Sample) -> None:
            message = kind.FromString(sample.payload.to_bytes())
            if message.task_id == out.task_id:
                with changed:
                    into.append(message)
                    changed.notify_all()

        return callback

    session = zenoh.open(zenoh_config("client", connect, identity=identity))
    try:
        subs = [session.declare_subscriber(convert.robot_key(robot_id, "plan"), collect(pb.Plan, out.plans)),
                session.declare_subscriber(convert.robot_key(robot_id, "status"), collect(pb.Status, out.statuses))]
        token = session.liveliness().declare_token(convert.robot_key(robot_id, "alive"))
        deadline = time.monotonic() + timeout_s
        sequence = 0
        for k, recorded in enumerate([*recording.frames, None]):
            while time.monotonic() < deadline:
                with changed:
                    if out.final is not None or len(out.plans) > k:
                        break
                if not out.statuses:  # the task, until the bridge answers it
                    session.put(convert.robot_key(robot_id, "task"), task.SerializeToString())
                if recorded is not None:
                    frame = pb.RGBDFrame()
                    frame.CopyFrom(recorded)
                    sequence += 1
                    frame.robot_id, frame.sequence = robot_id, sequence
                    session.put(convert.robot_key(robot_id, "rgbd"), frame.SerializeToString())
                with changed:
                    changed.wait(1.0 / rate_hz)
            if out.final is not None:
                break
        # The bridge puts the last plan and the final status on two keys, which may arrive in either order: a
        # final status first waits a moment for the plan it ends (`last`), if the task ended with one.
        with changed:
            changed.wait_for(lambda: any(p.last for p in out.plans), timeout=min(LAST_PLAN_WAIT_S,
                                                                                max(deadline - time.monotonic(), 0)))
        token.undeclare()
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    return out


def differences(recorded: list[pb.Plan], replayed: list[pb.Plan], tolerance_m: float = 0.005,
                tolerance_px: float = 2.0) -> list[str]:
    """Where the replayed plans differ from the recorded ones: counts, objects, poses, in-place flags, reasons."""
    out = []
    if len(recorded) != len(replayed):
        out.append(f"{len(replayed)} plans, the recording has {len(recorded)}")
    for a, b in zip(recorded, replayed, strict=False):
        where = f"plan {a.iteration}"
        if a.done != b.done:
            out.append(f"{where}: done {b.done}, recorded {a.done}")
        objs_a = {(o.word, o.instance): o for o in a.objects}
        objs_b = {(o.word, o.instance): o for o in b.objects}
        if set(objs_a) != set(objs_b):
            out.append(f"{where}: objects {sorted(objs_b)}, recorded {sorted(objs_a)}")
        for key in sorted(set(objs_a) & set(objs_b)):
            oa, ob = objs_a[key], objs_b[key]
            tol = tolerance_m if oa.units == "m" else tolerance_px
            for side in ("pick", "place"):
                pa, pb_ = getattr(oa, side).position, getattr(ob, side).position
                gap = max(abs(pa.x - pb_.x), abs(pa.y - pb_.y), abs(pa.z - pb_.z))
                if gap > tol:
                    out.append(f"{where}: {key[0]}#{key[1]} {side} {gap:.4g} {oa.units} from the recorded one")
            if oa.within_tolerance != ob.within_tolerance:
                out.append(f"{where}: {key[0]}#{key[1]} within_tolerance {ob.within_tolerance}, recorded "
                           f"{oa.within_tolerance}")
        reasons_a = sorted((u.word, u.reason) for u in a.unmatched)
        reasons_b = sorted((u.word, u.reason) for u in b.unmatched)
        if reasons_a != reasons_b:
            out.append(f"{where}: unmatched {reasons_b}, recorded {reasons_a}")
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="a recording of the bridge (PACA_RECORD_DIR/{robot}/{task}.mcap)")
    parser.add_argument("--robot", required=True, help="the robot id to play it back as")
    parser.add_argument("--recorded-robot", default=None, help="whose task to play, if the file holds several")
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="zenoh router endpoint(s), comma-separated")
    parser.add_argument("--identity", default=None, metavar="DIR", help="the robot's folder from `paca certs`")
    parser.add_argument("--task-id", default=None, help="default: replay-<random>")
    parser.add_argument("--check", action="store_true", help="exit 1 when the plans differ from the recorded ones")
    parser.add_argument("--tolerance-m", type=float, default=0.005, help="pick/place gap allowed by --check (m)")
    parser.add_argument("--timeout", type=float, default=600.0)


def run_replay(args: argparse.Namespace) -> int:
    try:
        recording = read_recording(args.file, args.recorded_robot)
    except (OSError, ValueError, McapError) as exc:
        print(f"paca replay: {args.file}: {exc}")
        return 2
    print(f"{args.file}: robot {recording.robot_id}, task {recording.task.task_id} ({recording.task.prompt!r}), "
          f"{len(recording.frames)} frames, {len(recording.plans)} plans; playing as {args.robot} via {args.connect}",
          flush=True)
    result = replay(recording, args.connect, args.robot, task_id=args.task_id, timeout_s=args.timeout,
                    identity=args.identity)
    for plan in result.plans:
        moves = sum(1 for o in plan.objects if not o.within_tolerance)
        print(f"plan {plan.iteration}: {moves} to move, {len(plan.objects) - moves} in place, "
              f"{len(plan.unmatched)} unmatched{' (done)' if plan.done else ''}", flush=True)
    final = result.final
    recorded_final = next((s for s in recording.statuses if s.final), None)
    print(f"final: {convert.state_name(final.state) if final else 'none within the timeout'}"
          + (f" (recorded: {convert.state_name(recorded_final.state)})" if recorded_final else ""), flush=True)
    if final is None:
        return 1
    if args.check:
        diffs = differences(recording.plans, result.plans, args.tolerance_m)
        if recorded_final is not None and recorded_final.state != final.state:
            diffs.append(f"final state {convert.state_name(final.state)}, recorded "
                         f"{convert.state_name(recorded_final.state)}")
        for line in diffs:
            print(f"differs: {line}", flush=True)
        print("plans match the recording" if not diffs else f"{len(diffs)} differences", flush=True)
        return 1 if diffs else 0
    return 0
