"""A zenoh participant's identity: its folder from `paca certs`, and the transport that presents it.

Robots, the bridge and the router each hold a folder: the site's CA with its own certificate and key
(mutual TLS), or a `login.json` (a user name and password, on a site without TLS). This module reads
such a folder and says how a session presents it (`proto.session.zenoh_config`); making the
certificates, logins and the router's access rules is the site's (`services.zenoh_site`).
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

AUTHS = ("tls", "password")
PROTOCOLS = {"tls": "tls", "password": "tcp"}  # the zenoh link each kind of site speaks
MAX_MESSAGE_BYTES = 64 * 2**20  # a 4096 px RGBD frame as PNGs is about 50 MB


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


def tls_link(ident: TlsIdentity, *, listen: bool) -> dict:
    """`transport/link` for mutual TLS with `ident`: only TLS links, the peer's certificate required."""
    side = "listen" if listen else "connect"
    return {"protocols": ["tls"],
            "tls": {"root_ca_certificate": str(ident.ca), f"{side}_certificate": str(ident.cert),
                    f"{side}_private_key": str(ident.key), "enable_mtls": True,
                    "verify_name_on_connect": True}}
