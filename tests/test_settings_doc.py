"""docs/settings.md is every PACA_* variable the code reads, as the settings classes define it, and stays so."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "settings.md"
# Where a PACA_* variable can be read or set: the code, the compose files, the image, the Makefile.
SOURCES = [*[p for d in ("apps", "paca", "proto", "services", "deploy", "bench", "scripts")
             for p in (ROOT / d).rglob("*") if p.suffix in (".py", ".sh", ".yaml", ".json5")
             and p.name != "settings_doc.py"],  # its prose is the page itself
           *ROOT.glob("compose*.yaml"), ROOT / "Dockerfile", ROOT / "Makefile", ROOT / ".env.example"]


@pytest.fixture(scope="module")
def generator():
    spec = importlib.util.spec_from_file_location("settings_doc", ROOT / "scripts" / "settings_doc.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_file_is_what_the_settings_classes_say(generator) -> None:
    assert DOC.read_text() == generator.render(), "docs/settings.md is stale: run `make settings-doc`"
    assert generator.main(["--check"]) == 0


def test_a_changed_description_makes_it_stale(generator) -> None:
    from services.robot_bridge.settings import BridgeSettings

    info = BridgeSettings.model_fields["settle_s"]
    saved = info.description
    try:
        info.description = saved + " (changed)"
        assert generator.main(["--check"]) == 1
        info.description = None
        with pytest.raises(SystemExit, match="settle_s has no description"):
            generator.render()
    finally:
        info.description = saved
    assert generator.main(["--check"]) == 0


def test_every_variable_of_every_settings_class_is_in_a_table(generator) -> None:
    from services.common.settings import env_names

    text = DOC.read_text()
    rows = set(re.findall(r"^\| `(PACA_\w+)`", text, re.M)) | set(re.findall(r"\(or `(PACA_\w+)`\)", text))
    for name, cls in generator.classes().items():
        missing = set(env_names(cls)) - rows
        assert not missing, f"{name} ({cls.__name__}) reads {sorted(missing)}, which no table of settings.md lists"


def test_every_variable_the_code_names_is_documented() -> None:
    text = DOC.read_text()
    named: dict[str, str] = {}
    for path in SOURCES:
        for m in re.finditer(r"\bPACA_[A-Z0-9_]+", path.read_text(errors="replace")):
            if not m.group(0).endswith("_"):  # PACA_ and PACA_ROS2_ are prefixes, PACA_{k}_PORT a template
                named.setdefault(m.group(0), str(path.relative_to(ROOT)))
    assert len(named) > 60, sorted(named)  # the walk found the code
    missing = {v: where for v, where in named.items() if f"`{v}`" not in text}
    assert not missing, f"named in the code but not in docs/settings.md: {missing}"
