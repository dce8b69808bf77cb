"""`paca certs`: a site's zenoh identities, and the router configuration that keys access on them.

    paca certs init --host robots.lab.example --robot r1 --robot r2   # CA, router, bridge, two robots
    paca certs robot r3                                               # enrol one more
    paca certs remove r2                                              # its rules go; its links say nothing
    paca certs list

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
    init = sub.add_parser("init", help="a new site: CA, router and bridge certificates, router.json5")
    init.add_argument("--host", action="append", default=[], help="a name or address robots dial the router by "
                      f"(repeatable; {', '.join(access.DEFAULT_HOSTS)} are always included)")
    init.add_argument("--robot", action="append", default=[], help="enrol this robot id too (repeatable)")
    init.add_argument("--listen", default=access.LISTEN, help="the router's endpoint(s), comma-separated")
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
    config = access.router_config(site, endpoints(layout["listen"]), root=layout["root"])
    return access.write_router_config(site, config)


def run_certs(args: argparse.Namespace) -> int:
    site: Path = args.site
    try:
        if args.certs_command == "init":
            for robot_id in args.robot:
                access.robot_name(robot_id)  # a bad id is refused before anything is written
            listen = endpoints(args.listen)
            access.check_tls_endpoints(listen)
            access.make_ca(site)
            hosts = list(dict.fromkeys([*access.DEFAULT_HOSTS, *args.host]))
            access.issue(site, site / "router", access.ROUTER_NAME, hosts, days=args.days)
            access.issue(site, site / "bridge", access.BRIDGE_NAME, days=args.days)
            (site / "site.json").write_text(json.dumps({"listen": listen, "root": args.root, "hosts": hosts}, indent=2))
            for robot_id in args.robot:
                access.issue(site, site / "robots" / robot_id, access.robot_name(robot_id), days=args.days)
            path = _rewrite(site)
            print(f"site {site}: CA, router ({', '.join(hosts)}), bridge, robots {access.robots(site) or 'none yet'}")
            print(f"router configuration: {path} (the router reads the site at {args.root})")
        elif args.certs_command == "robot":
            _layout(site)
            names = [access.robot_name(r) for r in args.ids]
            for robot_id, name in zip(args.ids, names, strict=True):
                access.issue(site, site / "robots" / robot_id, name, days=args.days)
                print(f"robot {robot_id}: {site / 'robots' / robot_id} (copy it onto the robot; common name {name})")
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
                ident = access.TlsIdentity(site / "robots" / robot_id)
                print(f"{robot_id}\t{ident.common_name()}\tuntil {ident.not_after():%Y-%m-%d}")
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        print(f"paca certs: {exc}")
        return 2
    return 0
