"""`paca certs`: a site's zenoh identities, and the router configuration that keys access on them.

    paca certs init --host robots.lab.example --robot r1 --robot r2   # CA, router, bridge, two robots
    paca certs robot r3                                               # enrol one more
    paca certs remove r2                                              # its rules go; its links say nothing
    paca certs list
    paca certs --site S init --auth password --robot r1               # logins over tcp where TLS is not wanted

Each command rewrites the site's `router.json5`; restart the router to read it (`docker compose restart zenoh`).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from proto import access
from proto.session import endpoints

SITE = Path("deploy/zenoh/site")
ROOT = "/zenoh"  # where compose mounts the site folder in the router's container


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--site", type=Path, default=SITE,
                        help=f"the site folder (default {SITE}; compose mounts PACA_ZENOH_SITE)")
    sub = parser.add_subparsers(dest="certs_command", required=True)
    init = sub.add_parser("init", help="a new site: CA, router and bridge certificates (or logins), router.json5")
    init.add_argument("--auth", choices=access.AUTHS, default="tls", help="tls: mutual TLS with certificates "
                      "(default); password: a user name and random password each, over plain tcp")
    init.add_argument("--host", action="append", default=[], help="a name or address robots dial the router by "
                      f"(repeatable; {', '.join(access.DEFAULT_HOSTS)} are always included; TLS sites)")
    init.add_argument("--robot", action="append", default=[], help="enrol this robot id too (repeatable)")
    init.add_argument("--listen", default=None, help="the router's endpoint(s), comma-separated (default "
                      f"{access.LISTEN}, or {access.LISTEN_PASSWORD} with --auth password)")
    init.add_argument("--root", default=ROOT, help="the site folder's path as the router sees it "
                      "(compose mounts it at /zenoh; give the site's own path for a zenohd on this machine)")
    init.add_argument("--days", type=int, default=access.DEFAULT_DAYS, help="certificate lifetime")
    robot = sub.add_parser("robot", help="enrol robots: a folder each under robots/, to copy onto the robot")
    robot.add_argument("ids", nargs="+")
    robot.add_argument("--days", type=int, default=access.DEFAULT_DAYS)
    remove = sub.add_parser("remove", help="withdraw robots: their folders and their rules go")
    remove.add_argument("ids", nargs="+")
    sub.add_parser("list", help="the robots enrolled")


def _layout(site: Path) -> dict:
    path = site / "site.json"
    if not path.is_file():
        raise FileNotFoundError(f"{site} is not a site folder (no site.json): run `paca certs init` first")
    return json.loads(path.read_text())


def _rewrite(site: Path) -> Path:
    layout = _layout(site)
    if layout.get("auth", "tls") == "password":
        access.write_credentials(site)
    config = access.router_config(site, endpoints(layout["listen"]), root=layout["root"])
    return access.write_router_config(site, config)


def _enrol(site: Path, auth: str, folder: Path, name: str, hosts: list[str] = (), days: int = access.DEFAULT_DAYS):
    if auth == "password":
        return access.issue_login(folder, name)
    return access.issue(site, folder, name, hosts, days=days)


def run_certs(args: argparse.Namespace) -> int:
    site: Path = args.site
    try:
        if args.certs_command == "init":
            for robot_id in args.robot:
                access.robot_name(robot_id)  # a bad id is refused before anything is written
            auth = args.auth
            listen = endpoints(args.listen or (access.LISTEN if auth == "tls" else access.LISTEN_PASSWORD))
            access.check_protocol(listen, auth)
            if auth == "password" and args.host:
                raise ValueError("--host names the router in its certificate; a password site has none")
            if (site / "site.json").exists():
                raise FileExistsError(f"{site} is already a site (site.json); enrol robots in it instead")
            hosts = list(dict.fromkeys([*access.DEFAULT_HOSTS, *args.host])) if auth == "tls" else []
            if auth == "tls":  # a password site has no CA, and its router no login: it checks, and dials no one
                access.make_ca(site)
                _enrol(site, auth, site / "router", access.ROUTER_NAME, hosts, args.days)
            _enrol(site, auth, site / "bridge", access.BRIDGE_NAME, days=args.days)
            site.mkdir(parents=True, exist_ok=True)
            layout = {"auth": auth, "listen": listen, "root": args.root, "hosts": hosts}
            (site / "site.json").write_text(json.dumps(layout, indent=2))
            for robot_id in args.robot:
                _enrol(site, auth, site / "robots" / robot_id, access.robot_name(robot_id), days=args.days)
            path = _rewrite(site)
            made = f"CA, router ({', '.join(hosts)})" if auth == "tls" else "logins, the router's dictionary"
            print(f"site {site}: {made}, bridge, robots {access.robots(site) or 'none yet'}")
            print(f"router configuration: {path} (the router reads the site at {args.root})")
        elif args.certs_command == "robot":
            auth = _layout(site).get("auth", "tls")
            names = [access.robot_name(r) for r in args.ids]
            for robot_id, name in zip(args.ids, names, strict=True):
                _enrol(site, auth, site / "robots" / robot_id, name, days=args.days)
                said = "common name" if auth == "tls" else "user"
                print(f"robot {robot_id}: {site / 'robots' / robot_id} (copy it onto the robot; {said} {name})")
            print(f"router configuration: {_rewrite(site)}; restart the router to read it")
        elif args.certs_command == "remove":
            _layout(site)
            for robot_id in args.ids:
                folder = site / "robots" / access.check_robot_id(robot_id)
                if not folder.is_dir():
                    print(f"robot {robot_id} is not enrolled in {site}")
                    return 2
                shutil.rmtree(folder)
                print(f"robot {robot_id}: withdrawn")
            print(f"router configuration: {_rewrite(site)}; restart the router to read it")
        else:
            _layout(site)
            for robot_id in access.robots(site):
                ident = access.identity(site / "robots" / robot_id)
                if isinstance(ident, access.Login):
                    print(f"{robot_id}\t{ident.user}\tpassword")
                else:
                    print(f"{robot_id}\t{ident.common_name()}\tuntil {ident.not_after():%Y-%m-%d}")
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        print(f"paca certs: {exc}")
        return 2
    return 0
