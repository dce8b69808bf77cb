"""The services' step-batching engine: concurrent requests share UNet calls, give what they give alone,
and work nobody waits for any more stops."""

import asyncio
import re
import threading
import time

import httpx
import numpy as np
import pytest
import torch

from paca import codec
from paca.models import ModelSpec
from services.attention.app import create_app as attention_app
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.generator.app import create_app as generator_app
from services.generator.settings import GeneratorSettings
from tests.conftest import live_server

SPEC = ModelSpec(model="tiny", device="cpu")
PROMPT = "apple, orange, plate"


def rgb(shift: int = 0) -> np.ndarray:
    x = np.full((64, 64, 3), 120, dtype=np.uint8)
    x[8:28, 8:40] = (210, 30, 30)
    x[36:58, 20:44] = (240, 150, 0)
    return np.roll(x, shift, axis=1)


def metric(text: str, name: str) -> float:
    m = re.search(rf"^{name}(?:{{[^}}]*}})? ([0-9.e+-]+)$", text, re.M)
    assert m, f"{name} not in /metrics"
    return float(m.group(1))


@pytest.fixture(scope="module")
def stack():
    engine = Engine(SPEC, queue_size=4, max_batch=8)
    gen = generator_app(GeneratorSettings(device="cpu"), engine)
    att = attention_app(AttentionSettings(device="cpu"), engine)
    with live_server(gen) as g, live_server(att) as a:
        yield g, a, engine


BODIES = [
    ("/v1/generate", dict(prompt=PROMPT, seed=1, steps=10, image=codec.encode_rgb(rgb()))),
    ("/v1/generate", dict(prompt="knife, fork", seed=2, steps=12, mode="6dof", image=codec.encode_rgb(rgb(5)))),
    ("/v1/invert", dict(prompt=PROMPT, steps=10, image=codec.encode_rgb(rgb()))),
]


def post_all(g: str, a: str, bodies) -> list[httpx.Response]:
    async def go():
        async with httpx.AsyncClient(timeout=120) as c:
            return await asyncio.gather(*(c.post((g if p == "/v1/generate" else a) + p, json=b) for p, b in bodies))

    return asyncio.run(go())


def image_of(r: httpx.Response) -> np.ndarray:
    out = r.json()
    return codec.decode_rgb(out.get("image") or out["reconstruction"], "image")


def test_concurrent_requests_share_calls_and_give_what_they_give_alone(stack):
    g, a, _ = stack
    alone = [post_all(g, a, [b])[0] for b in BODIES]
    before = httpx.get(g + "/metrics").text
    together = post_all(g, a, BODIES)
    after = httpx.get(g + "/metrics").text
    for x, y in zip(alone, together, strict=True):
        assert x.status_code == y.status_code == 200, y.text
        assert np.abs(image_of(x).astype(int) - image_of(y)).max() <= 1
        for word, rep in x.json()["objects"].items():
            assert rep["region"] == y.json()["objects"][word]["region"], word
    calls = metric(after, "paca_unet_batch_rows_count") - metric(before, "paca_unet_batch_rows_count")
    rows = metric(after, "paca_unet_batch_rows_sum") - metric(before, "paca_unet_batch_rows_sum")
    # alone: 10 + 12 + 10 + 10 calls; together the three requests share most of them
    assert rows == 2 * 10 + 2 * 12 + 10 + 10
    assert calls < 42 and rows / calls > 1.5, (calls, rows)
    waits = "paca_engine_queue_wait_seconds_count"
    assert metric(after, waits) == metric(before, waits) + 3
    assert metric(after, "paca_engine_tick_seconds_count") > 0
    assert metric(after, "paca_engine_jobs_in_flight") == 0


def test_many_concurrent_requests_each_get_their_own_prompt(stack):
    """Twelve requests at once: each is checked on the event loop while the inference thread encodes others
    with the same tokenizer (tests/test_tokens.py shows the race itself); all answer, each with its own goal,
    which is the one it gets alone."""
    g, a, _ = stack
    words = ["apple", "orange", "plate", "knife", "fork", "cup"]
    bodies = [("/v1/generate", dict(prompt=f"{words[i % 6]}, {words[(i + 1) % 6]}", seed=i, steps=2,
                                    image=codec.encode_rgb(rgb(i))))
              for i in range(12)]
    together = post_all(g, a, bodies)
    assert [r.status_code for r in together] == [200] * 12, [r.text[:200] for r in together if r.status_code != 200]
    for (_, body), r in zip(bodies, together, strict=True):
        assert sorted(r.json()["objects"]) == sorted(body["prompt"].split(", ")), r.json()["objects"].keys()
    alone = post_all(g, a, [bodies[5]])[0]
    assert np.abs(image_of(alone).astype(int) - image_of(together[5])).max() <= 1


def test_work_whose_caller_went_away_stops(stack):
    g, _, engine = stack
    slow = dict(prompt=PROMPT, steps=200, height=256, width=256, work_size=256)  # a minute or more on a CPU
    with pytest.raises(httpx.ReadTimeout):
        httpx.post(g + "/v1/generate", json=slow, timeout=1.5)
    deadline = time.monotonic() + 10
    while engine.in_flight or engine.queue_depth:
        assert time.monotonic() < deadline, "the abandoned job still runs"
        time.sleep(0.05)
    assert 'reason="client_gone"' in httpx.get(g + "/metrics").text
    r = httpx.post(g + "/v1/generate", json=BODIES[0][1] | {"steps": 2}, timeout=60)
    assert r.status_code == 200


def test_capacity_is_a_batch_plus_the_queue():
    engine = Engine(SPEC, queue_size=1, max_batch=2)
    app = generator_app(GeneratorSettings(device="cpu", warmup=False, request_timeout_s=30), engine)
    release = threading.Event()
    with live_server(app) as url:
        blockers = [threading.Thread(target=lambda: asyncio.run(engine.run(lambda m: release.wait(20), 25)))
                    for _ in range(3)]
        for b in blockers:
            b.start()
        while engine.queue_depth < 3:
            time.sleep(0.01)
        r = httpx.post(url + "/v1/generate", json=BODIES[0][1], timeout=10)
        assert r.status_code == 429 and "at most 2 batched and 1 waiting" in r.json()["detail"]
        release.set()
        for b in blockers:
            b.join(10)


def test_out_of_memory_in_a_batched_step_fails_its_requests_not_the_process(stack, monkeypatch):
    g, _, engine = stack
    unet = engine.models.sd.unet
    calls = {"n": 0}
    real_forward = unet.forward

    def forward(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 20.00 GiB")
        return real_forward(*args, **kwargs)

    monkeypatch.setattr(unet, "forward", forward)
    r = httpx.post(g + "/v1/generate", json=BODIES[0][1], timeout=60)
    assert r.status_code == 503 and "out of memory" in r.json()["detail"]
    monkeypatch.undo()
    assert httpx.post(g + "/v1/generate", json=BODIES[0][1], timeout=60).status_code == 200


def test_max_batch_setting_reaches_the_engine(monkeypatch):
    monkeypatch.setenv("PACA_MAX_BATCH", "3")
    monkeypatch.setenv("PACA_COMPILE", "0")
    s = GeneratorSettings()
    assert s.max_batch == 3 and s.compile is False
    monkeypatch.setenv("PACA_MAX_BATCH", "0")
    with pytest.raises(ValueError, match="max_batch"):
        GeneratorSettings()


def test_one_plans_requests_are_served_together_before_the_next_plans():
    """With one request at a time, plan A's invert (same request id as its generate) goes before plan B's."""
    from paca.goal import goal_program
    from paca.real import real_program

    engine = Engine(SPEC, queue_size=8, max_batch=1)
    engine.start()
    while not engine.ready:
        time.sleep(0.05)
    finished: list[str] = []
    release = threading.Event()

    async def go():
        async def one(name, fn, group):
            await engine.run(fn, 60, group=group)
            finished.append(name)

        blocker = asyncio.ensure_future(one("blocker", lambda m: release.wait(20), None))
        await asyncio.sleep(0.2)
        jobs = [one("generate A", lambda m: goal_program(m, PROMPT, ["apple"], steps=3), "A"),
                one("generate B", lambda m: goal_program(m, PROMPT, ["apple"], steps=3), "B"),
                one("invert A", lambda m: real_program(m, rgb(), PROMPT, ["apple"], steps=3), "A")]
        tasks = []
        for j in jobs:  # arrive in this order, while the worker is busy
            tasks.append(asyncio.ensure_future(j))
            await asyncio.sleep(0.05)
        release.set()
        await asyncio.gather(blocker, *tasks)

    asyncio.run(go())
    engine.shutdown()
    assert finished == ["blocker", "generate A", "invert A", "generate B"]
