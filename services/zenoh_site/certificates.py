"""Where certificates are made: the site's authority, each participant's certificate and key, and logins.

Private keys and passwords are written 0600 from their first byte. `self_signed` makes the throwaway
certificate of a link whose two ends are one process (the live view's inner server).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from collections.abc import Iterable
from pathlib import Path

from proto.identity import Login, TlsIdentity
from services.zenoh_site.access import CREDENTIALS, robots

DEFAULT_HOSTS = ("zenoh", "localhost", "127.0.0.1")  # the compose service name and loopback
DEFAULT_DAYS = 825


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
