"""The zenoh site: who may say what on the wire. Its certificates, its router and the router's access rules.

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

Here: `certificates.py` makes the authority, certificates and logins; `access.py` writes the router's
access rules and configuration; `router.py` runs the Python package as the router. Reading one
participant's folder is the contract's (`proto.identity`), since every robot does it; `paca certs`
(apps/certs.py) is the command around all of it.
"""

from proto.identity import AUTHS, PROTOCOLS, Identity, Login, TlsIdentity, check_identity, check_protocol, identity
from services.zenoh_site.access import (
    BRIDGE_NAME,
    LISTEN,
    LISTEN_PASSWORD,
    ROUTER_NAME,
    access_control,
    robot_name,
    robot_names,
    robots,
    ros2_keys,
    router_config,
    write_router_config,
)
from services.zenoh_site.certificates import (
    DEFAULT_DAYS,
    DEFAULT_HOSTS,
    issue,
    issue_login,
    make_ca,
    self_signed,
    write_credentials,
)

__all__ = [
    "AUTHS",
    "BRIDGE_NAME",
    "DEFAULT_DAYS",
    "DEFAULT_HOSTS",
    "LISTEN",
    "LISTEN_PASSWORD",
    "PROTOCOLS",
    "ROUTER_NAME",
    "Identity",
    "Login",
    "TlsIdentity",
    "access_control",
    "check_identity",
    "check_protocol",
    "identity",
    "issue",
    "issue_login",
    "make_ca",
    "robot_name",
    "robot_names",
    "robots",
    "ros2_keys",
    "router_config",
    "self_signed",
    "write_credentials",
    "write_router_config",
]
