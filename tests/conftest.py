from __future__ import annotations

import os

# One torch thread per process, unless the caller says otherwise: the tests run services side by side
# (in threads and in subprocesses, which inherit this), and on a small CPU their threads would fight
# for the same cores (a 6-DoF loop test takes 1.5x as long with two threads on two cores). `make test`
# runs two such workers (pytest-xdist), one per core of a two-core machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import httpx
import pytest
import torch
import uvicorn

from paca.models import Models, ModelSpec, load_models

torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


def pytest_collection_modifyitems(config, items):
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def tiny() -> Models:
    return load_models(ModelSpec(model="tiny", device="cpu"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def live_server(app, ready_path: str | None = "/readyz", timeout: float = 120.0, **config) -> Iterator[str]:
    """A real uvicorn server on a loopback port, in a thread of the test process (`config`: uvicorn's, such as
    root_path)."""
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", **config))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout
    while not server.started:
        if time.monotonic() > deadline:
            raise RuntimeError("server did not start")
        time.sleep(0.02)
    if ready_path:
        while httpx.get(url + ready_path).status_code != 200:
            if time.monotonic() > deadline:
                raise RuntimeError("server did not become ready")
            time.sleep(0.1)
    try:
        yield url
    finally:
        server.should_exit = True
        thread.join(timeout=10)
