"""`paca demo` as `make demo` runs it: `paca serve all`, a simulated robot over zenoh, pictures."""

import json
import os
import subprocess
import sys

from tests.conftest import free_port


def test_demo_runs_the_whole_stack_over_zenoh(tmp_path):
    ports = {k: str(free_port()) for k in ("GENERATOR", "ATTENTION", "MATCHER", "ORCHESTRATOR", "BRIDGE")}
    env = os.environ | {f"PACA_{k}_PORT": v for k, v in ports.items()} | {
        "PACA_ROUTER_LISTEN": f"tcp/127.0.0.1:{free_port()}", "PACA_DEVICE": "cpu"}
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "apps.cli", "demo", "--out", str(out), "--size", "64", "--steps", "4",
                           "--iterations", "1", "--mode", "6dof"], env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "trained by PACA" in proc.stdout and "PACA_MODEL" in proc.stdout
    names = {p.name for p in out.iterdir()}
    assert {"plan.json", "real.png", "goal.png", "line_map.png", "reconstruction.png", "pick_place.png",
            "attention_goal_apple.png", "attention_real_plate.png", "sheet.png"} <= names
    from PIL import Image

    for name in ("real.png", "goal.png", "pick_place.png", "attention_real_plate.png"):  # big enough to see
        assert min(Image.open(out / name).size) >= 512, name
    sheet = Image.open(out / "sheet.png")
    real = Image.open(out / "real.png").size  # the wrist camera's 848x480 frame, enlarged
    assert sheet.size[0] >= 4 * 320 and sheet.size[1] >= 3 * 320 * real[1] // real[0]  # 3 rows: frames, attention
    record = json.loads((out / "plan.json").read_text())
    assert record["final_state"] in ("DONE", "INCOMPLETE")
    assert len(record["plans"]) >= 2 and all(p["robotId"] == "demo" for p in record["plans"])
    assert [p["iteration"] for p in record["plans"]][:2] == [0, 1]
    from apps.replay import read_recording  # the task's MCAP beside plan.json: its task, frames and plans

    recording = read_recording(out / "task.mcap")
    assert recording.robot_id == "demo" and len(recording.plans) == len(record["plans"]) == len(recording.frames)
    assert [p.iteration for p in recording.plans] == [p["iteration"] for p in record["plans"]]
    assert not (out / ".recordings").exists()
    import imageio.v2 as imageio  # the physics arm's video of the task, and the frame the README shows

    video = imageio.get_reader(out / "task.mp4")
    assert video.count_frames() >= 10 and record["video"] == "task.mp4"
    assert Image.open(out / "video_frame.png").size == (480 + 636, 360)
    assert record["robot_counts"]["picks"] >= 1


def test_serve_all_serves_three_robots_and_shrugs_off_garbage():
    """`paca serve all` (embedded router) with three simulated robots and one sending garbage."""
    import time

    import httpx
    import zenoh

    from apps.sim.robot import SimRobot, sim_config
    from proto import convert
    from proto import paca_pb2 as pb

    ports = {k: free_port() for k in ("GENERATOR", "ATTENTION", "MATCHER", "ORCHESTRATOR", "BRIDGE")}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = os.environ | {f"PACA_{k}_PORT": str(v) for k, v in ports.items()} | {
        "PACA_ROUTER_LISTEN": endpoint, "PACA_DEVICE": "cpu", "PACA_STEPS": "3", "PACA_MAX_ITERATIONS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "serve", "all", "--log-level", "warning"], env=env)
    try:
        deadline = time.monotonic() + 180
        while True:
            assert proc.poll() is None and time.monotonic() < deadline
            try:
                if httpx.get(f"http://127.0.0.1:{ports['BRIDGE']}/readyz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        session = zenoh.open(sim_config(endpoint))
        statuses: list[pb.Status] = []
        sub = session.declare_subscriber(convert.robot_key("junk", "status"),
                                         lambda s: statuses.append(pb.Status.FromString(s.payload.to_bytes())))
        token = session.liveliness().declare_token(convert.robot_key("junk", "alive"))
        robots = [SimRobot(f"r{i}", connect=endpoint, prompt="apple, plate", seed=i, size=64, rate_hz=3.0).start()
                  for i in range(3)]
        time.sleep(1.0)
        for _ in range(3):
            session.put(convert.robot_key("junk", "rgbd"), b"\xff\x00 not a frame")
            session.put(convert.robot_key("junk", "task"), b"\x01\x02\x03")
            time.sleep(0.3)
        results = [r.wait(240) for r in robots]
        for i, res in enumerate(results):
            assert res.final_state in ("DONE", "INCOMPLETE"), (i, res.states)
            assert res.plans and all(p.robot_id == f"r{i}" for p in res.plans)
            assert "ERROR" not in res.states
        assert any(s.state == pb.STATE_ERROR for s in statuses), statuses
        metrics = httpx.get(f"http://127.0.0.1:{ports['BRIDGE']}/metrics").text
        assert 'paca_bridge_malformed_total{channel="rgbd",robot="junk"}' in metrics
        for r in robots:
            r.stop()
        token.undeclare()
        sub.undeclare()
        session.close()
    finally:
        proc.terminate()
        assert proc.wait(30) == 0
