"""The robot bridge with real parts only: an in-process zenoh router, the orchestrator, generator, attention
and matcher on loopback ports (one tiny-model engine), and simulated robots.

The tiny model's attention is noise, so `done` is never expected: tasks end by the re-observation limit
(INCOMPLETE). What is checked is the system: keys, states, isolation, outages, departures, reconnection.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import threading
import time
from contextlib import contextmanager

import httpx
import numpy as np
import pytest
import uvicorn
import zenoh
from PIL import Image
from prometheus_client.parser import text_string_to_metric_families

from apps.sim import SimRobot
from apps.sim.cli import run_sim_robot
from paca.models import ModelSpec
from proto import convert
from proto import paca_pb2 as pb
from proto.session import zenoh_config
from services.attention.app import create_app as attention_app
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.generator.app import create_app as generator_app
from services.generator.settings import GeneratorSettings
from services.matcher.app import create_app as matcher_app
from services.orchestrator.app import create_app as orchestrator_app
from services.orchestrator.settings import OrchestratorSettings
from services.robot_bridge.app import create_app as bridge_app
from services.robot_bridge.settings import BridgeSettings
from services.robot_bridge.slots import FairSlots
from tests.conftest import free_port, live_server
from tests.contract_only import CONTRACT_ONLY, GUARD

SIZE, STEPS = 64, 4
PROMPT = "apple, orange, plate"
pytestmark = pytest.mark.timeout(240)


class Server:
    """A uvicorn server that can be stopped and started again on the same port (an outage)."""

    def __init__(self, make_app) -> None:
        self.make_app = make_app
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.server: uvicorn.Server | None = None
        self.thread: threading.Thread | None = None

    def start(self, timeout: float = 60.0) -> None:
        self.server = uvicorn.Server(uvicorn.Config(self.make_app(), host="127.0.0.1", port=self.port,
                                                    log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            assert time.monotonic() < deadline, "server did not start"
            time.sleep(0.02)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=60)


class Router:
    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session: zenoh.Session | None = None

    def start(self) -> None:
        self.session = zenoh.open(zenoh_config("router", [], [self.endpoint]))

    def stop(self) -> None:
        self.session.close()
        self.session = None


@contextmanager
def orchestrator_server(model: str = "tiny"):
    """The orchestrator and its three services on loopback, one engine behind generator and attention."""
    engine = Engine(ModelSpec(model=model, device="cpu"), queue_size=16)
    gen = generator_app(GeneratorSettings(device="cpu", max_side=512), engine)
    att = attention_app(AttentionSettings(device="cpu", max_side=512), engine)
    try:
        with live_server(gen) as g, live_server(att) as a, live_server(matcher_app()) as m:
            server = Server(lambda: orchestrator_app(OrchestratorSettings(generator_url=g, attention_url=a,
                                                                          matcher_url=m, retries=0)))
            server.start()
            try:
                yield server
            finally:
                server.stop()
    finally:
        engine.shutdown()


@pytest.fixture(scope="module")
def orchestrator():
    with orchestrator_server() as server:
        yield server


@pytest.fixture(scope="module")
def router():
    r = Router()
    r.start()
    yield r
    if r.session is not None:
        r.stop()


@contextmanager
def bridge(orchestrator: Server, router: Router, **overrides):
    values = dict(orchestrator_url=orchestrator.url, zenoh_connect=router.endpoint, steps=STEPS, max_iterations=0,
                  retry_initial_s=0.2, retry_max_s=1.0, ready_poll_s=0.2, liveliness_grace_s=0.5, zenoh_retry_ms=200)
    settings = BridgeSettings(**(values | overrides))
    with live_server(bridge_app(settings), "/readyz", timeout=30) as url:
        yield url


@contextmanager
def listener(router: Router, *channels: str):
    """A plain zenoh client recording (key, message) of every robot on the given channels."""
    session = zenoh.open(zenoh_config("client", [router.endpoint]))
    seen: list[tuple[str, object]] = []
    kinds = {"plan": pb.Plan, "status": pb.Status}

    def record(channel):
        return lambda s: seen.append((str(s.key_expr), kinds[channel].FromString(s.payload.to_bytes())))

    subs = [session.declare_subscriber(convert.all_robots_key(c), record(c)) for c in channels]
    try:
        yield session, seen
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()


def robot(router: Router, robot_id: str, seed: int = 0, rate_hz: float = 4.0) -> SimRobot:
    return SimRobot(robot_id, connect=router.endpoint, prompt=PROMPT, seed=seed, rate_hz=rate_hz, size=SIZE)


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not (out := predicate()):
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)
    return out


def metric(url: str, name: str, **labels) -> float:
    for family in text_string_to_metric_families(httpx.get(url + "/metrics").text):
        for sample in family.samples:
            if sample.name == name and sample.labels == labels:
                return sample.value
    return 0.0


def statuses(seen, robot_id: str) -> list[pb.Status]:
    return [m for k, m in seen if k == convert.robot_key(robot_id, "status")]


def test_fair_slots_take_robots_in_turn_so_a_chatty_one_cannot_starve_others():
    async def turns() -> list[str]:
        slots, order = FairSlots(1), []

        async def robot(name: str, calls: int) -> None:
            for _ in range(calls):
                await slots.acquire(name)
                try:
                    order.append(name)
                    await asyncio.sleep(0.01)
                finally:
                    slots.release(name)

        await asyncio.gather(robot("chatty", 5), robot("a", 2), robot("b", 2))
        assert not slots.active and not slots.waiting
        return order

    async def cancelled_waiter() -> list[str]:
        slots = FairSlots(1)
        await slots.acquire("holder")
        waiter = asyncio.create_task(slots.acquire("leaves"))
        other = asyncio.create_task(slots.acquire("stays"))
        await asyncio.sleep(0.01)
        waiter.cancel()
        await asyncio.gather(waiter, return_exceptions=True)
        slots.release("holder")
        await asyncio.wait_for(other, 1)
        return sorted(slots.active)

    assert asyncio.run(turns()) == ["chatty", "a", "b", "chatty", "a", "b", "chatty", "chatty", "chatty"]
    assert asyncio.run(cancelled_waiter()) == ["stays"]


def test_three_robots_get_their_own_plans_and_a_malformed_one_gets_errors(orchestrator, router):
    # error_interval_s=0: every refusal is answered, so each problem below shows (the flood test limits them)
    with (bridge(orchestrator, router, max_inflight=2, error_interval_s=0) as url,
          listener(router, "plan", "status") as (session, seen)):
        before = metric(url, "paca_bridge_malformed_total", robot="junk", channel="rgbd")
        token = session.liveliness().declare_token(convert.robot_key("junk", "alive"))
        # its token first: frames of an id the bridge does not track yet are dropped unread
        wait_for(lambda: metric(url, "paca_bridge_robots_present") >= 1, 10, "junk's token")
        robots = [robot(router, f"r{i}", seed=i).start() for i in range(3)]
        garbage = [("rgbd", b"\x08\x96\x01 not a frame \xff\xff"), ("task", b"\xff\xfe\xfd"),
                   ("task", pb.Task(task_id="j1", prompt=" ").SerializeToString()),
                   ("rgbd", pb.RGBDFrame(robot_id="junk", sequence=1).SerializeToString())]
        for channel, payload in garbage:
            session.put(convert.robot_key("junk", channel), payload)
            time.sleep(0.05)
        results = [r.wait(120) for r in robots]
        for r in robots:
            r.stop()
        token.undeclare()

        for i, res in enumerate(results):
            assert res.final_state == "INCOMPLETE", (res.robot_id, res.states)  # tiny model: never done
            assert res.plans and all(p.robot_id == f"r{i}" and p.task_id == res.task_id for p in res.plans)
            assert res.plans[0].iteration == 0 and res.plans[0].goal_image.data[:4] == b"\x89PNG"
            assert res.states[0] == "ACCEPTED" and "PLANNING" in res.states
            assert "ERROR" not in res.states, res.statuses  # undisturbed by the junk robot
        plans = [(k, m) for k, m in seen if k.endswith("/plan")]
        assert {m.robot_id for _, m in plans} == {"r0", "r1", "r2"}
        assert all(convert.split_key(k)[0] == m.robot_id for k, m in plans)  # each plan on its robot's key only

        junk = statuses(seen, "junk")
        messages = [s.message for s in junk]
        assert junk and all(s.state == pb.STATE_ERROR for s in junk), messages
        assert any("not an RGBDFrame" in m for m in messages), messages
        assert any("not a Task" in m for m in messages), messages
        assert any("task.prompt" in m for m in messages), messages
        assert any("rgbd.color" in m for m in messages), messages
        assert metric(url, "paca_bridge_malformed_total", robot="junk", channel="rgbd") >= before + 2
        assert metric(url, "paca_bridge_malformed_total", robot="junk", channel="task") >= 2
        assert metric(url, "paca_bridge_plans_total", robot="r1") >= 1
        assert httpx.get(url + "/healthz").status_code == 200


def test_two_bridges_on_one_router_split_the_robots_by_id(orchestrator, router):
    """PACA_ROBOTS: each bridge serves the ids its pattern names; a robot's plans come from one bridge only."""
    with (bridge(orchestrator, router, robots="lab1-$*") as one, bridge(orchestrator, router, robots="lab2-$*") as two,
          listener(router, "plan") as (_, seen)):
        robots = [robot(router, "lab1-arm"), robot(router, "lab2-arm", seed=1)]
        for r in robots:
            r.start()
        results = [r.wait(120) for r in robots]
        assert [res.final_state for res in results] == ["INCOMPLETE", "INCOMPLETE"], [res.states for res in results]
        # per-robot series go when a robot leaves: read them while both are present
        assert metric(one, "paca_bridge_plans_total", robot="lab1-arm") == 1
        assert metric(one, "paca_bridge_frames_total", robot="lab2-arm") == 0  # never even seen
        assert metric(two, "paca_bridge_plans_total", robot="lab2-arm") == 1
        assert metric(two, "paca_bridge_frames_total", robot="lab1-arm") == 0
        for r in robots:
            r.stop()
    assert sorted(m.robot_id for _, m in seen) == ["lab1-arm", "lab2-arm"]  # one plan each, not two
    with pytest.raises(ValueError, match="PACA_ROBOTS"):
        BridgeSettings(robots="lab1/*")


def test_orchestrator_outage_is_reported_and_the_task_resumes(orchestrator, router):
    with bridge(orchestrator, router, max_iterations=2) as url:
        sim = robot(router, "outage", rate_hz=5.0).start()
        try:
            wait_for(lambda: sim.result.plans, 120, "the first plan")
            orchestrator.stop()  # lets a call in flight finish; the next one is refused
            try:
                wait_for(lambda: any(s.state == pb.STATE_ERROR and "orchestrator unavailable" in s.message
                                     for s in sim.result.statuses), 60, "an outage status")
                assert not sim.result.final_state
                wait_for(lambda: httpx.get(url + "/readyz").status_code == 503, 10, "the bridge not ready")
            finally:
                orchestrator.start()
            res = sim.wait(120)
        finally:
            sim.stop()
    errors = [s for s in res.statuses if s.state == pb.STATE_ERROR]
    assert errors and all(s.message.endswith("retrying") and not s.final for s in errors)
    assert res.final_state == "INCOMPLETE", res.states
    assert [p.iteration for p in res.plans] == [0, 1, 2]  # the kept goal carried over the outage
    after = res.states[res.states.index("ERROR"):]
    assert "OBSERVING" in after and after[-1] == "INCOMPLETE"


def test_a_robot_that_leaves_has_its_work_cancelled_and_a_new_task_replaces_the_old(orchestrator, router):
    with bridge(orchestrator, router) as url:
        sim = robot(router, "leaver", rate_hz=0.0).start()  # no frames: its task waits
        try:
            wait_for(lambda: "ACCEPTED" in sim.result.states, 20, "the task accepted")
            sim.leave()
            res = sim.wait(20)
        finally:
            sim.stop()
        assert res.final_state == "CANCELLED", res.states
        assert "liveliness" in res.statuses[-1].message
        assert metric(url, "paca_bridge_task_outcomes_total", state="CANCELLED") >= 1

        with listener(router, "status") as (session, seen):
            token = session.liveliness().declare_token(convert.robot_key("swapper", "alive"))
            for task_id in ("first", "second"):
                session.put(convert.robot_key("swapper", "task"), convert.make_task(PROMPT, task_id=task_id)
                            .SerializeToString())
                wait_for(lambda t=task_id: any(s.task_id == t and s.state == pb.STATE_ACCEPTED
                                               for s in statuses(seen, "swapper")), 20, f"task {task_id}")
            old = [s for s in statuses(seen, "swapper") if s.task_id == "first"]
            assert old[-1].state == pb.STATE_CANCELLED and "replaced by task second" in old[-1].message
            token.undeclare()


def test_the_bridge_keeps_working_across_a_router_restart(orchestrator, router):
    with bridge(orchestrator, router, max_iterations=1, liveliness_grace_s=2.0):
        sim = robot(router, "survivor", rate_hz=4.0).start()
        try:
            wait_for(lambda: "PLANNING" in sim.result.states, 60, "planning to start")
            router.stop()
            time.sleep(0.5)
            router.start()
            res = sim.wait(120)
        finally:
            sim.stop()
    assert res.final_state == "INCOMPLETE", res.states
    assert "CANCELLED" not in res.states
    assert res.plans and res.plans[-1].iteration >= 1  # re-observed after the restart


def test_the_bridge_waits_for_its_router_and_is_ready_once_it_is_up(orchestrator):
    late = Router()  # nobody listens on its port yet: a client session cannot open
    settings = BridgeSettings(orchestrator_url=orchestrator.url, zenoh_connect=late.endpoint, zenoh_retry_ms=100,
                              ready_poll_s=0.2)
    with live_server(bridge_app(settings), ready_path=None) as url:
        time.sleep(0.5)
        r = httpx.get(url + "/readyz")
        assert r.status_code == 503 and "cannot open" in r.json()["detail"]
        late.start()
        try:
            wait_for(lambda: httpx.get(url + "/readyz").status_code == 200, 20, "the bridge ready")
            with listener(late, "status") as (session, seen):
                token = session.liveliness().declare_token(convert.robot_key("late", "alive"))  # kept: dropped is gone
                session.put(convert.robot_key("late", "task"), convert.make_task(PROMPT).SerializeToString())
                wait_for(lambda: statuses(seen, "late"), 10, "a status from the bridge")
                token.undeclare()
        finally:
            late.stop()


def test_an_orchestrator_refusal_ends_the_task_with_its_detail(orchestrator, router):
    with bridge(orchestrator, router) as url, listener(router, "status") as (session, seen):
        frame = convert.make_frame(np.zeros((8, 60, 3), np.uint8), None, None, robot_id="odd", sequence=1)
        # kept for the test's length: a dropped token is undeclared, and the robot "leaves" after the grace
        token = session.liveliness().declare_token(convert.robot_key("odd", "alive"))
        task = convert.make_task(PROMPT, task_id="t").SerializeToString()

        def final_after_a_frame():
            # A robot streams its frames: one that reached the bridge before the token did is dropped.
            session.put(convert.robot_key("odd", "rgbd"), frame.SerializeToString())  # 8 px high: too small to plan
            return [s for s in statuses(seen, "odd") if s.final]

        session.put(convert.robot_key("odd", "task"), task)
        final = wait_for(final_after_a_frame, 30, "a final status")
        token.undeclare()
        assert final[0].state == pb.STATE_ERROR and final[0].task_id == "t"
        assert "refused the task (HTTP 422)" in final[0].message
        assert "frame.color.height" in final[0].message and "between 16 and 4096" in final[0].message
        assert metric(url, "paca_bridge_task_outcomes_total", state="ERROR") >= 1


@pytest.mark.parametrize("auth", ["tls", "password"])
def test_robot_with_its_identity_is_served_by_a_site_router(orchestrator, tmp_path, capsys, auth):
    """The compose layout: a site from `paca certs` (mutual TLS, or logins over tcp), its router with the access
    rules, the bridge with its identity, and `paca sim-robot --identity` with robot r1's folder: the task runs to
    its end."""
    from apps.cli import main
    from services import zenoh_site as access
    from services.zenoh_site.router import open_router

    site = tmp_path / "site"
    assert main(["certs", "--site", str(site), "init", "--auth", auth, "--robot", "r1"]) == 0
    port, protocol = free_port(), access.PROTOCOLS[auth]
    router_session = open_router([f"{protocol}/127.0.0.1:{port}"], site)
    tls_router = Router()
    tls_router.endpoint = f"{protocol}/localhost:{port}"
    try:
        with bridge(orchestrator, tls_router, zenoh_identity=site / "bridge"):
            capsys.readouterr()
            code = main(["sim-robot", "--id", "r1", "--connect", tls_router.endpoint,
                         "--identity", str(site / "robots/r1"), "--size", str(SIZE), "--rate", "4", "--timeout", "120"])
            out = capsys.readouterr().out
            assert code == 0, out
            assert "r1: INCOMPLETE; 1 plans" in out, out
    finally:
        router_session.close()


def test_sim_robot_command_runs_a_task_to_its_end(orchestrator, router, capsys):
    args = argparse.Namespace(id="cli", connect=router.endpoint, prompt=PROMPT, mode="3dof", seed=1, size=SIZE,
                              frame=None, rate=4.0, timeout=120.0, identity=None, policy="named", no_report=False,
                              physics=False, tool="suction", video=None)
    with bridge(orchestrator, router):
        assert run_sim_robot(args) == 0
    out = capsys.readouterr().out
    assert "cli: task cli-task sent" in out and "cli: plan 0" in out and "cli: INCOMPLETE" in out


@pytest.mark.parametrize("says", ["nothing", "everything"])
def test_plans_keep_ids_and_average_what_the_robot_says_it_did_not_move(orchestrator, router, says):
    """A robot whose arm does nothing sends the same frame look after look. Saying it moved nothing, each
    object's readings are averaged over the looks (1, 2, 3); saying it moved everything, none are. Either
    way the plans keep every real instance's number: the bridge carries the track and the robot's word."""

    class Still(SimRobot):
        def _execute(self, plan: pb.Plan) -> None:
            moved = [(o.word, o.instance) for o in plan.objects] if says == "everything" else []
            self._executed = convert.executed(plan.iteration, moved)

    with bridge(orchestrator, router, max_iterations=2):
        sim = Still(f"still-{says}", connect=router.endpoint, prompt=PROMPT, seed=4, rate_hz=4.0, size=SIZE)
        res = sim.run(180)
    assert res.final_state == "INCOMPLETE", res.statuses
    assert [p.iteration for p in res.plans] == [0, 1, 2]

    def ids(plan: pb.Plan) -> set[tuple[str, int]]:
        return {(o.word, o.instance) for o in plan.objects} | {
            (u.word, u.instance) for u in plan.unmatched if u.side == "real" and u.instance >= 0}

    assert res.plans[0].objects and ids(res.plans[0]) == ids(res.plans[1]) == ids(res.plans[2])
    for k, plan in enumerate(res.plans):
        assert {o.readings for o in plan.objects} == ({k + 1} if says == "nothing" else {1})


@pytest.mark.parametrize(("mode", "frame"), [("3dof", (100, 100)), ("6dof", (1280, 720))])  # 848x480: test_frames
def test_a_real_cameras_frame_gets_plans_on_its_own_pixels(orchestrator, router, mode, frame):
    w, h = frame
    with bridge(orchestrator, router, max_iterations=1):
        sim = SimRobot(f"cam{w}", connect=router.endpoint, prompt=PROMPT, mode=mode, seed=2, rate_hz=4.0, size=SIZE,
                       frame=frame).start()
        try:
            res = sim.wait(180)
        finally:
            sim.stop()
    assert res.final_state == "INCOMPLETE", res.statuses  # tiny model: never done, but planned
    assert "ERROR" not in res.states, res.statuses
    assert len(res.plans) == 2 and [p.iteration for p in res.plans] == [0, 1]
    assert [p.last for p in res.plans] == [False, True]  # the re-observation limit: no look follows plan 1
    goal = Image.open(io.BytesIO(res.plans[0].goal_image.data))
    assert goal.size == (w, h)
    for p in res.plans:
        for o in p.objects:  # picks are points of the frame's own camera, in front of it
            assert o.pick.position.z > 0


def test_the_documented_minimal_client_runs_a_task_to_its_end(orchestrator, router):
    """docs/robots.md's client, verbatim, against the real bridge, with the model stack and PACA's code unimportable:
    plans and a final status arrive."""
    import re
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    client = (root / "docs" / "minimal_robot.py").read_text()
    embedded = re.findall(r"```python\n(.*?)```", (root / "docs" / "robots.md").read_text(), re.S)
    assert client in embedded, "docs/robots.md must embed docs/minimal_robot.py as it is"
    refused = subprocess.run([sys.executable, "-c", GUARD + "import proto.convert"], capture_output=True,
                             text=True, timeout=60, cwd=root)
    assert refused.returncode != 0 and "contract alone" in refused.stderr, refused.stderr  # the guard bites
    with bridge(orchestrator, router, max_iterations=1):
        proc = subprocess.run([sys.executable, "-c", CONTRACT_ONLY, str(root / "docs" / "minimal_robot.py"),
                               router.endpoint, "doc1", PROMPT, "150"], capture_output=True, text=True, timeout=200,
                              cwd=root)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    out = proc.stdout
    assert "plan 0 for frame" in out and "plan 1 for frame" in out, out[-2000:]
    assert re.search(r"step 1 \w+#\d+: pick \(", out), out[-2000:]  # the plan's moves, in order
    assert "status INCOMPLETE" in out and "(final=True)" in out, out[-2000:]  # tiny model: never done


def test_robots_the_bridge_does_not_track_get_rate_limited_errors(orchestrator, router):
    """Only robots with a liveliness token get state. A refused robot, and one that only ever sends garbage (each
    time different, never parsed: the bridge is full): one error each per interval, not one per message, and no
    state."""
    frame = convert.make_frame(np.zeros((16, 16, 3), np.uint8), None, None, sequence=1).SerializeToString()
    with (bridge(orchestrator, router, max_robots=1, error_interval_s=30) as url,
          listener(router, "status") as (session, seen)):
        tokens = [session.liveliness().declare_token(convert.robot_key("owner", "alive"))]
        session.put(convert.robot_key("owner", "rgbd"), frame)  # the one robot the bridge has room for
        wait_for(lambda: metric(url, "paca_bridge_frames_total", robot="owner") >= 1, 10, "the owner's frame")
        tokens.append(session.liveliness().declare_token(convert.robot_key("extra", "alive")))  # no room
        for i in range(20):
            session.put(convert.robot_key("extra", "rgbd"), frame)  # no room: refused
            session.put(convert.robot_key("junk9", "rgbd"), b"\xff\xfe not a frame %d" % i)  # never tracked
            time.sleep(0.02)
        wait_for(lambda: all(statuses(seen, r) for r in ("extra", "junk9")), 10, "the errors")
        time.sleep(1.0)  # the other 19 of each would have arrived by now
        present = metric(url, "paca_bridge_robots_present")
        for token in tokens:
            token.undeclare()
    extra, junk = statuses(seen, "extra"), statuses(seen, "junk9")
    assert len(extra) == 1 and "at most 1 robots" in extra[0].message, [s.message for s in extra]
    assert len(junk) == 1 and "at most 1 robots" in junk[0].message, [s.message for s in junk]
    assert present == 1  # the owner; not the refused robot


def test_a_robot_without_a_liveliness_token_gets_no_state(orchestrator, router):
    """Frames and tasks from an id whose token is not up: one error per interval that says what to do, no task
    run, no entry; with its token up, the same task runs."""
    frame = convert.make_frame(np.zeros((16, 16, 3), np.uint8), None, None, sequence=1).SerializeToString()
    with (bridge(orchestrator, router, error_interval_s=30) as url,
          listener(router, "status") as (session, seen)):
        for i in range(10):
            session.put(convert.robot_key("nobody", "rgbd"), frame)
            session.put(convert.robot_key("nobody", "task"), convert.make_task(PROMPT, task_id=f"t{i}")
                        .SerializeToString())
            time.sleep(0.02)
        refused = wait_for(lambda: statuses(seen, "nobody"), 10, "the error")
        time.sleep(1.0)
        refused = statuses(seen, "nobody")
        present = metric(url, "paca_bridge_robots_present")
        token = session.liveliness().declare_token(convert.robot_key("nobody", "alive"))
        session.put(convert.robot_key("nobody", "task"), convert.make_task(PROMPT, task_id="later").SerializeToString())
        accepted = wait_for(lambda: [s for s in statuses(seen, "nobody") if s.task_id == "later"], 10, "ACCEPTED")
        token.undeclare()
    assert len(refused) == 1 and refused[0].state == pb.STATE_ERROR, [s.message for s in refused]
    assert "no liveliness token from robot nobody: declare paca/robots/nobody/alive" in refused[0].message
    assert present == 0
    assert accepted[0].state == pb.STATE_ACCEPTED


def test_a_refused_task_with_the_running_tasks_id_does_not_end_it(orchestrator, router):
    """Finality is said, not guessed: the refusal of a bad Task that reuses the running id is not final for it."""
    with bridge(orchestrator, router, max_iterations=1), listener(router, "status") as (session, seen):
        sim = robot(router, "r9", seed=3).start()
        try:
            wait_for(lambda: any(s.state == pb.STATE_PLANNING for s in statuses(seen, "r9")), 60, "planning")
            bad = pb.Task(task_id=sim.task.task_id, prompt=" ")  # an empty prompt: refused on arrival
            session.put(convert.robot_key("r9", "task"), bad.SerializeToString())
            refusal = wait_for(lambda: [s for s in statuses(seen, "r9") if "malformed task" in s.message], 20,
                               "the refusal")
            res = sim.wait(120)
            # a bad Task of its own id is refused for good: that task is over before it began
            session.put(convert.robot_key("r9", "task"), pb.Task(task_id="fresh", prompt=" ").SerializeToString())
            fresh = wait_for(lambda: [s for s in statuses(seen, "r9") if s.task_id == "fresh"], 20, "its refusal")
        finally:
            sim.stop()
    assert refusal[0].state == pb.STATE_ERROR and refusal[0].task_id == sim.task.task_id
    assert refusal[0].final is False  # the running task goes on
    assert res.final_state == "INCOMPLETE" and len(res.plans) == 2, res.statuses
    assert fresh[0].state == pb.STATE_ERROR and fresh[0].final is True


def test_oversized_payloads_are_dropped_unread_and_answered(orchestrator, router):
    """A frame over PACA_MAX_PAYLOAD_BYTES never reaches the bridge's state: the robot hears why, once."""
    big = convert.make_frame(np.random.default_rng(0).integers(0, 255, (256, 256, 3), np.uint8), None, None,
                             robot_id="big", sequence=1).SerializeToString()
    assert len(big) > 100_000
    with (bridge(orchestrator, router, max_payload_bytes=100_000, error_interval_s=30) as url,
          listener(router, "status") as (session, seen)):
        token = session.liveliness().declare_token(convert.robot_key("big", "alive"))
        for _ in range(5):
            session.put(convert.robot_key("big", "rgbd"), big)
        session.put(convert.robot_key("big", "task"), convert.make_task(PROMPT, task_id="t").SerializeToString())
        accepted = wait_for(lambda: [s for s in statuses(seen, "big") if s.state == pb.STATE_ACCEPTED], 10, "ACCEPTED")
        errors = wait_for(lambda: [s for s in statuses(seen, "big") if s.state == pb.STATE_ERROR], 10, "the error")
        time.sleep(0.5)
        token.undeclare()
        malformed = metric(url, "paca_bridge_malformed_total", robot="big", channel="rgbd")
    assert accepted[0].message == "waiting for a frame", accepted  # no oversized frame was kept
    assert len(errors) == 1 and f"is {len(big)} bytes, over the bridge's limit of 100000" in errors[0].message
    assert malformed == 5


def test_idle_robots_let_go_of_their_kept_frame():
    """A robot with no task that stays silent past PACA_IDLE_S keeps its entry but not its frame."""
    from services.common.metrics import Metrics
    from services.robot_bridge.bridge import Bridge

    async def scenario() -> tuple[int, int, bool, bool]:
        b = Bridge(BridgeSettings(idle_s=60), http=None, metrics=Metrics("robot_bridge"))
        frame = convert.make_frame(np.zeros((16, 16, 3), np.uint8), None, None, sequence=1).SerializeToString()
        for robot_id in ("quiet", "chatty"):
            b.on_alive(robot_id, True)
            b.on_frame(robot_id, frame)
        b.robots["quiet"].last_seen -= 61
        first = b.evict_idle()
        second = b.evict_idle()
        return first, second, b.robots["quiet"].frame is None, b.robots["chatty"].frame is not None

    assert asyncio.run(scenario()) == (1, 0, True, True)


def test_an_outage_longer_than_the_retry_budget_ends_the_task(router):
    """Retries have a budget: with no orchestrator for PACA_RETRY_BUDGET_S the task ends ERROR, final, naming it."""
    nowhere = Server(lambda: None)  # a free port nobody listens on
    settings = BridgeSettings(orchestrator_url=nowhere.url, zenoh_connect=router.endpoint, steps=STEPS,
                              retry_initial_s=0.2, retry_max_s=0.4, retry_budget_s=1.5, ready_poll_s=0.2,
                              zenoh_retry_ms=200)
    with live_server(bridge_app(settings), ready_path=None):
        sim = robot(router, "patient", rate_hz=4.0).start()
        try:
            res = sim.wait(30)
        finally:
            sim.stop()
    errors = [s for s in res.statuses if s.state == pb.STATE_ERROR]
    assert res.final_state == "ERROR", res.states
    assert [s.final for s in errors[:-1]] == [False] * (len(errors) - 1) and errors[-1].final
    assert "unavailable for 1.5 s (PACA_RETRY_BUDGET_S)" in errors[-1].message and "giving up" in errors[-1].message
    assert 2 <= len(errors) <= 8, [s.message for s in errors]  # 0.2, 0.4, 0.4, ... s apart within 1.5 s


def test_a_plan_the_robot_may_have_missed_is_sent_again_before_its_status():
    """Zenoh keeps nothing: a plan put while the robot's token was gone goes out again when it is back, once."""
    from services.common.metrics import Metrics
    from services.robot_bridge.bridge import Bridge

    async def scenario() -> list[tuple[str, bytes]]:
        sent: list[tuple[str, bytes]] = []
        b = Bridge(BridgeSettings(liveliness_grace_s=60), http=None, metrics=Metrics("robot_bridge"),
                   publish=lambda key, data: sent.append((key, data)))
        b.on_link(True)
        b.on_alive("away", True)
        robot = b.robots["away"]
        robot.last_status = convert.make_status("away", "t", pb.STATE_PLANNED, "plan 0")
        b.on_alive("away", False)  # the router restarts: its token goes
        robot.unsent_plan = b"plan 0 bytes"  # what _run keeps when it publishes to an absent robot
        b.on_alive("away", True)
        b.on_alive("away", False)
        b.on_alive("away", True)  # a second break: the plan is not sent a third time
        return sent

    sent = asyncio.run(scenario())
    assert [k.rsplit("/", 1)[1] for k, _ in sent] == ["plan", "status", "status"], sent
    assert sent[0][1] == b"plan 0 bytes"


def test_a_task_that_arrives_before_its_token_waits_for_it():
    """A token and the task sent just after it travel apart: the task that wins the race waits PACA_TOKEN_WAIT_S
    for the token (and then runs, once), and is refused, final and naming the token, when none comes."""
    from services.common.metrics import Metrics
    from services.robot_bridge.bridge import Bridge

    async def scenario() -> tuple[list[str], list[pb.Status], dict]:
        sent: list[tuple[str, bytes]] = []
        b = Bridge(BridgeSettings(token_wait_s=0.3), http=None, metrics=Metrics("robot_bridge"),
                   publish=lambda key, data: sent.append((key, data)))
        b._run = lambda robot, task: asyncio.sleep(3600)  # the orchestrator is not the subject here
        b.on_task("quick", convert.make_task(PROMPT, task_id="early").SerializeToString())
        b.on_task("never", convert.make_task(PROMPT, task_id="lost").SerializeToString())
        await asyncio.sleep(0.1)
        b.on_alive("quick", True)
        await asyncio.sleep(0.5)
        taken = {r.id: r.task.task_id for r in b.robots.values() if r.busy}
        for r in b.robots.values():
            r.worker.cancel()
        statuses = [pb.Status.FromString(d) for k, d in sent if k.endswith("/status")]
        return sorted(b.robots), statuses, taken

    tracked, statuses, taken = asyncio.run(scenario())
    assert tracked == ["quick"] and taken == {"quick": "early"}
    assert [(s.robot_id, s.task_id, s.state, s.final) for s in statuses] == [("never", "lost", pb.STATE_ERROR, True)]
    assert "no liveliness token from robot never" in statuses[0].message
