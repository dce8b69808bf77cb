"""One rearrangement through the HTTP services against the same method in-process, side by side.

Prints time per stage and the ratio (target <= 1.05: what the services add), then, with
`--robots`, plans per minute through the zenoh bridge with 1, 2 and 4 simulated robots. With `--ray`
the same plan also goes through Ray Serve (deploy/ray/serve.yaml on a local cluster: the proxy, the
orchestrator's handles and the replicas), side by side, and plans per minute are measured with 1 and 2 model replicas.

    python bench/e2e.py                    # tiny preset, 128 px, 50 steps, 3 repeats
    python bench/e2e.py --robots 1,2,4     # also plans per minute through the bridge
    python bench/e2e.py --ray              # also Ray Serve (needs pip install -e '.[ray]')
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time
from contextlib import ExitStack, contextmanager

import httpx
import uvicorn

from paca import codec
from paca.limits import MODES
from paca.models import ModelSpec
from paca.rearrange import rearrange
from paca.scenes import make_scene, oblique_camera, top_down_camera
from services.attention.app import create_app as attention_app
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.generator.app import create_app as generator_app
from services.generator.settings import GeneratorSettings
from services.matcher.app import create_app as matcher_app
from services.orchestrator.app import create_app as orchestrator_app
from services.orchestrator.settings import OrchestratorSettings

PROMPT = "apple, orange, plate"


class Server:
    """A uvicorn server on a loopback port, in a thread."""

    def __init__(self, app, port: int) -> None:
        self.url = f"http://127.0.0.1:{port}"
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> Server:
        self.thread.start()
        while not self.server.started:
            time.sleep(0.05)
        while httpx.get(self.url + "/readyz").status_code != 200:
            time.sleep(0.1)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(10)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="tiny")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--mode", default="6dof", choices=MODES)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--base-port", type=int, default=18000)
    ap.add_argument("--robots", default="", help="e.g. 1,2,4: plans per minute through the zenoh bridge")
    ap.add_argument("--window", type=float, default=60.0, help="seconds each robot count is measured")
    ap.add_argument("--ray", action="store_true", help="also through Ray Serve on a local cluster")
    ap.add_argument("--clients", type=int, default=4,
                    help="concurrent plans while Ray's throughput is measured (0: only the side-by-side plan)")
    args = ap.parse_args()

    spec = ModelSpec(model=args.model, device=args.device)
    engine = Engine(spec, queue_size=4)
    cam = top_down_camera(args.size) if args.mode == "3dof" else oblique_camera(args.size, tilt_deg=45)
    scene = make_scene(["apple", "orange", "plate"], camera=cam, seed=0)
    fx, fy, cx, cy = scene.intrinsics
    # One goal per plan on both paths: the tiny preset draws noise, which would make every plan try
    # goal_attempts goals and measure that instead of what the services add.
    body = dict(prompt=PROMPT, mode=args.mode, steps=args.steps, seed=0, goal_attempts=1,
                frame=dict(color=codec.encode_rgb(scene.rgb), depth=codec.encode_depth_mm(scene.depth),
                           intrinsics=dict(fx=fx, fy=fy, cx=cx, cy=cy)))
    p = args.base_port
    with ExitStack() as stack:
        model = dict(model=args.model, device=args.device)
        g = stack.enter_context(Server(generator_app(GeneratorSettings(**model), engine), p + 1))
        a = stack.enter_context(Server(attention_app(AttentionSettings(**model), engine), p + 2))
        m = stack.enter_context(Server(matcher_app(), p + 3))
        o = stack.enter_context(Server(orchestrator_app(OrchestratorSettings(
            generator_url=g.url, attention_url=a.url, matcher_url=m.url)), p))
        models = engine.models
        depth = codec.decode_depth_mm(body["frame"]["depth"], "depth")

        def in_process() -> dict:
            # the same work the services do, decoding included
            rgb = codec.decode_rgb(body["frame"]["color"])
            out = rearrange(models, PROMPT, rgb, depth=depth, intrinsics=scene.intrinsics, mode=args.mode,
                            steps=args.steps, goal_attempts=1)
            return out.timings

        def over_http() -> dict:
            r = httpx.post(o.url + "/v1/rearrange", json=body, timeout=600)
            r.raise_for_status()
            return r.json()["timings"]

        paths = [("in-process", in_process), ("HTTP services", over_http)]
        if args.ray:
            ray_url = stack.enter_context(ray_serve(args, p + 20, replicas=1))

            def over_ray() -> dict:
                r = httpx.post(ray_url + "/v1/rearrange", json=body, timeout=600)
                r.raise_for_status()
                return r.json()["timings"]

            paths.append(("Ray Serve", over_ray))
        for _, fn in paths:  # warm-up
            fn()
        runs: dict[str, list[tuple[float, dict]]] = {name: [] for name, _ in paths}
        for _ in range(args.repeats):
            for name, fn in paths:
                t0 = time.perf_counter()
                stages = fn()
                runs[name].append((time.perf_counter() - t0, stages))
        # After the side-by-side runs: in-process calls share the services' pipeline, which is single-threaded.
        throughput = bridge_throughput(o.url, args, p + 10) if args.robots else {}
        ray_rates = ray_throughput(args, body, p + 20) if args.ray and args.clients else {}
    print(f"model={args.model} device={models.info['device']} mode={args.mode} size={args.size} "
          f"steps={args.steps} repeats={args.repeats}")
    print("(in-process runs generation then inversion; the orchestrator runs them concurrently on one "
          "shared model, which serialises them on its single inference worker)")
    med = {}
    for name, rs in runs.items():
        med[name] = statistics.median(t for t, _ in rs)
        stages = {k: statistics.median(s[k] for _, s in rs if k in s) for k in ("generate", "invert", "match")}
        print(f"{name:14s}: {med[name]:7.3f} s   " + "  ".join(f"{k} {v:.3f}" for k, v in stages.items()))
    print(f"ratio HTTP / in-process: {med['HTTP services'] / med['in-process']:.3f}  (target <= 1.05)")
    if "Ray Serve" in med:
        print(f"ratio Ray Serve / HTTP: {med['Ray Serve'] / med['HTTP services']:.3f}  (target <= 1.05)")
    for replicas, (plans, seconds) in ray_rates.items():
        print(f"Ray Serve, {replicas} model replica(s), {args.clients} clients: {plans * 60 / seconds:6.1f} plans/min")
    for n, (plans, per_robot) in throughput.items():
        print(f"{n} robot(s) through the bridge: {plans * 60 / args.window:6.1f} plans/min "
              f"(per robot: {', '.join(str(c) for c in per_robot)} plans in {args.window:g} s)")


@contextmanager
def ray_serve(args, port: int, replicas: int):
    """deploy/ray/serve.yaml on a local Ray cluster with `replicas` model replicas (sharing the GPU, if any)."""
    from deploy.ray import run

    gpus = 0.0 if "cuda" not in engine_device(args) else 1.0 / replicas
    config = run.adjust(run.load_config(), port=port, host="127.0.0.1",
                        settings={"model": {"model": args.model, "device": args.device, "warmup": False}},
                        deployments={"model": {"num_replicas": replicas,
                                               "ray_actor_options": {"num_cpus": 0.25, "num_gpus": gpus}},
                                     "matcher": {"num_replicas": 1, "ray_actor_options": {"num_cpus": 0.25}},
                                     "orchestrator": {"num_replicas": 1, "ray_actor_options": {"num_cpus": 0.25}}})
    run.start(config)
    try:
        run.wait_running()
        url = f"http://127.0.0.1:{port}"
        while httpx.get(url + "/readyz", timeout=10).status_code != 200:
            time.sleep(0.5)
        yield url
    finally:
        run.stop()


def engine_device(args) -> str:
    from paca.models.device import resolve_device

    return str(resolve_device(args.device))


def ray_throughput(args, body: dict, port: int) -> dict[int, tuple[int, float]]:
    """Plans finished by `args.clients` concurrent callers in `args.window` seconds, per model replica count."""
    out = {}
    for replicas in (1, 2):
        with ray_serve(args, port, replicas) as url:
            httpx.post(url + "/v1/rearrange", json=body, timeout=600).raise_for_status()  # every replica warm
            done: list[float] = []
            stop = time.monotonic() + args.window

            t0 = time.monotonic()
            threads = [threading.Thread(target=_plan_until, args=(url, body, stop, done)) for _ in range(args.clients)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            out[replicas] = (len(done), time.monotonic() - t0)
    return out


def _plan_until(url: str, body: dict, stop: float, done: list[float]) -> None:
    with httpx.Client(timeout=600) as c:
        while time.monotonic() < stop:
            if c.post(url + "/v1/rearrange", json=body).status_code == 200:
                done.append(time.monotonic())


def bridge_throughput(orchestrator: str, args, port: int) -> dict[int, tuple[int, list[int]]]:
    """Robots re-observing without end (no iteration limit): plans delivered per window."""
    from apps.sim.robot import SimRobot
    from services.robot_bridge.app import create_app as bridge_app
    from services.robot_bridge.settings import BridgeSettings
    from services.zenoh_site.router import open_router

    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_router([endpoint])
    out = {}
    try:
        for n in (int(v) for v in args.robots.split(",")):
            settings = BridgeSettings(orchestrator_url=orchestrator, zenoh_connect=endpoint, steps=args.steps,
                                      max_iterations=10**6, goal_attempts=1, port=port + 1)
            with Server(bridge_app(settings), port + 1):
                robots = [SimRobot(f"bench{i}", connect=endpoint, mode=args.mode, seed=i, size=args.size,
                                   rate_hz=2.0).start() for i in range(n)]
                time.sleep(args.window)
                counts = [len(r.result.plans) for r in robots]
                for r in robots:
                    r.stop()
            out[n] = (sum(counts), counts)
    finally:
        router.close()
    return out


if __name__ == "__main__":
    main()
