"""Who may say what on the zenoh wire: a site's certificates and the router's access control.

A site has one certificate authority. The router, the bridge and every robot hold a certificate it
signed; the router accepts only TLS links with such a certificate (mutual TLS), and its
`access_control` rules are keyed on the certificate's common name: robot `r1` (common name
`paca-robot-r1`) may put only its own frames and task and declare only its own liveliness token, and
receives only its own plan and status; only the bridge (`paca-bridge`) may put plans and statuses.
Zenoh's rules name keys, not patterns of a name, so the router's configuration lists every enrolled
robot: enrolling one (`paca certs robot ID`) rewrites it, and the router is restarted to read it.

Zenoh checks no revocation list, and a withdrawn certificate stays valid (signed, unexpired): what
refuses it is that no rule names it. So each enrolment of an id gets a common name of its own
(`paca-robot-r1`, then `paca-robot-r1#2`, ...; `#` is in no id), the site counts enrolments in
`site.json`, and the rules name each robot's current certificate, read from its folder: once `r1` is
withdrawn and enrolled again, the old certificate names a subject no rule has.

A ROS 2 robot (`paca certs robot ID --ros2`) is given its topics' keys instead of `paca/robots/ID/...`:
exactly the ones the bridge reads (colour, depth, CameraInfo, task) and writes (picks, places, markers,
plan, status), in the key style its side speaks (zenoh-bridge-ros2dds or rmw_zenoh), kept in
`site.json` so that every rewrite names the same.

Where TLS is not wanted (`paca certs init --auth password`), each participant holds a user name and a
random password instead (`login.json`; the user names are the same common names), the router checks them
against its dictionary (`router/credentials.txt`) over plain tcp, and the same rules are keyed on the
user name. The password crosses the wire in a challenge, but the traffic itself is not encrypted.

A site folder, as `paca certs` writes it:

    site.json               how the site authenticates (tls or password), the router's endpoints and hosts
    ca.pem, ca.key          the authority (keep ca.key off the robots and the router; TLS sites only)
    router/                 ca.pem, cert.pem, key.pem of the router (names: the hosts robots dial),
                            or credentials.txt (every participant's user:password, the router's dictionary)
    bridge/                 the bridge's
    robots/<id>/            one robot's: the folder to copy onto that robot
    router.json5            the router's configuration (paths as the router sees them: `root`)
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from proto.convert import PREFIX, check_robot_id, valid_robot_id

BRIDGE_NAME = "paca-bridge"
ROUTER_NAME = "paca-router"
ROBOT_PREFIX = "paca-robot-"
ROBOT_PUTS = ("rgbd", "task")  # what a robot sends
BRIDGE_PUTS = ("plan", "status")  # what only the bridge sends, each robot receiving its own
DEFAULT_HOSTS = ("zenoh", "localhost", "127.0.0.1")  # the compose service name and loopback
DEFAULT_DAYS = 825
AUTHS = ("tls", "password")
PROTOCOLS = {"tls": "tls", "password": "tcp"}  # the zenoh link each kind of site speaks
LISTEN = "tls/0.0.0.0:7447"
LISTEN_PASSWORD = "tcp/0.0.0.0:7447"
CREDENTIALS = "credentials.txt"  # a password site's dictionary, in the router's folder
MAX_MESSAGE_BYTES = 64 * 2**20  # a 4096 px RGBD frame as PNGs is about 50 MB


def robot_name(robot_id: str, generation: int = 1) -> str:
    """The common name of robot `robot_id`'s certificate of its `generation`-th enrolment (`paca-robot-r1`, then
    `paca-robot-r1#2`, ...), the subject its access rules are keyed on."""
    base = ROBOT_PREFIX + check_robot_id(robot_id)
    return base if generation == 1 else f"{base}#{generation}"


@dataclass(frozen=True)
class TlsIdentity:
    """One participant's folder: the site's CA and its own certificate and key (PEM)."""

    folder: Path

    @property
    def ca(self) -> Path:
        return self.folder / "ca.pem"

    @property
    def cert(self) -> Path:
        return self.folder / "cert.pem"

    @property
    def key(self) -> Path:
        return self.folder / "key.pem"

    def check(self) -> TlsIdentity:
        missing = [p.name for p in (self.ca, self.cert, self.key) if not p.is_file()]
        if missing:
            raise ValueError(f"TLS folder {self.folder} lacks {', '.join(missing)} (made by `paca certs`; a "
                             "password site's folder holds login.json instead)")
        return self

    def certificate(self):
        from cryptography import x509

        return x509.load_pem_x509_certificate(self.cert.read_bytes())

    def common_name(self) -> str:
        from cryptography.x509.oid import NameOID

        return self.certificate().subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value

    def not_after(self) -> dt.datetime:
        return self.certificate().not_valid_after_utc


@dataclass(frozen=True)
class Login:
    """One participant's zenoh user name and password (`login.json`), for a site that does without TLS."""

    folder: Path

    @property
    def path(self) -> Path:
        return self.folder / "login.json"

    @cached_property
    def _data(self) -> dict:
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"login file {self.path} is unreadable: {exc}") from exc
        fields = ("user", "password")
        if not isinstance(data, dict) or not all(isinstance(data.get(k), str) and data[k] for k in fields):
            raise ValueError(f"login file {self.path} must hold a non-empty user and password (made by `paca certs`)")
        return data

    def check(self) -> Login:
        self._data  # noqa: B018 - read and checked once, here
        return self

    @property
    def user(self) -> str:
        return self._data["user"]

    @property
    def password(self) -> str:
        return self._data["password"]


Identity = TlsIdentity | Login


def identity(folder: str | Path) -> Identity:
    """A participant's folder from `paca certs`: a login where it holds `login.json`, else TLS files."""
    folder = Path(folder)
    return Login(folder).check() if (folder / "login.json").is_file() else TlsIdentity(folder).check()


def check_protocol(endpoints: Iterable[str], auth: str) -> None:
    """A TLS site speaks only `tls/`, a password site only `tcp/`: without a CA a TLS link cannot be verified."""
    protocol, kind = PROTOCOLS[auth], {"tls": "a TLS folder", "password": "a login"}[auth]
    other = [e for e in endpoints if not e.startswith(f"{protocol}/")]
    if other:
        raise ValueError(f"with {kind} every zenoh endpoint must be {protocol}/host:port, got {', '.join(other)}")


def check_endpoints(ident: Identity | None, endpoints: Iterable[str]) -> None:
    """`check_protocol` for an identity (`None`: a password site's router, which holds only its dictionary)."""
    check_protocol(endpoints, "tls" if isinstance(ident, TlsIdentity) else "password")


def check_identity(folder: str | Path, endpoints: Iterable[str]) -> Identity:
    """A complete identity folder, and endpoints it can speak: refused at start, not at connect."""
    ident = identity(folder)
    check_endpoints(ident, endpoints)
    return ident


def transport(ident: Identity, *, listen: bool) -> dict:
    """The `transport` section that presents `ident`: mutual TLS links, or a user name and password."""
    if isinstance(ident, TlsIdentity):
        return {"link": tls_link(ident, listen=listen)}
    return {"auth": {"usrpwd": {"user": ident.user, "password": ident.password}}}


# -- certificates ---------------------------------------------------------------------------------------
def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _write_private(path: Path, data: bytes) -> None:
    """A secret readable by its owner only from its first byte: a new file created 0600 beside `path` (so an
    existing file's mode does not matter either), written, then renamed over it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _sans(names: Iterable[str]):
    from cryptography import x509

    out = []
    for name in names:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(name)))
        except ValueError:
            out.append(x509.DNSName(name))
    return out


def _certificate(subject: str, key, issuer, signer, days: int, *, ca: bool, extra: Iterable = ()):
    """One X.509 v3 certificate: what a CA and a participant's certificate share, then `extra` extensions."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import NameOID

    now = dt.datetime.now(dt.UTC)
    builder = (x509.CertificateBuilder()
               .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
               .issuer_name(issuer or x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
               .public_key(key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
               .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=ca, crl_sign=ca,
                                            content_commitment=False, key_encipherment=False, data_encipherment=False,
                                            key_agreement=False, encipher_only=False, decipher_only=False),
                              critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False))
    for extension in extra:
        builder = builder.add_extension(extension, critical=False)
    return builder.sign(signer, hashes.SHA256())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def self_signed(common_name: str, hosts: Iterable[str], days: int = 30) -> tuple[bytes, bytes]:
    """A throwaway certificate and its PKCS#8 key (PEM) for `hosts`, signed by itself: for a link whose two ends
    are one process, which trusts exactly this certificate (the live view's inner server)."""
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = _key()
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    cert = _certificate(common_name, key, name, key, days, ca=False, extra=[
        x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), x509.SubjectAlternativeName(_sans(hosts))])
    return _pem_cert(cert), _pem_key(key)


def make_ca(site: Path, name: str = "PACA site CA", days: int = 3650) -> None:
    """The site's authority: `ca.pem` and `ca.key` in `site` (refuses to replace an existing one)."""
    site.mkdir(parents=True, exist_ok=True)
    if (site / "ca.key").exists():
        raise FileExistsError(f"{site} already has a CA (ca.key); enrol robots with it instead of making another")
    key = _key()
    (site / "ca.pem").write_bytes(_pem_cert(_certificate(name, key, None, key, days, ca=True)))
    _write_private(site / "ca.key", _pem_key(key))


def issue(site: Path, folder: Path, common_name: str, hosts: Iterable[str] = (),
          days: int = DEFAULT_DAYS) -> TlsIdentity:
    """A certificate for `common_name` signed by the site's CA, written as a `TlsIdentity` folder.

    `hosts` are the names and addresses others dial this participant by (the router's); every
    certificate also carries its common name, so it serves as a client certificate for mutual TLS.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID

    ca_pem = (site / "ca.pem").read_bytes()
    ca_cert = x509.load_pem_x509_certificate(ca_pem)
    ca_key = serialization.load_pem_private_key((site / "ca.key").read_bytes(), password=None)
    key = _key()
    cert = _certificate(common_name, key, ca_cert.subject, ca_key, days, ca=False, extra=[
        x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
        x509.SubjectAlternativeName(_sans(dict.fromkeys([*hosts, common_name]))),
        x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key())])
    ident = TlsIdentity(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ident.ca.write_bytes(ca_pem)
    ident.cert.write_bytes(_pem_cert(cert))
    _write_private(ident.key, _pem_key(key))
    return ident


def issue_login(folder: Path, user: str) -> Login:
    """A user name and a fresh random password for a password site, written as a `Login` folder."""
    login = Login(folder)
    _write_private(login.path, json.dumps({"user": user, "password": secrets.token_urlsafe(24)}).encode())
    return login


def write_credentials(site: Path) -> Path:
    """The router's dictionary of a password site: every enrolled participant's `user:password`, one a line."""
    logins = [Login(site / "bridge"), *(Login(site / "robots" / r) for r in robots(site))]
    path = site / "router" / CREDENTIALS
    _write_private(path, "".join(f"{login.user}:{login.password}\n" for login in logins).encode())
    return path


# -- the router's rules ---------------------------------------------------------------------------------
def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys}


def access_control(names: Mapping[str, str], auth: str = "tls",
                   ros2: Mapping[str, Mapping[str, list[str]]] | None = None) -> dict:
    """The router's `access_control` section: deny by default, then each participant's own keys.

    `names` maps each robot id to its subject (its certificate's common name, or its login's user); a robot
    in `ros2` (id -> {"in": keys the bridge reads, "out": keys it writes}) gets those keys instead of its
    `paca/robots/{id}/...`, and the bridge gets them too. Ingress rules say what a participant may send or
    declare; egress rules what the router hands it. Denied messages are dropped by the router, so a robot
    cannot even learn that a key is in use. Subjects are certificate common names, or on a password site
    user names.
    """
    kind = {"tls": "cert_common_names", "password": "usernames"}[auth]
    ros2 = dict(ros2 or {})
    everyone = f"{PREFIX}/*"
    rules = [
        _rule("bridge-in", "ingress", ["put"], [f"{everyone}/{c}" for c in BRIDGE_PUTS]),
        _rule("bridge-in-declare", "ingress", ["declare_subscriber"], [f"{everyone}/{c}" for c in ROBOT_PUTS]),
        _rule("bridge-in-alive", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
              [f"{everyone}/alive"]),
        _rule("bridge-out", "egress", ["put"], [f"{everyone}/{c}" for c in ROBOT_PUTS]),
        _rule("bridge-out-declare", "egress", ["declare_subscriber"], [f"{everyone}/{c}" for c in BRIDGE_PUTS]),
        _rule("bridge-out-alive", "egress", ["liveliness_token", "reply"], [f"{everyone}/alive"]),
    ]
    bridge_rules = [r["id"] for r in rules]
    subjects = [{"id": "bridge", kind: [BRIDGE_NAME]}]
    policies = []
    for robot_id in sorted(names):
        check_robot_id(robot_id)
        if robot_id in ros2:  # its topics: in, what it publishes and the bridge reads; out, the reverse
            ins, outs = list(ros2[robot_id]["in"]), list(ros2[robot_id]["out"])
            bridge_side = [
                _rule(f"bridge-{robot_id}-in", "ingress", ["put"], outs),
                _rule(f"bridge-{robot_id}-in-declare", "ingress", ["declare_subscriber"], ins),
                _rule(f"bridge-{robot_id}-out", "egress", ["put"], ins),
                _rule(f"bridge-{robot_id}-out-declare", "egress", ["declare_subscriber"], outs),
            ]
            rules += bridge_side
            bridge_rules += [r["id"] for r in bridge_side]
        else:
            own = f"{PREFIX}/{robot_id}"
            ins, outs = [f"{own}/{c}" for c in ROBOT_PUTS], [f"{own}/{c}" for c in BRIDGE_PUTS]
        robot_rules = [
            _rule(f"{robot_id}-in", "ingress", ["put"], ins),
            _rule(f"{robot_id}-in-declare", "ingress", ["declare_subscriber"], outs),
            _rule(f"{robot_id}-out", "egress", ["put"], outs),
            _rule(f"{robot_id}-out-declare", "egress", ["declare_subscriber"], ins),
        ]
        if robot_id not in ros2:  # a ROS 2 robot holds no PACA liveliness token
            robot_rules.insert(2, _rule(f"{robot_id}-in-alive", "ingress", ["liveliness_token"],
                                        [f"{PREFIX}/{robot_id}/alive"]))
        rules += robot_rules
        subjects.append({"id": f"robot-{robot_id}", kind: [names[robot_id]]})
        policies.append({"id": f"robot-{robot_id}", "subjects": [f"robot-{robot_id}"],
                         "rules": [r["id"] for r in robot_rules]})
    policies.insert(0, {"id": "bridge", "subjects": ["bridge"], "rules": bridge_rules})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def tls_link(ident: TlsIdentity, *, listen: bool) -> dict:
    """`transport/link` for mutual TLS with `ident`: only TLS links, the peer's certificate required."""
    side = "listen" if listen else "connect"
    return {"protocols": ["tls"],
            "tls": {"root_ca_certificate": str(ident.ca), f"{side}_certificate": str(ident.cert),
                    f"{side}_private_key": str(ident.key), "enable_mtls": True,
                    "verify_name_on_connect": True}}


def router_config(site: Path, listen: Iterable[str] = (LISTEN,), root: str | Path | None = None,
                  max_message_bytes: int = MAX_MESSAGE_BYTES) -> dict:
    """The router's whole configuration for the robots enrolled in `site`.

    `root` is where the router finds the site folder (`/zenoh` in compose); the site's own path by default.
    `max_message_bytes` bounds one reassembled message (zenoh's default is 1 GiB): a larger frame is dropped
    by the router before any robot or the bridge sees it.
    """
    listen = list(listen)
    password = (site / "router" / CREDENTIALS).is_file()  # a password site's router holds only the dictionary
    check_endpoints(None if password else TlsIdentity(site / "router").check(), listen)
    rx = {"rx": {"max_message_size": int(max_message_bytes)}}
    where = Path(root or site) / "router"
    if password:
        auth, section = "password", {"link": {"protocols": ["tcp"]} | rx,
                                     "auth": {"usrpwd": {"dictionary_file": str(where / CREDENTIALS)}}}
    else:
        auth, section = "tls", {"link": tls_link(TlsIdentity(where), listen=True) | rx}
    section["shared_memory"] = {"enabled": False}  # as every PACA session (proto.session.zenoh_config)
    return {"mode": "router", "listen": {"endpoints": listen}, "scouting": {"multicast": {"enabled": False}},
            "transport": section, "access_control": access_control(robot_names(site), auth, ros2_keys(site))}


def robots(site: Path) -> list[str]:
    """The robots enrolled in `site` (a folder under `robots/` each, with a certificate or a login)."""
    folder = site / "robots"
    if not folder.is_dir():
        return []
    return sorted(p.name for p in folder.iterdir() if valid_robot_id(p.name)
                  and ((p / "cert.pem").is_file() or (p / "login.json").is_file()))


def robot_names(site: Path) -> dict[str, str]:
    """Each enrolled robot's subject, from its own folder: its certificate's common name, or its login's user."""
    out = {}
    for robot_id in robots(site):
        ident = identity(site / "robots" / robot_id)
        out[robot_id] = ident.user if isinstance(ident, Login) else ident.common_name()
    return out


def ros2_keys(site: Path) -> dict[str, dict[str, list[str]]]:
    """The ROS 2 robots of `site` (`site.json`'s `ros2`): id -> {"in": [...], "out": [...]} keys."""
    path = site / "site.json"
    layout = json.loads(path.read_text()) if path.is_file() else {}
    return {r: {"in": v["in"], "out": v["out"]} for r, v in (layout.get("ros2") or {}).items()}


def write_router_config(site: Path, config: dict) -> Path:
    path = site / "router.json5"
    path.write_text("// Written by `paca certs`; rerun it to enrol a robot, then restart the router.\n"
                    + json.dumps(config, indent=2) + "\n")
    return path
