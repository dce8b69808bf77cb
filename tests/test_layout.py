"""The library stands alone: every module of `paca/` imports with the service and robot stacks absent."""

from __future__ import annotations

import subprocess
import sys

BLOCKED = ("fastapi", "uvicorn", "zenoh", "starlette", "httpx", "services", "proto", "apps")

SCRIPT = f"""
import importlib, pkgutil, sys
for name in {BLOCKED!r}:
    sys.modules[name] = None  # `import name` now raises ImportError
import paca
names = [m.name for m in pkgutil.walk_packages(paca.__path__, "paca.")]
for name in names:
    importlib.import_module(name)
print(len(names))
"""


def test_every_library_module_imports_without_http_zenoh_or_the_apps():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert int(proc.stdout.split()[-1]) >= 30  # every module was reached, not an empty walk


def test_the_library_has_no_service_or_app_module():
    import paca

    names = {m.name for m in __import__("pkgutil").walk_packages(paca.__path__, "paca.")}
    assert not {n for n in names if n.split(".")[1] in ("cli", "sim", "demo")}, sorted(names)
