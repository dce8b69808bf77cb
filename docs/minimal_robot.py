"""A minimal PACA robot client, from the contract alone: frames and one task out, plans and statuses in.

    python docs/minimal_robot.py [ENDPOINT] [ROBOT_ID] [OBJECTS] [TIMEOUT_S] [IDENTITY]
    defaults:                    tcp/127.0.0.1:7447  r1  "apple, orange, plate"  300  (none)

It needs the generated protobuf module of paca.proto (`proto/paca_pb2.py`, or `protoc --python_out` of your
own), protobuf, zenoh 1.x and numpy: nothing of PACA's model stack. It draws one synthetic table, declares its
liveliness token, subscribes to its plan and status keys, publishes frames at about 2 Hz and one task, and
prints every plan and status. OBJECTS are the words to plan; the prompt is them and the view, ", top-down".
It does not execute plans: a real robot moves the objects, then keeps sending frames that show the result.
IDENTITY is a robot's folder from `paca certs robot ID` (ca.pem, cert.pem,
key.pem) for a site's mutual-TLS router (ENDPOINT tls/host:7447). Exit status 0 when a final status of its
task arrives, 1 on timeout or when no router answers.
"""

from __future__ import annotations

import json
import secrets
import struct
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import zenoh

from proto import paca_pb2 as pb

FRAME_PERIOD_S = 0.5  # about 2 Hz
TASK_RESEND_S = 2.0  # zenoh keeps nothing for late subscribers: resend the same task until a status names it
SIZE = 64  # pixels a side; any size from 16 to 4096 is taken
FX = FY = 55.4  # a 60-degree field of view at 64 px; K must be the colour camera's, at the frame's size
CX = CY = (SIZE - 1) / 2
TABLE_M = 0.45  # a top-down camera 45 cm above the table


def key(robot_id: str, channel: str) -> str:
    return f"paca/robots/{robot_id}/{channel}"


def png(pixels: np.ndarray) -> bytes:
    """PNG bytes of an 8-bit RGB (h, w, 3) or a 16-bit grey (h, w) image: zlib and struct, nothing else."""
    h, w = pixels.shape[:2]
    if pixels.ndim == 3:
        colour, depth, rows = 2, 8, pixels.astype(np.uint8).reshape(h, w * 3)
    else:
        colour, depth, rows = 0, 16, pixels.astype(">u2").view(np.uint8).reshape(h, w * 2)  # PNG is big-endian
    raw = b"".join(b"\x00" + row.tobytes() for row in rows)  # filter type 0 on every row

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def table() -> tuple[np.ndarray, np.ndarray]:
    """A wooden table seen from above with a red apple, an orange and a white plate: RGB and depth in metres."""
    v, u = np.mgrid[0:SIZE, 0:SIZE]
    rgb = np.empty((SIZE, SIZE, 3), np.uint8)
    rgb[:] = (150, 111, 74)
    depth = np.full((SIZE, SIZE), TABLE_M)
    for (cu, cv), radius, colour, height in (((44, 42), 11, (235, 235, 230), 0.015),  # plate
                                             ((18, 20), 6, (200, 30, 35), 0.07),      # apple
                                             ((40, 16), 6, (245, 140, 20), 0.07)):    # orange
        inside = (u - cu) ** 2 + (v - cv) ** 2 <= radius**2
        rgb[inside] = colour
        depth[inside] = TABLE_M - height
    return rgb, depth


def frame(robot_id: str, sequence: int, rgb: np.ndarray, depth_m: np.ndarray) -> pb.RGBDFrame:
    msg = pb.RGBDFrame(robot_id=robot_id, sequence=sequence, frame_id="camera_color_optical_frame")
    msg.timestamp.GetCurrentTime()
    msg.color.format, msg.color.data = "png", png(rgb)
    msg.depth.compressed.format = "png"
    msg.depth.compressed.data = png(np.round(depth_m * 1000).astype(np.uint16))  # millimetres, 0 = no reading
    msg.depth.scale = 0.001
    msg.calibration.width, msg.calibration.height = SIZE, SIZE
    msg.calibration.K.extend([FX, 0, CX, 0, FY, CY, 0, 0, 1])  # row-major 3x3
    return msg


def session_config(endpoint: str, identity: str | None) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/shared_memory/enabled", "false")  # plain links, also on the bridge's host
    if identity:  # a site's mutual TLS: the site's CA, this robot's certificate and key
        folder = Path(identity)
        tls = {"root_ca_certificate": str(folder / "ca.pem"), "connect_certificate": str(folder / "cert.pem"),
               "connect_private_key": str(folder / "key.pem"), "enable_mtls": True}
        config.insert_json5("transport/link/tls", json.dumps(tls))
    return config


def xyz(v: pb.Vector3) -> str:
    return f"({v.x:.3f}, {v.y:.3f}, {v.z:.3f})"


def main(argv: list[str]) -> int:
    endpoint = argv[1] if len(argv) > 1 else "tcp/127.0.0.1:7447"
    robot_id = argv[2] if len(argv) > 2 else "r1"
    words = argv[3] if len(argv) > 3 else "apple, orange, plate"
    timeout_s = float(argv[4]) if len(argv) > 4 else 300.0
    identity = argv[5] if len(argv) > 5 else None
    objects = [w.strip() for w in words.split(",") if w.strip()]
    # A 3-DoF prompt ends with the view, "top-down", as the paper's do; the words to plan are listed apart, so
    # the view is not taken for an object. The robot chooses the task id: unique per robot.
    task = pb.Task(task_id=f"{robot_id}-{secrets.token_hex(4)}", prompt=", ".join([*objects, "top-down"]),
                   objects=objects, mode=pb.MODE_3DOF, seed=3)
    rgb, depth = table()
    answered, ended = threading.Event(), threading.Event()

    def on_plan(sample: zenoh.Sample) -> None:
        plan = pb.Plan.FromString(sample.payload.to_bytes())
        if plan.task_id != task.task_id:
            return
        print(f"plan {plan.iteration} for frame {plan.frame_sequence}: done={plan.done}, last={plan.last}, "
              f"{len(plan.unmatched)} unmatched")
        for o in plan.objects:  # in the order an arm carries them out: step 1, 2, ..., then those in place
            print(f"  step {o.step} {o.word}#{o.instance}: pick {xyz(o.pick.position)} "
                  f"place {xyz(o.place.position)} [{o.units}] within_tolerance={o.within_tolerance}")

    def on_status(sample: zenoh.Sample) -> None:
        status = pb.Status.FromString(sample.payload.to_bytes())
        print(f"status {pb.State.Name(status.state).removeprefix('STATE_')} [{status.task_id or '-'}]: "
              f"{status.message} (final={status.final})")
        if status.task_id == task.task_id:
            answered.set()
        if status.final and status.task_id in (task.task_id, ""):  # "": a refusal that names no task
            ended.set()

    try:
        session = zenoh.open(session_config(endpoint, identity))
    except zenoh.ZError as exc:
        print(f"no zenoh router at {endpoint}: {exc}", file=sys.stderr)
        return 1
    with (
        session,
        session.liveliness().declare_token(key(robot_id, "alive")),  # first: without it the bridge ignores us
        session.declare_subscriber(key(robot_id, "plan"), on_plan),
        session.declare_subscriber(key(robot_id, "status"), on_status),
    ):
        deadline, sequence, task_sent = time.monotonic() + timeout_s, 0, float("-inf")
        while not ended.is_set() and time.monotonic() < deadline:
            sequence += 1
            session.put(key(robot_id, "rgbd"), frame(robot_id, sequence, rgb, depth).SerializeToString())
            if not answered.is_set() and time.monotonic() - task_sent >= TASK_RESEND_S:
                session.put(key(robot_id, "task"), task.SerializeToString())
                task_sent = time.monotonic()
            ended.wait(FRAME_PERIOD_S)
    return 0 if ended.is_set() else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
