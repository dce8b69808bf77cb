"""`make demo`: the whole stack on this machine, one simulated robot through one task over zenoh.

Starts `paca serve all` (every service, one shared model, an embedded zenoh router), runs a robot
until its task ends (by default an xArm 6 in pybullet with a suction cup and a wrist camera, filmed
into task.mp4; `teleport=True` is the toy world's table moved by the plans instead), asks the
orchestrator once over HTTP for the pictures of the same task (same prompt, seed and first frame),
writes them with plan.json, and stops the stack.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
from google.protobuf.json_format import MessageToDict
from PIL import Image

from apps.demo import arrows, enlarge, enlargement, model_note, sheet
from apps.sim.robot import SimRobot
from paca import codec
from paca.pictures import overlay_masks

PROMPT = "apple, orange, plate"


def _wait_ready(url: str, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"paca serve all exited with {proc.returncode}")
        try:
            if httpx.get(url + "/readyz", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"{url} not ready after {timeout_s:g} s")
        time.sleep(0.3)


def _save(path: Path, rgb: np.ndarray) -> None:
    Image.fromarray(rgb).save(path)


def pictures(out: Path, orchestrator: str, robot: SimRobot, frame: dict, steps: int) -> dict:
    """The goal, line map, reconstruction, attention overlays and arrows of the robot's task, each at least
    512 px on its shorter side, and `sheet.png` with all of them side by side."""
    task = robot.task
    body = dict(prompt=task.prompt, objects=list(task.objects) or None, seed=task.seed, steps=steps,
                mode="6dof" if task.mode == 2 else "3dof", frame=frame)
    r = httpx.post(orchestrator + "/v1/rearrange", json=body, timeout=600)
    r.raise_for_status()
    plan = r.json()
    real = codec.decode_rgb(frame["color"], "frame.color")
    goal = codec.decode_rgb(plan["goal"]["image"], "goal.image")
    k = enlargement(real.shape)
    top = [("real frame", enlarge(real, k)), (f"goal (seed {plan['goal']['seed']})", enlarge(goal, k))]
    if plan["reconstruction"]:
        top.append(("reconstruction", enlarge(codec.decode_rgb(plan["reconstruction"], "reconstruction"), k)))
    if plan["goal"]["line_map"]:
        top.append(("line map", enlarge(codec.decode_rgb(plan["goal"]["line_map"], "line_map"), k)))
    moves = [(o["word"], o["pick_pixel"], o["place_pixel"]) for o in plan["objects"]]
    top.append(("pick -> place", arrows(real, moves, k)))
    rows = [top]
    for side, image, reps in (("real", real, plan["real_representations"]),
                              ("goal", goal, plan["goal"]["representations"])):
        row = []
        for word, rep in reps.items():
            core = codec.decode_mask(rep["core"], "core") if rep.get("core") else None
            region = codec.decode_mask(rep["region"], "region")
            picture = overlay_masks(enlarge(image, k), enlarge(region, k), None if core is None else enlarge(core, k))
            _save(out / f"attention_{side}_{word}.png", picture)
            row.append((f"{side}: {word}", picture))
        rows.append(row)
    names = {"real frame": "real", "reconstruction": "reconstruction", "line map": "line_map",
             "pick -> place": "pick_place"}
    for caption, picture in top:
        _save(out / f"{names.get(caption, 'goal')}.png", picture)
    _save(out / "sheet.png", sheet(rows))
    return plan


def run_stack_demo(out_dir: str | Path, mode: str = "3dof", size: int = 64, steps: int = 50, seed: int = 0,
                   iterations: int = 10, timeout_s: float = 600.0, teleport: bool = False,
                   tool: str = "suction") -> int:
    from services.orchestrator.settings import OrchestratorSettings
    from services.robot_bridge.settings import BridgeSettings
    from services.zenoh_site.router import RouterSettings

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    recordings = out / ".recordings"  # the bridge's PACA_RECORD_DIR; the task's file becomes out/task.mcap
    shutil.rmtree(recordings, ignore_errors=True)
    env = os.environ | {"PACA_STEPS": str(steps), "PACA_MAX_ITERATIONS": str(iterations),
                        "PACA_RECORD_DIR": str(recordings)}
    orchestrator = f"http://127.0.0.1:{OrchestratorSettings().port}"
    bridge = f"http://127.0.0.1:{BridgeSettings().port}"
    router = RouterSettings().router_listen
    print("starting the stack: paca serve all", flush=True)
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "serve", "all", "--log-level", "warning"], env=env)
    try:
        _wait_ready(orchestrator, proc, 180)
        _wait_ready(bridge, proc, 60)
        body = None
        if not teleport:
            from apps.sim.cli import physics_body

            (out / "task.mp4").unlink(missing_ok=True)
            body = physics_body(PROMPT, mode, seed, tool, None, video=str(out / "task.mp4"))
            print(f"robot 'demo': an xArm 6 with a {tool} and a wrist camera, in pybullet", flush=True)
        robot = SimRobot("demo", connect=router, prompt=PROMPT, mode=mode, seed=seed, size=size, rate_hz=2.0,
                         body=body, on_event=lambda line: print(f"  robot: {line}", flush=True))
        look = robot.body.observe(0)
        fx, fy, cx, cy = look.camera.intrinsics
        frame = dict(color=codec.encode_rgb(look.rgb), depth=codec.encode_depth_mm(look.depth),
                     intrinsics=dict(fx=fx, fy=fy, cx=cx, cy=cy))
        print(f"robot 'demo' asks for {robot.task.prompt!r} ({mode}) over zenoh at {router}", flush=True)
        result = robot.run(timeout_s)
        print(f"task ended: {result.final_state or 'timeout'} after {len(result.plans)} plans, "
              f"{result.moves} moves, {result.elapsed_s:.1f} s", flush=True)
        robot.body.close()
        video = getattr(robot.body, "video", None)
        if video is not None and video.still() is not None:
            _save(out / "video_frame.png", video.still())
            print(f"task.mp4: {video.frames} frames of the arm at work", flush=True)
        first = pictures(out, orchestrator, robot, frame, steps)
        record = {"robot": "demo", "task": MessageToDict(robot.task), "final_state": result.final_state,
                  "done": result.done, "moves": result.moves, "frames": result.frames,
                  "plans": [MessageToDict(p, always_print_fields_with_no_presence=True) for p in result.plans],
                  "statuses": [MessageToDict(s) for s in result.statuses], "first_plan_http": {
                      k: first[k] for k in ("objects", "unmatched", "done", "timings", "warnings")}}
        for p in record["plans"]:
            p.get("goalImage", {}).pop("data", None)  # the picture is goal.png
        record["recording"] = "task.mcap"
        if body is not None:
            record["video"] = "task.mp4"
            record["robot_counts"] = {k: v for k, v in vars(body.counts).items() if k != "events"}
        (out / "plan.json").write_text(json.dumps(record, indent=2))
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    files = sorted(recordings.glob("demo/*.mcap"), key=lambda p: p.stat().st_mtime)
    if files:  # written whole once the bridge has stopped
        shutil.move(files[-1], out / "task.mcap")
    shutil.rmtree(recordings, ignore_errors=True)
    written = "plan.json, task.mcap (open it in Foxglove, or `paca replay`)" + (", task.mp4" if not teleport else "")
    print(f"{written} and pictures written to {out.resolve()}")
    print(model_note(os.environ.get("PACA_MODEL", "toy")))
    return 0 if result.finished else 1
