"""Recordings and the live view, with the real bridge, router, orchestrator and services (tiny model):
a task written as MCAP with Foxglove's schemas, read back with mcap's reader, played back with `paca replay`,
and the same channels served live on a Foxglove WebSocket server."""

from __future__ import annotations

import argparse
import json
import logging
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from apps.replay import differences, read_recording, run_replay
from apps.sim import SimRobot
from paca.errors import InputError
from proto import convert
from proto import paca_pb2 as pb
from services.robot_bridge.record import Recorder, task_file
from tests.conftest import free_port
from tests.test_bridge import PROMPT, SIZE, bridge, listener, orchestrator, router, wait_for  # noqa: F401

pytestmark = pytest.mark.timeout(300)
WORDS = [w.strip() for w in PROMPT.split(",")]
TOKEN = "live-view-token"


def run_task(orchestrator, router, robot_id: str, **settings):  # noqa: F811
    with bridge(orchestrator, router, max_iterations=1, **settings), listener(router, "plan") as (_, seen):
        sim = SimRobot(robot_id, connect=router.endpoint, prompt=PROMPT, seed=6, rate_hz=4.0, size=SIZE).start()
        try:
            res = sim.wait(180)
        finally:
            sim.stop()
        time.sleep(0.2)
    return sim, res, [m for k, m in seen if k == convert.robot_key(robot_id, "plan")]


def test_a_task_is_one_mcap_file_foxglove_reads_and_replay_gives_its_plans_again(orchestrator, router,  # noqa: F811
                                                                                  tmp_path, capsys):
    sim, res, published = run_task(orchestrator, router, "rec1", record_dir=tmp_path)
    assert res.final_state == "INCOMPLETE" and len(published) == 2, res.statuses
    files = list(tmp_path.glob("*/*.mcap"))
    assert [f.relative_to(tmp_path).as_posix() for f in files] == [f"rec1/{res.task_id}.mcap"]

    with open(files[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        decoded = {}
        for _, channel, _, message in reader.iter_decoded_messages():
            decoded.setdefault(channel.topic, []).append(message)
    assert {"foxglove.CompressedImage", "foxglove.RawImage", "foxglove.CameraCalibration", "foxglove.PosesInFrame",
            "foxglove.SceneUpdate", "foxglove.Log", "paca.v1.Plan", "paca.v1.RGBDFrame", "paca.v1.Task"} <= schemas
    for name in ("rgbd", "color", "depth", "calibration", "plan", "poses/pick", "poses/place", "arrows"):
        assert counts[f"/rec1/{name}"] == 2, name  # one per plan: the frame it used, and what it made
    assert counts["/rec1/goal"] == 1 and counts["/rec1/task"] == 1
    for word in WORDS:  # an overlay per object: of the goal once, of the real frame per plan
        assert counts[f"/rec1/attention/goal/{word}"] == 1 and counts[f"/rec1/attention/real/{word}"] == 2
    assert counts["/rec1/log"] == counts["/rec1/status"] == len(res.statuses)

    # The plans in the file are the ones the robot got, byte for byte; their poses and arrows are its moves.
    assert [p.SerializeToString() for p in decoded["/rec1/plan"]] == [p.SerializeToString() for p in published]
    for plan, picks, arrows in zip(published, decoded["/rec1/poses/pick"], decoded["/rec1/arrows"], strict=True):
        moves = [o for o in plan.objects if not o.within_tolerance]
        assert moves and len(picks.poses) == len(moves) == len(arrows.entities[0].arrows)
        for pose, o in zip(picks.poses, moves, strict=True):
            assert (pose.position.x, pose.position.y, pose.position.z) == (o.pick.position.x, o.pick.position.y,
                                                                           o.pick.position.z)
    finals = [m for m in decoded["/rec1/log"] if "INCOMPLETE" in m.message]
    assert len(finals) == 1 and finals[0].level == Log.WARNING

    # Played back to a bridge as another robot, the recording gives the same plans.
    recording = read_recording(files[0])
    assert recording.robot_id == "rec1" and len(recording.frames) == 2 and recording.task == sim.task
    with bridge(orchestrator, router, max_iterations=1):
        code = run_replay(argparse.Namespace(file=str(files[0]), robot="replay1", recorded_robot=None,
                                             connect=router.endpoint, identity=None, task_id=None, check=True,
                                             tolerance_m=0.005, timeout=180.0))
    out = capsys.readouterr().out
    assert code == 0 and "plans match the recording" in out, out
    assert "plan 0:" in out and "plan 1:" in out and "final: INCOMPLETE (recorded: INCOMPLETE)" in out


def test_plans_that_differ_from_the_recording_are_named():
    a = pb.Plan(iteration=0, objects=[pb.ObjectPlan(word="apple", instance=0, units="m",
                                                    pick=pb.Pose(position=pb.Vector3(x=0.1)))])
    b = pb.Plan()
    b.CopyFrom(a)
    assert differences([a], [b]) == []
    b.objects[0].pick.position.x = 0.11
    b.objects[0].within_tolerance = True
    assert differences([a], [b]) == ["plan 0: apple#0 pick 0.01 m from the recorded one",
                                     "plan 0: apple#0 within_tolerance True, recorded False"]
    assert differences([a], []) == ["0 plans, the recording has 1"]


def test_a_recording_without_the_robot_asked_for_is_refused(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    code = run_replay(argparse.Namespace(file=str(bad), robot="r", recorded_robot=None, connect="tcp/127.0.0.1:1",
                                         identity=None, task_id=None, check=False, tolerance_m=0.005, timeout=1.0))
    assert code == 2 and "paca replay:" in capsys.readouterr().out


def test_the_live_view_serves_its_token_and_drops_a_robot_that_left(orchestrator, router):  # noqa: F811
    from websockets.sync.client import connect

    port = free_port()
    with bridge(orchestrator, router, max_iterations=3, foxglove_port=port, foxglove_token=TOKEN):
        sim = SimRobot("live1", connect=router.endpoint, prompt=PROMPT, seed=6, rate_hz=4.0, size=SIZE).start()
        try:
            with connect(f"ws://127.0.0.1:{port}/?token={TOKEN}", subprotocols=["foxglove.sdk.v1"], max_size=None,
                         open_timeout=10) as ws:
                channels, got = {}, None
                deadline = time.monotonic() + 150
                topics = lambda: {c["topic"] for c in channels.values()}  # noqa: E731
                while (got is None or "/live1/log" not in topics()) and time.monotonic() < deadline:
                    message = ws.recv(timeout=deadline - time.monotonic())
                    if isinstance(message, str):
                        op = json.loads(message)
                        if op["op"] == "advertise":
                            new = [c for c in op["channels"] if c["topic"].startswith("/live1/")]
                            channels.update({c["id"]: c for c in new})
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": c["id"], "channelId": c["id"]} for c in new]}))
                    elif message[0] == 0x01 and got is None:
                        sub, _ = struct.unpack_from("<IQ", message, 1)
                        got = (channels[sub], message[13:])
                sim.stop()  # its token goes: after the grace, so do its channels
                gone: set[int] = set()
                deadline = time.monotonic() + 30
                while gone != set(channels) and time.monotonic() < deadline:
                    message = ws.recv(timeout=deadline - time.monotonic())
                    if isinstance(message, str) and (op := json.loads(message))["op"] == "unadvertise":
                        gone |= set(op["channelIds"]) & set(channels)
        finally:
            sim.stop()
    assert got is not None, f"no message on {sorted(c['topic'] for c in channels.values())}"
    topics = {c["topic"]: c for c in channels.values()}
    assert topics["/live1/log"]["schemaName"] == "foxglove.Log" and topics["/live1/log"]["encoding"] == "protobuf"
    channel, payload = got
    if channel["schemaName"] == "foxglove.Log":
        assert "task" in Log.FromString(payload).message
    else:
        assert channel["schemaName"].startswith(("foxglove.", "paca.v1.")) and payload
    assert gone == set(channels), sorted(topics[c]["topic"] for c in set(channels) - gone)  # every one unadvertised


def test_the_live_view_needs_its_token_an_allowed_origin_and_with_certificates_tls(tmp_path):
    """Its gate, on a real socket: 401 without the token, 403 from an Origin it does not know, and behind it
    an inner server that neither a plain client nor one without this process's certificate can reach; with
    a certificate and key given, wss:// only."""
    import ssl

    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from services.robot_bridge import foxglove
    from services.robot_bridge.live import LiveView
    from services.zenoh_site.certificates import self_signed

    def status(url: str, **kwargs) -> int:
        try:
            with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=5, **kwargs) as ws:
                return 101 if json.loads(ws.recv(timeout=5))["op"] == "serverInfo" else 0
        except InvalidStatus as exc:
            return exc.response.status_code

    live = LiveView("127.0.0.1", 0, token=TOKEN, origins=("https://app.foxglove.dev",))
    try:
        live.log(foxglove.task_records("r1", convert.make_task(PROMPT, task_id="t1"), time.time_ns())[0])
        url = f"ws://127.0.0.1:{live.port}"
        assert status(url) == 401 and status(url + "/?token=wrong") == 401
        assert status(url, additional_headers={"Authorization": "Bearer wrong"}) == 401
        assert status(url + f"/?token={TOKEN}") == 101
        assert status(url, additional_headers={"Authorization": f"Bearer {TOKEN}"}) == 101
        assert status(url + f"/?token={TOKEN}", origin="http://evil.example") == 403  # a page in a browser
        assert status(url + f"/?token={TOKEN}", origin="https://app.foxglove.dev") == 101
        inner = live.inner_url
        for kwargs in ({}, {"ssl": ssl.create_default_context()}):  # in the clear, or without its certificate
            with pytest.raises(Exception):  # noqa: B017 (the handshake fails, however the library says so)
                status(inner.replace("wss://", "ws://") if not kwargs else inner, **kwargs)
        assert live.forget("/r1/") == 1 and live.channels == {}
    finally:
        live.close()

    cert, key = self_signed("live.lab.example", ["127.0.0.1"])
    (tmp_path / "cert.pem").write_bytes(cert)
    (tmp_path / "key.pem").write_bytes(key)
    secure = LiveView("127.0.0.1", 0, token=TOKEN, certificate=tmp_path / "cert.pem", private_key=tmp_path / "key.pem")
    try:
        trusted = ssl.create_default_context(cadata=cert.decode())
        assert status(f"wss://127.0.0.1:{secure.port}/?token={TOKEN}", ssl=trusted) == 101
        with pytest.raises(Exception):  # noqa: B017 (plain WebSocket against a TLS port)
            status(f"ws://127.0.0.1:{secure.port}/?token={TOKEN}")
    finally:
        secure.close()


def test_live_view_tls_settings_are_checked_at_start(tmp_path):
    from pydantic import ValidationError

    from services.robot_bridge.settings import BridgeSettings

    (tmp_path / "cert.pem").write_text("x")
    with pytest.raises(ValidationError, match="go together"):
        BridgeSettings(foxglove_certificate=tmp_path / "cert.pem")
    with pytest.raises(ValidationError, match="does not exist"):
        BridgeSettings(foxglove_certificate=tmp_path / "cert.pem", foxglove_private_key=tmp_path / "none.pem")
    assert BridgeSettings(foxglove_origins="https://a.example/, app://x").foxglove_origin_list() == (
        "https://a.example", "app://x")


def record_tasks(recorder: Recorder, robot_id: str, n: int, frames: int = 2, prefix: str = "t") -> list[Path]:
    """`n` tasks of `frames` used frames each, through the recorder's own worker, as the bridge reports them."""
    rng = np.random.default_rng(0)
    made = []
    for i in range(n):
        task = convert.make_task(PROMPT, task_id=f"{prefix}{i}")
        recorder.task_started(robot_id, task)
        for _ in range(frames):  # noise: a recording does not compress below its frames
            frame = convert.make_frame(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8), np.full((64, 64), 0.6),
                                       (60.0, 60.0, 32.0, 32.0), robot_id=robot_id)
            recorder.frame_used(robot_id, task, frame)
        recorder.task_ended(robot_id, task)
        recorder.flush()
        made.append(recorder.files[-1])
    return made


def test_recordings_stay_inside_their_folder(tmp_path, caplog):
    rec = tmp_path / "rec"
    rec.mkdir()
    (tmp_path / "elsewhere").mkdir()
    (rec / "linked").symlink_to(tmp_path / "elsewhere")  # a robot folder that is a link out of the recordings
    recorder = Recorder(rec)
    try:
        for robot_id in ("..", ".", "linked", "a/../../b"):
            recorder.task_started(robot_id, convert.make_task(PROMPT, task_id="t1"))
        recorder.flush()
    finally:
        recorder.close()
    assert recorder.files == []
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == ["elsewhere", "rec",
                                                                                         "rec/linked"]
    assert sum("robot_id" in r.getMessage() or "robot_id" in (r.exc_text or "") for r in caplog.records) >= 4
    with pytest.raises(InputError, match="robot_id"):
        task_file(rec, "..", "t1")


def test_the_oldest_recordings_go_first_within_the_disk_budget(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="paca")
    one = Recorder(tmp_path / "probe")
    try:
        size = record_tasks(one, "r1", 1)[0].stat().st_size  # one task's file
    finally:
        one.close()
    budget = int(3.5 * size)
    rec = tmp_path / "rec"
    recorder = Recorder(rec, max_bytes=budget)
    try:
        made = record_tasks(recorder, "r1", 6)
        kept = sorted(rec.glob("*/*.mcap"))
        assert sum(p.stat().st_size for p in kept) <= budget
        assert kept == sorted(made[-3:]), kept  # the newest three: the oldest went first
        assert sum("deleted" in r.getMessage() for r in caplog.records) == 3
    finally:
        recorder.close()
    # A budget an earlier run's files already fill: they are counted, and go first.
    again = Recorder(rec, max_bytes=budget)
    try:
        newer = record_tasks(again, "r2", 2, prefix="u")
        assert sorted(rec.glob("*/*.mcap")) == sorted([made[-1], *newer])
    finally:
        again.close()
    # One task larger than the whole budget: its recording stops, with a log line, as a readable file.
    small = Recorder(tmp_path / "small", max_bytes=20 * size)
    try:
        long = record_tasks(small, "r3", 1, frames=120)[0]  # under the queue of 256 events
    finally:
        small.close()
    assert any("recording of robot 'r3' task 't0' stopped at" in r.getMessage() for r in caplog.records)
    assert 20 * size < long.stat().st_size < 20 * size + 2**20  # stopped within one of the writer's chunks
    with open(long, "rb") as f:
        summary = make_reader(f, decoder_factories=[DecoderFactory()]).get_summary()
    assert 0 < summary.statistics.channel_message_counts[next(
        c for c, ch in summary.channels.items() if ch.topic == "/r3/rgbd")] < 120
