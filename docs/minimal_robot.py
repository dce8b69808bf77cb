"""A minimal PACA robot client: frames and one task out, plans and statuses in, over zenoh.

    python docs/minimal_robot.py [ENDPOINT] [ROBOT_ID] [PROMPT] [TIMEOUT_S]
    defaults:                    tcp/127.0.0.1:7447  r1  "apple, orange, plate"  300

It renders one synthetic table, declares its liveliness token, subscribes to its plan and status keys,
publishes frames at about 2 Hz and one task, and prints every plan and status. It does not execute
plans: a real robot moves the objects, then keeps sending frames that show the result. Exit status 0
when a final status arrives, 1 on timeout or when no router answers.
"""

from __future__ import annotations

import sys
import threading
import time

import zenoh

from paca.scenes.world import world_scene
from proto import convert
from proto import paca_pb2 as pb
from proto.session import zenoh_config

FRAME_PERIOD_S = 0.5  # about 2 Hz
TASK_RESEND_S = 2.0  # zenoh keeps nothing for late subscribers: resend the same task until a status names it


def xyz(v: pb.Vector3) -> str:
    return f"({v.x:.3f}, {v.y:.3f}, {v.z:.3f})"


def main(argv: list[str]) -> int:
    endpoint = argv[1] if len(argv) > 1 else "tcp/127.0.0.1:7447"
    robot_id = argv[2] if len(argv) > 2 else "r1"
    prompt = argv[3] if len(argv) > 3 else "apple, orange, plate"
    timeout_s = float(argv[4]) if len(argv) > 4 else 300.0
    scene = world_scene(["apple", "orange", "plate"], "3dof", 3)  # 64x64 RGB, depth and intrinsics
    task = convert.make_task(prompt)  # 3-DoF; the robot chooses the task id (here a random one)
    answered, ended = threading.Event(), threading.Event()

    def on_plan(sample: zenoh.Sample) -> None:
        plan = pb.Plan.FromString(sample.payload.to_bytes())
        if plan.task_id != task.task_id:
            return
        print(f"plan {plan.iteration} for frame {plan.frame_sequence}: done={plan.done}, "
              f"{len(plan.unmatched)} unmatched")
        for o in plan.objects:
            print(f"  {o.word}#{o.instance}: pick {xyz(o.pick.position)} place {xyz(o.place.position)} [{o.units}] "
                  f"within_tolerance={o.within_tolerance}")

    def on_status(sample: zenoh.Sample) -> None:
        status = pb.Status.FromString(sample.payload.to_bytes())
        print(f"status {convert.state_name(status.state)} [{status.task_id or '-'}]: {status.message} "
              f"(final={status.final})")
        if status.task_id == task.task_id:
            answered.set()
        if status.final and status.task_id in (task.task_id, ""):  # "": a refusal that names no task
            ended.set()

    try:
        session = zenoh.open(zenoh_config("client", endpoint))
    except zenoh.ZError as exc:
        print(f"no zenoh router at {endpoint}: {exc}", file=sys.stderr)
        return 1
    with (
        session,
        session.liveliness().declare_token(convert.robot_key(robot_id, "alive")),
        session.declare_subscriber(convert.robot_key(robot_id, "plan"), on_plan),
        session.declare_subscriber(convert.robot_key(robot_id, "status"), on_status),
    ):
        deadline, sequence, task_sent = time.monotonic() + timeout_s, 0, float("-inf")
        while not ended.is_set() and time.monotonic() < deadline:
            sequence += 1
            frame = convert.frame_from_scene(scene, robot_id, sequence)
            session.put(convert.robot_key(robot_id, "rgbd"), frame.SerializeToString())
            if not answered.is_set() and time.monotonic() - task_sent >= TASK_RESEND_S:
                session.put(convert.robot_key(robot_id, "task"), task.SerializeToString())
                task_sent = time.monotonic()
            ended.wait(FRAME_PERIOD_S)
    return 0 if ended.is_set() else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
