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
        "without --physics, what the arm takes: the entry's object at the pick position (named), or whatever lies "
        "under it (pick-point)"))
    parser.add_argument("--physics", action="store_true", help="an xArm 6 in pybullet carries the objects, with a "
                        "wrist camera (848x480 unless --frame says otherwise)")
    parser.add_argument("--tool", choices=("suction", "gripper"), default="suction",
                        help="with --physics: a suction cup (the paper's vacuum gripper) or the arm's parallel gripper")
    parser.add_argument("--video", default=None, metavar="FILE.mp4",
                        help="with --physics: write the task's video (third-person view with the plan's arrows)")
    parser.add_argument("--no-report", action="store_true", help="do not say in frames what was moved")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the task to end")


def physics_body(prompt: str | None, mode: str, seed: int, tool: str, frame: tuple[int, int] | None,
                 video: str | None = None):
    """The toy world's table for `prompt` and `seed` in pybullet, an xArm 6 with `tool` and its wrist camera."""
    from apps.sim.physics.camera import D405_FRAME, WristCamera
    from apps.sim.physics.robot import PhysicsBody
    from apps.sim.physics.video import TaskVideo
    from apps.sim.robot import default_scene

    width, height = frame or D405_FRAME
    body = PhysicsBody(default_scene(prompt, mode, seed, 64), mode, tool, seed=seed,
                       camera=WristCamera(width, height))
    if video:
        body.video = TaskVideo(body, video)
    return body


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
    if not args.physics and (args.video or args.tool != "suction"):
        print("--tool and --video need --physics (the arm in pybullet)")
        return 2
    if args.identity:
        from proto.identity import check_identity
        from proto.session import endpoints

        try:
            check_identity(args.identity, endpoints(args.connect))
        except ValueError as exc:
            print(f"--identity: {exc}")
            return 2
    body = physics_body(args.prompt, args.mode, args.seed, args.tool, frame, args.video) if args.physics else None
    robot = SimRobot(args.id, connect=args.connect, prompt=args.prompt, mode=args.mode, seed=args.seed,
                     rate_hz=args.rate, size=args.size, frame=frame, identity=args.identity, body=body,
                     policy=args.policy, report=not args.no_report, on_event=lambda line: print(line, flush=True))
    print(f"{args.id}: {robot.task.prompt!r} ({args.mode}, seed {args.seed}) via {args.connect}", flush=True)
    try:
        result = robot.run(args.timeout)
    except ConnectionError as exc:
        print(f"{args.id}: {exc}", flush=True)
        return 1
    finally:
        robot.body.close()
    state = result.final_state or f"no final state within {args.timeout:g} s"
    print(f"{args.id}: {state}; {len(result.plans)} plans, {result.moves} moves, {result.frames} frames, "
          f"{result.elapsed_s:.1f} s{' (every object at its goal)' if result.done else ''}", flush=True)
    return 0 if result.finished else 1
