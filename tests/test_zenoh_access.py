"""Zenoh access by identity, with a real router: a site made by `paca certs`, mutual TLS (or logins over tcp)
and the router's access_control rules, robots and the bridge as zenoh clients holding their identities.

The whole robot path (frames in, plans out through the bridge and the services) over this router is in
tests/test_bridge.py (`test_robot_with_its_identity_is_served_by_a_site_router`).
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest
import zenoh

from apps.cli import main
from proto.session import zenoh_config
from services import zenoh_site as access
from services.robot_bridge import cdr as ros2
from services.zenoh_site.router import open_router
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("zenoh") / "site"
    assert main(["certs", "--site", str(folder), "init", "--robot", "r1", "--robot", "r2"]) == 0
    return folder


@pytest.fixture(scope="module")
def router(site: Path):
    port = free_port()
    session = open_router([f"tls/127.0.0.1:{port}"], site)
    yield f"tls/localhost:{port}"  # the certificate names localhost and 127.0.0.1: either verifies
    session.close()


class Inbox:
    """What one subscriber received, as (key, payload); `wait_for` polls until a sample arrives."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def wait_for(self, item: tuple[str, bytes], timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while item not in self.snapshot():
            assert time.monotonic() < deadline, f"{item} never arrived; got {self.snapshot()}"
            time.sleep(0.02)

    def snapshot(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self.items)


def client(router: str, folder: Path) -> zenoh.Session:
    return zenoh.open(zenoh_config("client", router, identity=folder))


@pytest.fixture(scope="module", params=access.AUTHS)
def any_site(request, tmp_path_factory) -> tuple[Path, str]:
    """A site of robots r1 and r2 and its router, for each way a site authenticates."""
    folder = tmp_path_factory.mktemp(f"zenoh-{request.param}") / "site"
    assert main(["certs", "--site", str(folder), "init", "--auth", request.param, "--robot", "r1",
                 "--robot", "r2"]) == 0
    port, protocol = free_port(), access.PROTOCOLS[request.param]
    session = open_router([f"{protocol}/127.0.0.1:{port}"], folder)
    yield folder, f"{protocol}/localhost:{port}"
    session.close()


def settle() -> None:
    time.sleep(0.5)  # declarations reach the router and the other clients


def test_each_robot_says_and_hears_only_its_own_keys(any_site: tuple[Path, str]) -> None:
    site, router = any_site
    bridge, r1, r2 = (client(router, site / p) for p in ("bridge", "robots/r1", "robots/r2"))
    try:
        at_bridge, at_r1, r2_camera, r2_everything, alive = Inbox(), Inbox(), Inbox(), Inbox(), Inbox()
        keep = [
            bridge.declare_subscriber("paca/robots/*/rgbd", at_bridge),
            bridge.declare_subscriber("paca/robots/*/task", at_bridge),
            bridge.liveliness().declare_subscriber("paca/robots/*/alive", alive),
            r1.declare_subscriber("paca/robots/r1/plan", at_r1),
            r1.declare_subscriber("paca/robots/r1/status", at_r1),
            r2.declare_subscriber("paca/robots/r1/rgbd", r2_camera),  # r1's camera
            r2.declare_subscriber("paca/robots/**", r2_everything),
        ]
        spoofed_token = r2.liveliness().declare_token("paca/robots/r1/alive")
        settle()
        # r2 speaks for r1 first; then the genuine messages, whose arrival shows the path works.
        for channel in ("rgbd", "task", "plan", "status"):
            r2.put(f"paca/robots/r1/{channel}", b"from r2")
        r1.put("paca/robots/r1/rgbd", b"frame")
        r1.put("paca/robots/r1/task", b"task")
        r1.put("paca/robots/r1/plan", b"a robot's own plan")  # robots do not send plans: the bridge does
        bridge.put("paca/robots/r1/plan", b"plan")
        bridge.put("paca/robots/r1/status", b"status")
        bridge.put("paca/robots/r2/plan", b"r2's plan")
        at_bridge.wait_for(("paca/robots/r1/rgbd", b"frame"))
        at_bridge.wait_for(("paca/robots/r1/task", b"task"))
        at_r1.wait_for(("paca/robots/r1/plan", b"plan"))
        at_r1.wait_for(("paca/robots/r1/status", b"status"))
        settle()
        assert sorted(at_bridge.snapshot()) == [("paca/robots/r1/rgbd", b"frame"), ("paca/robots/r1/task", b"task")]
        # r1 hears the bridge's plan and status, and its own put only through its own session (zenoh delivers a
        # session's puts to its own subscribers locally); r2's spoofed plan and status never reach it.
        assert sorted(at_r1.snapshot()) == [("paca/robots/r1/plan", b"a robot's own plan"),
                                            ("paca/robots/r1/plan", b"plan"), ("paca/robots/r1/status", b"status")]
        assert [p for _, p in r2_camera.snapshot()] == [b"from r2"]  # its own put, delivered locally: not r1's frame
        assert {p for _, p in r2_everything.snapshot()} == {b"from r2"}
        assert alive.snapshot() == [], "r2 declared r1's liveliness token and the bridge saw it"
        token = r1.liveliness().declare_token("paca/robots/r1/alive")
        deadline = time.monotonic() + 10
        while not alive.snapshot():
            assert time.monotonic() < deadline, "r1's own token never reached the bridge"
            time.sleep(0.02)
        assert [k for k, _ in alive.snapshot()] == ["paca/robots/r1/alive"]
        token.undeclare()
        spoofed_token.undeclare()
        for entity in keep:
            entity.undeclare()
    finally:
        for s in (bridge, r1, r2):
            s.close()


def _cannot_connect(config: zenoh.Config) -> str:
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        return str(exc)
    routers = session.info.routers_zid()
    session.close()
    pytest.fail(f"a session opened and reached routers {routers}")


def test_no_certificate_no_link(site: Path, router: str, tmp_path: Path) -> None:
    port = router.rsplit(":", 1)[1]
    assert "Unable to connect" in _cannot_connect(zenoh_config("client", f"tcp/127.0.0.1:{port}"))
    # TLS that trusts the router but shows no certificate of its own
    anonymous = zenoh_config("client", router)
    anonymous.insert_json5("transport/link", json.dumps({"protocols": ["tls"], "tls": {
        "root_ca_certificate": str(site / "ca.pem"), "enable_mtls": False}}))
    assert "Unable to connect" in _cannot_connect(anonymous)
    # a certificate for "r1" signed by another site's authority
    other = tmp_path / "other"
    assert main(["certs", "--site", str(other), "init", "--robot", "r1"]) == 0
    forged = other / "robots" / "r1"
    (forged / "ca.pem").write_bytes((site / "ca.pem").read_bytes())  # it trusts our router; we do not trust it
    assert "Unable to connect" in _cannot_connect(zenoh_config("client", router, identity=forged))


def test_a_withdrawn_robot_is_heard_no_more(tmp_path: Path) -> None:
    folder = tmp_path / "site"
    assert main(["certs", "--site", str(folder), "init", "--robot", "r1", "--robot", "r2"]) == 0
    kept = tmp_path / "r2"  # what a withdrawn robot still holds: a certificate the CA signed
    shutil.copytree(folder / "robots" / "r2", kept)
    assert main(["certs", "--site", str(folder), "remove", "r2"]) == 0
    assert access.robots(folder) == ["r1"]
    port = free_port()
    router = open_router([f"tls/127.0.0.1:{port}"], folder)
    bridge = client(f"tls/127.0.0.1:{port}", folder / "bridge")
    r1, r2 = client(f"tls/127.0.0.1:{port}", folder / "robots" / "r1"), client(f"tls/127.0.0.1:{port}", kept)
    try:
        inbox = Inbox()
        sub = bridge.declare_subscriber("paca/robots/*/rgbd", inbox)
        settle()
        r2.put("paca/robots/r2/rgbd", b"r2")
        r1.put("paca/robots/r1/rgbd", b"r1")
        inbox.wait_for(("paca/robots/r1/rgbd", b"r1"))
        settle()
        assert inbox.snapshot() == [("paca/robots/r1/rgbd", b"r1")]
        sub.undeclare()
    finally:
        for s in (bridge, r1, r2, router):
            s.close()


def test_router_rules_name_every_robot_and_nothing_more(site: Path) -> None:
    acl = access.router_config(site)["access_control"]
    assert acl["default_permission"] == "deny"
    by_id = {r["id"]: r for r in acl["rules"]}
    assert by_id["r1-in"]["key_exprs"] == ["paca/robots/r1/rgbd", "paca/robots/r1/task"]
    assert by_id["r1-out"]["key_exprs"] == ["paca/robots/r1/plan", "paca/robots/r1/status"]
    assert by_id["bridge-in"]["key_exprs"] == ["paca/robots/*/plan", "paca/robots/*/status"]
    assert all(r["permission"] == "allow" for r in acl["rules"])
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {"bridge": ["paca-bridge"], "robot-r1": ["paca-robot-r1"], "robot-r2": ["paca-robot-r2"]}
    assert access.TlsIdentity(site / "robots" / "r2").common_name() == "paca-robot-r2"


def test_the_example_router_file_is_what_paca_certs_writes(tmp_path: Path) -> None:
    """deploy/zenoh/router.example.json5 is the router file of a site with robots r1 and r2, as compose mounts it."""
    folder = tmp_path / "site"
    assert main(["certs", "--site", str(folder), "init", "--robot", "r1", "--robot", "r2"]) == 0
    assert (folder / "router.json5").read_text() == (ROOT / "deploy" / "zenoh" / "router.example.json5").read_text()


def test_certs_refuses_what_would_break_a_site(site: Path, tmp_path: Path, capsys) -> None:
    assert main(["certs", "--site", str(site), "init"]) == 2
    assert "already a site" in capsys.readouterr().out
    assert main(["certs", "--site", str(site), "robot", "bad/id"]) == 2
    assert "robot_id" in capsys.readouterr().out
    assert main(["certs", "--site", str(site), "remove", "r9"]) == 2
    assert "not enrolled" in capsys.readouterr().out
    assert main(["certs", "--site", str(tmp_path / "none"), "robot", "r3"]) == 2
    assert "paca certs init" in capsys.readouterr().out
    assert main(["certs", "--site", str(tmp_path / "x"), "init", "--listen", "tcp/0.0.0.0:7447"]) == 2
    assert "tls/host:port" in capsys.readouterr().out
    assert main(["certs", "--site", str(site), "list"]) == 0
    assert [ln.split("\t")[:2] for ln in capsys.readouterr().out.splitlines()] == [
        ["r1", "paca-robot-r1"], ["r2", "paca-robot-r2"]]


def test_tls_settings_are_checked_at_start(site: Path, tmp_path: Path, capsys) -> None:
    from pydantic import ValidationError

    from services.robot_bridge.settings import BridgeSettings

    settings = BridgeSettings(zenoh_identity=site / "bridge", zenoh_connect="tls/zenoh:7447")
    assert settings.zenoh_identity == site / "bridge"
    with pytest.raises(ValidationError, match=r"lacks ca\.pem, cert\.pem, key\.pem"):
        BridgeSettings(zenoh_identity=tmp_path, zenoh_connect="tls/zenoh:7447")
    with pytest.raises(ValidationError, match="tls/host:port"):
        BridgeSettings(zenoh_identity=site / "bridge", zenoh_connect="tcp/zenoh:7447")
    assert main(["sim-robot", "--id", "r1", "--identity", str(site / "robots" / "r1"), "--connect", "tcp/x:7447"]) == 2
    assert "tls/host:port" in capsys.readouterr().out


def test_no_password_no_link(tmp_path: Path) -> None:
    """On a password site only enrolled logins connect: not a wrong password, an unknown user, no login, a
    withdrawn robot's login (its line leaves the router's dictionary) or a TLS client."""
    folder = tmp_path / "site"
    assert main(["certs", "--site", str(folder), "init", "--auth", "password", "--robot", "r1", "--robot", "r2"]) == 0
    kept = tmp_path / "r2"
    shutil.copytree(folder / "robots" / "r2", kept)
    assert main(["certs", "--site", str(folder), "remove", "r2"]) == 0
    port = free_port()
    router = open_router([f"tcp/127.0.0.1:{port}"], folder)
    endpoint = f"tcp/127.0.0.1:{port}"
    try:
        r1 = client(endpoint, folder / "robots" / "r1")
        assert r1.info.routers_zid(), "r1's login reached no router"
        r1.close()
        wrong = tmp_path / "wrong"
        access.issue_login(wrong, "paca-robot-r1")  # the right user, another password
        assert "Unable to connect" in _cannot_connect(zenoh_config("client", endpoint, identity=wrong))
        stranger = tmp_path / "stranger"
        access.issue_login(stranger, "paca-robot-r9")
        assert "Unable to connect" in _cannot_connect(zenoh_config("client", endpoint, identity=stranger))
        assert "Unable to connect" in _cannot_connect(zenoh_config("client", endpoint))
        assert "Unable to connect" in _cannot_connect(zenoh_config("client", endpoint, identity=kept))
    finally:
        router.close()


def test_a_password_site_is_written_for_its_router_alone(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "site"
    assert main(["certs", "--site", str(folder), "init", "--auth", "password", "--robot", "r1"]) == 0
    assert main(["certs", "--site", str(folder), "robot", "r2"]) == 0
    assert not (folder / "ca.key").exists()
    logins = {name: access.Login(folder / name) for name in ("bridge", "robots/r1", "robots/r2")}
    assert {n: v.user for n, v in logins.items()} == {
        "bridge": "paca-bridge", "robots/r1": "paca-robot-r1", "robots/r2": "paca-robot-r2"}
    assert len({v.password for v in logins.values()}) == 3 and all(len(v.password) >= 32 for v in logins.values())
    dictionary = folder / "router" / "credentials.txt"
    assert sorted(dictionary.read_text().splitlines()) == sorted(f"{v.user}:{v.password}" for v in logins.values())
    assert {p.stat().st_mode & 0o777 for p in (dictionary, *(v.path for v in logins.values()))} == {0o600}
    config = json.loads((folder / "router.json5").read_text().split("\n", 1)[1])
    assert config["listen"]["endpoints"] == ["tcp/0.0.0.0:7447"]
    assert config["transport"]["auth"]["usrpwd"] == {"dictionary_file": "/zenoh/router/credentials.txt"}
    assert sorted(p.name for p in (folder / "router").iterdir()) == ["credentials.txt"]  # no secret elsewhere
    assert not any(v.password in (folder / "router.json5").read_text() for v in logins.values())
    subjects = {s["id"]: s["usernames"] for s in config["access_control"]["subjects"]}
    assert subjects == {"bridge": ["paca-bridge"], "robot-r1": ["paca-robot-r1"], "robot-r2": ["paca-robot-r2"]}
    capsys.readouterr()
    assert main(["certs", "--site", str(folder), "list"]) == 0
    assert capsys.readouterr().out.splitlines() == ["r1\tpaca-robot-r1\tpassword", "r2\tpaca-robot-r2\tpassword"]
    assert main(["certs", "--site", str(tmp_path / "x"), "init", "--auth", "password", "--host", "a.lab"]) == 2
    assert "a password site has none" in capsys.readouterr().out
    assert main(["certs", "--site", str(tmp_path / "y"), "init", "--auth", "password", "--listen",
                 "tls/0.0.0.0:7447"]) == 2
    assert "tcp/host:port" in capsys.readouterr().out


def test_login_settings_are_checked_at_start(tmp_path: Path, capsys) -> None:
    from pydantic import ValidationError

    from services.robot_bridge.settings import BridgeSettings

    folder = tmp_path / "site"
    assert main(["certs", "--site", str(folder), "init", "--auth", "password", "--robot", "r1"]) == 0
    assert BridgeSettings(zenoh_identity=folder / "bridge", zenoh_connect="tcp/zenoh:7447").zenoh_identity
    with pytest.raises(ValidationError, match="with a login every zenoh endpoint must be tcp/host:port"):
        BridgeSettings(zenoh_identity=folder / "bridge", zenoh_connect="tls/zenoh:7447")
    (folder / "bridge" / "login.json").write_text('{"user": "paca-bridge"}')
    with pytest.raises(ValidationError, match="must hold a non-empty user and password"):
        BridgeSettings(zenoh_identity=folder / "bridge", zenoh_connect="tcp/zenoh:7447")
    assert main(["sim-robot", "--id", "r1", "--identity", str(folder / "robots" / "r1"), "--connect",
                 "tls/x:7447"]) == 2
    assert "tcp/host:port" in capsys.readouterr().out


def test_sessions_leave_no_shared_memory_behind(site: Path) -> None:
    """Zenoh's shared memory is off in every PACA session and router: same-host clients that come and go put
    no 16 MiB segments in /dev/shm for the bridge to map and keep (its memory grew by one per session)."""
    shm = Path("/dev/shm")
    if not shm.is_dir():
        pytest.skip("no /dev/shm on this system")
    before = set(shm.glob("*.zenoh"))
    port = free_port()
    router = zenoh.open(zenoh_config("router", listen=[f"tcp/127.0.0.1:{port}"]))
    receiver = zenoh.open(zenoh_config("client", f"tcp/127.0.0.1:{port}"))
    inbox = Inbox()
    sub = receiver.declare_subscriber("paca/robots/*/rgbd", inbox)
    try:
        for i in range(3):
            sender = zenoh.open(zenoh_config("client", f"tcp/127.0.0.1:{port}"))
            settle()
            payload = bytes([i]) * 2**20  # a frame's size: what zenoh would have put in shared memory
            sender.put(f"paca/robots/s{i}/rgbd", payload)
            inbox.wait_for((f"paca/robots/s{i}/rgbd", payload))
            sender.close()
        assert set(shm.glob("*.zenoh")) - before == set()
        assert access.router_config(site)["transport"]["shared_memory"] == {"enabled": False}
    finally:
        sub.undeclare()
        receiver.close()
        router.close()


def test_a_robot_enrolled_again_does_not_revive_its_withdrawn_certificate(tmp_path: Path, capsys) -> None:
    """Zenoh checks no revocation list: each enrolment of an id has a common name of its own, and the rules name
    only the current one. After `remove r2` and `robot r2`, the old certificate opens a link (the CA signed it)
    but every message it sends is dropped, while the new one is heard."""
    folder = tmp_path / "site"
    assert main(["certs", "--site", str(folder), "init", "--robot", "r1", "--robot", "r2"]) == 0
    old = tmp_path / "old-r2"
    shutil.copytree(folder / "robots" / "r2", old)
    capsys.readouterr()
    assert main(["certs", "--site", str(folder), "remove", "r2"]) == 0
    said = capsys.readouterr().out
    serial = access.TlsIdentity(old).certificate().serial_number
    assert "robot r2: withdrawn; certificate paca-robot-r2 " in said and f"serial {serial:x}" in said, said
    assert main(["certs", "--site", str(folder), "robot", "r2"]) == 0
    assert "common name paca-robot-r2#2" in capsys.readouterr().out
    assert main(["certs", "--site", str(folder), "robot", "r2"]) == 0  # issued again: the #2 folder is now stale
    assert access.TlsIdentity(folder / "robots" / "r2").common_name() == "paca-robot-r2#3"
    subjects = {s["id"]: s["cert_common_names"] for s in access.router_config(folder)["access_control"]["subjects"]}
    assert subjects["robot-r2"] == ["paca-robot-r2#3"] and subjects["robot-r1"] == ["paca-robot-r1"]
    port = free_port()
    router = open_router([f"tls/127.0.0.1:{port}"], folder)
    endpoint = f"tls/127.0.0.1:{port}"
    bridge, withdrawn, current = (client(endpoint, f) for f in (folder / "bridge", old, folder / "robots" / "r2"))
    try:
        inbox, alive, at_old = Inbox(), Inbox(), Inbox()
        subs = [bridge.declare_subscriber("paca/robots/*/rgbd", inbox),
                bridge.declare_subscriber("paca/robots/*/task", inbox),
                bridge.liveliness().declare_subscriber("paca/robots/*/alive", alive),
                withdrawn.declare_subscriber("paca/robots/r2/status", at_old)]
        stale_token = withdrawn.liveliness().declare_token("paca/robots/r2/alive")
        settle()
        withdrawn.put("paca/robots/r2/rgbd", b"old")
        withdrawn.put("paca/robots/r2/task", b"old task")
        current.put("paca/robots/r2/rgbd", b"new")
        bridge.put("paca/robots/r2/status", b"for the new r2")
        inbox.wait_for(("paca/robots/r2/rgbd", b"new"))
        settle()
        assert inbox.snapshot() == [("paca/robots/r2/rgbd", b"new")]
        assert alive.snapshot() == [] and at_old.snapshot() == []  # no token, and it hears nothing
        stale_token.undeclare()
        for sub in subs:
            sub.undeclare()
    finally:
        for s in (bridge, withdrawn, current, router):
            s.close()


def test_ids_that_would_reach_outside_the_site_are_refused_and_nothing_is_touched(site: Path, capsys) -> None:
    before = sorted(p.relative_to(site).as_posix() for p in site.rglob("*"))
    for command in (["remove", ".."], ["remove", "."], ["remove", "r1", ".."], ["robot", ".."], ["robot", "a b"],
                    ["robot", "r3", "x\ny"], ["robot", "--", "-rf"]):
        assert main(["certs", "--site", str(site), *command]) == 2, command
        out = capsys.readouterr().out
        assert "robot_id: must be 1 to 64 of A-Z a-z 0-9 . _ -" in out, (command, out)
    assert sorted(p.relative_to(site).as_posix() for p in site.rglob("*")) == before  # ca.key included
    assert access.robots(site) == ["r1", "r2"]


def test_private_keys_are_the_owners_alone_from_their_first_byte(tmp_path: Path, monkeypatch) -> None:
    """Each secret is written into a file created 0600 (O_EXCL) and renamed over its path, so no other user can
    read it at any moment, whatever the umask and whatever mode a file it replaces had."""
    import os

    created, renamed = [], []
    real_open, real_replace = os.open, os.replace

    def spy_open(path, flags, mode=0o777, *args, **kwargs):
        if str(path).endswith(".tmp"):
            created.append((Path(path).name, flags, mode))
        return real_open(path, flags, mode, *args, **kwargs)

    def spy_replace(src, dst):
        renamed.append((Path(dst).name, os.stat(src).st_mode & 0o777, os.stat(src).st_size))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "open", spy_open)
    monkeypatch.setattr(os, "replace", spy_replace)
    old_umask = os.umask(0)  # a write-then-chmod would leave each key 0666 for a moment
    try:
        folder = tmp_path / "site"
        assert main(["certs", "--site", str(folder), "init", "--robot", "r1"]) == 0
        (folder / "robots" / "r1" / "key.pem").chmod(0o644)  # a key that somebody opened up
        assert main(["certs", "--site", str(folder), "robot", "r1"]) == 0
        pw = tmp_path / "pw"
        assert main(["certs", "--site", str(pw), "init", "--auth", "password", "--robot", "r1"]) == 0
    finally:
        os.umask(old_umask)
    assert {name for name, _, _ in renamed} == {"ca.key", "key.pem", "login.json", "credentials.txt"}
    assert all(mode == 0o600 and size > 0 for _, mode, size in renamed), renamed
    assert all(flags & os.O_EXCL and flags & os.O_CREAT and mode == 0o600 for _, flags, mode in created), created
    keys = [folder / "ca.key", *folder.rglob("key.pem"), *pw.rglob("login.json"), pw / "router" / "credentials.txt"]
    assert {p.stat().st_mode & 0o777 for p in keys} == {0o600}
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.parametrize("style", ["ros2dds", "rmw_zenoh"])
def test_a_ros2_robot_says_and_hears_exactly_the_topics_the_bridge_reads_and_writes(tmp_path: Path, style: str,
                                                                                   capsys) -> None:
    """`paca certs robot arm1 --ros2`: arm1 may put its colour, depth, CameraInfo and task topics under its
    namespace and hear the bridge's picks, places, markers, plan and status there; nothing of another
    namespace, no PACA key, and no other robot may speak for it."""
    from services.robot_bridge.ros2 import OUTPUTS
    from services.robot_bridge.settings import BridgeSettings

    folder = tmp_path / "site"
    assert main(["certs", "--site", str(folder), "init", "--robot", "r1"]) == 0
    assert main(["certs", "--site", str(folder), "robot", "arm1", "--ros2", "--namespace", "/lab/arm1", "--keys",
                 style]) == 0
    assert main(["certs", "--site", str(folder), "robot", "arm2", "--ros2", "--keys",
                 "rmw_zenoh" if style == "ros2dds" else "ros2dds"]) == 2  # one key style per bridge
    assert "one style for all" in capsys.readouterr().out
    keys = ros2.KeyStyle(style)
    settings = BridgeSettings(ros2_robots="arm1=/lab/arm1", ros2_keys=style)
    color = keys.key("lab/arm1", settings.ros2_color_topic, ros2.IMAGE)  # with the type hash a robot puts
    task = keys.key("lab/arm1", settings.ros2_task_topic, ros2.STRING)
    picks = keys.key("lab/arm1", "/paca/picks", OUTPUTS["picks"])
    other = keys.key("lab/arm2", settings.ros2_color_topic, ros2.IMAGE)
    port = free_port()
    router = open_router([f"tls/127.0.0.1:{port}"], folder)
    endpoint = f"tls/127.0.0.1:{port}"
    bridge, arm1, r1 = (client(endpoint, folder / p) for p in ("bridge", "robots/arm1", "robots/r1"))
    try:
        at_bridge, at_arm1 = Inbox(), Inbox()
        subs = [bridge.declare_subscriber(keys.key("lab/arm1", settings.ros2_color_topic, ros2.IMAGE,
                                                   subscribe=True), at_bridge),
                bridge.declare_subscriber(keys.key("lab/arm1", settings.ros2_task_topic, ros2.STRING,
                                                   subscribe=True), at_bridge),
                bridge.declare_subscriber(other, at_bridge),
                bridge.declare_subscriber("paca/robots/*/rgbd", at_bridge),
                arm1.declare_subscriber(keys.key("lab/arm1", "/paca/picks", OUTPUTS["picks"], subscribe=True),
                                        at_arm1),
                arm1.declare_subscriber(keys.key("lab/arm1", "/paca/*", ros2.STRING) if style == "ros2dds"
                                        else "**", at_arm1)]
        settle()
        r1.put(color, b"r1 speaking for arm1")
        arm1.put(other, b"arm1 speaking for arm2")
        arm1.put("paca/robots/arm1/rgbd", b"a PACA key")
        bridge.put(keys.key("lab/arm2", "/paca/picks", OUTPUTS["picks"]), b"arm2's picks")
        arm1.put(color, b"colour")
        arm1.put(task, b"task")
        bridge.put(picks, b"picks")
        at_bridge.wait_for((color, b"colour"))
        at_bridge.wait_for((task, b"task"))
        at_arm1.wait_for((picks, b"picks"))
        settle()
        assert sorted(at_bridge.snapshot()) == sorted([(color, b"colour"), (task, b"task")])
        assert {p for _, p in at_arm1.snapshot()} <= {b"picks", b"colour", b"task", b"arm1 speaking for arm2",
                                                       b"a PACA key"}  # its own puts, delivered locally
        assert b"arm2's picks" not in {p for _, p in at_arm1.snapshot()}
        for sub in subs:
            sub.undeclare()
    finally:
        for s in (bridge, arm1, r1, router):
            s.close()
    rules = {r["id"]: r for r in access.router_config(folder)["access_control"]["rules"]}
    assert rules["arm1-in"]["key_exprs"] == [keys.key("lab/arm1", t, ty, subscribe=True) for t, ty in (
        (settings.ros2_color_topic, ros2.IMAGE), (settings.ros2_depth_topic, ros2.IMAGE),
        (settings.ros2_info_topic, ros2.CAMERA_INFO), (settings.ros2_task_topic, ros2.STRING))]
    assert rules["arm1-out"]["key_exprs"] == [keys.key("lab/arm1", f"/paca/{n}", ty, subscribe=True)
                                              for n, ty in OUTPUTS.items()]
    assert "arm1-in-alive" not in rules and not any("paca/robots/arm1" in k for r in rules.values()
                                                    if r["id"].startswith("arm1") for k in r["key_exprs"])


def test_the_minimal_client_joins_a_site_with_its_folder_alone(site: Path, router: str) -> None:
    """docs/minimal_robot.py with a robot's folder from `paca certs` (and the contract alone importable): its
    frames and task reach the bridge's identity over mutual TLS; speaking as another robot, they are dropped."""
    import subprocess
    import sys

    from proto import paca_pb2 as pb
    from tests.contract_only import CONTRACT_ONLY

    root = Path(__file__).resolve().parents[1]
    inbox = Inbox()
    with (client(router, site / "bridge") as bridge, bridge.declare_subscriber("paca/robots/*/rgbd", inbox),
          bridge.declare_subscriber("paca/robots/*/task", inbox)):
        settle()
        for robot, folder in (("r1", "r1"), ("r2", "r1")):  # r1's certificate speaking for r2: dropped
            proc = subprocess.run([sys.executable, "-c", CONTRACT_ONLY, str(root / "docs" / "minimal_robot.py"),
                                   router, robot, "apple, orange, plate", "3", str(site / "robots" / folder)],
                                  capture_output=True, text=True, timeout=60, cwd=root)
            assert proc.returncode == 1 and "no zenoh router" not in proc.stderr, proc.stderr  # timed out: no bridge
        settle()
    got = inbox.snapshot()
    keys = {key for key, _ in got}
    assert keys == {"paca/robots/r1/rgbd", "paca/robots/r1/task"}, keys
    frame = pb.RGBDFrame.FromString(next(p for k, p in got if k.endswith("/rgbd")))
    assert frame.robot_id == "r1" and frame.color.data.startswith(b"\x89PNG") and len(frame.calibration.K) == 9
    task = pb.Task.FromString(next(p for k, p in got if k.endswith("/task")))
    assert task.prompt == "apple, orange, plate, top-down" and list(task.objects) == ["apple", "orange", "plate"]
