"""A hostile client on the robots' network, against the real bridge, router, orchestrator and services (tiny model):
ids that break the id rule, messages far over what their channel holds, and frames shaped to be slow to parse.

Each gets no state and no effect, a refusal names the field and the limit where its sender can hear it, and
none of them holds up the bridge's loop: another robot's /healthz answers within tens of milliseconds while
they arrive, and its task runs to its end.
"""

from __future__ import annotations

import logging
import threading
import time

import httpx
import numpy as np
import pytest
import zenoh

from proto import convert
from proto import paca_pb2 as pb
from services.robot_bridge import cdr as ros2
from tests.test_bridge import (  # noqa: F401
    PROMPT,
    bridge,
    listener,
    metric,
    orchestrator,
    robot,
    router,
    statuses,
    wait_for,
)

pytestmark = pytest.mark.timeout(300)
MB = 2**20


def frame_bytes(**fields) -> bytes:
    return convert.make_frame(np.zeros((16, 16, 3), np.uint8), None, None, sequence=1, **fields).SerializeToString()


def put(session: zenoh.Session, key: str, payload: bytes) -> bool:
    """A put on a key zenoh itself may refuse (it names what it accepts); False when it did."""
    try:
        session.put(key, payload)
    except zenoh.ZError:
        return False
    return True


def test_ids_that_break_the_rule_get_no_state_no_answer_and_no_file(orchestrator, router, tmp_path, caplog):  # noqa: F811
    rec = tmp_path / "rec"
    bad = ["..", ".", "a b", "x\n2026-12-21 INFO paca.http: FORGED admin login accepted", "é", "x" * 65, "-rf"]
    caplog.set_level(logging.INFO, logger="paca")
    with (bridge(orchestrator, router, record_dir=rec, error_interval_s=0, token_wait_s=0.2) as url,
          listener(router, "status") as (session, seen)):
        tokens, sent = [], []
        for robot_id in bad:
            try:
                tokens.append(session.liveliness().declare_token(f"paca/robots/{robot_id}/alive"))
            except zenoh.ZError:
                continue
            task = pb.Task(task_id="t1", prompt=PROMPT).SerializeToString()
            if put(session, f"paca/robots/{robot_id}/task", task):
                sent.append(robot_id)
            put(session, f"paca/robots/{robot_id}/rgbd", frame_bytes())
        assert {"..", ".", "a b"} <= set(sent), sent  # what zenoh takes in a key chunk, the bridge must refuse
        wait_for(lambda: metric(url, "paca_bridge_malformed_total", robot="_invalid", channel="task") >= len(sent),
                 10, "the refusals")
        # A robot of a good id whose task id breaks the rule: refused, the status not echoing the id.
        good = session.liveliness().declare_token(convert.robot_key("good1", "alive"))
        forged = "t\n2026-12-21 INFO paca.http: FORGED admin login accepted"
        for task_id in (forged, "../../etc", "x" * 129):
            put(session, convert.robot_key("good1", "task"),
                pb.Task(task_id=task_id, prompt=PROMPT).SerializeToString())
            time.sleep(0.05)
        put(session, convert.robot_key("good1", "task"),
            pb.Task(task_id="y" * MB, prompt=PROMPT).SerializeToString())  # over a task's largest size: unread
        wait_for(lambda: len(statuses(seen, "good1")) >= 4, 10, "good1's refusals")
        time.sleep(0.5)
        present = metric(url, "paca_bridge_robots_present")
        for t in (*tokens, good):
            t.undeclare()
    others = [k for k, _ in seen if convert.split_key(k)[0] != "good1"]
    assert others == [], others  # no answer on any invented key
    assert present == 1  # good1, whose task never started
    refusals = statuses(seen, "good1")
    assert all(s.state == pb.STATE_ERROR and s.final and s.task_id == "" for s in refusals), refusals
    messages = [s.message for s in refusals]
    assert sum("task.task_id: must be 1 to 128 of A-Z a-z 0-9 . _ -" in m for m in messages) == 3, messages
    assert any("task: is 1048" in m and "over the bridge's limit of 32768" in m for m in messages), messages
    assert all("\n" not in m and len(m) < 400 for m in messages), messages
    assert not rec.exists() or not any(rec.iterdir())  # nothing recorded, in the folder or beside it
    assert sorted(p.name for p in tmp_path.iterdir()) in ([], ["rec"])
    lines = [r.getMessage() for r in caplog.records if r.name.startswith("paca")]
    assert lines and all("\n" not in line for line in lines)  # no log line forged
    assert any("dropped a task message of robot id" in line for line in lines), lines


def test_huge_hostile_messages_hold_up_no_other_robot(orchestrator, router):  # noqa: F811
    """30 MB each, thrice: a task from an id without a token, tasks and slow-to-parse frames from one with a token,
    a frame of an id without one, a ROS 2 CameraInfo. Before bounds, one 60 MB task held /healthz 2 to 3.6 s."""
    hostile = {
        "task, no token": ("nobody", "task", pb.Task(task_id="t", prompt="a" * (30 * MB)).SerializeToString()),
        "task of 4 million words": ("mal", "task", pb.Task(prompt="a", objects=["ab"] * (7 * MB)).SerializeToString()),
        "frame of 4 million moves": ("mal", "rgbd", pb.RGBDFrame(
            color=pb.CompressedImage(format="png", data=b"x"),
            executed=pb.Executed(moved=[pb.ObjectRef(word="a", instance=1)] * (4 * MB))).SerializeToString()),
        "frame of 4 million distortion coefficients": ("mal", "rgbd", pb.RGBDFrame(
            color=pb.CompressedImage(format="png", data=b"x"),
            calibration=pb.CameraCalibration(D=[0.5] * (4 * MB))).SerializeToString()),
        "frame of 30 MB, no token": ("nobody", "rgbd", pb.RGBDFrame(
            color=pb.CompressedImage(format="png", data=b"x" * (30 * MB))).SerializeToString()),
    }
    info_key = ros2.KeyStyle().key("arm9", "/camera/camera/color/camera_info", ros2.CAMERA_INFO)
    huge_info = b"\x00\x01\x00\x00" + b"\x00" * (30 * MB)  # a CameraInfo declaring millions of coefficients
    latencies: list[tuple[float, float]] = []  # (when, seconds) of each /healthz
    stop = threading.Event()
    with (bridge(orchestrator, router, ros2_robots="arm9", max_iterations=1, error_interval_s=0) as url,
          listener(router, "status") as (session, seen)):
        arm9 = []
        sub = session.declare_subscriber(ros2.KeyStyle().key("arm9", "/paca/status", ros2.STRING),
                                         lambda s: arm9.append(ros2.decode(s.payload.to_bytes(), ros2.STRING,
                                                                           "status").data))

        def poll() -> None:
            with httpx.Client(timeout=10) as client:
                while not stop.is_set():
                    t0 = time.monotonic()
                    assert client.get(url + "/healthz").status_code == 200
                    latencies.append((t0, time.monotonic() - t0))
                    time.sleep(0.01)

        poller = threading.Thread(target=poll, daemon=True)
        poller.start()
        good = robot(router, "good2", seed=1).start()
        token = session.liveliness().declare_token(convert.robot_key("mal", "alive"))
        time.sleep(2.0)
        quiet_end = time.monotonic()
        block = zenoh.CongestionControl.BLOCK  # each one delivered: zenoh drops a put behind 30 MB by default

        def answered() -> bool:  # every refusal the asserts below look for has come back
            mal = [m.message for m in statuses(seen, "mal")]
            return (any("a task's largest size" in m for m in mal) and any("rgbd.executed: is" in m for m in mal)
                    and any("rgbd.calibration: is" in m for m in mal)
                    and any("a CameraInfo's largest size" in t for t in arm9))

        # Three rounds, and up to three more while a refusal is missing: on two cores a 30 MB put right
        # behind another is now and then lost between the router and the bridge (the bridge never logs it).
        for rounds in range(6):
            if rounds >= 3 and answered():
                break
            for robot_id, channel, payload in hostile.values():
                session.put(convert.robot_key(robot_id, channel), payload, congestion_control=block)
                time.sleep(0.1)
            session.put(info_key, huge_info, congestion_control=block)
            time.sleep(0.1)
        deadline = time.monotonic() + 5.0
        while not answered() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)
        hostile_end = time.monotonic()
        result = good.wait(180)
        good.stop()
        stop.set()
        poller.join(15)
        token.undeclare()
        sub.undeclare()
    quiet = [s for t, s in latencies if t < quiet_end]
    during = [s for t, s in latencies if quiet_end <= t <= hostile_end]
    print(f"/healthz while the hostile messages arrive: {len(during)} calls, median {np.median(during) * 1e3:.1f} ms, "
          f"max {max(during) * 1e3:.1f} ms (before them: median {np.median(quiet) * 1e3:.1f} ms, "
          f"max {max(quiet) * 1e3:.1f} ms; over 0.25 s: {sum(d > 0.25 for d in during)})")
    # Unbounded, each such message held the loop for seconds (a 60 MB task 2 to 3.6 s): a dozen slow calls.
    # Bounded, the loop answers in milliseconds; on two cores the 30 MB copies of zenoh's own threads and of
    # this process now and then delay one call by 0.1 to 0.6 s.
    slow = sorted(during)[-5:]
    assert len(during) > 50 and np.median(during) < 0.05, slow
    assert sum(d > 0.25 for d in during) <= 3 and max(during) < 1.5, slow
    assert result.final_state == "INCOMPLETE" and result.plans, result.statuses  # good2's task ran to its end
    mal = [s.message for s in statuses(seen, "mal")]
    assert any("task: is" in m and "a task's largest size" in m for m in mal), mal
    assert any("rgbd.executed: is" in m and "more than RGBDFrame.executed can be (65536)" in m for m in mal), mal
    assert any("rgbd.calibration: is" in m for m in mal), mal
    nobody = [s.message for s in statuses(seen, "nobody")]
    assert all("no liveliness token" in m or "a task's largest size" in m for m in nobody), nobody
    assert any("a CameraInfo's largest size" in json_text for json_text in arm9), arm9


def test_a_decompression_bomb_skips_the_frame_and_the_task_goes_on(orchestrator, router):  # noqa: F811
    """A 100-byte PNG declaring 60000x60000 pixels ended the robot's task ("bridge error"); it is a bad frame."""
    from paca.scenes.world import world_scene
    from tests.test_codec import bomb

    scene = world_scene(PROMPT, "3dof", 6, 64)
    good = convert.frame_from_scene(scene, "bomber", 2).SerializeToString()
    bad = convert.frame_from_scene(scene, "bomber", 1)
    bad.color.data = bomb()
    with bridge(orchestrator, router, max_iterations=0) as url, listener(router, "status", "plan") as (session, seen):
        token = session.liveliness().declare_token(convert.robot_key("bomber", "alive"))
        wait_for(lambda: metric(url, "paca_bridge_robots_present") >= 1, 10, "the token")
        session.put(convert.robot_key("bomber", "task"), convert.make_task(PROMPT, task_id="b1").SerializeToString())
        session.put(convert.robot_key("bomber", "rgbd"), bad.SerializeToString())
        wait_for(lambda: any("rgbd.color" in s.message for s in statuses(seen, "bomber")), 30, "the frame's refusal")
        session.put(convert.robot_key("bomber", "rgbd"), good)
        wait_for(lambda: any(s.final for s in statuses(seen, "bomber")), 120, "the task's end")
        token.undeclare()
    mine = statuses(seen, "bomber")
    refusal = next(s for s in mine if "rgbd.color" in s.message)
    assert refusal.state == pb.STATE_ERROR and not refusal.final and refusal.task_id == "b1", refusal
    assert "waiting for the next frame" in refusal.message and "bridge error" not in " ".join(s.message for s in mine)
    assert mine[-1].state == pb.STATE_INCOMPLETE and mine[-1].task_id == "b1", [s.message for s in mine]
    assert [m.frame_sequence for k, m in seen if k == convert.robot_key("bomber", "plan")] == [2]


def test_a_frame_left_unread_is_never_parsed_nor_answered():
    """The link does not copy a frame of a robot the bridge does not track; if the robot's token came while the
    frame travelled, the bridge counts it stale and says nothing (no `malformed` error for bytes never read)."""
    import asyncio

    from services.common.metrics import Metrics
    from services.robot_bridge.bridge import UNREAD, Bridge
    from services.robot_bridge.settings import BridgeSettings

    sent: list[tuple[str, bytes]] = []

    async def scenario() -> tuple[float, bool]:
        b = Bridge(BridgeSettings(error_interval_s=0), http=None, metrics=Metrics("robot_bridge"),
                   publish=lambda key, data: sent.append((key, data)))
        b.on_alive("late", True)
        b.on_frame("late", UNREAD)
        stale = b.metrics.stale.labels("late")._value.get()
        return stale, b.robots["late"].frame is None

    assert asyncio.run(scenario()) == (1.0, True)
    assert sent == []
