"""The `paca` command: serve the services, run the demo."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

SERVICES = ("generator", "attention", "matcher", "orchestrator")


# name -> (app factory module, settings class name)
APPS = {
    "generator": ("services.generator.app", "services.generator.settings", "GeneratorSettings"),
    "attention": ("services.attention.app", "services.attention.settings", "AttentionSettings"),
    "matcher": ("services.matcher.app", "services.matcher.settings", "MatcherSettings"),
    "orchestrator": ("services.orchestrator.app", "services.orchestrator.settings", "OrchestratorSettings"),
}


def _app(name: str):
    """The service's settings (from the environment) and its app."""
    import importlib

    app_mod, settings_mod, settings_cls = APPS[name]
    settings = getattr(importlib.import_module(settings_mod), settings_cls)()
    return settings, importlib.import_module(app_mod).create_app(settings)


def _serve(args: argparse.Namespace) -> int:
    from services.common.serve import serve

    names = list(dict.fromkeys(args.names))
    if args.port is not None and len(names) > 1:
        print("--port applies to a single service; set PACA_<SERVICE>_PORT for each instead", file=sys.stderr)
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
    from paca.demo import run_demo
    from services.common.settings import ModelServiceSettings

    run_demo(args.out, ModelServiceSettings().model_spec(), size=args.size, steps=args.steps, seed=args.seed)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="paca", description="PACA: tidy a table from a sentence")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("serve", help="run services (several names: one process, one shared model)")
    p.add_argument("names", nargs="+", choices=SERVICES)
    p.add_argument("--host", default=None)
    p.add_argument("--port", type=int, default=None)
    p.add_argument("--log-level", default="info")
    p.set_defaults(func=_serve)
    d = sub.add_parser("demo", help="the method in-process on a synthetic scene; writes pictures")
    d.add_argument("--out", default="out/demo")
    d.add_argument("--size", type=int, default=256)
    d.add_argument("--steps", type=int, default=50)
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
