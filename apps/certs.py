"""`paca certs`: a site's zenoh identities, and the router configuration that keys access on them.

    paca certs init --host robots.lab.example --robot r1 --robot r2   # CA, router, bridge, two robots
    paca certs robot r3                                               # enrol one more
    paca certs robot arm1 --ros2 --namespace /arm1                    # a ROS 2 robot: its topics, not paca/...
    paca certs remove r2                                              # its rules go, its certificate is refused
    paca certs list
    paca certs --site S init --auth password --robot r1               # logins over tcp where TLS is not wanted

Each command rewrites the site's `router.json5`; restart the router to read it (`docker compose restart zenoh`).
A robot enrolled again gets a certificate of a new common name (`paca-robot-r2#2`): the rules name only the
current one, so a withdrawn certificate stays refused. A ROS 2 robot's keys are the topics the bridge reads and
writes, from the same PACA_ROS2_* settings the bridge reads (or --keys, --domain), kept in site.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from proto import convert
from proto.session import endpoints
from services import zenoh_site
from services.robot_bridge import cdr

SITE = Path("deploy/zenoh/site")
ROOT = "/zenoh"  # where compose mounts the site folder in the router's container


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--site", type=Path, default=SITE,
                        help=f"the site folder (default {SITE}; compose mounts PACA_ZENOH_SITE)")
    sub = parser.add_subparsers(dest="certs_command", required=True)
    init = sub.add_parser("init", help="a new site: CA, router and bridge certificates (or logins), router.json5")
    init.add_argument("--auth", choices=zenoh_site.AUTHS, default="tls", help="tls: mutual TLS with certificates "
                      "(default); password: a user name and random password each, over plain tcp")
    init.add_argument("--host", action="append", default=[], help="a name or address robots dial the router by "
                      f"(repeatable; {', '.join(zenoh_site.DEFAULT_HOSTS)} are always included; TLS sites)")
    init.add_argument("--robot", action="append", default=[], help="enrol this robot id too (repeatable)")
    init.add_argument("--listen", default=None, help="the router's endpoint(s), comma-separated (default "
                      f"{zenoh_site.LISTEN}, or {zenoh_site.LISTEN_PASSWORD} with --auth password)")
    init.add_argument("--root", default=ROOT, help="the site folder's path as the router sees it "
                      "(compose mounts it at /zenoh; give the site's own path for a zenohd on this machine)")
    init.add_argument("--days", type=int, default=zenoh_site.DEFAULT_DAYS, help="certificate lifetime")
    robot = sub.add_parser("robot", help="enrol robots: a folder each under robots/, to copy onto the robot")
    robot.add_argument("ids", nargs="+")
    robot.add_argument("--days", type=int, default=zenoh_site.DEFAULT_DAYS)
    robot.add_argument("--ros2", action="store_true", help="ROS 2 robots (zenoh-bridge-ros2dds or rmw_zenoh): "
                       "rules for exactly the topics the bridge reads and writes under their namespace")
    robot.add_argument("--namespace", default=None, help="the ROS 2 namespace (default: the id; '' for none); "
                       "one robot at a time")
    robot.add_argument("--keys", choices=("ros2dds", "rmw_zenoh"), default=None,
                       help="how its topics appear on zenoh (default PACA_ROS2_KEYS, else ros2dds)")
    robot.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID, rmw_zenoh keys (default "
                       "PACA_ROS2_DOMAIN, else 0)")
    remove = sub.add_parser("remove", help="withdraw robots: their folders and their rules go")
    remove.add_argument("ids", nargs="+")
    sub.add_parser("list", help="the robots enrolled")


def _layout(site: Path) -> dict:
    path = site / "site.json"
    if not path.is_file():
        raise FileNotFoundError(f"{site} is not a site folder (no site.json): run `paca certs init` first")
    return json.loads(path.read_text())


def _save(site: Path, layout: dict) -> None:
    (site / "site.json").write_text(json.dumps(layout, indent=2))


def _generation(layout: dict, robot_id: str) -> int:
    """The next enrolment of `robot_id` in this site: 1 the first time, then 2, ... never one a withdrawn
    certificate holds (a site.json from before the count: every id starts at 2)."""
    enrolments = layout.get("enrolments")
    previous = enrolments.get(robot_id, 0) if enrolments is not None else 1
    return previous + 1


def _ros2_profile(layout: dict, robot_id: str, args: argparse.Namespace) -> dict:
    """Where a ROS 2 robot's topics are and what the router lets through for it, from the bridge's settings."""
    from services.robot_bridge.ros2 import topic_keys
    from services.robot_bridge.settings import BridgeSettings

    env = BridgeSettings(ros2_robots="")
    overrides = {k: v for k, v in (("ros2_keys", args.keys), ("ros2_domain", args.domain)) if v is not None}
    settings = env.model_copy(update=overrides)
    namespace = cdr.check_namespace(robot_id if args.namespace is None else args.namespace)
    for other, profile in (layout.get("ros2") or {}).items():
        if other != robot_id and (profile["keys"], profile["domain"]) != (settings.ros2_keys, settings.ros2_domain):
            raise ValueError(f"ROS 2 robot {other} is enrolled with {profile['keys']} keys in domain "
                             f"{profile['domain']}: the bridge speaks one style for all (PACA_ROS2_KEYS, "
                             "PACA_ROS2_DOMAIN); enrol with the same")
    return {"namespace": namespace, "keys": settings.ros2_keys, "domain": settings.ros2_domain,
            **topic_keys(settings, namespace)}


def _rewrite(site: Path) -> Path:
    layout = _layout(site)
    if layout.get("auth", "tls") == "password":
        zenoh_site.write_credentials(site)
    config = zenoh_site.router_config(site, endpoints(layout["listen"]), root=layout["root"])
    return zenoh_site.write_router_config(site, config)


def _enrol(site: Path, auth: str, folder: Path, name: str, hosts: list[str] = (), days: int = zenoh_site.DEFAULT_DAYS):
    if auth == "password":
        return zenoh_site.issue_login(folder, name)
    return zenoh_site.issue(site, folder, name, hosts, days=days)


def run_certs(args: argparse.Namespace) -> int:
    site: Path = args.site
    try:
        if args.certs_command == "init":
            for robot_id in args.robot:
                zenoh_site.robot_name(robot_id)  # a bad id is refused before anything is written
            auth = args.auth
            listen = endpoints(args.listen or (zenoh_site.LISTEN if auth == "tls" else zenoh_site.LISTEN_PASSWORD))
            zenoh_site.check_protocol(listen, auth)
            if auth == "password" and args.host:
                raise ValueError("--host names the router in its certificate; a password site has none")
            if (site / "site.json").exists():
                raise FileExistsError(f"{site} is already a site (site.json); enrol robots in it instead")
            hosts = list(dict.fromkeys([*zenoh_site.DEFAULT_HOSTS, *args.host])) if auth == "tls" else []
            if auth == "tls":  # a password site has no CA, and its router no login: it checks, and dials no one
                zenoh_site.make_ca(site)
                _enrol(site, auth, site / "router", zenoh_site.ROUTER_NAME, hosts, args.days)
            _enrol(site, auth, site / "bridge", zenoh_site.BRIDGE_NAME, days=args.days)
            site.mkdir(parents=True, exist_ok=True)
            layout = {"auth": auth, "listen": listen, "root": args.root, "hosts": hosts,
                      "enrolments": dict.fromkeys(args.robot, 1)}
            _save(site, layout)
            for robot_id in args.robot:
                _enrol(site, auth, site / "robots" / robot_id, zenoh_site.robot_name(robot_id), days=args.days)
            path = _rewrite(site)
            made = f"CA, router ({', '.join(hosts)})" if auth == "tls" else "logins, the router's dictionary"
            print(f"site {site}: {made}, bridge, robots {zenoh_site.robots(site) or 'none yet'}")
            print(f"router configuration: {path} (the router reads the site at {args.root})")
        elif args.certs_command == "robot":
            layout = _layout(site)
            auth = layout.get("auth", "tls")
            for robot_id in args.ids:
                convert.check_robot_id(robot_id)  # every id checked before anything is written
            if args.ros2 and args.namespace is not None and len(args.ids) > 1:
                raise ValueError("--namespace names one robot's topics: enrol ROS 2 robots one at a time with it")
            profiles = {r: _ros2_profile(layout, r, args) for r in args.ids} if args.ros2 else {}
            for robot_id in args.ids:
                generation = _generation(layout, robot_id) if auth == "tls" else 1
                name = zenoh_site.robot_name(robot_id, generation)
                _enrol(site, auth, site / "robots" / robot_id, name, days=args.days)
                layout.setdefault("enrolments", {})[robot_id] = generation
                ros = layout.setdefault("ros2", {})
                if robot_id in profiles:
                    ros[robot_id] = profiles[robot_id]
                else:
                    ros.pop(robot_id, None)
                _save(site, layout)
                said = "common name" if auth == "tls" else "user"
                kind = f" (ROS 2, namespace /{profiles[robot_id]['namespace']}, {profiles[robot_id]['keys']} keys)" \
                    if robot_id in profiles else ""
                print(f"robot {robot_id}{kind}: {site / 'robots' / robot_id} (copy it onto the robot; {said} {name})")
            if layout.get("ros2"):
                robots = ",".join(f"{r}={p['namespace']}" for r, p in sorted(layout["ros2"].items()))
                first = next(iter(layout["ros2"].values()))
                print(f"on the bridge: PACA_ROS2_ROBOTS={robots} PACA_ROS2_KEYS={first['keys']}"
                      + (f" PACA_ROS2_DOMAIN={first['domain']}" if first["keys"] == "rmw_zenoh" else ""))
            print(f"router configuration: {_rewrite(site)}; restart the router to read it")
        elif args.certs_command == "remove":
            layout = _layout(site)
            folders = {r: site / "robots" / convert.check_robot_id(r) for r in args.ids}  # all checked first
            for robot_id, folder in folders.items():
                if not folder.is_dir():
                    print(f"robot {robot_id} is not enrolled in {site}")
                    return 2
                print(f"robot {robot_id}: withdrawn; {_revoked(folder)}")
                shutil.rmtree(folder)
                (layout.get("ros2") or {}).pop(robot_id, None)
            _save(site, layout)
            print(f"router configuration: {_rewrite(site)}; restart the router to read it")
        else:
            _layout(site)
            for robot_id in zenoh_site.robots(site):
                ident = zenoh_site.identity(site / "robots" / robot_id)
                if isinstance(ident, zenoh_site.Login):
                    print(f"{robot_id}\t{ident.user}\tpassword")
                else:
                    print(f"{robot_id}\t{ident.common_name()}\tuntil {ident.not_after():%Y-%m-%d}")
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        print(f"paca certs: {exc}")
        return 2
    return 0


def _revoked(folder: Path) -> str:
    """What withdrawing this folder's identity revokes, for the operator's record."""
    ident = zenoh_site.identity(folder)
    if isinstance(ident, zenoh_site.Login):
        return f"login {ident.user} leaves the router's dictionary"
    cert = ident.certificate()
    return (f"certificate {ident.common_name()} (serial {cert.serial_number:x}, valid until "
            f"{ident.not_after():%Y-%m-%d}) is refused by the router once it restarts: no rule names it, and "
            "enrolling the id again issues another name")
