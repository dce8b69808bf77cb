"""Every service checks the API key and the body size before it reads the body; costly asks are refused.

The key is judged on the route path, so a service mounted under a prefix (Ray Serve's route prefix, the
`model` application's mounts; tests/test_ray.py has Serve itself) is guarded as on its own port.
"""

import socket
import time

import httpx
import pytest
from fastapi import FastAPI

from paca.errors import InputError
from paca.limits import check_cost
from paca.models import ModelSpec
from services.attention.app import create_app as attention_app
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.generator.app import create_app as generator_app
from services.generator.settings import GeneratorSettings
from services.matcher.app import create_app as matcher_app
from services.matcher.settings import MatcherSettings
from services.orchestrator.app import create_app as orchestrator_app
from services.orchestrator.settings import OrchestratorSettings
from tests.conftest import live_server
from tests.test_orchestrator import frame

KEY = "correct horse battery staple"
AUTH = {"Authorization": f"Bearer {KEY}"}
PROMPT = "apple, orange, plate"
LIMIT = 256 * 1024


@pytest.fixture(scope="module")
def keyed():
    """The whole stack with one site key; the orchestrator passes it on."""
    engine = Engine(ModelSpec(model="tiny", device="cpu"), queue_size=4)
    common = dict(api_key=KEY, max_body_bytes=LIMIT)
    with (live_server(generator_app(GeneratorSettings(device="cpu", max_cost=2.0, **common), engine)) as g,
          live_server(attention_app(AttentionSettings(device="cpu", **common), engine)) as a,
          live_server(matcher_app(MatcherSettings(**common))) as m):
        orch = orchestrator_app(OrchestratorSettings(generator_url=g, attention_url=a, matcher_url=m, **common))
        with live_server(orch, ready_path="/healthz") as o:
            yield {"generator": g, "attention": a, "matcher": m, "orchestrator": o}


ROUTES = {"generator": "/v1/generate", "attention": "/v1/invert", "matcher": "/v1/match",
          "orchestrator": "/v1/rearrange"}


def raw(url: str, head: str, timeout: float = 5.0) -> tuple[int, float]:
    """Send only a request head (a body promised, never sent); the status and how long the answer took."""
    host, port = url.removeprefix("http://").split(":")
    t0 = time.monotonic()
    with socket.create_connection((host, int(port)), timeout=timeout) as s:
        s.sendall(head.encode())
        status = int(s.recv(4096).split(b" ", 2)[1])
    return status, time.monotonic() - t0


@pytest.mark.parametrize("service", list(ROUTES))
def test_no_key_is_401_before_the_body_is_read(keyed, service):
    url = keyed[service]
    r = httpx.post(url + ROUTES[service], json={"prompt": PROMPT}, timeout=10)
    assert r.status_code == 401 and "API key" in r.json()["detail"]
    assert r.headers["www-authenticate"] == "Bearer"
    wrong = httpx.post(url + ROUTES[service], json={}, headers={"Authorization": "Bearer nope"}, timeout=10)
    assert wrong.status_code == 401
    # a head that promises 10 GB and sends none of it is answered at once, not after a read timeout
    status, took = raw(url, f"POST {ROUTES[service]} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                            "Content-Length: 10000000000\r\n\r\n")
    assert status == 401 and took < 2.0
    assert httpx.get(url + "/healthz", timeout=10).status_code == 200  # health stays open
    assert httpx.get(url + "/metrics", timeout=10).status_code == 401  # PACA_PROTECT_METRICS, on by default
    assert httpx.get(url + "/metrics", headers=AUTH, timeout=10).status_code == 200


@pytest.mark.parametrize("service", list(ROUTES))
def test_every_route_but_the_probes_needs_the_key(keyed, service):
    url = keyed[service]
    for path in ("/openapi.json", "/docs", "/redoc", "/metrics", "/nowhere", "/healthz/", "/healthzx", "/v1"):
        r = httpx.get(url + path, timeout=10)
        assert r.status_code == 401, (path, r.status_code)
    assert httpx.get(url + "/openapi.json", headers=AUTH, timeout=10).status_code == 200
    assert httpx.get(url + "/nowhere", headers=AUTH, timeout=10).status_code == 404
    assert httpx.get(url + "/healthz", timeout=10).status_code == 200
    assert httpx.get(url + "/readyz", timeout=10).status_code in (200, 503)  # open, whatever it says


def test_a_mounted_service_checks_the_key_on_its_route_path(keyed):
    """As Ray Serve runs them: a root path (Serve's route prefix) and mounts (the `model` application's
    /generator and /attention). The route a request reaches needs the key, whatever prefix is before it."""
    engine_apps = {"generator": generator_app(GeneratorSettings(device="cpu", api_key=KEY)),
                   "matcher": matcher_app(MatcherSettings(api_key=KEY))}
    parent = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)
    parent.mount("/model/generator", engine_apps["generator"])
    parent.mount("/matcher", engine_apps["matcher"])
    with live_server(parent, ready_path="/matcher/healthz", root_path="/serve") as url:
        for path in ("/matcher/v1/match", "/model/generator/v1/generate"):
            assert httpx.post(url + path, json={}, timeout=10).status_code == 401, path
            wrong = httpx.post(url + path, json={}, headers={"Authorization": "Bearer nope"}, timeout=10)
            assert wrong.status_code == 401, path
            keyed_call = httpx.post(url + path, json={}, headers=AUTH, timeout=10)
            assert keyed_call.status_code == 422, (path, keyed_call.text)  # through the guard, to the service's checks
        assert httpx.get(url + "/matcher/metrics", timeout=10).status_code == 401
        assert httpx.get(url + "/matcher/openapi.json", timeout=10).status_code == 401
        assert httpx.get(url + "/matcher/healthz", timeout=10).status_code == 200
        assert httpx.get(url + "/model/generator/readyz", timeout=10).status_code in (200, 503)


def test_metrics_can_be_opened_alone(keyed):
    with live_server(matcher_app(MatcherSettings(api_key=KEY, protect_metrics=False))) as url:
        assert httpx.get(url + "/metrics", timeout=10).status_code == 200
        assert httpx.get(url + "/openapi.json", timeout=10).status_code == 401
        assert httpx.post(url + "/v1/match", json={}, timeout=10).status_code == 401


def test_a_request_id_is_kept_only_when_it_is_a_plain_token(keyed):
    url = keyed["matcher"]
    kept = httpx.get(url + "/healthz", headers={"X-Request-ID": "abc-123.x:y"}, timeout=10)
    assert kept.headers["x-request-id"] == "abc-123.x:y"
    for given in ("two words", "x" * 129, "forged\tINFO line", "é".encode()):
        r = httpx.get(url + "/healthz", headers={"X-Request-ID": given}, timeout=10)
        assert r.headers["x-request-id"] not in (given, "é") and len(r.headers["x-request-id"]) == 32, given


@pytest.mark.parametrize("service", list(ROUTES))
def test_a_body_over_the_limit_is_413_by_its_length_or_as_it_streams(keyed, service):
    url = keyed[service]
    status, took = raw(url, f"POST {ROUTES[service]} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {KEY}\r\n"
                            f"Content-Type: application/json\r\nContent-Length: {LIMIT + 1}\r\n\r\n")
    assert status == 413 and took < 2.0

    def chunks():  # no Content-Length: chunked transfer, counted as it arrives
        yield b'{"prompt": "'
        for _ in range(LIMIT // 1024 + 2):
            yield b"a" * 1024
        yield b'"}'

    r = httpx.post(url + ROUTES[service], content=chunks(), headers=AUTH | {"content-type": "application/json"},
                   timeout=30)
    assert r.status_code == 413 and "PACA_MAX_BODY_BYTES" in r.json()["detail"]


def test_the_orchestrator_passes_the_key_on(keyed):
    body = dict(prompt=PROMPT, steps=4, frame=frame())
    r = httpx.post(keyed["orchestrator"] + "/v1/rearrange", json=body, headers=AUTH, timeout=120)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert {o["word"] for o in plan["objects"]} | {u["word"] for u in plan["unmatched"]} == set(PROMPT.split(", "))


def test_a_small_budget_shows_what_a_request_costs():
    with pytest.raises(InputError) as err:
        check_cost(3, 64, 5, 0.05, "(goal_attempts + 2) x steps x work_size^2")
    assert "= 0.061 megapixel-steps, over this service's budget of 0.05" in err.value.message  # was "= 0"


def test_a_request_over_the_cost_budget_is_422_naming_its_fields(keyed):
    costly = dict(prompt=PROMPT, steps=200, goal_attempts=8, work_size=1024, frame=frame())
    r = httpx.post(keyed["orchestrator"] + "/v1/rearrange", json=costly, headers=AUTH, timeout=30)
    assert r.status_code == 422, r.text
    err = r.json()["detail"][0]
    assert err["loc"] == ["body", "steps"] and "goal_attempts" in err["msg"] and "work_size" in err["msg"]
    assert "2097" in err["msg"]  # (8 + 2) x 200 x 1024^2 / 1e6
    # the generator's own budget (2 here): 50 steps at 256^2 is 3.3 megapixel-steps
    r = httpx.post(keyed["generator"] + "/v1/generate", json=dict(prompt=PROMPT, steps=50, work_size=256),
                   headers=AUTH, timeout=30)
    assert r.status_code == 422 and "PACA_MAX_COST" in r.json()["detail"][0]["msg"]
    ok = httpx.post(keyed["generator"] + "/v1/generate", json=dict(prompt=PROMPT, steps=4), headers=AUTH, timeout=60)
    assert ok.status_code == 200, ok.text


def test_a_decompression_bomb_is_a_422_naming_its_field(keyed):
    """A PNG of 100 bytes that declares 60000x60000 pixels, in every image field a client sends."""
    import base64

    from tests.test_codec import bomb

    png, depth = (base64.b64encode(bomb(depth16=d)).decode() for d in (False, True))
    reps = {"objects": {"apple": {"region": png, "core": png}}}
    cases = [("orchestrator", "/v1/rearrange", dict(prompt=PROMPT, steps=4, frame=frame() | {"color": png}),
              ["body", "frame", "color"]),
             ("orchestrator", "/v1/rearrange", dict(prompt=PROMPT, steps=4, frame=frame() | {"depth": depth}),
              ["body", "frame", "depth"]),
             ("generator", "/v1/generate", dict(prompt=PROMPT, steps=4, mode="6dof", image=png), ["body", "image"]),
             ("attention", "/v1/invert", dict(prompt=PROMPT, steps=4, image=png), ["body", "image"]),
             ("matcher", "/v1/match", dict(mode="3dof", real=reps, goal=reps),
              ["body", "real", "objects", "apple", "region"])]
    for service, route, body, loc in cases:
        r = httpx.post(keyed[service] + route, json=body, headers=AUTH, timeout=60)
        assert r.status_code == 422, (service, loc, r.status_code, r.text[:300])
        err = r.json()["detail"][0]
        assert err["loc"] == loc, (service, err)
        assert "exceeds limit" in err["msg"] or "more than" in err["msg"], err
    assert httpx.get(keyed["orchestrator"] + "/healthz", timeout=10).status_code == 200
