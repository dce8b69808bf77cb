"""What a task looks like in Foxglove: its frames, goal, attention, poses and statuses as Foxglove's messages.

Every message is a (topic, protobuf message, time) with the schemas of the published
`foxglove-schemas-protobuf` package, so an MCAP file of them (mcap's protobuf writer) or a live
Foxglove WebSocket channel opens in Foxglove as it is. Topics are per robot, `/{robot}/...`. The
wire messages the task was made of (`paca.v1.RGBDFrame`, `Task`, `Plan`) ride along unchanged on
`/{robot}/rgbd`, `/task` and `/plan`: what `paca replay` sends back to a bridge, and what a test compares.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass

import cv2
import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message
from scipy.spatial.transform import Rotation

from paca import codec
from paca.pictures import overlay_masks
from proto import convert
from proto import paca_pb2 as pb
from proto.http import RearrangeResponse


@dataclass(frozen=True)
class Record:
    topic: str
    message: Message
    time_ns: int


def topic(robot_id: str, name: str) -> str:
    return f"/{robot_id}/{name}"


def _png(rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError("could not encode PNG")
    return data.tobytes()


def _image(ts, frame_id: str, png: bytes) -> CompressedImage:
    out = CompressedImage(frame_id=frame_id, data=png, format="png")
    out.timestamp.CopyFrom(ts)
    return out


def _pose(p: pb.Pose) -> Pose:
    return Pose(position=Vector3(x=p.position.x, y=p.position.y, z=p.position.z),
                orientation=Quaternion(x=p.orientation.x, y=p.orientation.y, z=p.orientation.z, w=p.orientation.w))


def task_records(robot_id: str, task: pb.Task, time_ns: int) -> list[Record]:
    return [Record(topic(robot_id, "task"), task, time_ns)]


def frame_records(robot_id: str, frame: pb.RGBDFrame, time_ns: int) -> list[Record]:
    """A frame a plan used: the wire message, and its colour, depth (16UC1 mm) and calibration for Foxglove."""
    ts, frame_id = frame.timestamp, frame.frame_id or frame.color.frame_id
    color = CompressedImage(frame_id=frame_id, data=frame.color.data, format=frame.color.format.lower())
    color.timestamp.CopyFrom(ts)
    out = [Record(topic(robot_id, "rgbd"), frame, time_ns), Record(topic(robot_id, "color"), color, time_ns)]
    if frame.HasField("depth"):
        mm = np.clip(np.round(convert.depth_metres(frame.depth) * 1000.0), 0, 65535).astype("<u2")
        depth = RawImage(frame_id=frame_id, width=mm.shape[1], height=mm.shape[0], encoding="16UC1",
                         step=2 * mm.shape[1], data=mm.tobytes())
        depth.timestamp.CopyFrom(ts)
        out.append(Record(topic(robot_id, "depth"), depth, time_ns))
    if frame.HasField("calibration"):
        c = frame.calibration
        cal = CameraCalibration(frame_id=frame_id, width=c.width, height=c.height, distortion_model=c.distortion_model,
                                D=list(c.D), K=list(c.K), R=list(c.R), P=list(c.P))
        cal.timestamp.CopyFrom(ts)
        out.append(Record(topic(robot_id, "calibration"), cal, time_ns))
    return out


def arrow(pick: pb.Pose, place: pb.Pose) -> ArrowPrimitive | None:
    """An arrow from pick to place (Foxglove's arrows point along their pose's +x); None for a zero move."""
    a = np.array([pick.position.x, pick.position.y, pick.position.z])
    d = np.array([place.position.x, place.position.y, place.position.z]) - a
    length = float(np.linalg.norm(d))
    if length < 1e-9:
        return None
    rot, _ = Rotation.align_vectors([d / length], [[1.0, 0.0, 0.0]])
    qx, qy, qz, qw = rot.as_quat()
    head = min(0.25 * length, 0.02)
    return ArrowPrimitive(pose=Pose(position=Vector3(x=a[0], y=a[1], z=a[2]),
                                    orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
                          shaft_length=length - head, shaft_diameter=0.004, head_length=head, head_diameter=0.012,
                          color=Color(r=1.0, g=0.85, b=0.0, a=1.0))


def plan_records(robot_id: str, plan: pb.Plan, resp: RearrangeResponse, frame: pb.RGBDFrame,
                 time_ns: int) -> list[Record]:
    """A plan: the wire Plan, poses and arrows of its moves (metric plans), the goal and its line map (first
    plan), and an attention overlay per object of the goal (first plan) and of the real frame (every plan)."""
    ts, frame_id = plan.frame_timestamp if plan.HasField("frame_timestamp") else plan.timestamp, frame.frame_id
    out = [Record(topic(robot_id, "plan"), plan, time_ns)]
    moves = [o for o in plan.objects if not o.within_tolerance and o.units == "m"]
    for name, side in (("pick", "pick"), ("place", "place")):
        poses = PosesInFrame(frame_id=frame_id, poses=[_pose(getattr(o, side)) for o in moves])
        poses.timestamp.CopyFrom(ts)
        out.append(Record(topic(robot_id, f"poses/{name}"), poses, time_ns))
    entity = SceneEntity(frame_id=frame_id, id="moves", arrows=[a for o in moves if (a := arrow(o.pick, o.place))])
    entity.timestamp.CopyFrom(ts)
    out.append(Record(topic(robot_id, "arrows"), SceneUpdate(entities=[entity]), time_ns))
    real = codec.decode_rgb(base64.b64encode(frame.color.data).decode("ascii"), "rgbd.color")
    sides = [("real", real, resp.real_representations)]
    if plan.iteration == 0:
        goal = codec.decode_rgb(resp.goal.image, "goal.image")
        out.append(Record(topic(robot_id, "goal"), _image(ts, frame_id, base64.b64decode(resp.goal.image)), time_ns))
        if resp.goal.line_map:
            out.append(Record(topic(robot_id, "goal/lines"), _image(ts, frame_id, base64.b64decode(resp.goal.line_map)),
                              time_ns))
        sides.append(("goal", goal, resp.goal.representations))
    for side, image, reps in sides:
        for word, rep in reps.items():
            region = codec.decode_mask(rep.region, f"{side}.{word}.region")
            core = codec.decode_mask(rep.core, f"{side}.{word}.core") if rep.core else None
            if region.shape != image.shape[:2]:
                continue  # a representation of another size than its picture: nothing honest to draw
            png = _png(overlay_masks(image, region, core))
            out.append(Record(topic(robot_id, f"attention/{side}/{word}"), _image(ts, frame_id, png), time_ns))
    return out


LEVELS = {pb.STATE_ERROR: Log.ERROR, pb.STATE_CANCELLED: Log.WARNING, pb.STATE_INCOMPLETE: Log.WARNING}


def status_records(robot_id: str, status: pb.Status, time_ns: int) -> list[Record]:
    """A status as a Foxglove log line: errors that end the task are ERROR, those it recovers from WARNING."""
    level = LEVELS.get(status.state, Log.INFO)
    if status.state == pb.STATE_ERROR and not status.final:
        level = Log.WARNING
    text = f"{convert.state_name(status.state)} task {status.task_id}: {status.message}"
    log = Log(level=level, message=text, name=f"paca/{robot_id}", file="", line=0)
    log.timestamp.CopyFrom(status.timestamp)
    return [Record(topic(robot_id, "log"), log, time_ns), Record(topic(robot_id, "status"), status, time_ns)]

