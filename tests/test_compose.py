"""compose.yaml, its two overrides and the Dockerfile against the code they run.

- docker compose accepts every variant (`docker-compose config -q`, and `docker compose config -q` where the
  v2 plugin is installed; `make setup` installs Debian's docker-compose, see scripts/system-packages.sh);
- every service runs real `paca serve` names, listens on the ports their settings classes resolve from the
  compose environment, and its healthcheck asks those ports for /readyz;
- generator and attention are one `model` process (one model, one engine), the only one holding a GPU;
- every PACA_* variable compose sets is a field (or validation alias) of that service's settings class, and
  the settings class accepts the values;
- the dependency graph, the GPU reservations (default) and their absence (CPU variant), the zenoh version.
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
import shutil
import subprocess
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import AliasChoices, AliasPath, ValidationError
from pydantic_settings import BaseSettings, SettingsError

ROOT = Path(__file__).resolve().parents[1]
BASE, GPU, CPU = "compose.yaml", "compose.override.yaml", "compose.cpu.yaml"
# `docker compose up` reads compose.yaml + compose.override.yaml; naming files with -f leaves the override out.
VARIANTS = {"default": [BASE, GPU], "cpu": [BASE, CPU], "base-only": [BASE]}
# `paca serve` name -> the module holding its settings class (the one BaseSettings subclass defined there)
SETTINGS_MODULES = {
    "generator": "services.generator.settings",
    "attention": "services.attention.settings",
    "matcher": "services.matcher.settings",
    "orchestrator": "services.orchestrator.settings",
    "robot-bridge": "services.robot_bridge.settings",
}
# compose service -> the `paca serve` names it runs in its one process
SERVES = {
    "model": ("generator", "attention"),
    "matcher": ("matcher",),
    "orchestrator": ("orchestrator",),
    "robot-bridge": ("robot-bridge",),
}
MODEL_SERVICE = "model"
MODEL_NAMES = SERVES[MODEL_SERVICE]
HOLDS = [(service, name) for service, names in SERVES.items() for name in names]  # (compose service, serve name)
SD15 = "stable-diffusion-v1-5/stable-diffusion-v1-5"
# A site's zenoh folder as `paca certs init` writes it (the `site` fixture makes it before any test reads it).
SITE_DIR = Path(tempfile.gettempdir()) / f"paca-compose-site-{os.getpid()}"
SITE_ENV = {"PACA_API_KEY": "site-key", "PACA_ZENOH_SITE": str(SITE_DIR)}  # what .env holds (compose requires both)
INSTALL_HINT = ("no docker compose binary: run `bash scripts/system-packages.sh` (installs Debian's docker-compose: "
                "apt-get install docker-compose) or install the Docker Compose v2 plugin (docker-compose-plugin)")


# ---------------------------------------------------------------------------------------------- compose files


class MissingVariable(ValueError):
    """A `${VAR:?message}` whose variable is unset (or empty): compose refuses to start."""


def _interpolate(value: Any, env: dict[str, str]) -> Any:
    """Compose's variable substitution for the forms these files use: ${VAR}, ${VAR:-default}, ${VAR-default},
    ${VAR:?message}, ${VAR?message}, $$."""
    if isinstance(value, dict):
        return {k: _interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [_interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def sub(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name, op, default = m.group(1) or m.group(4), m.group(2), m.group(3) or ""
        if op is None:
            return env.get(name, "")
        if op == ":-":
            return env.get(name) or default
        if op in (":?", "?"):
            if (op == ":?" and not env.get(name)) or name not in env:
                raise MissingVariable(f"{name}: {default}")
            return env[name]
        return env.get(name, default)

    rest = re.sub(r"\$\$|\$\{(\w+)(?:(:?[-?])([^}]*))?\}|\$(\w+)", sub, value)
    assert "${" not in rest, f"unsupported substitution in {value!r}"
    return rest


def _merge(base: Any, override: Any) -> Any:
    if isinstance(base, dict) and isinstance(override, dict):
        out = dict(base)
        for k, v in override.items():
            out[k] = _merge(base[k], v) if k in base else v
        return out
    return override


def _load(name: str) -> dict:
    with open(ROOT / name) as f:
        return yaml.safe_load(f)


def _environment(service: dict) -> dict[str, str | None]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) if "=" in item else (item, None) for item in env)
    return {k: None if v is None else str(v).lower() if isinstance(v, bool) else str(v) for k, v in env.items()}


def merged(variant: str, shell: dict[str, str] | None = None) -> dict[str, dict]:
    """The services of a variant as compose sees them from a shell with these variables (default: the site's
    required key, as in .env)."""
    doc: dict = {}
    for name in VARIANTS[variant]:
        doc = _merge(doc, _load(name))
    services = _interpolate(doc["services"], SITE_ENV if shell is None else shell)
    for svc in services.values():
        svc["environment"] = _environment(svc)
    return services


def paca_services(services: dict[str, dict]) -> dict[str, dict]:
    return {name: svc for name, svc in services.items() if "build" in svc}


@pytest.fixture(scope="module", autouse=True)
def site():
    from apps.cli import main

    shutil.rmtree(SITE_DIR, ignore_errors=True)
    assert main(["certs", "--site", str(SITE_DIR), "init", "--robot", "r1"]) == 0
    yield SITE_DIR
    shutil.rmtree(SITE_DIR, ignore_errors=True)


def on_host(env: dict[str, str | None], volumes: list[str]) -> dict[str, str | None]:
    """Values that are paths inside the container, as the host paths the service's bind mounts give them."""
    mounts = [v.split(":")[:2] for v in volumes if isinstance(v, str) and v.startswith("/")]
    out = dict(env)
    for key, value in env.items():
        for source, target in mounts:
            if value is not None and (value == target or value.startswith(target + "/")):
                out[key] = source + value[len(target):]
    return out


# -------------------------------------------------------------------------------------------- docker compose


def _compose_binaries() -> list[list[str]]:
    found = []
    if shutil.which("docker-compose"):
        found.append(["docker-compose"])
    if shutil.which("docker"):
        probe = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True, timeout=60)
        if probe.returncode == 0:
            found.append(["docker", "compose"])
    return found


@pytest.fixture(scope="module")
def compose_binaries() -> list[list[str]]:
    found = _compose_binaries()
    if not found:
        print(INSTALL_HINT)
        pytest.skip(INSTALL_HINT)
    return found


def _run_compose(binary: list[str], files: list[str] | None, *args: str,
                 site: dict[str, str] = SITE_ENV) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PACA_", "COMPOSE_"))}
    with tempfile.TemporaryDirectory() as tmp:
        env_file = Path(tmp) / "site.env"  # a developer's .env must not change what is checked
        env_file.write_text("".join(f"{k}={v}\n" for k, v in site.items()))
        cmd = [*binary, "--env-file", str(env_file)]
        for f in files or []:
            cmd += ["-f", f]
        return subprocess.run([*cmd, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)


def _version(binary: list[str]) -> str:
    out = subprocess.run([*binary, "version"], capture_output=True, text=True, timeout=60).stdout
    return out.splitlines()[0] if out else "?"


def test_compose_refuses_to_start_without_the_site_key(compose_binaries: list[list[str]]) -> None:
    site = {"PACA_ZENOH_SITE": str(SITE_DIR)}
    with pytest.raises(MissingVariable, match="PACA_API_KEY"):
        merged("default", site)
    with pytest.raises(MissingVariable, match="PACA_API_KEY"):
        merged("cpu", {"PACA_API_KEY": ""} | site)
    with pytest.raises(MissingVariable, match="paca certs init"):
        merged("default", {"PACA_API_KEY": "k"})
    for binary in compose_binaries:
        res = _run_compose(binary, VARIANTS["cpu"], "config", "-q", site=site)
        assert res.returncode != 0 and "PACA_API_KEY" in res.stdout + res.stderr, (binary, res.stdout, res.stderr)
        res = _run_compose(binary, VARIANTS["cpu"], "config", "-q", site={"PACA_API_KEY": "k"})
        assert res.returncode != 0 and "paca certs init" in res.stdout + res.stderr, (binary, res.stdout, res.stderr)
    example = (ROOT / ".env.example").read_text()
    assert re.search(r"^PACA_API_KEY=$", example, re.M), "the example names the key and leaves it to the site"
    assert re.search(r"^PACA_ZENOH_SITE=$", example, re.M), "the example names the zenoh site folder"


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_compose_accepts_the_files(variant: str, compose_binaries: list[list[str]]) -> None:
    failures = []
    for binary in compose_binaries:
        res = _run_compose(binary, VARIANTS[variant], "config", "-q")
        if res.returncode != 0:
            failures.append(f"`{' '.join(binary)} {' '.join('-f ' + f for f in VARIANTS[variant])} config -q` "
                            f"({_version(binary)}) exited {res.returncode}:\n{res.stdout}{res.stderr}")
    assert not failures, "\n".join(failures)


def test_compose_merges_as_this_test_reads_it(compose_binaries: list[list[str]]) -> None:
    """docker compose's own merge and substitution give the environment and reservations the other tests check."""
    runs = [("default", None), *VARIANTS.items()]  # None: no -f, as a plain `docker compose up` reads them
    for binary in compose_binaries:
        for variant, files in runs:
            res = _run_compose(binary, files, "config")
            assert res.returncode == 0, res.stdout + res.stderr
            theirs = yaml.safe_load(res.stdout)["services"]
            ours = merged(variant)
            assert set(theirs) == set(ours), (binary, variant)
            for name, svc in ours.items():
                env = _environment(theirs[name])
                for key, value in svc["environment"].items():
                    if value is None:  # passed through from the shell; unset here
                        assert env.get(key) is None, (binary, variant, name, key, env.get(key))
                    else:
                        assert env.get(key) == value, (binary, variant, name, key, env.get(key), value)
                assert _gpu_devices(theirs[name]) == _gpu_devices(svc), (binary, variant, name)


# ------------------------------------------------------------------------------------------- settings classes


def settings_class(service: str) -> type[BaseSettings]:
    module_name = SETTINGS_MODULES[service]
    path = ROOT / (module_name.replace(".", "/") + ".py")
    if not path.exists():
        pytest.skip(f"{path.relative_to(ROOT)} does not exist yet: the {service} environment is not checked "
                    f"against its settings class until it does")
    module = importlib.import_module(module_name)
    defined = [c for _, c in inspect.getmembers(module, inspect.isclass)
               if issubclass(c, BaseSettings) and c.__module__ == module.__name__]
    leaves = [c for c in defined if not any(o is not c and issubclass(o, c) for o in defined)]
    assert len(leaves) == 1, f"{module_name}: expected one settings class, found {[c.__name__ for c in leaves]}"
    return leaves[0]


def env_names(cls: type[BaseSettings]) -> dict[str, str]:
    """Environment variable (upper case unless case_sensitive) -> field, as pydantic-settings reads them."""
    config = cls.model_config
    prefix = config.get("env_prefix", "")
    prefix_aliases = config.get("env_prefix_target", "variable") in ("alias", "all")
    names: dict[str, str] = {}
    for field, info in cls.model_fields.items():
        alias = info.validation_alias
        choices = alias.choices if isinstance(alias, AliasChoices) else [] if alias is None else [alias]
        aliases = [c.path[0] if isinstance(c, AliasPath) else c for c in choices]
        for env in [prefix + a if prefix_aliases else a for a in aliases if isinstance(a, str)] or [prefix + field]:
            names[env if config.get("case_sensitive", False) else env.upper()] = field
    return names


def load_settings(service: str, env: dict[str, str | None], monkeypatch: pytest.MonkeyPatch,
                  volumes: list[str] | None = None) -> BaseSettings:
    """The settings object the service builds from this compose environment (nothing else from the shell);
    paths inside the container are read through the service's `volumes`."""
    cls = settings_class(service)
    env = on_host(env, volumes or [])
    with monkeypatch.context() as m:
        for key in list(os.environ):
            if key.upper().startswith("PACA_"):
                m.delenv(key)
        for key, value in env.items():
            if value is not None:
                m.setenv(key, value)
        try:
            return cls()
        except (ValidationError, SettingsError) as exc:  # SettingsError: e.g. a list field given a non-JSON value
            pytest.fail(f"{service}: {cls.__name__} rejects the compose environment {env}:\n{exc!r}")


def container_ports(svc: dict) -> set[int]:
    ports = {int(str(p).split("/")[0]) for p in svc.get("expose", [])}
    for p in svc.get("ports", []):
        ports.add(int(p["target"]) if isinstance(p, dict) else int(str(p).split("/")[0].rsplit(":", 1)[-1]))
    return ports


def healthcheck_ports(name: str, svc: dict) -> set[int]:
    """The ports whose /readyz the healthcheck asks: `http://127.0.0.1:PORT/readyz`, or a loop over a tuple of
    ports formatted into `http://127.0.0.1:{p}/readyz`."""
    test = svc.get("healthcheck", {}).get("test")
    assert isinstance(test, list) and test[:1] == ["CMD"], f"{name}: healthcheck test should be a CMD list: {test}"
    command = " ".join(test[1:])
    assert "urllib" in command, f"{name}: the slim image has no curl; use python -c with urllib: {command}"
    ports = {int(p) for p in re.findall(r"https?://(?:127\.0\.0\.1|localhost):(\d+)/readyz\b", command)}
    loop = re.search(r"https?://(?:127\.0\.0\.1|localhost):\{(\w+)\}/readyz\b.*\bfor \1 in \(([\d, ]+)\)", command)
    if loop:
        ports |= {int(p) for p in loop.group(2).replace(",", " ").split()}
    assert ports, f"{name}: the healthcheck should GET /readyz on the service's ports: {command}"
    return ports


def _gpu_devices(svc: dict) -> list:
    devices = (svc.get("deploy") or {}).get("resources", {}).get("reservations", {}).get("devices", [])
    return [(d.get("driver"), int(d.get("count", 0)), sorted(d.get("capabilities", []))) for d in devices]


def test_every_command_is_a_paca_serve_name() -> None:
    from apps.cli import SERVICES

    services = paca_services(merged("default"))
    assert set(services) == set(SERVES), sorted(services)
    unknown = {}
    for name, svc in services.items():
        command = svc.get("command")
        want = ["paca", "serve", *SERVES[name]]
        assert command == want, f"{name}: command should be {' '.join(want)}, got {command}"
        unknown |= {n: command for n in SERVES[name] if n not in SERVICES}
    assert not unknown, (f"compose runs `paca serve` names that apps/cli.py does not know: {sorted(unknown)}; "
                         f"apps.cli.SERVICES is {SERVICES}")
    missing = set(SERVICES) - {n for names in SERVES.values() for n in names} - {"all"}
    assert not missing, f"`paca serve` names without a compose service: {sorted(missing)}"


@pytest.mark.parametrize(("service", "name"), HOLDS)
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_service_matches_its_settings(variant: str, service: str, name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    svc = merged(variant)[service]
    env = svc["environment"]
    # One environment for the process: every variable is a setting of one of the services it runs.
    known = {k for other in SERVES[service] for k in env_names(settings_class(other))}
    cls = settings_class(name)
    case_sensitive = cls.model_config.get("case_sensitive", False)
    unknown = [k for k in env if k.upper().startswith("PACA_") and (k if case_sensitive else k.upper()) not in known]
    assert not unknown, (f"{service}: compose sets {unknown}, which no settings class of {SERVES[service]} reads; "
                         f"they read {sorted(known)}")
    assert "PACA_PORT" not in env, f"{service}: PACA_PORT would give {SERVES[service]} one port; use PACA_<NAME>_PORT"

    settings = load_settings(name, env, monkeypatch, svc.get("volumes"))
    assert settings.host == "0.0.0.0", f"{service}: in a container it must listen on 0.0.0.0 (PACA_HOST)"
    port = settings.port
    assert port in container_ports(svc), f"{service}: {name} listens on {port}, compose exposes {container_ports(svc)}"
    assert port in healthcheck_ports(service, svc), f"{service}: the healthcheck does not ask {name}'s port {port}"
    ports = {load_settings(n, env, monkeypatch, svc.get("volumes")).port for n in SERVES[service]}
    assert len(ports) == len(SERVES[service]), f"{service}: {SERVES[service]} would share a port: {ports}"

    if service == MODEL_SERVICE:
        assert {"models:/models", "models:/models:rw"} & set(svc.get("volumes", [])), \
            f"{service}: mount the model cache volume at /models (HF_HOME)"
        expected = {"default": (SD15, "cuda"), "cpu": ("/opt/paca/toy", "cpu"), "base-only": (SD15, "auto")}[variant]
        assert (settings.model, settings.device) == expected, service
        # One engine needs one ModelSpec: the two halves read the same weights, device and dtype.
        specs = {load_settings(n, env, monkeypatch, svc.get("volumes")).model_spec() for n in SERVES[service]}
        assert len(specs) == 1, f"{service}: generator and attention would load different models: {specs}"
    if service == "orchestrator":
        services = merged(variant)
        for dep in ("generator", "attention", "matcher"):
            host = next(s for s, names in SERVES.items() if dep in names)
            dep_port = load_settings(dep, services[host]["environment"], monkeypatch).port
            url = getattr(settings, f"{dep}_url")
            assert url == f"http://{host}:{dep_port}", f"orchestrator reaches {dep} at {url}, not http://{host}:{dep_port}"
    if service == "robot-bridge":
        services = merged(variant)
        orch_port = load_settings("orchestrator", services["orchestrator"]["environment"], monkeypatch).port
        if "orchestrator_url" in cls.model_fields:
            assert settings.orchestrator_url == f"http://orchestrator:{orch_port}"
        if "zenoh_connect" in cls.model_fields:
            assert "tls/zenoh:7447" in str(settings.zenoh_connect), settings.zenoh_connect
        if "zenoh_identity" in cls.model_fields:  # the site's bridge identity, and nothing else of the site
            from services.zenoh_site import BRIDGE_NAME, TlsIdentity

            assert settings.zenoh_identity == SITE_DIR / "bridge", settings.zenoh_identity
            assert TlsIdentity(settings.zenoh_identity).common_name() == BRIDGE_NAME
            assert [v.split(":")[0] for v in svc["volumes"]] == [str(SITE_DIR / "bridge")], svc["volumes"]
        if "orchestrator_api_key" in cls.model_fields:  # one exported PACA_API_KEY reaches both ends
            keyed = merged(variant, SITE_ENV | {"PACA_API_KEY": "k"})
            orch = load_settings("orchestrator", keyed["orchestrator"]["environment"], monkeypatch)
            bridge = load_settings(name, keyed[service]["environment"], monkeypatch, svc.get("volumes"))
            assert settings.orchestrator_api_key == SITE_ENV["PACA_API_KEY"]
            assert orch.api_key == bridge.orchestrator_api_key == "k", (orch.api_key, bridge.orchestrator_api_key)
            assert all(load_settings(n, keyed[host]["environment"], monkeypatch).api_key == "k"
                       for host, n in HOLDS if n in ("generator", "attention", "matcher"))


# ---------------------------------------------------------------------------------------- the rest of the file


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_dependencies_wait_for_readiness(variant: str) -> None:
    services = merged(variant)

    def deps(name: str) -> dict[str, str]:
        d = services[name].get("depends_on") or {}
        return {k: "service_started" for k in d} if isinstance(d, list) else {k: v["condition"] for k, v in d.items()}

    assert deps("orchestrator") == dict.fromkeys((MODEL_SERVICE, "matcher"), "service_healthy")
    zenoh_condition = "service_healthy" if "healthcheck" in services["zenoh"] else "service_started"
    assert deps("robot-bridge") == {"orchestrator": "service_healthy", "zenoh": zenoh_condition}
    for name in services:
        for dep, condition in deps(name).items():
            if condition == "service_healthy":
                assert "healthcheck" in services[dep], f"{name} waits for {dep} to be healthy; it has no healthcheck"


def test_gpu_reservations() -> None:
    nvidia = [("nvidia", 1, ["gpu"])]
    for variant in VARIANTS:
        for name, svc in merged(variant).items():
            want = nvidia if variant == "default" and name == MODEL_SERVICE else []
            assert _gpu_devices(svc) == want, f"{variant}: {name} reserves {_gpu_devices(svc)}"


def test_one_model_process_holds_the_gpu(compose_binaries: list[list[str]]) -> None:
    """What `docker compose config` prints for a plain `docker compose up`: one service on the GPU, and it runs
    generator and attention together (one model in memory, one step scheduler for both halves of a plan)."""
    for binary in compose_binaries:
        res = _run_compose(binary, None, "config")
        assert res.returncode == 0, res.stdout + res.stderr
        services = yaml.safe_load(res.stdout)["services"]
        on_gpu = [name for name, svc in services.items() if _gpu_devices(svc)]
        assert on_gpu == [MODEL_SERVICE], (binary, on_gpu)
        model = [name for name, svc in services.items()
                 if {"generator", "attention"} & set(svc.get("command") or [])]
        assert model == [MODEL_SERVICE], (binary, model)
        assert services[MODEL_SERVICE]["command"] == ["paca", "serve", "generator", "attention"]


def test_zenoh_router_matches_the_python_package() -> None:
    with open(ROOT / "pyproject.toml", "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    version = next(d.split("==", 1)[1] for d in deps if d.startswith("eclipse-zenoh=="))
    zenoh = merged("default")["zenoh"]
    assert zenoh["image"] == f"eclipse/zenoh:{version}"
    assert 7447 in container_ports(zenoh)


def test_zenoh_router_reads_the_site() -> None:
    """The router runs the site's router.json5: TLS on 7447, its certificate mounted where the file says, the
    name the bridge dials (`zenoh`) in that certificate, and never the CA's key."""
    import json

    from cryptography import x509

    zenoh = merged("default")["zenoh"]
    assert zenoh["command"] == ["-c", "/zenoh/router.json5"], zenoh["command"]
    path = Path(on_host({"c": "/zenoh/router.json5"}, zenoh["volumes"])["c"])
    config = json.loads("".join(ln for ln in path.read_text().splitlines() if not ln.startswith("//")))
    assert config["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    tls = config["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True and config["transport"]["link"]["protocols"] == ["tls"]
    assert config["access_control"]["enabled"] and config["access_control"]["default_permission"] == "deny"
    files = on_host({k: tls[k] for k in ("root_ca_certificate", "listen_certificate", "listen_private_key")},
                    zenoh["volumes"])
    assert all(Path(f).is_file() and f.startswith(str(SITE_DIR / "router")) for f in files.values()), files
    cert = x509.load_pem_x509_certificate(Path(files["listen_certificate"]).read_bytes())
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value.get_values_for_type(x509.DNSName)
    assert "zenoh" in names, names
    assert not any("ca.key" in v or v.split(":")[0] == str(SITE_DIR) for v in zenoh["volumes"]), zenoh["volumes"]


def test_a_password_site_runs_through_the_same_compose(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`paca certs init --auth password` and PACA_ZENOH_CONNECT=tcp/zenoh:7447 in .env: the router's file
    listens on tcp with its dictionary inside its own mount, and the bridge presents its login there."""
    import json

    from apps.cli import main
    from services.zenoh_site import BRIDGE_NAME, Login

    folder = tmp_path / "site"
    assert main(["certs", "--site", str(folder), "init", "--auth", "password", "--robot", "r1"]) == 0
    services = merged("default", SITE_ENV | {"PACA_ZENOH_SITE": str(folder), "PACA_ZENOH_CONNECT": "tcp/zenoh:7447"})
    zenoh, bridge = services["zenoh"], services["robot-bridge"]
    path = Path(on_host({"c": "/zenoh/router.json5"}, zenoh["volumes"])["c"])
    config = json.loads("".join(ln for ln in path.read_text().splitlines() if not ln.startswith("//")))
    assert config["listen"]["endpoints"] == ["tcp/0.0.0.0:7447"]
    dictionary = on_host({"d": config["transport"]["auth"]["usrpwd"]["dictionary_file"]}, zenoh["volumes"])["d"]
    assert Path(dictionary) == folder / "router" / "credentials.txt" and Path(dictionary).is_file()
    settings = load_settings("robot-bridge", bridge["environment"], monkeypatch, bridge.get("volumes"))
    assert settings.connect_endpoints() == ["tcp/zenoh:7447"]
    assert Login(settings.zenoh_identity).user == BRIDGE_NAME


def test_dockerfile() -> None:
    text = (ROOT / "Dockerfile").read_text()
    lines = [ln.strip() for ln in re.sub(r"\\\n", " ", text).splitlines() if ln.strip() and not ln.startswith("#")]
    assert lines[0] == "FROM python:3.11-slim", lines[0]
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0"), "the image should run as a non-root user"
    assert any(re.match(r"ENV .*\bHF_HOME=/models\b", ln) for ln in lines), "HF_HOME=/models"
    assert 'CMD ["paca", "serve", "orchestrator"]' in lines
    for pkg in ("libegl1", "libgl1", "libgomp1", "libusb-1.0-0"):
        assert re.search(rf"apt-get install .*\s{re.escape(pkg)}(\s|$)", text), f"the image should install {pkg}"
    copied = {ln.split()[1].rstrip("/") for ln in lines if ln.startswith("COPY ")}
    for src in ("pyproject.toml", "README.md", "paca", "services", "proto", "apps", "scripts"):
        assert src in copied or any(src in ln.split()[1:-1] for ln in lines if ln.startswith("COPY ")), src
    exposed = {int(p) for ln in lines if ln.startswith("EXPOSE ") for p in ln.split()[1:]}
    ports = {p for svc in paca_services(merged("default")).values() for p in container_ports(svc)}
    assert ports <= exposed, f"EXPOSE {sorted(exposed)} lacks {sorted(ports - exposed)}"
    ignored = (ROOT / ".dockerignore").read_text().split()
    for path in (".venv", "out", ".git"):
        assert path in ignored, f".dockerignore should list {path}"


def test_the_rayservice_manifest_serves_deploy_ray_serve_yaml() -> None:
    """KubeRay's serveConfigV2 is the Serve config as it is, on the Dockerfile's image with the Ray extra."""
    root = ROOT
    manifest = yaml.safe_load((root / "deploy" / "ray" / "rayservice.yaml").read_text())
    serve_config = yaml.safe_load((root / "deploy" / "ray" / "serve.yaml").read_text())
    assert manifest["kind"] == "RayService"
    in_pod = yaml.safe_load(manifest["spec"]["serveConfigV2"])
    assert serve_config["http_options"]["host"] == "127.0.0.1"  # `serve run`, `paca serve --ray`: loopback
    assert in_pod["http_options"].pop("host") == "0.0.0.0"  # a pod's interfaces, behind the NetworkPolicy
    serve_config["http_options"].pop("host")
    assert in_pod == serve_config
    assert {a["name"]: a["route_prefix"] for a in serve_config["applications"]} == {
        "model": "/model", "matcher": "/matcher", "orchestrator": "/"}
    cluster = manifest["spec"]["rayClusterConfig"]
    assert cluster["authOptions"] == {"mode": "token"}  # GCS, raylets and the dashboard's Jobs API need Ray's token
    gpu = next(g for g in cluster["workerGroupSpecs"] if g["groupName"] == "gpu")
    assert gpu["template"]["spec"]["containers"][0]["resources"]["limits"]["nvidia.com/gpu"] == "1"
    assert "PACA_EXTRAS" in (root / "Dockerfile").read_text() and "ray = [" in (root / "pyproject.toml").read_text()


def test_the_network_policy_admits_only_ray_pods_the_operator_and_the_bridge() -> None:
    """Ray's ports run code for whoever reaches them: the policy selects every Ray pod and opens the dashboard
    to the operator's namespace alone and Serve's proxy to the bridge alone; no rule admits everyone."""
    policy = yaml.safe_load((ROOT / "deploy" / "ray" / "networkpolicy.yaml").read_text())
    assert policy["kind"] == "NetworkPolicy" and policy["spec"]["policyTypes"] == ["Ingress"]
    ray_pods = {"ray.io/is-ray-node": "yes"}
    assert policy["spec"]["podSelector"]["matchLabels"] == ray_pods
    rules = policy["spec"]["ingress"]
    assert all(rule.get("from") for rule in rules)  # a rule without `from` would admit every source
    by_port = {tuple(p["port"] for p in rule.get("ports", [])): rule["from"] for rule in rules}
    assert by_port[()] == [{"podSelector": {"matchLabels": ray_pods}}]
    operator = {"kubernetes.io/metadata.name": "kuberay-system"}
    assert by_port[(8265,)] == [{"namespaceSelector": {"matchLabels": operator}}]
    assert by_port[(8000,)] == [{"podSelector": {"matchLabels": {"app": "paca-bridge"}}}]
    assert set(by_port) == {(), (8265,), (8000,)}


def test_ray_config_adjustments_replace_only_what_they_name() -> None:
    from deploy.ray import run

    base = run.load_config()
    out = run.adjust(base, port=8123, settings={"model": {"model": "tiny"}},
                     deployments={"matcher": {"num_replicas": 3, "ray_actor_options": {"num_cpus": 0.25}}})
    matcher = run.application(out, "matcher")["deployments"][0]
    assert matcher["num_replicas"] == 3 and "autoscaling_config" not in matcher
    assert matcher["ray_actor_options"] == {"num_cpus": 0.25}
    assert run.application(out, "model")["args"]["settings"] == {"model": "tiny"}
    assert out["http_options"]["port"] == 8123 and base["http_options"]["port"] == 8000  # a copy
    assert run.application(out, "model")["deployments"][0] == run.application(base, "model")["deployments"][0]
