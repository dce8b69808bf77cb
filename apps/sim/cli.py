"""`paca sim-robot`: one simulated robot against a running stack (router, bridge, orchestrator, services)."""

from __future__ import annotations

import argparse

from paca.limits import MODES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--id", required=True, help="robot id: its keys are paca/robots/{id}/...")
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="zenoh router endpoint(s), comma-separated")
    parser.add_argument("--identity", default=None, metavar="DIR", help="the robot's folder from `paca certs robot "
                        "ID`: TLS (ca.pem, cert.pem, key.pem; endpoints tls/host:port) or a login.json (tcp/host:port)")
    parser.add_argument("--prompt", default=None, help="object words, comma-separated (default: apple, orange, plate)")
    parser.add_argument("--mode", choices=MODES, default="3dof")
    parser.add_argument("--seed", type=int, default=0, help="scene layout and goal seed")
    parser.add_argument("--size", type=int, default=64, help="camera image side in pixels (multiple of 8; "
                        "the toy model's is 64)")
    parser.add_argument("--frame", default=None, metavar="WxH", help="a real camera's frame around the square view "
                        "(e.g. 848x480, 1280x720): the same table, the frame's own size and intrinsics")
    parser.add_argument("--rate", type=float, default=2.0, help="frames per second")
    parser.add_argument("--policy", choices=("named", "pick-point"), default="named", help=(
        "what the arm takes: the entry's object at the pick position (named), or whatever lies under it (pick-point)"))
    parser.add_argument("--no-report", action="store_true", help="do not say in frames what was moved")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the task to end")


def run_sim_robot(args: argparse.Namespace) -> int:
    """Run one robot's task to its end, printing what happens; 0 when it finished (DONE or INCOMPLETE)."""
    from apps.sim.robot import SimRobot  # zenoh and the HTTP models: only when a robot runs, not for `paca --help`

    if args.size <= 0 or args.size % 8:
        print(f"--size must be a positive multiple of 8, got {args.size}")
        return 2
    frame = None
    if args.frame:
        try:
            frame = tuple(int(v) for v in args.frame.lower().split("x"))
        except ValueError:
            frame = ()
        if len(frame) != 2 or min(frame) < 16:
            print(f"--frame takes WIDTHxHEIGHT, each at least 16, got {args.frame!r}")
            return 2
    if args.identity:
        from proto.access import check_identity
        from proto.session import endpoints

        try:
            check_identity(args.identity, endpoints(args.connect))
        except ValueError as exc:
            print(f"--identity: {exc}")
            return 2
    robot = SimRobot(args.id, connect=args.connect, prompt=args.prompt, mode=args.mode, seed=args.seed,
                     rate_hz=args.rate, size=args.size, frame=frame, identity=args.identity,
                     policy=args.policy, report=not args.no_report, on_event=lambda line: print(line, flush=True))
    print(f"{args.id}: {robot.task.prompt!r} ({args.mode}, seed {args.seed}) via {args.connect}", flush=True)
    try:
        result = robot.run(args.timeout)
    except ConnectionError as exc:
        print(f"{args.id}: {exc}", flush=True)
        return 1
    state = result.final_state or f"no final state within {args.timeout:g} s"
    print(f"{args.id}: {state}; {len(result.plans)} plans, {result.moves} moves, {result.frames} frames, "
          f"{result.elapsed_s:.1f} s{' (every object at its goal)' if result.done else ''}", flush=True)
    return 0 if result.finished else 1
