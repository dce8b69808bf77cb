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
    proc = subprocess.run([sys.executable, "-m", "paca.cli", "demo", "--out", str(out), "--size", "64", "--steps", "4",
                           "--iterations", "1", "--mode", "6dof"], env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "random weights" in proc.stdout and "PACA_MODEL" in proc.stdout
    names = {p.name for p in out.iterdir()}
    assert {"plan.json", "real.png", "goal.png", "line_map.png", "reconstruction.png", "pick_place.png",
            "attention_goal_apple.png", "attention_real_plate.png"} <= names
    record = json.loads((out / "plan.json").read_text())
    assert record["final_state"] in ("DONE", "INCOMPLETE")
    assert len(record["plans"]) >= 2 and all(p["robotId"] == "demo" for p in record["plans"])
    assert [p["iteration"] for p in record["plans"]][:2] == [0, 1]
