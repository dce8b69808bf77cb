"""The HTTP reference is each service's OpenAPI, rendered offline by scripts/openapi.py: every /v1 route and its
fields, without starting a service."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_tool_writes_every_services_document_and_a_digest(tmp_path: Path) -> None:
    digest = tmp_path / "http.md"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "openapi.py"), "--out", str(tmp_path),
                          "--markdown", str(digest)], capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    routes = {"generator": "/v1/generate", "attention": "/v1/invert", "matcher": "/v1/match",
              "orchestrator": "/v1/rearrange", "robot-bridge": None}
    for name, route in routes.items():
        doc = json.loads((tmp_path / f"{name}.json").read_text())
        assert doc["openapi"].startswith("3.") and "/readyz" in doc["paths"], name
        if route:
            assert route in doc["paths"], (name, sorted(doc["paths"]))
            assert {"401", "422"} <= set(doc["paths"][route]["post"]["responses"]), name
    text = digest.read_text()
    for route in filter(None, routes.values()):
        assert f"POST {route}" in text
    assert "| `real_representations` |" in text  # the plan's field the README's list once missed
    assert "| `prompt` | string | required |" in text
