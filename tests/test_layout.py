"""Each folder one job, and the boundaries between them held.

- The library stands alone: every module of `paca/` imports with the service and robot stacks absent.
- The contract stands alone: every module of `proto/` imports with protobuf, pydantic, numpy and Pillow
  only, as a robot-side install has them.
- No import circle among the library's modules; no function of `paca/`, `services/` or `proto/` over
  80 lines.
- Each job a newcomer looks for is in the file its name says, and only there.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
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


# -- the contract ----------------------------------------------------------------------------------------
# The distributions the contract may load (pydantic with its own parts), and the library modules it reads.
CONTRACT_NEEDS = ("google", "pydantic", "pydantic_core", "typing_extensions", "annotated_types", "typing_inspection",
                  "numpy", "PIL")
CONTRACT_LIBRARY = ("paca", "paca.errors", "paca.limits", "paca.words", "paca.codec")
MODEL_STACK = ("torch", "transformers", "diffusers", "cv2", "open3d", "scipy", "zenoh", "fastapi", "rosbags")

CONTRACT_SCRIPT = f"""
import importlib, importlib.abc, importlib.machinery, json, pkgutil, sys, sysconfig
sys.path.insert(0, {str(ROOT)!r})
allowed = set(sys.stdlib_module_names) | {{*{CONTRACT_NEEDS!r}, "proto"}}
library = {CONTRACT_LIBRARY!r}
stdlib = tuple(sysconfig.get_paths()[k] for k in ("stdlib", "platstdlib"))
refused = set()


def in_stdlib(top):  # the interpreter's own private modules (_sysconfigdata_...), not in stdlib_module_names
    spec = importlib.machinery.PathFinder.find_spec(top)
    origin = (spec.origin or "") if spec else ""
    return origin.startswith(stdlib) and "site-packages" not in origin


class OnlyTheContractsDependencies(importlib.abc.MetaPathFinder):
    # An environment that holds the contract's dependencies and nothing else: any other module is not there.
    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if (top == "paca" and name not in library) or (top != "paca" and top not in allowed
                                                       and not in_stdlib(top)):
            refused.add(name)
            raise ModuleNotFoundError(f"No module named {{name!r}} (not installed with the contract)", name=name)
        return None


sys.meta_path.insert(0, OnlyTheContractsDependencies())
import proto
names = [m.name for m in pkgutil.walk_packages(proto.__path__, "proto.")]
for name in names:
    importlib.import_module(name)
stack = sorted(n for n in sys.modules if n.split(".")[0] in {MODEL_STACK!r})
library_loaded = sorted(n for n in sys.modules if n.split(".")[0] == "paca")
print(json.dumps({{"modules": names, "stack": stack, "library": library_loaded, "refused": sorted(refused)}}))
"""


def test_the_contract_imports_with_protobuf_pydantic_numpy_and_pillow_alone():
    """Every module of proto/ imports where nothing else is installed (an isolated interpreter in which any other
    module is missing): no torch, transformers, OpenCV, open3d, SciPy or zenoh, and of the library only the
    four small modules the contract reads."""
    proc = subprocess.run([sys.executable, "-I", "-c", CONTRACT_SCRIPT], capture_output=True, text=True, timeout=120,
                          cwd="/")
    assert proc.returncode == 0, proc.stderr[-3000:]
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert {"proto.convert", "proto.http", "proto.paca_pb2", "proto.session", "proto.identity"} <= set(seen["modules"])
    assert seen["stack"] == [], seen
    assert set(seen["library"]) <= set(CONTRACT_LIBRARY), seen


# -- no import circle in the library ------------------------------------------------------------------------
def _library_modules() -> dict[str, Path]:
    out = {}
    for path in (ROOT / "paca").rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The library modules `module` imports, at any depth of its code (TYPE_CHECKING and function bodies too).

    `from package import name` is an import of `package.name` where that is a module, else of `package`."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for target in targets:
            while target not in modules and "." in target:
                target = target.rsplit(".", 1)[0]
            if target in modules and target != module:
                out.add(target)
    return out


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_circle_among_the_library_modules():
    modules = _library_modules()
    graph = {m: _imports(m, p, modules) for m, p in modules.items()}
    assert sum(len(v) for v in graph.values()) > 100  # the graph was read, not empty
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]  # the check finds one
    assert _circles(graph) == []


# -- no long dense function -----------------------------------------------------------------------------------
MAX_FUNCTION_LINES = 80


def test_no_function_of_the_library_the_services_or_the_contract_is_over_80_lines():
    """Measured from `def` to the function's last line (its docstring counts): past that, a phase has a name."""
    long = []
    for folder in ("paca", "services", "proto"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.name.endswith("_pb2.py"):
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    lines = node.end_lineno - node.lineno + 1
                    if lines > MAX_FUNCTION_LINES:
                        long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines} lines)")
    assert not long, long


# -- each job where its name says --------------------------------------------------------------------------
def _defines(path: str, name: str) -> bool:
    tree = ast.parse((ROOT / path).read_text())
    return any(isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and n.name == name
               for n in tree.body)


def _code_files() -> list[Path]:
    return [p for folder in ("paca", "services", "proto", "apps") for p in sorted((ROOT / folder).rglob("*.py"))]


def _importers(module: str) -> set[str]:
    """The files of paca/, services/, proto/ and apps/ that import `module` (a top-level distribution)."""
    out = set()
    for path in _code_files():
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            if any(n == module or n.startswith(module + ".") for n in names):
                out.add(str(path.relative_to(ROOT)))
    return out


def test_the_api_key_is_checked_in_services_common_guard():
    from services.common.app import install
    from services.common.guard import Guard

    assert _defines("services/common/guard.py", "Guard")
    from fastapi import FastAPI

    from services.common.metrics import Metrics

    app = FastAPI()
    install(app, Metrics("layout"), lambda: (True, ""))
    assert Guard in [m.cls for m in app.user_middleware]  # every service's app factory puts it in front


def test_a_robots_cdr_frame_is_decoded_in_services_robot_bridge_cdr():
    assert _defines("services/robot_bridge/cdr.py", "decode") and _defines("services/robot_bridge/cdr.py", "rgbd_frame")
    assert _importers("rosbags") == {"services/robot_bridge/cdr.py"}  # the one reader of CDR


def test_certificates_are_made_in_services_zenoh_site_certificates():
    for name in ("make_ca", "issue", "issue_login", "self_signed"):
        assert _defines("services/zenoh_site/certificates.py", name), name
    writers = {str(p.relative_to(ROOT)) for p in _code_files() if "CertificateBuilder" in p.read_text()}
    assert writers == {"services/zenoh_site/certificates.py"}


def test_real_instances_are_assigned_to_goal_instances_by_match_assign_instances():
    assert _defines("paca/matching/match.py", "assign_instances")
    callers = []  # every call of the assignment (paca.matching.assign.assign), by the function it is in
    for path in _code_files():
        for fn in ast.walk(ast.parse(path.read_text())):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for call in ast.walk(fn):
                    if isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == "assign":
                        callers.append(f"{path.relative_to(ROOT)}:{fn.name}")
    assert callers == ["paca/matching/match.py:assign_instances"]
