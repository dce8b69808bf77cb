"""The router's access rules, keyed on each participant's subject, and its whole configuration for a site.

Deny by default; each robot may put only its own frames and task and declare only its own liveliness
token, and receives only its own plan and status; only the bridge may put plans and statuses. A ROS 2
robot is given its topics' keys instead (`site.json`'s `ros2`). The rules name every enrolled robot's
current certificate (or login), read from its folder (see `services.zenoh_site`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path

from proto.convert import PREFIX, check_robot_id, valid_robot_id
from proto.identity import MAX_MESSAGE_BYTES, Login, TlsIdentity, check_endpoints, identity, tls_link

BRIDGE_NAME = "paca-bridge"
ROUTER_NAME = "paca-router"
ROBOT_PREFIX = "paca-robot-"
ROBOT_PUTS = ("rgbd", "task")  # what a robot sends
BRIDGE_PUTS = ("plan", "status")  # what only the bridge sends, each robot receiving its own
LISTEN = "tls/0.0.0.0:7447"
LISTEN_PASSWORD = "tcp/0.0.0.0:7447"
CREDENTIALS = "credentials.txt"  # a password site's dictionary, in the router's folder


def robot_name(robot_id: str, generation: int = 1) -> str:
    """The common name of robot `robot_id`'s certificate of its `generation`-th enrolment (`paca-robot-r1`, then
    `paca-robot-r1#2`, ...), the subject its access rules are keyed on."""
    base = ROBOT_PREFIX + check_robot_id(robot_id)
    return base if generation == 1 else f"{base}#{generation}"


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
