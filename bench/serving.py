"""Serving many robots: the step-batching engine against the serial one (PACA_MAX_BATCH=1), side by side.

One run measures both engines, each in a fresh process with its own stack on loopback ports
(generator + attention sharing one model, matcher, orchestrator): max_batch 1, then batched. For each
mode and each N, N plans are sent at once; per row: plans per minute, p50 and p99 latency, mean rows
per UNet call (from /metrics), peak memory, and the ratio to the serial engine. Then plans per minute
through the zenoh bridge with 1, 2, 4, 8 simulated robots that tidy table after table (a new task
when one ends), over a window (--window, at least until every robot has its first plan). First, the
UNet's cost per call at each batch size (where the default max_batch comes from).

    python bench/serving.py                          # toy model, 3dof and 6dof, N = 1, 2, 4, 8
    python bench/serving.py --model sd15-random --size 512 --device cuda   # on a GPU
    python bench/serving.py --concurrency "" --robots 1,2,4,8            # the bridge alone
    python bench/serving.py --engines batched --compile --sweep-repeats 0   # PACA_COMPILE=1's rows alone
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import statistics
import subprocess
import sys
import threading
import time
from contextlib import ExitStack

import httpx
import numpy as np
import torch
from e2e import Server  # bench/ is the script's folder, as in bench/toy.py

from paca import codec
from paca.models import ModelSpec, load_models
from paca.scenes.world import world_prompt, world_scene
from services.attention.app import create_app as attention_app
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.generator.app import create_app as generator_app
from services.generator.settings import GeneratorSettings
from services.matcher.app import create_app as matcher_app
from services.orchestrator.app import create_app as orchestrator_app
from services.orchestrator.settings import OrchestratorSettings

WORDS = ["apple", "orange", "plate"]


class PeakMemory:
    """Peak resident memory of this process (CPU) or peak allocated CUDA memory, over a `with` block."""

    def __init__(self, cuda: bool) -> None:
        self.cuda, self.peak, self._stop = cuda, 0, threading.Event()

    @staticmethod
    def rss() -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    def _sample(self) -> None:
        while not self._stop.wait(0.05):
            self.peak = max(self.peak, self.rss())

    def __enter__(self) -> PeakMemory:
        if self.cuda:
            torch.cuda.reset_peak_memory_stats()
        else:
            self.peak = self.rss()
            self._thread = threading.Thread(target=self._sample, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.cuda:
            self.peak = torch.cuda.max_memory_allocated()
        else:
            self._stop.set()
            self._thread.join()


def metric_sum(text: str, name: str) -> float:
    return sum(float(v) for v in re.findall(rf"^{name}(?:{{[^}}]*}})? ([0-9.e+-]+)$", text, re.M))


def counts(values: str) -> list[int]:
    return [int(v) for v in values.split(",") if v.strip()]


def delta(before: str, after: str, name: str) -> float:
    return metric_sum(after, name) - metric_sum(before, name)


def unet_sweep(args) -> list[tuple[int, float]]:
    """Milliseconds per UNet call at each batch size, same inputs shape as the services' calls."""
    m = load_models(ModelSpec(model=args.model, device=args.device), depth=False)
    side = (args.size or m.native_size) // m.vae_scale_factor
    unet = m.sd.unet
    out = []
    with torch.inference_mode():
        for rows in (1, 2, 4, 8, 12, 16, 24):
            x = torch.randn(rows, 4, side, side, device=m.device, dtype=m.dtype)
            t = torch.full((rows,), 500, device=m.device)
            e = torch.randn(rows, 77, unet.config.cross_attention_dim, device=m.device, dtype=m.dtype)
            for _ in range(2):
                unet(x, t, encoder_hidden_states=e)
            times = []
            for _ in range(args.sweep_repeats):
                if m.device.type == "cuda":
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
                unet(x, t, encoder_hidden_states=e)
                if m.device.type == "cuda":
                    torch.cuda.synchronize()
                times.append(time.perf_counter() - t0)
            out.append((rows, 1000 * statistics.median(times)))
    del m
    return out


def bodies(mode: str, n: int, args) -> list[dict]:
    out = []
    for i in range(n):
        scene = world_scene(WORDS, mode, 100 + i, args.size or 64)
        fx, fy, cx, cy = scene.intrinsics
        out.append(dict(prompt=world_prompt(scene.words, mode), objects=WORDS, mode=mode, steps=args.steps, seed=i,
                        goal_attempts=1, work_size=args.size,
                        frame=dict(color=codec.encode_rgb(scene.rgb), depth=codec.encode_depth_mm(scene.depth),
                                   intrinsics=dict(fx=fx, fy=fy, cx=cx, cy=cy))))
    return out


def concurrent_plans(url: str, batch: list[dict]) -> tuple[float, list[float]]:
    async def one(c: httpx.AsyncClient, body: dict) -> float:
        t0 = time.perf_counter()
        r = await c.post(url + "/v1/rearrange", json=body)
        r.raise_for_status()
        return time.perf_counter() - t0

    async def go() -> list[float]:
        async with httpx.AsyncClient(timeout=1800) as c:
            return await asyncio.gather(*(one(c, b) for b in batch))

    t0 = time.perf_counter()
    lat = asyncio.run(go())
    return time.perf_counter() - t0, lat


def p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def bridge_rate(orchestrator: str, args, port: int, n: int, mode: str) -> tuple[float, float, list[int]]:
    """A site whose robots tidy table after table: when a robot's task ends (DONE, or INCOMPLETE at the
    bridge's re-observation limit) it starts a new task on a new table. Plans per minute over the window
    (at least until every robot has had its first plan); first plans cost a goal, re-observations not."""
    from apps.sim.robot import SimRobot
    from services.robot_bridge.app import create_app as bridge_app
    from services.robot_bridge.settings import BridgeSettings

    endpoint = f"tcp/127.0.0.1:{port}"
    settings = BridgeSettings(orchestrator_url=orchestrator, zenoh_connect=endpoint, steps=args.steps,
                              goal_attempts=1, port=port + 1, max_inflight=n)
    done_plans = [0] * n
    current: list[SimRobot | None] = [None] * n
    stop = threading.Event()

    def slot(i: int) -> None:
        k = 0
        while not stop.is_set():
            seed = 200 + 17 * i + k
            body = None
            if args.physics:  # one pybullet world per robot, each its own engine client, in this process
                from apps.sim.cli import physics_body

                body = physics_body(None, mode, seed, "suction", None)
            robot = SimRobot(f"bench{i}", connect=endpoint, mode=mode, seed=seed, size=args.size or 64,
                             rate_hz=2.0, task_id=f"bench{i}-task{k}", body=body).start()
            current[i] = robot
            while not stop.is_set() and not robot.result.finished:
                time.sleep(0.1)
            robot.stop()
            robot.body.close()
            done_plans[i] += len(robot.result.plans)
            current[i] = None
            k += 1

    def plans(i: int) -> int:
        robot = current[i]
        return done_plans[i] + (len(robot.result.plans) if robot is not None else 0)

    with Server(bridge_app(settings), port + 1):
        threads = [threading.Thread(target=slot, args=(i,), daemon=True) for i in range(n)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        while time.perf_counter() - t0 < args.window or any(plans(i) == 0 for i in range(n)):
            time.sleep(0.2)
            if time.perf_counter() - t0 > 20 * args.window:
                break
        elapsed = time.perf_counter() - t0
        counts = [plans(i) for i in range(n)]
        stop.set()
        for t in threads:
            t.join(30)
    return sum(counts) * 60 / elapsed, elapsed, counts


def run_engine(args, name: str, max_batch: int) -> dict:
    """Every row for one engine: its own stack, in its own process (see `main`)."""
    model = dict(model=args.model, device=args.device)
    engine = Engine(ModelSpec(**model), queue_size=16, max_batch=max_batch,
                    compile_backend="inductor" if args.compile else None)
    out: dict = {"plans": [], "bridge": []}
    with ExitStack() as stack:
        port = args.base_port
        timeout = dict(request_timeout_s=1800, max_batch=max_batch, compile=args.compile)
        gen = stack.enter_context(Server(generator_app(GeneratorSettings(**model, **timeout), engine), port + 1))
        att = stack.enter_context(Server(attention_app(AttentionSettings(**model, **timeout), engine), port + 2))
        mat = stack.enter_context(Server(matcher_app(), port + 3))
        orch = stack.enter_context(Server(orchestrator_app(OrchestratorSettings(
            generator_url=gen.url, attention_url=att.url, matcher_url=mat.url, inference_timeout_s=1800)), port))
        cuda = engine.models.device.type == "cuda"
        for mode in args.modes.split(",") if counts(args.concurrency) else []:
            concurrent_plans(orch.url, bodies(mode, 1, args))  # warm-up
            for n in counts(args.concurrency):
                before = httpx.get(gen.url + "/metrics").text
                with PeakMemory(cuda) as mem:
                    wall, lat = concurrent_plans(orch.url, bodies(mode, n, args))
                after = httpx.get(gen.url + "/metrics").text
                calls = delta(before, after, "paca_unet_batch_rows_count")
                rows = delta(before, after, "paca_unet_batch_rows_sum")
                row = dict(mode=mode, n=n, rate=n * 60 / wall, p50=p(lat, 50), p99=p(lat, 99),
                           rows_per_call=rows / max(calls, 1), peak_mib=mem.peak / 2**20)
                out["plans"].append(row)
                print(f"{mode} N={n} {name} (max batch {max_batch}): {row['rate']:6.1f} plans/min  "
                      f"p50 {row['p50']:6.2f} s  p99 {row['p99']:6.2f} s  rows/call {row['rows_per_call']:4.2f}  "
                      f"peak {row['peak_mib']:7.0f} MiB", file=sys.stderr, flush=True)
        if args.robots:
            from services.zenoh_site.router import open_router

            zport = port + 50
            router = open_router([f"tcp/127.0.0.1:{zport}"])
            try:
                mode = args.modes.split(",")[0]
                for n in counts(args.robots):
                    rate, elapsed, per_robot = bridge_rate(orch.url, args, zport, n, mode)
                    out["bridge"].append(dict(mode=mode, n=n, rate=rate, elapsed=elapsed, counts=per_robot))
                    print(f"bridge {mode} {n} robot(s) {name}: {rate:6.1f} plans/min over {elapsed:.0f} s "
                          f"(per robot {per_robot})", file=sys.stderr, flush=True)
            finally:
                router.close()
    engine.shutdown()
    return out


def child(args, what: str) -> dict | list:
    """Run one part in a fresh process: two engines (or a sweep and an engine) in one process slow each
    other down on a CPU, each calling thread bringing its own OpenMP team onto the same cores."""
    cmd = [sys.executable, __file__, "--part", what] + [a for a in sys.argv[1:]]
    res = subprocess.run(cmd, stdout=subprocess.PIPE, check=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="toy")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--size", type=int, default=None, help="frame and working size; default the model's own")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--modes", default="3dof,6dof")
    ap.add_argument("--concurrency", default="1,2,4,8")
    ap.add_argument("--max-batch", type=int, default=None, help="the batched engine's; default PACA_MAX_BATCH's")
    ap.add_argument("--robots", default="1,2,4,8", help="'' to skip the bridge")
    ap.add_argument("--window", type=float, default=90.0, help="least seconds per robot count")
    ap.add_argument("--physics", action="store_true", help="the bridge's robots are xArm 6 arms in pybullet "
                    "(848x480 wrist cameras) instead of the toy world's teleporting table")
    ap.add_argument("--sweep-repeats", type=int, default=10)
    ap.add_argument("--base-port", type=int, default=18400)
    ap.add_argument("--engines", default="serial,batched", help="which engines to measure")
    ap.add_argument("--compile", action="store_true", help="torch.compile the UNet, as PACA_COMPILE=1 does (each "
                    "batch size is compiled at warm-up, before the rows are timed)")
    ap.add_argument("--part", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    max_batch = args.max_batch or GeneratorSettings().max_batch
    if args.part is not None:
        if args.part == "sweep":
            result = unet_sweep(args)
        else:
            result = run_engine(args, args.part, 1 if args.part == "serial" else max_batch)
        print(json.dumps(result))
        return
    if args.sweep_repeats > 0:
        sweep = child(args, "sweep")
        base = sweep[0][1]
        print(f"UNet per call ({args.model}, {args.size or 'native'} px): " +
              ", ".join(f"{r} rows {ms:.1f} ms ({r * base / ms:.2f}x samples/s)" for r, ms in sweep))
    engines = args.engines.split(",")
    results = {name: child(args, name) for name in engines}
    print(f"\n| mode | plans at once | engine | max batch | plans/min | p50 | p99 | rows/UNet call | peak memory "
          f"| x serial plans/min | x serial p50 |{' (torch.compile)' if args.compile else ''}")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    serial = {(r["mode"], r["n"]): r for r in results.get("serial", {"plans": []})["plans"]}
    for mode in args.modes.split(","):
        for n in counts(args.concurrency):
            base_row = serial.get((mode, n))
            for name in engines:
                r = next(x for x in results[name]["plans"] if (x["mode"], x["n"]) == (mode, n))
                ratios = (f"{r['rate'] / base_row['rate']:.2f} | {r['p50'] / base_row['p50']:.2f}" if base_row
                          else "- | -")
                print(f"| {mode} | {n} | {name} | {1 if name == 'serial' else max_batch} | {r['rate']:.1f} "
                      f"| {r['p50']:.2f} s | {r['p99']:.2f} s | {r['rows_per_call']:.2f} | {r['peak_mib']:.0f} MiB "
                      f"| {ratios} |")
    if args.robots:
        print("\n| mode | robots | engine | plans/min | window | plans per robot |")
        print("|---|---|---|---|---|---|")
        for name in engines:
            for b in results[name]["bridge"]:
                print(f"| {b['mode']} | {b['n']} | {name} | {b['rate']:.1f} | {b['elapsed']:.0f} s "
                      f"| {', '.join(map(str, b['counts']))} |")


if __name__ == "__main__":
    main()
