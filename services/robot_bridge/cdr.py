"""ROS 2 robots on zenoh, with no PACA code on the robot: their CDR messages as PACA's wire messages.

A ROS 2 robot reaches zenoh through `zenoh-bridge-ros2dds` (a topic `/camera/color/image_raw` becomes
the key `{namespace}/camera/color/image_raw`, payloads CDR as DDS carries them) or speaks zenoh itself
through `rmw_zenoh` (keys `{domain}/{topic}/{DDS type name}/{type hash}`, the hash RIHS01). Either
way the payload is CDR, read and written with rosbags' typestore, which needs no ROS install. This
module holds every conversion: images, depth and CameraInfo into an `RGBDFrame`, a task from a
`std_msgs/String`, and a plan out as `geometry_msgs/PoseArray`s, RViz arrows and JSON strings.
"""

from __future__ import annotations

import json
import re
import struct
from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np
from google.protobuf.json_format import MessageToDict
from rosbags.typesys import Stores, get_typestore

from paca import codec
from paca.errors import InputError
from proto import convert
from proto import paca_pb2 as pb

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
STRING = "std_msgs/msg/String"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
KEY_STYLES = ("ros2dds", "rmw_zenoh")
DISTROS = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY, "kilted": Stores.ROS2_KILTED}
COLOR_ENCODINGS = {"rgb8": None, "bgr8": None, "rgba8": cv2.COLOR_RGBA2BGR, "bgra8": cv2.COLOR_BGRA2BGR,
                   "mono8": cv2.COLOR_GRAY2BGR}
DEPTH_ENCODINGS = {"16uc1": convert.DEPTH_MM, "mono16": convert.DEPTH_MM, "32fc1": 1.0}
ARROW = 0  # visualization_msgs/Marker.ARROW
# The largest CDR the bridge reads of the small topics, before decoding: a CameraInfo is under 1 KiB (14
# distortion coefficients at most), a task String under 30 KiB (a JSON task at convert's bounds, escaped).
MAX_INFO_BYTES = MAX_TEXT_BYTES = 64 * 2**10
ADD, DELETEALL = 0, 3


@cache
def typestore(distro: str = "jazzy"):
    """The message definitions of one ROS 2 distribution (their wire layout; rmw_zenoh also keys on their hash)."""
    if distro not in DISTROS:
        raise ValueError(f"distro must be one of {sorted(DISTROS)}, got {distro!r}")
    return get_typestore(DISTROS[distro])


def dds_type_name(typename: str) -> str:
    """`sensor_msgs/msg/Image` as DDS (and rmw_zenoh's keys) spell it: `sensor_msgs::msg::dds_::Image_`."""
    package, kind, name = typename.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def type_hash(typename: str, distro: str = "jazzy") -> str:
    """The RIHS01 hash of a type, as rmw_zenoh puts it in every key."""
    return typestore(distro).hash_rihs01(typename)


_NAMESPACE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


def check_namespace(namespace: str) -> str:
    """A ROS 2 namespace as the bridge keys on it (`/lab/arm1` -> `lab/arm1`; '' for none): ROS's own name rule,
    tokens of letters, digits and '_' not starting with a digit, so no key wildcard or path trick reaches a key."""
    ns = namespace.strip("/")
    if ns and not _NAMESPACE.fullmatch(ns):
        raise ValueError(f"ROS 2 namespace {namespace!r} must be '/'-separated names of A-Z a-z 0-9 _, each "
                         "starting with a letter or '_'")
    return ns


def topic_path(namespace: str, topic: str) -> str:
    """`{namespace}/{topic}` without leading, trailing or doubled slashes: a topic's key chunks."""
    return "/".join(part for part in f"{namespace}/{topic}".split("/") if part)


@dataclass(frozen=True)
class KeyStyle:
    """How a robot's topics appear as zenoh keys: through zenoh-bridge-ros2dds, or rmw_zenoh's own."""

    style: str = "ros2dds"
    domain: int = 0
    distro: str = "jazzy"

    def __post_init__(self) -> None:
        if self.style not in KEY_STYLES:
            raise ValueError(f"style must be one of {KEY_STYLES}, got {self.style!r}")

    def key(self, namespace: str, topic: str, typename: str, *, subscribe: bool = False) -> str:
        """The key of `topic`; to subscribe, rmw_zenoh's type hash is a wildcard (any version of the type)."""
        path = topic_path(namespace, topic)
        if self.style == "ros2dds":
            return path
        digest = "*" if subscribe else type_hash(typename, self.distro)
        return f"{self.domain}/{path}/{dds_type_name(typename)}/{digest}"


# -- CDR --------------------------------------------------------------------------------------------
def decode(data: bytes, typename: str, field: str, distro: str = "jazzy"):
    """A CDR payload as a rosbags message; a payload that is not one is the robot's error, named by `field`."""
    try:
        return typestore(distro).deserialize_cdr(bytes(data), typename)
    except Exception as exc:  # rosbags raises assorted errors on short or foreign bytes
        raise InputError(field, f"is not a CDR {typename} ({len(data)} bytes: {type(exc).__name__}: {exc})") from None


def encode(msg, typename: str, distro: str = "jazzy") -> bytes:
    return bytes(typestore(distro).serialize_cdr(msg, typename, little_endian=True))


def _header(stamp_ns: int, frame_id: str, distro: str):
    t = typestore(distro).types
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                          nanosec=stamp_ns % 10**9),
                                    frame_id=frame_id)


def stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


def _timestamp(ns: int):
    ts = convert.timestamp()
    ts.FromNanoseconds(ns)
    return ts


# -- robot -> PACA ---------------------------------------------------------------------------------
def _rows(msg, dtype: np.dtype, channels: int, field: str) -> np.ndarray:
    """An Image's pixels as (height, width[, channels]) of `dtype`, honouring `step` padding and byte order."""
    h, w = int(msg.height), int(msg.width)
    width_bytes = w * channels * dtype.itemsize
    if h == 0 or w == 0:
        raise InputError(field, f"is {w}x{h}: width and height must be positive")
    if h * w > codec.MAX_PIXELS:
        raise InputError(field, f"is {w}x{h}, more than {codec.MAX_PIXELS} pixels")
    if msg.step < width_bytes:
        raise InputError(f"{field}.step", f"is {msg.step} bytes, less than width x {channels * dtype.itemsize}")
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < msg.step * h:
        raise InputError(f"{field}.data", f"holds {data.size} bytes, step x height = {msg.step * h}")
    rows = data[: msg.step * h].reshape(h, msg.step)[:, :width_bytes]
    order = ">" if msg.is_bigendian else "<"
    values = np.ascontiguousarray(rows).view(dtype.newbyteorder(order)).reshape(h, w, channels)
    return values.astype(dtype.newbyteorder("="), copy=False).squeeze(-1) if channels == 1 else values


def color_image(msg, typename: str, field: str = "color") -> pb.CompressedImage:
    """The colour as PACA takes it: a CompressedImage's JPEG or PNG as is, a raw Image as PNG."""
    ts, frame_id = _timestamp(stamp_ns(msg)), msg.header.frame_id
    if typename == COMPRESSED:
        data = bytes(np.asarray(msg.data, dtype=np.uint8).tobytes())
        if data[:3] == b"\xff\xd8\xff":
            kind = "jpeg"
        elif data[:8] == b"\x89PNG\r\n\x1a\n":
            kind = "png"
        else:
            raise InputError(f"{field}.data", f"is neither JPEG nor PNG (format {msg.format!r})")
        return pb.CompressedImage(timestamp=ts, frame_id=frame_id, data=data, format=kind)
    encoding = msg.encoding.lower()
    if encoding not in COLOR_ENCODINGS:
        raise InputError(f"{field}.encoding", f"must be one of {sorted(COLOR_ENCODINGS)}, got {msg.encoding!r}")
    channels = {"rgba8": 4, "bgra8": 4, "mono8": 1}.get(encoding, 3)
    pixels = _rows(msg, np.dtype(np.uint8), channels, field)
    if encoding == "rgb8":
        bgr = pixels[..., ::-1]
    elif encoding == "bgr8":
        bgr = pixels
    else:
        bgr = cv2.cvtColor(pixels, COLOR_ENCODINGS[encoding])
    ok, png = cv2.imencode(".png", np.ascontiguousarray(bgr), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise InputError(field, "could not be encoded as PNG")
    return pb.CompressedImage(timestamp=ts, frame_id=frame_id, data=png.tobytes(), format="png")


def depth_image(msg, field: str = "depth") -> pb.DepthImage:
    """Aligned depth (16UC1 in millimetres, 32FC1 in metres) as PACA's raw depth, little-endian."""
    encoding = msg.encoding.lower()
    if encoding not in DEPTH_ENCODINGS:
        raise InputError(f"{field}.encoding", f"must be '16UC1' (mm) or '32FC1' (m), got {msg.encoding!r}")
    dtype = np.dtype("<f4") if encoding == "32fc1" else np.dtype("<u2")
    values = _rows(msg, dtype, 1, field).astype(dtype)
    h, w = values.shape
    raw = pb.RawImage(timestamp=_timestamp(stamp_ns(msg)), frame_id=msg.header.frame_id, width=w, height=h,
                      encoding="32FC1" if encoding == "32fc1" else "16UC1", step=w * dtype.itemsize,
                      data=values.tobytes())
    return pb.DepthImage(raw=raw, scale=DEPTH_ENCODINGS[encoding])


def calibration(msg) -> pb.CameraCalibration:
    """CameraInfo field for field (k, d, r, p are Foxglove's K, D, R, P)."""
    return pb.CameraCalibration(
        timestamp=_timestamp(stamp_ns(msg)), frame_id=msg.header.frame_id, width=int(msg.width),
        height=int(msg.height), distortion_model=msg.distortion_model, D=[float(v) for v in msg.d],
        K=[float(v) for v in msg.k], R=[float(v) for v in msg.r], P=[float(v) for v in msg.p])


def rgbd_frame(robot_id: str, sequence: int, color: pb.CompressedImage, depth: pb.DepthImage | None,
               info: pb.CameraCalibration | None) -> pb.RGBDFrame:
    frame = pb.RGBDFrame(timestamp=color.timestamp, frame_id=color.frame_id, robot_id=robot_id, sequence=sequence,
                         color=color)
    if depth is not None:
        frame.depth.CopyFrom(depth)
    if info is not None:
        frame.calibration.CopyFrom(info)
    return frame


TASK_FIELDS = {"prompt", "objects", "mode", "seed", "task_id"}


def task_from_text(text: str, field: str = "task") -> pb.Task:
    """A `std_msgs/String` task: the prompt itself ("apple, orange, plate"), or a JSON object with `prompt`
    and optionally `objects`, `mode` ("3dof"/"6dof"), `seed` and `task_id` (resending one id is idempotent)."""
    text = text.strip()
    if not text.startswith("{"):
        task = pb.Task(prompt=text)
        convert.check_task(task)
        return task
    try:
        fields = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(field, f"starts with '{{' but is not JSON: {exc}") from None
    if not isinstance(fields, dict):
        raise InputError(field, "must be a JSON object")
    if unknown := set(fields) - TASK_FIELDS:
        raise InputError(f"{field}.{sorted(unknown)[0]}", f"is not a task field (known: {sorted(TASK_FIELDS)})")
    for name, kind in (("prompt", str), ("task_id", str), ("mode", str), ("seed", int)):
        if name in fields and (not isinstance(fields[name], kind) or isinstance(fields[name], bool)):
            raise InputError(f"{field}.{name}", f"must be a {kind.__name__}, got {fields[name]!r}")
    objects = fields.get("objects", [])
    if not isinstance(objects, list) or not all(isinstance(w, str) for w in objects):
        raise InputError(f"{field}.objects", "must be a list of words")
    seed = fields.get("seed", 0)
    if seed < 0:
        raise InputError(f"{field}.seed", f"must be at least 0, got {seed}")
    try:
        mode = convert.mode_enum(fields.get("mode", "3dof"))
    except InputError as exc:
        raise InputError(f"{field}.mode", exc.message) from None
    task = pb.Task(task_id=fields.get("task_id", ""), prompt=fields.get("prompt", ""), objects=objects,
                   mode=mode, seed=min(seed, 2**64 - 1))
    convert.check_task(task)
    return task


# -- PACA -> robot ---------------------------------------------------------------------------------
def _ros_pose(p: pb.Pose, distro: str):
    t = typestore(distro).types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=p.position.x, y=p.position.y, z=p.position.z),
        orientation=t["geometry_msgs/msg/Quaternion"](x=p.orientation.x, y=p.orientation.y, z=p.orientation.z,
                                                       w=p.orientation.w))


def moves(plan: pb.Plan) -> list[pb.ObjectPlan]:
    """The objects a robot should move: those of the plan not yet within tolerance, in plan order."""
    return [o for o in plan.objects if not o.within_tolerance]


def plan_messages(plan: pb.Plan, frame_id: str, distro: str = "jazzy") -> dict[str, bytes]:
    """A plan as ROS 2 messages: `picks` and `places` (PoseArray, index i = the i-th object to move),
    `markers` (MarkerArray: an arrow pick -> place per move, after a DELETEALL) and `plan` (the whole plan
    as JSON in a String). Poses are metric, in the camera frame of the frame the plan answers (its
    `frame_id` and stamp); a pixel plan (no depth or CameraInfo) sends empty pose arrays and says so in
    `plan`'s `units`."""
    t = typestore(distro).types
    ns = plan.frame_timestamp.ToNanoseconds() if plan.HasField("frame_timestamp") else plan.timestamp.ToNanoseconds()
    header = _header(ns, frame_id, distro)
    todo = [o for o in moves(plan) if o.units == "m"]
    picks = t[POSE_ARRAY](header=header, poses=[_ros_pose(o.pick, distro) for o in todo])
    places = t[POSE_ARRAY](header=header, poses=[_ros_pose(o.place, distro) for o in todo])
    point, color, none = t["geometry_msgs/msg/Point"], t["std_msgs/msg/ColorRGBA"], np.zeros(0, dtype=np.uint8)

    def marker(action: int, i: int = 0, obj: pb.ObjectPlan | None = None):
        points = [] if obj is None else [point(x=p.position.x, y=p.position.y, z=p.position.z)
                                         for p in (obj.pick, obj.place)]
        return t["visualization_msgs/msg/Marker"](
            header=header, ns="paca" if obj is None else f"paca/{obj.word}#{obj.instance}", id=i, type=ARROW,
            action=action, pose=_ros_pose(pb.Pose(orientation=pb.Quaternion(w=1.0)), distro),
            scale=t["geometry_msgs/msg/Vector3"](x=0.005, y=0.01, z=0.01), color=color(r=1.0, g=0.85, b=0.0, a=1.0),
            lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False, points=points,
            colors=[], texture_resource="",
            texture=t["sensor_msgs/msg/CompressedImage"](header=header, format="", data=none), uv_coordinates=[],
            text="" if obj is None else f"{obj.word}#{obj.instance}", mesh_resource="",
            mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=none), mesh_use_embedded_materials=False)

    markers = t[MARKER_ARRAY](markers=[marker(DELETEALL)] + [marker(ADD, i, o) for i, o in enumerate(todo)])
    return {"picks": encode(picks, POSE_ARRAY, distro), "places": encode(places, POSE_ARRAY, distro),
            "markers": encode(markers, MARKER_ARRAY, distro), "plan": text_message(plan_json(plan), distro)}


def plan_json(plan: pb.Plan) -> str:
    """The plan as JSON (protobuf's JSON mapping), without the goal picture's bytes; `moves` indexes the arrays."""
    d = MessageToDict(plan, always_print_fields_with_no_presence=True)
    d.pop("goalImage", None)
    d["moves"] = [{"word": o.word, "instance": o.instance} for o in moves(plan) if o.units == "m"]
    return json.dumps(d)


def status_json(status: pb.Status) -> str:
    return json.dumps({"task_id": status.task_id, "robot_id": status.robot_id,
                       "state": convert.state_name(status.state), "message": status.message,
                       "progress": round(float(status.progress), 4), "final": status.final,
                       "stamp": status.timestamp.ToNanoseconds() / 1e9})


def text_message(text: str, distro: str = "jazzy") -> bytes:
    return encode(typestore(distro).types[STRING](data=text), STRING, distro)


# -- rmw_zenoh's attachment ------------------------------------------------------------------------
def rmw_attachment(sequence: int, source_ns: int, gid: bytes) -> bytes:
    """What rmw_zenoh's subscribers need beside each sample (one without it is dropped): sequence number and
    source time as little-endian int64, then the 16-byte publisher gid as zenoh-ext serializes an array
    (its length, 16, as one LEB128 byte). The layout of rmw_zenoh_cpp 0.2.4 and later."""
    if len(gid) != 16:
        raise ValueError(f"gid must be 16 bytes, got {len(gid)}")
    return struct.pack("<qqB", sequence, source_ns, 16) + gid
