"""PACA on Ray Serve: a local Ray cluster started here (2 CPUs), deploy/ray/serve.yaml with the tiny model and
a site API key.

The Serve endpoint must plan as the compose path does, check the key on every application's routes as the
compose path does, spread matcher work over its two replicas, replace a replica killed under load while
requests go on, and leave no Ray process behind.
"""

from __future__ import annotations

import os
import threading
import time

import httpx
import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="the Ray extra is not installed (pip install -e '.[ray]')")

from deploy.ray import run  # noqa: E402
from deploy.ray.deployments import REPLICA_HEADER  # noqa: E402
from paca import codec  # noqa: E402
from paca.scenes import make_goal_pair, top_down_camera  # noqa: E402
from paca.scenes.world import world_scene  # noqa: E402
from tests.conftest import free_port  # noqa: E402
from tests.test_bridge import PROMPT, SIZE, STEPS, orchestrator  # noqa: E402, F401
from tests.test_matcher_service import intrinsics, wire  # noqa: E402
from tests.test_matching import oracle  # noqa: E402

pytestmark = pytest.mark.timeout(900)
KEY = "ray-site-key"
AUTH = {"Authorization": f"Bearer {KEY}"}
TINY = {"model": "tiny", "device": "cpu", "max_side": 512, "warmup": False}


def ray_processes() -> list[str]:
    import psutil

    out = []
    for p in psutil.process_iter(["name", "cmdline"]):
        line = " ".join(p.info["cmdline"] or [])
        if p.info["name"] in ("raylet", "gcs_server") or "ray::" in line or "ray/_private/" in line:
            out.append(f"{p.pid} {line[:100]}")
    return out


@pytest.fixture(scope="module")
def serve_url():
    port = free_port()
    keyed = {"api_key": KEY}
    settings = {"model": TINY | keyed, "matcher": keyed, "orchestrator": keyed}
    config = run.adjust(run.load_config(), port=port, settings=settings, deployments={
        "model": {"num_replicas": 1, "ray_actor_options": {"num_cpus": 0.5, "num_gpus": 0}},
        # one request at a time per matcher replica, so concurrent requests must use both
        "matcher": {"num_replicas": 2, "max_ongoing_requests": 1, "ray_actor_options": {"num_cpus": 0.25}},
        "orchestrator": {"num_replicas": 1, "ray_actor_options": {"num_cpus": 0.25}}})
    run.start(config, num_cpus=2, num_gpus=0)
    try:
        run.wait_running(timeout_s=300)
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 180
        while httpx.get(url + "/readyz", timeout=10).status_code != 200:  # the model loads after Serve's start
            assert time.monotonic() < deadline, httpx.get(url + "/readyz", timeout=10).text
            time.sleep(0.5)
        yield url
    finally:
        run.stop()
    deadline = time.monotonic() + 30
    while (left := ray_processes()) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not left, f"Ray processes left after shutdown: {left}"


def test_the_local_cluster_is_this_machines_alone(serve_url, tmp_path):
    """Serve's proxy on loopback (serve.yaml's host), and a driver without the cluster's own token refused: Ray's
    GCS listens on every interface, and reaching it is running code."""
    import subprocess
    import sys

    import psutil

    port = int(serve_url.rsplit(":", 1)[1])
    listening = {c.laddr.ip for c in psutil.net_connections("inet") if c.status == "LISTEN" and c.laddr.port == port}
    assert listening == {"127.0.0.1"}, listening
    gcs = ray.get_runtime_context().gcs_address
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")} | {"HOME": str(tmp_path)}
    for extra in ({}, {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": "not-the-token"}, {"RAY_AUTH_MODE": "disabled"}):
        out = subprocess.run([sys.executable, "-c", f"import ray; ray.init(address={gcs!r}); print('joined')"],
                             env=env | extra, capture_output=True, text=True, timeout=120)
        assert out.returncode != 0 and "joined" not in out.stdout, (extra, out.stdout[-500:], out.stderr[-500:])
        assert "auth" in out.stderr.lower() or "token" in out.stderr.lower(), (extra, out.stderr[-800:])


def rearrange_body() -> dict:
    scene = world_scene(PROMPT, "3dof", 6, SIZE)
    fx, fy, cx, cy = scene.intrinsics
    frame = dict(color=codec.encode_rgb(scene.rgb), depth=codec.encode_depth_mm(scene.depth),
                 intrinsics=dict(fx=fx, fy=fy, cx=cx, cy=cy))
    return dict(prompt=PROMPT, seed=6, steps=STEPS, frame=frame)


def match_body() -> dict:
    real, goal, _ = make_goal_pair(["apple", "fork", "plate"], camera=top_down_camera(128), seed=3)
    return dict(mode="3dof", intrinsics=intrinsics(real),
                real=dict(objects=wire(oracle(real)), depth=codec.encode_depth_mm(real.depth)),
                goal=dict(objects=wire(oracle(goal))))


def test_the_serve_endpoint_plans_as_the_compose_path_does(serve_url, orchestrator):  # noqa: F811
    body = rearrange_body()
    via_ray = httpx.post(serve_url + "/v1/rearrange", json=body, headers=AUTH, timeout=300)
    via_http = httpx.post(orchestrator.url + "/v1/rearrange", json=body, timeout=300)
    assert via_ray.status_code == via_http.status_code == 200, via_ray.text
    a, b = via_ray.json(), via_http.json()
    assert via_ray.headers[REPLICA_HEADER].startswith("SERVE_REPLICA::orchestrator#orchestrator#")
    assert [(o["word"], o["instance"]) for o in a["objects"]] == [(o["word"], o["instance"]) for o in b["objects"]]
    assert a["objects"] and a["done"] == b["done"] and a["unmatched"] == b["unmatched"]
    for oa, ob in zip(a["objects"], b["objects"], strict=True):
        assert np.allclose(oa["pick"]["position"], ob["pick"]["position"], atol=1e-4)
        assert np.allclose(oa["place"]["position"], ob["place"]["position"], atol=1e-4)
        assert oa["within_tolerance"] == ob["within_tolerance"]
    assert sorted(u["reason"] for u in a["unmatched"]) == sorted(u["reason"] for u in b["unmatched"])
    assert a["goal"]["seed"] == b["goal"]["seed"]


def answering(url: str, body: dict, rounds: int = 10) -> set[str]:
    """The matcher replicas that answer rounds of concurrent requests (a busy replica makes Serve pick the other)."""
    seen: set[str] = set()
    with httpx.Client(timeout=120, headers=AUTH) as client:
        for _ in range(rounds):
            threads = [threading.Thread(target=lambda: seen.add(
                client.post(url + "/matcher/v1/match", json=body).headers[REPLICA_HEADER])) for _ in range(3)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            if len(seen) == 2:
                break
    return seen


WORK_ROUTES = ["/v1/rearrange", "/matcher/v1/match", "/model/generator/v1/generate", "/model/attention/v1/invert"]


def test_every_application_checks_the_key_on_its_routes(serve_url):
    """Serve hands each application its path under the route prefix (root_path /matcher, /model, and the model's
    own mounts): the key is judged on the route path all the same. Probes stay open."""
    for path in [*WORK_ROUTES, "/openapi.json", "/matcher/openapi.json", "/model/generator/metrics",
                 "/model/attention/docs"]:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": KEY}):
            r = httpx.request("GET" if not path.startswith(tuple(WORK_ROUTES)) else "POST", serve_url + path,
                              json={}, headers=headers, timeout=60)
            assert r.status_code == 401, (path, headers, r.status_code, r.text[:200])
    for path in WORK_ROUTES:  # with the key: the service's own checks of the empty body
        r = httpx.post(serve_url + path, json={}, headers=AUTH, timeout=60)
        assert r.status_code == 422, (path, r.text[:200])
    ok = httpx.post(serve_url + "/matcher/v1/match", json=match_body(), headers=AUTH, timeout=120)
    assert ok.status_code == 200 and ok.json()["objects"], ok.text[:200]
    for path in ("/healthz", "/readyz", "/matcher/healthz", "/matcher/readyz", "/model/generator/healthz",
                 "/model/attention/readyz"):
        assert httpx.get(serve_url + path, timeout=60).status_code == 200, path


def test_two_matcher_replicas_both_take_work_and_a_killed_one_is_replaced(serve_url):
    body = match_body()
    replicas = answering(serve_url, body)
    assert len(replicas) == 2, replicas  # Serve's router spreads requests over both

    statuses: list[int] = []
    stop = threading.Event()

    def load() -> None:
        with httpx.Client(timeout=120, headers=AUTH) as client:
            while not stop.is_set():
                statuses.append(client.post(serve_url + "/matcher/v1/match", json=body).status_code)

    plans: list[tuple[float, float, int, str]] = []  # (start, end, status, body): their matching goes through handles

    def plan() -> None:
        plan_body = rearrange_body()
        with httpx.Client(timeout=300, headers=AUTH) as client:
            while not stop.is_set():
                start = time.monotonic()
                r = client.post(serve_url + "/v1/rearrange", json=plan_body)
                plans.append((start, time.monotonic(), r.status_code, r.text))

    workers = [threading.Thread(target=load) for _ in range(2)] + [threading.Thread(target=plan)]
    for w in workers:
        w.start()
    time.sleep(2.0)
    before = len(statuses)
    killed = time.monotonic()
    ray.kill(ray.get_actor(sorted(replicas)[0], namespace="serve"), no_restart=True)
    deadline = time.monotonic() + 180
    while True:  # Serve's controller starts a new replica in its place
        running = ray.serve.status().applications["matcher"].deployments["matcher"].replica_states.get("RUNNING", 0)
        if running == 2 and len(statuses) > before + 12 and any(t > killed and c == 200 for _, t, c, _ in plans):
            break
        assert time.monotonic() < deadline, f"matcher not back to 2 replicas: {running}"
        time.sleep(0.5)
    stop.set()
    for w in workers:
        w.join(120)
    failed = [s for s in statuses if s != 200]
    assert len(failed) <= 2 and all(s in (500, 502, 503) for s in failed), failed  # only those in flight
    assert statuses[-10:] == [200] * 10
    # The orchestrator retries a call whose replica died; one it cannot place is a 503 naming the matcher.
    # Now and then Ray leaves a call sent to the dying replica unanswered: the plan in flight at the kill
    # may then end in the matcher's read timeout, a 504 naming it; no plan after the kill may.
    assert all(c == 200 or ("matcher" in text and (c == 503 or (c == 504 and start < killed)))
               for start, _, c, text in plans), plans
    assert sum(c == 504 for *_, c, _ in plans) <= 1, plans
    # The proxy's router hears of the new replica by long poll, a moment after the controller counts it RUNNING.
    deadline = time.monotonic() + 60
    while len(after := answering(serve_url, body)) < 2 and time.monotonic() < deadline:
        time.sleep(1.0)
    assert len(after) == 2 and sorted(replicas)[0] not in after  # the dead one's place is a new replica


def test_bad_input_through_serve_gets_the_orchestrators_own_422(serve_url):
    body = rearrange_body() | {"frame": {"color": codec.encode_rgb(np.zeros((40, 40, 3), np.uint8))},
                               "mode": "6dof"}
    r = httpx.post(serve_url + "/v1/rearrange", json=body, headers=AUTH, timeout=120)
    assert r.status_code == 422 and "depth" in r.text  # the orchestrator's own checks, through the proxy


async def _through_handles(app: str, path: str, **kwargs) -> httpx.Response:
    from deploy.ray.handles import HandleTransport

    async with httpx.AsyncClient(mounts={f"http://{app}": HandleTransport(app)}, headers=AUTH) as client:
        return await client.post(f"http://{app}{path}", **kwargs)


def test_handles_answer_as_http_does_and_fail_as_the_clients_expect(serve_url):
    import asyncio

    body = match_body()
    direct = httpx.post(serve_url + "/matcher/v1/match", json=body, headers=AUTH, timeout=120)
    handled = asyncio.run(_through_handles("matcher", "/v1/match", json=body, timeout=120))
    assert handled.status_code == direct.status_code == 200
    assert handled.json()["objects"] == direct.json()["objects"]
    assert handled.headers[REPLICA_HEADER].startswith("SERVE_REPLICA::matcher#matcher#")
    bad = asyncio.run(_through_handles("matcher", "/v1/match", json=body | {"mode": "4dof"}, timeout=120))
    assert bad.status_code == 422 and "mode" in bad.text  # the service's own refusal, whole
    slow = dict(prompt=PROMPT, seed=1, steps=50)
    with pytest.raises(httpx.ReadTimeout):  # what the orchestrator's clients turn into a 504 naming the service
        asyncio.run(_through_handles("model", "/generator/v1/generate", json=slow,
                                     timeout=httpx.Timeout(0.05, connect=5)))
    with pytest.raises(httpx.ConnectError, match="nowhere"):  # retried, then a 503 naming the service
        asyncio.run(_through_handles("nowhere", "/v1/match", json=body, timeout=10))
