"""The `paca` command: serve the services, run the demo."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from pathlib import Path

from paca.limits import GOAL_ATTEMPTS, MODES

SERVICES = ("generator", "attention", "matcher", "orchestrator", "robot-bridge")


# name -> (app factory module, settings class name)
APPS = {
    "generator": ("services.generator.app", "services.generator.settings", "GeneratorSettings"),
    "attention": ("services.attention.app", "services.attention.settings", "AttentionSettings"),
    "matcher": ("services.matcher.app", "services.matcher.settings", "MatcherSettings"),
    "orchestrator": ("services.orchestrator.app", "services.orchestrator.settings", "OrchestratorSettings"),
    "robot-bridge": ("services.robot_bridge.app", "services.robot_bridge.settings", "BridgeSettings"),
}


def _settings_classes(names: list[str]) -> dict:
    import importlib

    return {n: getattr(importlib.import_module(APPS[n][1]), APPS[n][2]) for n in names}


def _one_environment(names: list[str], how: str) -> str | None:
    """Why these services cannot read one environment as it is (None if they can): a variable several of them
    read with different defaults would give them one port, or one timeout where the chain needs the bridge's
    longest (docs/settings.md, "One environment, several services")."""
    import os

    from services.common.settings import other_names, shared_variables

    classes = _settings_classes(names)
    problems = []
    for variable, defaults in shared_variables(classes, os.environ).items():
        readers = ", ".join(f"{n} ({d})" for n, d in defaults.items())
        instead = other_names(classes, variable)
        fix = (f"unset it and set {', '.join(instead)} instead" if instead else
               "unset it, or run those services as separate `paca serve NAME` processes to set it for each")
        problems.append(f"{variable} is read by {readers}: one value would give them all the same; {fix}")
    return f"{how}: " + "; ".join(problems) if problems else None


def _app(name: str):
    """The service's settings (from the environment) and its app."""
    import importlib

    app_mod, settings_mod, settings_cls = APPS[name]
    settings = getattr(importlib.import_module(settings_mod), settings_cls)()
    return settings, importlib.import_module(app_mod).create_app(settings)


def _serve_all(args: argparse.Namespace) -> int:
    """Every service on loopback, one shared model, and an embedded zenoh router."""
    from services.common.serve import serve
    from services.zenoh_site.router import RouterSettings, open_router

    refused = _one_environment(list(APPS), "paca serve all")
    if refused:
        print(refused, file=sys.stderr)
        return 2
    settings = {name: _app(name)[0] for name in APPS}
    host = args.host or settings["orchestrator"].host  # --host, else PACA_HOST (127.0.0.1)
    urls = {n: f"http://{host}:{settings[n].port}" for n in ("generator", "attention", "matcher", "orchestrator")}
    router = RouterSettings()
    settings["orchestrator"] = settings["orchestrator"].model_copy(update={
        "generator_url": urls["generator"], "attention_url": urls["attention"], "matcher_url": urls["matcher"]})
    bridge = {"orchestrator_url": urls["orchestrator"], "zenoh_connect": router.router_listen}
    if router.router_site is not None and settings["robot-bridge"].zenoh_identity is None:
        bridge["zenoh_identity"] = router.router_site / "bridge"  # the site's own bridge identity
    settings["robot-bridge"] = settings["robot-bridge"].model_copy(update=bridge)
    import importlib

    apps = []
    for name, (app_mod, _, _) in APPS.items():
        s = settings[name]
        apps.append((importlib.import_module(app_mod).create_app(s), host, s.port))
        print(f"paca {name}: http://{host}:{s.port}", flush=True)
    session = open_router(router.endpoints(), router.router_site)
    print(f"paca zenoh router: {router.router_listen}", flush=True)
    try:
        asyncio.run(serve(apps, log_level=args.log_level))
    finally:
        session.close()
    return 0


def _router(args: argparse.Namespace) -> int:
    """A zenoh router alone, as `paca serve all` embeds it: for sites without zenohd, and the soak."""
    import signal
    import threading

    from services.zenoh_site.router import RouterSettings, open_router

    router = RouterSettings()
    session = open_router(router.endpoints(), router.router_site)
    site = f" (site {router.router_site}: mutual TLS, access by identity)" if router.router_site else ""
    print(f"paca zenoh router: {router.router_listen}{site}", flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stop.wait()
    session.close()
    return 0


def _serve_ray(args: argparse.Namespace) -> int:
    """deploy/ray/serve.yaml on a Ray cluster: a local one by default, or `--ray-address`'s; until Ctrl-C."""
    import signal
    import threading

    try:
        from deploy.ray import run
    except ImportError as exc:
        print(f"paca serve --ray needs the Ray extra: pip install -e '.[ray]' ({exc})", file=sys.stderr)
        return 2
    if args.names:
        print("--ray serves every service (deploy/ray/serve.yaml): give no names", file=sys.stderr)
        return 2
    config = run.load_config(args.ray_config) if args.ray_config else run.load_config()
    deployments = {}
    if args.ray_address is None:  # this machine alone: logical CPUs small enough for a laptop, GPUs as found
        import torch

        gpus = args.num_gpus if args.num_gpus is not None else float(torch.cuda.is_available())
        deployments = {"model": {"ray_actor_options": {"num_cpus": 0.5, "num_gpus": gpus}},
                       "matcher": {"ray_actor_options": {"num_cpus": 0.25}},
                       "orchestrator": {"ray_actor_options": {"num_cpus": 0.25}}}
    elif args.num_gpus is not None:
        deployments = {"model": {"ray_actor_options": {"num_gpus": args.num_gpus}}}
    port = args.port if args.port is not None else config["http_options"]["port"]
    config = run.adjust(config, port=port, host=args.host, deployments=deployments)
    run.start(config, address=args.ray_address)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        run.wait_running()
        host = args.host or config["http_options"]["host"]
        print(f"paca on Ray Serve: http://{host}:{port} (orchestrator), /model/generator, /model/attention, "
              "/matcher", flush=True)
        stop.wait()
    finally:
        run.stop()
    return 0


def _serve(args: argparse.Namespace) -> int:
    from services.common.serve import serve

    if args.ray:
        return _serve_ray(args)
    unknown = [n for n in args.names if n not in (*SERVICES, "all")]
    if not args.names or unknown:
        print(f"name the services to serve: {', '.join(SERVICES)}, or all, or --ray"
              + (f" (not {', '.join(unknown)})" if unknown else ""), file=sys.stderr)
        return 2
    names = list(dict.fromkeys(args.names))
    if "all" in names:
        if len(names) > 1 or args.port is not None:
            print("'all' runs every service on its own port: give it alone, without --port", file=sys.stderr)
            return 2
        return _serve_all(args)
    if args.port is not None and len(names) > 1:
        print("--port applies to a single service; set PACA_<SERVICE>_PORT for each instead", file=sys.stderr)
        return 2
    refused = _one_environment(names, f"paca serve {' '.join(names)}") if len(names) > 1 else None
    if refused:
        print(refused, file=sys.stderr)
        return 2
    apps = []
    for name in names:
        # Services in one process with the same weights share one engine (one model, one queue).
        settings, app = _app(name)
        host = args.host or settings.host
        port = args.port if args.port is not None else settings.port
        apps.append((app, host, port))
        print(f"paca {name}: http://{host}:{port}  ({getattr(settings, 'model', 'cpu')})", flush=True)
    asyncio.run(serve(apps, log_level=args.log_level))
    return 0


def _demo(args: argparse.Namespace) -> int:
    if args.in_process:
        from apps.demo import run_demo
        from services.common.settings import ModelServiceSettings

        run_demo(args.out, ModelServiceSettings().model_spec(), size=args.size, steps=args.steps, seed=args.seed)
        return 0
    from apps.sim.demo import run_stack_demo

    return run_stack_demo(args.out, mode=args.mode, size=args.size, steps=args.steps, seed=args.seed,
                          iterations=args.iterations, timeout_s=args.timeout, teleport=args.teleport,
                          tool=args.tool)


def _rearrange(args: argparse.Namespace) -> int:
    import base64
    import json

    from PIL import Image

    from paca import codec
    from paca.errors import InputError
    from paca.models import load_models
    from paca.rearrange import rearrange
    from services.common.settings import ModelServiceSettings

    def b64(path: str) -> str:
        return base64.b64encode(Path(path).read_bytes()).decode("ascii")

    k = tuple(float(v) for v in args.intrinsics.split(",")) if args.intrinsics else None
    if k is not None and len(k) != 4:
        print("--intrinsics takes fx,fy,cx,cy", file=sys.stderr)
        return 2
    try:
        # the services' decoders, with their checks: a depth that is not 16-bit millimetres is refused
        rgb = codec.decode_rgb(b64(args.rgb), "--rgb")
        depth = codec.decode_depth_mm(b64(args.depth), "--depth") if args.depth else None
        settings = ModelServiceSettings()
        models = load_models(settings.model_spec(), depth=args.mode == "6dof")
        out = rearrange(models, args.prompt, rgb, depth=depth, intrinsics=k, mode=args.mode, seed=args.seed,
                        steps=args.steps, goal_attempts=args.goal_attempts,
                        work_size=args.work_size or settings.work_size, fit=args.fit or settings.fit)
    except InputError as exc:
        print(f"paca rearrange: {exc}", file=sys.stderr)
        return 2
    plan = out.match.to_dict() | {"done": out.done, "goal_seed": out.goal.seed, "timings": out.timings,
                                  "framing": out.real.framing.to_dict() if out.real.framing else None}
    text = json.dumps(plan, indent=2)
    if args.out:
        Path(args.out).write_text(text)
        Image.fromarray(out.goal.image).save(Path(args.out).with_suffix(".goal.png"))
    print(text)
    return 0


def _train_toy(args: argparse.Namespace) -> int:
    from paca.train.toy import train_toy

    meta = train_toy(Path(args.out), schedule=args.schedule, seed=args.seed)
    seconds = sum(meta["seconds"].values())
    print(f"toy model ({args.schedule} schedule) written to {Path(args.out).resolve()} in {seconds / 60:.1f} min")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="paca", description="PACA: tidy a table from a sentence")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("serve", help="run services (several names: one process, one shared model)")
    p.add_argument("names", nargs="*", metavar="NAME", help=f"one or more of {', '.join(SERVICES)}, or all")
    p.add_argument("--host", default=None)
    p.add_argument("--port", type=int, default=None)
    p.add_argument("--ray", action="store_true", help="every service as Ray Serve deployments (deploy/ray/serve.yaml)"
                   " on a local Ray cluster, or the one at --ray-address; needs pip install -e '.[ray]'")
    p.add_argument("--ray-address", default=None, help="a running Ray cluster (e.g. ray://head:10001 or auto)")
    p.add_argument("--ray-config", default=None, help="a Serve config other than deploy/ray/serve.yaml")
    p.add_argument("--num-gpus", type=float, default=None, help="GPUs per model replica (fractions share a card; "
                   "default: the config's, or on a local cluster 1 with CUDA, else 0)")
    p.add_argument("--log-level", default="info")
    p.set_defaults(func=_serve)
    z = sub.add_parser("router", help="a zenoh router alone (PACA_ROUTER_LISTEN; PACA_ROUTER_SITE for TLS and "
                       "access by identity)")
    z.set_defaults(func=_router)
    d = sub.add_parser("demo", help="the whole stack and a simulated robot over zenoh; writes plan and pictures")
    d.add_argument("--out", default="out/demo")
    d.add_argument("--in-process", action="store_true", help="the method without services, both modes")
    d.add_argument("--mode", default="3dof", choices=MODES,
                   help="3dof by default, where the toy model ends the most tasks in place")
    d.add_argument("--size", type=int, default=64, help="image side (the toy model's is 64)")
    d.add_argument("--steps", type=int, default=50)
    # Goals are samples and the toy model misses some (seed 3's 3-DoF task hunts an apple to INCOMPLETE):
    # the default is a seed whose task ends DONE in both modes on the physics arm (3-DoF after 2 plans,
    # 6-DoF after 4); bench/physics.py counts how often tasks end in place.
    d.add_argument("--seed", type=int, default=0, help="scene and goal seed")
    d.add_argument("--iterations", type=int, default=10,
                   help="re-observations before the bridge gives up (its own default, PACA_MAX_ITERATIONS)")
    d.add_argument("--timeout", type=float, default=600.0, help="seconds the robot waits for its task to end")
    d.add_argument("--teleport", action="store_true", help="the robot without an arm: the toy world's table, each "
                   "object moved by its plan's transform (the default is an xArm 6 in pybullet)")
    d.add_argument("--tool", choices=("suction", "gripper"), default="suction", help="the arm's tool")
    d.set_defaults(func=_demo)
    from apps.certs import add_arguments as add_certs_arguments
    from apps.certs import run_certs
    from apps.sim.cli import add_arguments, run_sim_robot

    certs = sub.add_parser("certs", help="a site's zenoh certificates and the router's access rules; enrol robots")
    add_certs_arguments(certs)
    certs.set_defaults(func=run_certs)
    sim = sub.add_parser("sim-robot", help="a simulated robot: synthetic frames and a task over zenoh, executes plans")
    add_arguments(sim)
    sim.set_defaults(func=run_sim_robot)
    from apps.replay import add_arguments as add_replay_arguments
    from apps.replay import run_replay

    rp = sub.add_parser("replay", help="play a bridge's recording (MCAP) back to a bridge as a robot; --check "
                        "compares the plans")
    add_replay_arguments(rp)
    rp.set_defaults(func=run_replay)
    r = sub.add_parser("rearrange", help="plan one frame in-process: pick and place poses as JSON")
    r.add_argument("--rgb", required=True, help="PNG or JPEG, any size (16 to 4096 px a side)")
    r.add_argument("--depth", help="16-bit PNG in millimetres")
    r.add_argument("--intrinsics", help="fx,fy,cx,cy in pixels")
    r.add_argument("--prompt", required=True)
    r.add_argument("--mode", default="3dof", choices=MODES)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--steps", type=int, default=50)
    r.add_argument("--goal-attempts", type=int, default=GOAL_ATTEMPTS,
                   help="goals from seed, seed + 1, ... until one places every object (1: the first goal)")
    r.add_argument("--work-size", type=int, help="side the model runs at (default: PACA_WORK_SIZE, else native)")
    r.add_argument("--fit", choices=["crop", "pad"], help="how the frame becomes the working square "
                                                         "(default: PACA_FIT, else crop)")
    r.add_argument("--out", help="write the plan here (and the goal next to it)")
    r.set_defaults(func=_rearrange)
    t = sub.add_parser("train-toy", help="train the embedded toy model from scratch (save_pretrained folders)")
    t.add_argument("--out", default="models/toy")
    t.add_argument("--schedule", default="full", choices=["full", "short"], help="short: a minute, for tests")
    t.add_argument("--seed", type=int, default=0)
    t.set_defaults(func=_train_toy)
    args = parser.parse_args(argv)
    from services.common.logs import configure

    configure(logging.INFO)
    logging.getLogger("httpx").setLevel(logging.WARNING)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
