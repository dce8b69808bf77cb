"""Schemathesis against every service's live OpenAPI: a short, seeded run each, no 5xx and no hang.

Real apps on real uvicorn servers (tiny model, CPU), fuzzed through their own `/openapi.json` with the
site's API key, so cases get past the guard and reach the handlers. Responses must also keep to the
schema: documented status codes, content types and bodies. Valid cases carry real PNGs where the schema
only says "string" (base64 noise never gets past the decoder), so they reach the model and the matcher.
"""

from __future__ import annotations

import os
from contextlib import ExitStack

import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from paca import codec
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
from services.robot_bridge.app import create_app as bridge_app
from services.robot_bridge.settings import BridgeSettings
from tests.conftest import live_server
from tests.test_bridge import Router

KEY = "fuzz-key"
AUTH = {"Authorization": f"Bearer {KEY}"}
# Valid cases per operation (invalid ones: two thirds as many), and a seed for a longer, new run than make
# test's derandomized one: FUZZ_EXAMPLES=200 FUZZ_SEED=7 .venv/bin/pytest --timeout 0 tests/test_api_fuzz.py
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "15"))
SEED = os.environ.get("FUZZ_SEED")
TIMEOUT_S = 30.0  # one request; a hang fails the case (a slow service answers its 504 first: it has 20 s)
SERVICES = ["generator", "attention", "matcher", "orchestrator", "robot-bridge"]
# A small budget so the largest legal request stays quick on a CPU: 64 px work, few steps.
LIMITS = dict(api_key=KEY, max_cost=0.05, request_timeout_s=20.0)
MODEL = dict(device="cpu", max_side=64) | LIMITS
HEALTH = [("GET", "/healthz"), ("GET", "/readyz"), ("GET", "/metrics")]
WORK = {"generator": [("POST", "/v1/generate")], "attention": [("POST", "/v1/invert")],
        "matcher": [("POST", "/v1/match")], "orchestrator": [("POST", "/v1/rearrange")], "robot-bridge": []}
# Health routes take no input: only the work routes get negative (schema-violating) cases too.
CASES = [(s, m, p, "positive") for s in SERVICES for m, p in HEALTH + WORK[s]] + [
    (s, m, p, "negative") for s in SERVICES for m, p in WORK[s]]
STEPPED = ("/v1/generate", "/v1/invert", "/v1/rearrange")
FUZZ_STEPS = 3  # denoising steps of a valid case at most (the default 50 would take seconds a case on a CPU)
# At most this in a valid case: goals per plan, and the frame a goal is drawn for (results are resampled to
# it: 4096^2 masks and maps per object take tens of seconds to encode)
CHEAP = {"goal_attempts": 2, "height": 256, "width": 256}
SIZES = [(16, 16), (64, 64), (48, 32), (24, 64)]  # (width, height) of a case's frame
RGB, MASK, DEPTH = ("image", "color", "line_map"), ("region", "core"), ("depth",)
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.fixture(scope="module")
def urls():
    engine = Engine(ModelSpec(model="tiny", device="cpu"), queue_size=8)
    router = Router()
    router.start()
    try:
        with ExitStack() as stack:
            gen = stack.enter_context(live_server(generator_app(GeneratorSettings(**MODEL), engine)))
            att = stack.enter_context(live_server(attention_app(AttentionSettings(**MODEL), engine)))
            mat = stack.enter_context(live_server(matcher_app(MatcherSettings(**LIMITS))))
            orch = stack.enter_context(live_server(orchestrator_app(OrchestratorSettings(
                generator_url=gen, attention_url=att, matcher_url=mat, retries=0, default_work_size=64,
                inference_timeout_s=24, match_timeout_s=24, plan_timeout_s=26,
                **LIMITS | {"max_cost": 0.1}))))  # goal attempts and two passes
            bridge = stack.enter_context(live_server(bridge_app(BridgeSettings(
                orchestrator_url=orch, orchestrator_api_key=KEY, zenoh_connect=router.endpoint, steps=4,
                ready_poll_s=1.0, zenoh_retry_ms=200, **LIMITS | {"request_timeout_s": 28})), timeout=30))
            yield {"generator": gen, "attention": att, "matcher": mat, "orchestrator": orch, "robot-bridge": bridge}
    finally:
        router.stop()
        engine.shutdown()


@pytest.fixture(scope="module")
def schemas(urls):
    return {name: schemathesis.openapi.from_url(url + "/openapi.json", headers=AUTH) for name, url in urls.items()}


def test_every_operation_is_fuzzed(schemas):
    for name, schema in schemas.items():
        ops = {(r.ok().method.upper(), r.ok().path) for r in schema.get_all_operations()}
        assert ops == set(HEALTH + WORK[name]), name


def picture(kind: str, size: tuple[int, int], rng: np.random.Generator) -> str:
    w, h = size
    if kind == "rgb":
        return codec.encode_rgb(rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    blob = np.zeros((h, w), dtype=bool)
    for _ in range(rng.integers(0, 4)):
        x, y = rng.integers(0, w), rng.integers(0, h)
        blob[y:y + rng.integers(1, h + 1), x:x + rng.integers(1, w + 1)] = True
    if kind == "mask":
        return codec.encode_mask(blob)
    return codec.encode_depth_mm(np.where(blob, 0.8, 1.0) * rng.uniform(0.5, 1.5) * (rng.random((h, w)) > 0.05))


def with_pictures(body, size: tuple[int, int], rng: np.random.Generator, odd: float):
    """Each base64 field of a valid body as a real PNG of the case's frame size (with chance `odd`, another)."""
    if isinstance(body, list):
        return [with_pictures(v, size, rng, odd) for v in body]
    if not isinstance(body, dict):
        return body
    out = {}
    for key, value in body.items():
        kind = "rgb" if key in RGB else "mask" if key in MASK else "depth" if key in DEPTH else None
        if kind and isinstance(value, str):
            out[key] = picture(kind, SIZES[rng.integers(len(SIZES))] if rng.random() < odd else size, rng)
        else:
            out[key] = with_pictures(value, size, rng, odd)
    return out


def camera(size: tuple[int, int]) -> dict:
    return {"fx": float(size[0]), "fy": float(size[0]), "cx": size[0] / 2, "cy": size[1] / 2}


@st.composite
def valid_cases(draw, strategy):
    """A positive case made cheap and meaningful: few steps, real pictures; half the time the depth and
    intrinsics 6dof needs, and a match between plain words on both sides."""
    case = draw(strategy)
    body = case.body
    if not isinstance(body, dict):
        return case
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    size = draw(st.sampled_from(SIZES))
    body = with_pictures(body, size, rng, odd=0.03)
    if case.operation.path in STEPPED:
        body["steps"] = min(body.get("steps", FUZZ_STEPS), FUZZ_STEPS)
    for name, most in CHEAP.items():
        if isinstance(body.get(name), int | float) and not isinstance(body[name], bool):
            body[name] = min(body[name], most)
    if isinstance(body.get("objects"), list) and draw(st.booleans()):
        del body["objects"]  # the prompt's words, which random ones seldom are
    frame = body.get("frame")
    if isinstance(frame, dict) and draw(st.booleans()):
        frame["depth"], frame["intrinsics"] = picture("depth", size, rng), camera(size)
    if isinstance(body.get("real"), dict) and isinstance(body.get("goal"), dict) and draw(st.booleans()):
        words = ["apple", "cup", "plate"][:draw(st.integers(1, 3))]
        for side in ("real", "goal"):
            body[side]["objects"] = {w: {"region": picture("mask", size, rng), "core": picture("mask", size, rng)}
                                     for w in words}
            body[side]["depth"] = picture("depth", size, rng)
        body |= {"intrinsics": camera(size), "objects": words if draw(st.booleans()) else None}
    case.body = body
    return case


@pytest.mark.parametrize(("service", "method", "path", "mode"), CASES)
def test_fuzz(schemas, urls, service, method, path, mode):
    strategy = schemas[service][path][method].as_strategy(generation_mode=GenerationMode(mode))

    @settings(max_examples=EXAMPLES if mode == "positive" else EXAMPLES * 2 // 3, derandomize=SEED is None,
              deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(case=valid_cases(strategy) if mode == "positive" else strategy)
    def run(case):
        case.call_and_validate(base_url=urls[service], headers=AUTH, timeout=TIMEOUT_S, checks=CHECKS)

    (run if SEED is None else seed(int(SEED))(run))()


@pytest.mark.parametrize(("service", "path"), [(s, p) for s in SERVICES for _, p in WORK[s]])
def test_without_the_key_is_a_documented_401(schemas, urls, service, path):
    @settings(max_examples=3, derandomize=True, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(case=schemas[service][path]["POST"].as_strategy())
    def run(case):
        r = case.call_and_validate(base_url=urls[service], timeout=TIMEOUT_S, checks=CHECKS)
        assert r.status_code == 401, r.text

    run()
