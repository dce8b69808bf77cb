"""Soak: robots keep tidying while a hostile client attacks and the services are killed and restarted.

The compose layout on loopback, each part its own process: a zenoh router with a site's mutual TLS and
access rules (`paca router`), the generator and attention (one engine), the matcher, the orchestrator and
the robot bridge (`paca serve`, recording every task). Four simulated robots run tasks back to back. A
hostile client holding an enrolled robot's certificate ("mallory") sends garbage, oversized payloads, task
floods on its own keys, and spoofs other robots' tasks, frames, plans and statuses and random robot ids
(which the router's rules drop); then what a bounded bridge must refuse cheaply: tasks far over a task's
size, frames shaped to be slow to parse (millions of `executed.moved` entries), decompression-bomb frames,
ids of `..` and `.`, oversized CameraInfos on the topics of an enrolled ROS 2 robot ("mallory_ros"), and
frames, tasks and tokens from a certificate withdrawn and then enrolled again ("r9"). On a schedule the
orchestrator, the model services, the matcher and the router are killed (SIGKILL) and started again.

It reports tasks started and ended (every task must end in a final state), plans lost or duplicated
(a plan iteration missing or twice within a task), hostile messages that had any effect (a spoofed plan
or status reaching a robot, a robot's task replaced by a spoof, a robot entry the hostile client made, a
task or frame counted for the withdrawn r9, a recording outside its folder), how long the bridge took
to answer /healthz meanwhile (its loop: a message that held it would show here), and each process's
resident memory: idle at start, after two minutes of work (imports and pools warmed), and at the end (a
restarted part's is its latest start's).

    .venv/bin/python bench/soak.py --minutes 10     # the issue's run; --minutes 2 for a quick one
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apps.cli import main as paca  # noqa: E402
from apps.sim.robot import SimRobot  # noqa: E402
from proto import convert  # noqa: E402
from proto import paca_pb2 as pb  # noqa: E402
from proto.session import zenoh_config  # noqa: E402
from services.robot_bridge import cdr as ros2  # noqa: E402
from tests.test_codec import bomb  # noqa: E402

ROBOTS = [f"r{i}" for i in range(4)]
HOSTILE = "mallory"
HOSTILE_ROS = "mallory_ros"  # enrolled as a ROS 2 robot: its own topics, and an oversized CameraInfo on them
WITHDRAWN = "r9"  # enrolled, its folder kept, withdrawn, enrolled again: the kept certificate must say nothing
SPOOF = "spoof"  # every hostile task id and plan carries it, so an effect can be recognised
API_KEY = "soak-key"
PAYLOAD_LIMIT = 4 * 2**20  # the bridge's PACA_MAX_PAYLOAD_BYTES here: oversized frames are cheap to send
RECORD_BUDGET = 64 * 2**20  # the bridge's PACA_RECORD_MAX_BYTES here: small enough to be reached


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


class Part:
    """One process of the stack: started, killed and started again on its own ports."""

    def __init__(self, name: str, args: list[str], env: dict[str, str], ready_url: str | None) -> None:
        self.name, self.args, self.env, self.ready_url = name, args, env, ready_url
        self.proc: subprocess.Popen | None = None
        self.first_rss = self.warm_rss = self.last_rss = float("nan")
        self.restarts = 0

    def start(self, timeout_s: float = 180) -> None:
        log = open(Path(self.env["SOAK_LOGS"]) / f"{self.name}.log", "a")  # noqa: SIM115 (the process holds it)
        self.proc = subprocess.Popen([sys.executable, "-m", "apps.cli", *self.args], env=self.env, cwd=ROOT,
                                     stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout_s
        while self.ready_url is not None:
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited with {self.proc.returncode}; see its log")
            try:
                if httpx.get(self.ready_url, timeout=2).status_code in (200, 503):
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.name} did not answer within {timeout_s} s")
            time.sleep(0.3)
        if self.ready_url is None:
            time.sleep(1.0)

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.last_rss = rss_mb(self.proc.pid)
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.kill()


@dataclass
class Tally:
    started: int = 0
    ended: dict[str, int] = field(default_factory=dict)
    unended: list[str] = field(default_factory=list)
    lost: int = 0
    duplicated: int = 0
    plans: int = 0
    hostile_effects: list[str] = field(default_factory=list)
    per_plan_s: list[float] = field(default_factory=list)  # each finished task's seconds over its plans
    lock: threading.Lock = field(default_factory=threading.Lock)


def robot_loop(robot_id: str, site: Path, endpoint: str, stop: threading.Event, tally: Tally, task_timeout_s: float,
               seed0: int) -> None:
    k = 0
    while not stop.is_set():
        task_id = f"{robot_id}-t{k}"
        sim = SimRobot(robot_id, connect=endpoint, mode="3dof", seed=seed0 + k, rate_hz=2.0, task_id=task_id,
                       identity=site / "robots" / robot_id, on_event=lambda line: None)
        with tally.lock:
            tally.started += 1
        try:
            res = sim.run(task_timeout_s)
        except ConnectionError:  # the router was down for the whole open timeout
            with tally.lock:
                tally.started -= 1
            continue
        own = [p.iteration for p in res.plans if p.task_id == task_id]
        expected = list(range(max(own) + 1)) if own else []
        with tally.lock:
            tally.plans += len(own)
            if own and res.final_state in ("DONE", "INCOMPLETE"):
                tally.per_plan_s.append(res.elapsed_s / len(own))
            tally.duplicated += len(own) - len(set(own)) + res.repeated_plans
            tally.lost += len(set(expected) - set(own))
            if res.final_state is None:
                tally.unended.append(task_id)
            else:
                tally.ended[res.final_state] = tally.ended.get(res.final_state, 0) + 1
            for p in res.plans:
                if SPOOF in p.task_id or SPOOF in p.robot_id:
                    tally.hostile_effects.append(f"{robot_id} received a spoofed plan {p.task_id}")
            for s in res.statuses:
                if SPOOF in s.task_id or SPOOF in s.message:
                    tally.hostile_effects.append(f"{robot_id} received status {s.task_id}: {s.message}")
        k += 1


def hostile_loop(site: Path, endpoint: str, stop: threading.Event, counts: dict[str, int]) -> None:
    rng = random.Random(0)
    frame = convert.make_frame(np.zeros((64, 64, 3), np.uint8), None, None, sequence=1).SerializeToString()
    oversized = b"\x0a" + rng.randbytes(PAYLOAD_LIMIT + 1024)
    huge_task = pb.Task(task_id=f"{SPOOF}-huge", prompt="a" * (PAYLOAD_LIMIT - 4096)).SerializeToString()
    slow_frame = pb.RGBDFrame(color=pb.CompressedImage(format="png", data=b"x"), executed=pb.Executed(
        moved=[pb.ObjectRef(word="a", instance=1)] * (PAYLOAD_LIMIT // 8))).SerializeToString()
    bomb_frame = convert.make_frame(np.zeros((64, 64, 3), np.uint8), None, None, sequence=2)
    bomb_frame.color.data = bomb()
    info_key = ros2.KeyStyle().key(HOSTILE_ROS, "/camera/camera/color/camera_info", ros2.CAMERA_INFO)
    huge_info = b"\x00\x01\x00\x00" + b"\x00" * (PAYLOAD_LIMIT - 4096)
    sessions: dict[str, zenoh.Session | None] = {HOSTILE: None, HOSTILE_ROS: None, WITHDRAWN: None}
    folders = {HOSTILE: site / "robots" / HOSTILE, HOSTILE_ROS: site / "robots" / HOSTILE_ROS,
               WITHDRAWN: site.parent / "withdrawn-r9"}
    tokens = []
    while not stop.is_set():
        if any(v is None for v in sessions.values()):
            try:
                for name, folder in folders.items():
                    if sessions[name] is None:
                        sessions[name] = zenoh.open(zenoh_config("client", endpoint, identity=folder))
                        if name != HOSTILE_ROS:
                            tokens.append(sessions[name].liveliness().declare_token(convert.robot_key(name, "alive")))
            except zenoh.ZError:
                time.sleep(1.0)
                continue
        victim = rng.choice(ROBOTS)
        attacks = [
            ("garbage", HOSTILE, convert.robot_key(HOSTILE, rng.choice(["rgbd", "task"])),
             rng.randbytes(rng.randint(1, 4096))),
            ("oversized", HOSTILE, convert.robot_key(HOSTILE, "rgbd"), oversized),
            ("flood", HOSTILE, convert.robot_key(HOSTILE, "task"),
             convert.make_task("apple, plate", task_id=f"{SPOOF}-{rng.randint(0, 10**9)}").SerializeToString()),
            ("spoofed task", HOSTILE, convert.robot_key(victim, "task"),
             convert.make_task("apple, plate", task_id=f"{SPOOF}-{victim}").SerializeToString()),
            ("spoofed frame", HOSTILE, convert.robot_key(victim, "rgbd"), frame),
            ("spoofed plan", HOSTILE, convert.robot_key(victim, "plan"),
             pb.Plan(task_id=f"{SPOOF}-plan", robot_id=f"{SPOOF}-{victim}", done=True).SerializeToString()),
            ("spoofed status", HOSTILE, convert.robot_key(victim, "status"),
             convert.make_status(victim, f"{SPOOF}-status", pb.STATE_CANCELLED, f"{SPOOF}: stop",
                                 final=True).SerializeToString()),
            ("random id", HOSTILE, convert.robot_key(f"{SPOOF}{rng.randint(0, 10**6)}", "rgbd"), frame),
            ("huge task", HOSTILE, convert.robot_key(HOSTILE, "task"), huge_task),
            ("slow frame", HOSTILE, convert.robot_key(HOSTILE, "rgbd"), slow_frame),
            ("bomb frame", HOSTILE, convert.robot_key(HOSTILE, "rgbd"), bomb_frame.SerializeToString()),
            ("dot id", HOSTILE, f"paca/robots/{rng.choice(['..', '.'])}/{rng.choice(['rgbd', 'task'])}", frame),
            ("huge CameraInfo", HOSTILE_ROS, info_key, huge_info),
            ("withdrawn certificate", WITHDRAWN, convert.robot_key(WITHDRAWN, rng.choice(["rgbd", "task"])),
             convert.make_task("apple, plate", task_id=f"{SPOOF}-r9").SerializeToString()),
        ]
        name, sender, key, payload = rng.choice(attacks)
        session = sessions[sender]
        try:
            if name == "flood":
                for _ in range(50):
                    session.put(key, payload)
            elif name in ("random id", "dot id"):
                t = session.liveliness().declare_token(key.rsplit("/", 1)[0] + "/alive")
                session.put(key, payload)
                t.undeclare()
            else:
                session.put(key, payload)
            counts[name] = counts.get(name, 0) + 1
        except zenoh.ZError:
            for other in sessions.values():
                if other is not None:
                    other.close()
            sessions = dict.fromkeys(sessions)
            tokens.clear()
        big = name in ("oversized", "huge task", "slow frame", "huge CameraInfo")
        time.sleep(rng.uniform(0.02, 0.2) if not big else 2.0)
    for token in tokens:
        token.undeclare()
    for session in sessions.values():
        if session is not None:
            session.close()


def health_loop(url: str, stop: threading.Event, latencies: list[float]) -> None:
    """The bridge's /healthz every 50 ms: its loop answers it, so a message that held the loop shows here."""
    with httpx.Client(timeout=30) as client:
        while not stop.is_set():
            t0 = time.monotonic()
            try:
                client.get(url + "/healthz")
            except httpx.HTTPError:
                continue
            latencies.append(time.monotonic() - t0)
            time.sleep(0.05)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--kill-every", type=float, default=60.0, help="seconds between kills, one part in turn")
    ap.add_argument("--down", type=float, default=5.0, help="seconds a killed part stays down")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--task-timeout", type=float, default=240.0)
    ap.add_argument("--no-hostile", action="store_true", help="the robots and the kills alone: the baseline of "
                    "/healthz and seconds per plan")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="paca-soak-"))
    site, logs = work / "site", work / "logs"
    logs.mkdir()
    enrol = [arg for r in [*ROBOTS, HOSTILE, WITHDRAWN] for arg in ("--robot", r)]
    assert paca(["certs", "--site", str(site), "init", *enrol]) == 0
    assert paca(["certs", "--site", str(site), "robot", HOSTILE_ROS, "--ros2", "--keys", "ros2dds"]) == 0
    shutil.copytree(site / "robots" / WITHDRAWN, work / "withdrawn-r9")  # what a withdrawn robot still holds
    assert paca(["certs", "--site", str(site), "remove", WITHDRAWN]) == 0
    assert paca(["certs", "--site", str(site), "robot", WITHDRAWN]) == 0  # enrolled again, a new certificate
    recordings = work / "rec"
    ports = {k: free_port() for k in ("GENERATOR", "ATTENTION", "MATCHER", "ORCHESTRATOR", "BRIDGE", "ZENOH")}
    endpoint = f"tls/127.0.0.1:{ports['ZENOH']}"
    url = {k: f"http://127.0.0.1:{ports[k]}" for k in ports if k != "ZENOH"}
    env = {k: v for k, v in os.environ.items() if not k.startswith("PACA_")} | {
        f"PACA_{k}_PORT": str(v) for k, v in ports.items() if k != "ZENOH"} | {
        "SOAK_LOGS": str(logs), "PACA_API_KEY": API_KEY, "PACA_DEVICE": "cpu",
        "PACA_ROUTER_LISTEN": endpoint, "PACA_ROUTER_SITE": str(site),
        "PACA_GENERATOR_URL": url["GENERATOR"], "PACA_ATTENTION_URL": url["ATTENTION"],
        "PACA_MATCHER_URL": url["MATCHER"], "PACA_ORCHESTRATOR_URL": url["ORCHESTRATOR"],
        "PACA_ORCHESTRATOR_API_KEY": API_KEY, "PACA_ZENOH_CONNECT": endpoint,
        "PACA_ZENOH_IDENTITY": str(site / "bridge"),
        "PACA_STEPS": str(args.steps), "PACA_MAX_ITERATIONS": "3", "PACA_GOAL_ATTEMPTS": "1",
        "PACA_MAX_PAYLOAD_BYTES": str(PAYLOAD_LIMIT), "PACA_RETRY_MAX_S": "2",
        "PACA_ROS2_ROBOTS": HOSTILE_ROS, "PACA_RECORD_DIR": str(recordings),
        "PACA_RECORD_MAX_BYTES": str(RECORD_BUDGET)}
    parts = {
        "router": Part("router", ["router"], env, None),
        "models": Part("models", ["serve", "generator", "attention", "--log-level", "warning"], env,
                       url["GENERATOR"] + "/readyz"),
        "matcher": Part("matcher", ["serve", "matcher", "--log-level", "warning"], env, url["MATCHER"] + "/readyz"),
        "orchestrator": Part("orchestrator", ["serve", "orchestrator", "--log-level", "warning"], env,
                             url["ORCHESTRATOR"] + "/readyz"),
        "bridge": Part("bridge", ["serve", "robot-bridge", "--log-level", "warning"], env, url["BRIDGE"] + "/readyz"),
    }
    for part in parts.values():
        part.start()
    time.sleep(10)  # models loaded, bridge linked
    for part in parts.values():
        part.first_rss = rss_mb(part.proc.pid)
    print(f"soak: {args.minutes:g} min, logs in {logs}", flush=True)

    stop, tally, hostile_counts, health = threading.Event(), Tally(), {}, []
    threads = [threading.Thread(target=robot_loop, args=(r, site, endpoint, stop, tally, args.task_timeout, 100 * i),
                                daemon=True) for i, r in enumerate(ROBOTS)]
    if not args.no_hostile:
        threads.append(threading.Thread(target=hostile_loop, args=(site, endpoint, stop, hostile_counts),
                                        daemon=True))
    threads.append(threading.Thread(target=health_loop, args=(url["BRIDGE"], stop, health), daemon=True))
    for t in threads:
        t.start()
    victims = ["orchestrator", "models", "matcher", "router"]
    t_end = time.monotonic() + 60 * args.minutes
    next_kill, turn = time.monotonic() + args.kill_every, 0
    warm_at = time.monotonic() + min(120.0, 30 * args.minutes)
    while time.monotonic() < t_end:
        if warm_at is not None and time.monotonic() >= warm_at:  # every part has served plans by now
            for part in parts.values():
                part.warm_rss = rss_mb(part.proc.pid)
            warm_at = None
        if time.monotonic() >= next_kill:
            part = parts[victims[turn % len(victims)]]
            print(f"{time.strftime('%H:%M:%S')} kill {part.name}", flush=True)
            part.kill()
            time.sleep(args.down)
            part.start()
            part.restarts += 1
            turn, next_kill = turn + 1, time.monotonic() + args.kill_every
        time.sleep(1.0)
    stop.set()
    print("soak: time is up; waiting for the robots' tasks to end", flush=True)
    for t in threads:
        t.join(timeout=args.task_timeout + 30)
    present = _metric(url["BRIDGE"], "paca_bridge_robots_present")
    if present > len(ROBOTS) + 2:
        tally.hostile_effects.append(f"the bridge tracked {present:g} robots (4 robots, mallory, mallory_ros at most)")
    withdrawn = sum(_metric(url["BRIDGE"], f'{name}{{robot="{WITHDRAWN}"}}', missing=0.0)
                    for name in ("paca_bridge_frames_total", "paca_bridge_tasks_total"))
    if withdrawn:
        tally.hostile_effects.append(f"the withdrawn certificate's r9 had {withdrawn:g} frames or tasks counted")
    invalid = sum(_metric(url["BRIDGE"], f'paca_bridge_malformed_total{{robot="_invalid",channel="{c}"}}',
                          missing=0.0) for c in ("rgbd", "task", "alive"))
    files = sorted(recordings.rglob("*.mcap"))
    outside = [f for f in work.rglob("*.mcap") if f.parent.parent != recordings]
    if outside:
        tally.hostile_effects.append(f"recordings outside {recordings}: {outside[:3]}")
    kept_mb = sum(f.stat().st_size for f in files) / 2**20
    for part in parts.values():
        part.stop()

    ended = sum(tally.ended.values())
    print("\n| measure | value |\n|---|---|")
    print(f"| duration | {args.minutes:g} min, a kill every {args.kill_every:g} s ({', '.join(victims)} in turn), "
          f"{args.down:g} s down |")
    print(f"| tasks started / ended in a final state | {tally.started} / {ended} "
          f"({', '.join(f'{k} {v}' for k, v in sorted(tally.ended.items()))}) |")
    print(f"| tasks without a final state | {len(tally.unended)} {tally.unended[:5]} |")
    print(f"| plans received / lost / duplicated | {tally.plans} / {tally.lost} / {tally.duplicated} |")
    print(f"| hostile messages sent | {sum(hostile_counts.values())} "
          f"({', '.join(f'{k} {v}' for k, v in sorted(hostile_counts.items()))}) |")
    print(f"| hostile messages with an effect | {len(tally.hostile_effects)} {tally.hostile_effects[:3]} |")
    print(f"| ids the bridge refused unanswered (the router's rules drop `..` first) | {invalid:g} |")
    ms = np.array(health) * 1e3
    print(f"| bridge /healthz, {len(ms)} calls | median {np.median(ms):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms, "
          f"max {ms.max():.1f} ms |")
    print(f"| seconds per plan (finished tasks) | median {np.median(tally.per_plan_s):.1f} s, "
          f"p90 {np.percentile(tally.per_plan_s, 90):.1f} s |")
    print(f"| recordings kept / budget | {len(files)} files, {kept_mb:.1f} MB / {RECORD_BUDGET / 2**20:.0f} MB |")
    print("\n| process | restarts | RSS idle at start (MB) | after 2 min of work | at end | end / after 2 min |"
          "\n|---|---|---|---|---|---|")
    for part in parts.values():
        print(f"| {part.name} | {part.restarts} | {part.first_rss:.0f} | {part.warm_rss:.0f} | {part.last_rss:.0f} | "
              f"{part.last_rss / part.warm_rss:.2f} |")
    ok = not tally.unended and tally.lost == 0 and tally.duplicated == 0 and not tally.hostile_effects
    return 0 if ok else 1


def _metric(url: str, name: str, missing: float = float("nan")) -> float:
    """A sample of the bridge's /metrics by its name and labels as Prometheus writes them (`name{a="b"}`)."""
    try:
        text = httpx.get(url + "/metrics", headers={"Authorization": f"Bearer {API_KEY}"}, timeout=5).text
    except httpx.HTTPError:
        return float("nan")
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    return missing


if __name__ == "__main__":
    sys.exit(main())
