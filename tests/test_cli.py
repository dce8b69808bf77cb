"""`paca serve` as a user runs it: a subprocess on loopback ports, stopped with SIGTERM."""

import os
import signal
import subprocess
import sys
import time

import httpx
import numpy as np

from paca import codec
from tests.conftest import free_port


def wait_ready(port: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, "server exited"
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz").status_code == 200:
                return
        except httpx.TransportError:
            pass
        assert time.monotonic() < deadline, "service did not become ready"
        time.sleep(0.2)


def _metric(text: str, name: str) -> float:
    from prometheus_client.parser import text_string_to_metric_families

    return sum(s.value for family in text_string_to_metric_families(text) for s in family.samples if s.name == name)


def test_serve_generator_and_attention_in_one_process():
    gport, aport = free_port(), free_port()
    env = os.environ | {"PACA_DEVICE": "cpu", "PACA_GENERATOR_PORT": str(gport), "PACA_ATTENTION_PORT": str(aport)}
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "serve", "generator", "attention",
                             "--log-level", "warning"], env=env)
    try:
        wait_ready(gport, proc)
        wait_ready(aport, proc)
        rgb = np.full((64, 64, 3), 100, dtype=np.uint8)
        rgb[10:30, 10:50] = (200, 40, 40)
        for mode in ("3dof", "6dof"):
            body = dict(prompt="apple, orange, plate", mode=mode, image=codec.encode_rgb(rgb), steps=4)
            g = httpx.post(f"http://127.0.0.1:{gport}/v1/generate", json=body | dict(height=64, width=64), timeout=60)
            a = httpx.post(f"http://127.0.0.1:{aport}/v1/invert", json=body, timeout=60)
            assert g.status_code == a.status_code == 200, (g.text, a.text)
            assert set(g.json()["objects"]) == set(a.json()["objects"]) == {"apple", "orange", "plate"}
            assert codec.decode_rgb(g.json()["image"]).shape == (64, 64, 3)
        # One engine behind both (compose's `model` service): each half's /metrics counts every UNet call of
        # the shared step scheduler, its own and the other's; two engines would count 4 and 8 calls a mode.
        calls = [_metric(httpx.get(f"http://127.0.0.1:{port}/metrics").text, "paca_unet_batch_rows_count")
                 for port in (gport, aport)]
        assert calls[0] == calls[1] >= 2 * (4 + 8), calls
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_one_environment_for_several_services_refuses_what_would_be_shared(monkeypatch):
    """`paca serve all` (and several names) read every service's settings from one environment: PACA_PORT would
    give them one port and PACA_REQUEST_TIMEOUT_S one timeout (the bridge's must stay the chain's longest), so
    both are refused at once, naming the variable and what to set instead; nothing is started."""
    for key in [k for k in os.environ if k.upper().startswith("PACA_")]:
        monkeypatch.delenv(key)
    cases = [
        (["all"], {"PACA_PORT": "9000"}, ["PACA_PORT", "PACA_GENERATOR_PORT", "PACA_BRIDGE_PORT"]),
        (["all"], {"paca_request_timeout_s": "50"}, ["PACA_REQUEST_TIMEOUT_S", "robot-bridge (1900.0)",
                                                     "matcher (60.0)", "paca serve NAME"]),
        (["generator", "attention"], {"PACA_PORT": "9000"}, ["PACA_PORT", "PACA_ATTENTION_PORT"]),
    ]
    for names, env, said in cases:
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "apps.cli", "serve", *names], env=os.environ | env,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, (names, env, proc.stdout, proc.stderr)
        assert all(s in proc.stderr for s in said), (said, proc.stderr)
        assert "http://" not in proc.stdout, proc.stdout  # refused before any service was built
        assert time.monotonic() - t0 < 60
    from apps.cli import _one_environment

    # the same timeout for generator and attention is one setting of one model: accepted
    monkeypatch.setenv("PACA_REQUEST_TIMEOUT_S", "50")
    assert _one_environment(["generator", "attention"], "paca serve generator attention") is None
    assert "PACA_REQUEST_TIMEOUT_S" in _one_environment(["matcher", "robot-bridge"], "paca serve")
    monkeypatch.delenv("PACA_REQUEST_TIMEOUT_S")
    assert _one_environment(["generator", "attention", "matcher", "orchestrator", "robot-bridge"], "x") is None


def test_rearrange_command_writes_a_plan(tmp_path, monkeypatch, capsys):
    import json

    from PIL import Image

    from apps.cli import main
    from paca.scenes import make_scene, top_down_camera

    scene = make_scene(["apple", "plate"], camera=top_down_camera(64), seed=0)
    Image.fromarray(scene.rgb).save(tmp_path / "rgb.png")
    Image.fromarray((scene.depth * 1000).astype(np.uint16)).save(tmp_path / "depth.png")
    monkeypatch.setenv("PACA_DEVICE", "cpu")
    k = ",".join(map(str, scene.intrinsics))
    assert main(["rearrange", "--rgb", str(tmp_path / "rgb.png"), "--depth", str(tmp_path / "depth.png"),
                 "--intrinsics", k, "--prompt", "apple, plate", "--steps", "4",
                 "--goal-attempts", "1", "--out", str(tmp_path / "plan.json")]) == 0
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["goal_seed"] == 0
    assert {o["word"] for o in plan["objects"]} | {u["word"] for u in plan["unmatched"]} == {"apple", "plate"}
    assert (tmp_path / "plan.goal.png").exists()
    assert main(["rearrange", "--rgb", str(tmp_path / "rgb.png"), "--prompt", "apple", "--intrinsics", "1,2"]) == 2
    # an 8-bit depth is not millimetres: refused before any model runs
    Image.fromarray((scene.depth * 100).astype(np.uint8)).save(tmp_path / "depth8.png")
    assert main(["rearrange", "--rgb", str(tmp_path / "rgb.png"), "--depth", str(tmp_path / "depth8.png"),
                 "--intrinsics", k, "--prompt", "apple"]) == 2
    assert "16-bit" in capsys.readouterr().err
    assert main(["rearrange", "--rgb", str(tmp_path / "rgb.png"), "--prompt", "apple", "--steps", "4",
                 "--goal-attempts", "0"]) == 2
    assert "goal_attempts" in capsys.readouterr().err
