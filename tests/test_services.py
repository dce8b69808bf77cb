"""Generator and attention as real uvicorn servers on loopback ports."""

import asyncio
import base64
import io
import threading
import time

import httpx
import numpy as np
import pytest
import torch
from PIL import Image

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


def real_rgb(size: int = 128) -> np.ndarray:
    rgb = np.full((size, size, 3), 120, dtype=np.uint8)
    rgb[10:50, 10:70] = (210, 30, 30)
    rgb[70:110, 60:120] = (240, 150, 0)
    rgb[:, size // 2] = 255
    return rgb


def png_b64(rgb: np.ndarray) -> str:
    return codec.encode_rgb(rgb)


def decode_png(data: str) -> Image.Image:
    img = Image.open(io.BytesIO(base64.b64decode(data)))
    assert img.format == "PNG"
    return img


@pytest.fixture(scope="module")
def stack():
    """Generator and attention in one process, sharing one engine as `paca serve` does."""
    engine = Engine(SPEC, queue_size=4)
    gen = generator_app(GeneratorSettings(device="cpu", max_side=512), engine)
    att = attention_app(AttentionSettings(device="cpu", max_side=512), engine)
    with live_server(gen) as g, live_server(att) as a:
        yield g, a, engine


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_generate_and_invert(stack, mode):
    g, a, _ = stack
    body = dict(prompt=PROMPT, seed=3, mode=mode, steps=6, height=128, width=128, work_size=128, return_maps=True,
                return_depth=True, image=png_b64(real_rgb()))
    r = httpx.post(g + "/v1/generate", json=body, timeout=120)
    assert r.status_code == 200, r.text
    out = r.json()
    assert set(out) >= {"image", "seed", "line_map", "objects", "depth", "timings"}
    assert decode_png(out["image"]).size == (128, 128) and out["seed"] == 3
    assert (out["line_map"] is not None) == (mode == "6dof")
    assert set(out["objects"]) == {"apple", "orange", "plate"}
    for rep in out["objects"].values():
        region = np.asarray(decode_png(rep["region"]))
        assert region.shape == (128, 128) and set(np.unique(region)) <= {0, 255}
        mid = codec.decode_map(rep["maps"]["mid"], "mid")
        assert mid.min() == 0.0 and mid.max() == 1.0
        near = np.abs(mid - 0.3) < 2e-5  # 16-bit quantisation may flip pixels at the threshold
        assert np.array_equal((region == 255)[~near], (mid >= 0.3)[~near])
    depth = codec.decode_relative_depth(out["depth"], "depth")
    assert depth.shape == (128, 128) and 0.0 <= depth.min() <= depth.max() <= 1.0
    assert out["timings"]["generate"] > 0

    r = httpx.post(a + "/v1/invert", json=dict(image=png_b64(real_rgb()), prompt=PROMPT, mode=mode, steps=6),
                   timeout=120)
    assert r.status_code == 200, r.text
    inv = r.json()
    assert decode_png(inv["reconstruction"]).size == (128, 128)
    assert set(inv["objects"]) == {"apple", "orange", "plate"} and inv["objects"]["apple"]["maps"] is None
    assert isinstance(inv["psnr"], float) and inv["psnr"] > 0
    assert set(inv["timings"]) >= {"encode", "invert", "reconstruct"}


def test_same_seed_same_bytes(stack):
    g, _, _ = stack
    body = dict(prompt=PROMPT, seed=11, steps=4, height=64, width=64)
    a = httpx.post(g + "/v1/generate", json=body, timeout=60).json()["image"]
    b = httpx.post(g + "/v1/generate", json=body, timeout=60).json()["image"]
    c = httpx.post(g + "/v1/generate", json=body | {"seed": 12}, timeout=60).json()["image"]
    assert a == b != c


BAD_B64 = "not base64 at all!"
NOT_IMAGE = base64.b64encode(b"hello, this is not an image").decode()
GEN_OK = dict(prompt=PROMPT, steps=4, height=64, width=64)


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        (dict(mode="6dof", image=BAD_B64), "image"),
        (dict(mode="6dof", image=NOT_IMAGE), "image"),
        (dict(height=8), "height"),  # frames from 16 to 4096 px a side
        (dict(width=5000), "width"),
        (dict(work_size=100), "work_size"),  # not a multiple of 8
        (dict(work_size=1024), "work_size"),  # over this service's max_side of 512
        (dict(work_size=8, height=None, width=None), "work_size"),  # the frame it implies is under 16 px
        (dict(mode="2dof"), "mode"),
        (dict(mode="6dof"), "image"),
        (dict(steps=1), "steps"),
        (dict(steps=1000), "steps"),
        (dict(objects=["banana"]), "objects"),
        (dict(prompt=""), "prompt"),
        (dict(prompt=", ".join(["apple"] * 50)), "prompt"),
        (dict(guidance_scale=-1), "guidance_scale"),
        (dict(tau_core=2), "tau_core"),
    ],
)
def test_generate_bad_input_is_422_naming_the_field(stack, patch, field):
    g, _, _ = stack
    r = httpx.post(g + "/v1/generate", json=GEN_OK | patch, timeout=60)
    assert r.status_code == 422, r.text
    assert any(field in d["loc"] for d in r.json()["detail"]), r.json()


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        (dict(image=BAD_B64), "image"),
        (dict(image=NOT_IMAGE), "image"),
        (dict(image=png_b64(np.zeros((8, 64, 3), np.uint8))), "image"),  # frames from 16 to 4096 px a side
        (dict(work_size=1024), "work_size"),  # over this service's max_side of 512
        (dict(mode="top"), "mode"),
        (dict(steps=0), "steps"),
        (dict(objects=["fork"]), "objects"),
        (dict(prompt=""), "prompt"),
    ],
)
def test_invert_bad_input_is_422_naming_the_field(stack, patch, field):
    _, a, _ = stack
    body = dict(image=png_b64(real_rgb(64)), prompt=PROMPT, steps=4) | patch
    r = httpx.post(a + "/v1/invert", json=body, timeout=60)
    assert r.status_code == 422, r.text
    assert any(field in d["loc"] for d in r.json()["detail"]), r.json()


def test_missing_image_is_422(stack):
    _, a, _ = stack
    r = httpx.post(a + "/v1/invert", json=dict(prompt=PROMPT), timeout=10)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "image"]


def test_metrics_and_request_id(stack):
    g, _, _ = stack
    r = httpx.post(g + "/v1/generate", json=GEN_OK, headers={"X-Request-ID": "abc-123"}, timeout=60)
    assert r.status_code == 200 and r.headers["X-Request-ID"] == "abc-123"
    text = httpx.get(g + "/metrics").text
    assert 'paca_http_requests_total{route="/v1/generate",service="generator",status="200"}' in text
    assert 'paca_failures_total{reason="invalid_input",service="generator"}' in text
    assert httpx.get(g + "/healthz").json()["status"] == "ok"


class Blocker:
    """Occupies an engine's single worker with a real job until released."""

    def __init__(self, engine: Engine, seconds: float = 30) -> None:
        self.release = threading.Event()
        self.thread = threading.Thread(
            target=lambda: asyncio.run(engine.run(lambda m: self.release.wait(seconds), seconds + 5)), daemon=True)
        self.engine = engine

    def __enter__(self):
        self.thread.start()
        while self.engine.queue_depth == 0:
            time.sleep(0.01)
        return self

    def __exit__(self, *exc):
        self.release.set()
        self.thread.join(10)


def test_full_queue_is_429_and_late_request_is_504():
    engine = Engine(SPEC, queue_size=0, max_batch=1)
    settings = GeneratorSettings(device="cpu", queue_size=0, request_timeout_s=0.5, warmup=False)
    app = generator_app(settings, engine)
    with live_server(app) as url:
        with Blocker(engine):
            r = httpx.post(url + "/v1/generate", json=GEN_OK, timeout=10)
            assert r.status_code == 429 and "busy" in r.json()["detail"]
        engine.queue_size = 1
        with Blocker(engine):
            t0 = time.monotonic()
            r = httpx.post(url + "/v1/generate", json=GEN_OK, timeout=10)
            assert r.status_code == 504 and "deadline" in r.json()["detail"]
            assert time.monotonic() - t0 < 5
        # The worker is free again: a real generation succeeds once the deadline allows it on a loaded machine.
        settings.request_timeout_s = 60
        assert httpx.post(url + "/v1/generate", json=GEN_OK, timeout=90).status_code == 200


def test_out_of_memory_fails_the_request_not_the_process(stack, monkeypatch):
    g, _, _ = stack
    import services.generator.routes as routes

    def oom(*a, **k):
        raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 20.00 GiB")

    monkeypatch.setattr(routes, "goal_program", oom)
    r = httpx.post(g + "/v1/generate", json=GEN_OK, timeout=30)
    assert r.status_code == 503 and "out of memory" in r.json()["detail"]
    monkeypatch.undo()
    assert httpx.post(g + "/v1/generate", json=GEN_OK, timeout=30).status_code == 200


def test_not_ready_until_loaded_and_a_failed_load_names_the_model(tmp_path):
    engine = Engine(SPEC, queue_size=1)
    app = generator_app(GeneratorSettings(device="cpu"), engine)
    with live_server(app, ready_path=None) as url:
        first = httpx.get(url + "/readyz")
        assert first.status_code == 503, first.text
        assert httpx.post(url + "/v1/generate", json=GEN_OK, timeout=10).status_code == 503
        deadline = time.monotonic() + 60
        while httpx.get(url + "/readyz").status_code != 200:
            assert time.monotonic() < deadline
            time.sleep(0.1)
    missing = str(tmp_path / "no-such-model")
    bad = generator_app(GeneratorSettings(model=missing, device="cpu"), Engine(ModelSpec(model=missing), 1))
    with live_server(bad, ready_path=None) as url:
        deadline = time.monotonic() + 30
        while "no-such-model" not in (r := httpx.get(url + "/readyz")).text:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        assert r.status_code == 503
        r = httpx.post(url + "/v1/generate", json=GEN_OK, timeout=10)
        assert r.status_code == 503 and "model" in r.json()["detail"]


def test_work_past_its_deadline_stops_and_frees_the_worker():
    engine = Engine(SPEC, queue_size=2)
    settings = GeneratorSettings(device="cpu", request_timeout_s=1.0, warmup=False)
    app = generator_app(settings, engine)
    with live_server(app) as url:
        slow = dict(prompt=PROMPT, steps=200, height=256, width=256)  # minutes of work on a CPU
        t0 = time.monotonic()
        r = httpx.post(url + "/v1/generate", json=slow, timeout=60)
        assert r.status_code == 504, r.text
        # the loop stopped at its next step: the worker takes the next request at once
        settings.request_timeout_s = 60
        r = httpx.post(url + "/v1/generate", json=GEN_OK | {"steps": 2}, timeout=60)
        assert r.status_code == 200
        assert time.monotonic() - t0 < 30  # the slow job alone would take minutes
