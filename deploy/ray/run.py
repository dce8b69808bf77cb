"""A PACA Serve config on a Ray cluster: a local one started here (`paca serve --ray`, the tests), or one
reached by address. What `serve run CONFIG` does, with the config's deployments adjustable before it is sent."""

from __future__ import annotations

import copy
import os
import secrets
import time
from pathlib import Path
from typing import Any

import yaml

SERVE_YAML = Path(__file__).with_name("serve.yaml")
APPLICATIONS = ("model", "matcher", "orchestrator")


def load_config(path: str | Path = SERVE_YAML) -> dict[str, Any]:
    return yaml.safe_load(Path(path).read_text())


def application(config: dict[str, Any], name: str) -> dict[str, Any]:
    return next(a for a in config["applications"] if a["name"] == name)


def adjust(config: dict[str, Any], *, port: int | None = None, host: str | None = None,
           settings: dict[str, dict[str, Any]] | None = None,
           deployments: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """A copy of `config` with the proxy's port, applications' settings and deployments' options replaced
    (`deployments={"matcher": {"num_replicas": 2}}` drops that deployment's autoscaling)."""
    out = copy.deepcopy(config)
    if port is not None:
        out["http_options"]["port"] = port
    if host is not None:
        out["http_options"]["host"] = host
    for name, values in (settings or {}).items():
        args = application(out, name).setdefault("args", {})
        args["settings"] = {**(args.get("settings") or {}), **values}
    for name, options in (deployments or {}).items():
        deployment = application(out, name)["deployments"][0]
        if "num_replicas" in options:
            deployment.pop("autoscaling_config", None)
        for key, value in options.items():
            if key == "ray_actor_options":
                deployment[key] = {**deployment.get(key, {}), **value}
            else:
                deployment[key] = value
    return out


def start(config: dict[str, Any], *, address: str | None = None, num_cpus: float | None = None,
          num_gpus: float | None = None) -> None:
    """Connect to (or start) a Ray cluster and submit `config`, as `serve run` does; see `wait_running`.

    A cluster started here is this machine's alone: it runs no dashboard, and it requires a fresh token of
    its own (Ray's token authentication, on by default for a local cluster since Ray 2.59; `RAY_AUTH_TOKEN` in
    the environment its processes inherit) unless `RAY_AUTH_MODE`/`RAY_AUTH_TOKEN` say otherwise. Ray's GCS
    and raylets listen on every interface, and Ray names its node by the machine's address even when asked
    for 127.0.0.1 (Ray 2.60 has no setting for either): the token is what keeps another machine, or another
    user of this one, from running code on them.
    """
    import ray
    from ray.serve._private.api import serve_start
    from ray.serve.config import gRPCOptions
    from ray.serve.schema import ServeDeploySchema

    schema = ServeDeploySchema.model_validate(config)
    if not ray.is_initialized():
        # Ray turns token authentication on for a new local cluster unless told otherwise
        if address is None and os.environ.get("RAY_AUTH_MODE", "token") == "token":
            os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))  # not ~/.ray/auth_token, written 0644
        ray.init(address=address, num_cpus=num_cpus, num_gpus=num_gpus, namespace="serve",
                 include_dashboard=False, log_to_driver=False)
    client = serve_start(http_options=schema.http_options.model_dump(), proxy_location=schema.proxy_location,
                         grpc_options=gRPCOptions(**schema.grpc_options.model_dump()))
    client.deploy_apps(schema, _blocking=False)


def wait_running(names: tuple[str, ...] = APPLICATIONS, timeout_s: float = 300.0) -> None:
    """Until every application runs; a failed deployment raises with Serve's message."""
    from ray import serve

    deadline = time.monotonic() + timeout_s
    while True:
        apps = serve.status().applications
        states = {n: apps[n].status if n in apps else "NOT_STARTED" for n in names}
        failed = {n: apps[n].message for n in names if n in apps and apps[n].status == "DEPLOY_FAILED"}
        if failed:
            raise RuntimeError(f"Serve applications failed: {failed}")
        if all(s == "RUNNING" for s in states.values()):
            return
        if time.monotonic() > deadline:
            raise TimeoutError(f"Serve applications not running after {timeout_s:g} s: {states}")
        time.sleep(0.5)


def stop() -> None:
    """Serve's applications and proxy, then the Ray processes this driver started."""
    import ray
    from ray import serve

    if ray.is_initialized():
        serve.shutdown()
        ray.shutdown()
