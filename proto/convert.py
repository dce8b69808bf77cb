"""The one place the zenoh wire (`paca.proto`) meets the HTTP models (`proto.http`) and numpy.

Robots speak protobuf (Foxglove-style images and calibration); the orchestrator speaks JSON with base64
PNGs. Every conversion between the two lives here, so the bridge and the simulated robot agree on units:
depth leaves this module as a 16-bit PNG in millimetres whatever the robot sent, intrinsics as fx, fy,
cx, cy taken from the row-major K, poses as position plus [qx, qy, qz, qw].

Problems raise `paca.errors.InputError` naming the field (`rgbd.depth.raw.step`, `task.prompt`, ...)
so a robot's status message can say exactly what was wrong.

A robot's side of the contract: it needs protobuf, pydantic, numpy and Pillow (PNG), nothing of the
model stack. How the bridge reads a frame for a plan (images decoded, a lens's distortion removed with
OpenCV) is `services.robot_bridge.frames`.
"""

from __future__ import annotations

import base64
import io
import math
import re
import time
import uuid

import numpy as np
from google.protobuf.message import DecodeError
from google.protobuf.timestamp_pb2 import Timestamp
from PIL import Image

from paca import codec
from paca.errors import InputError
from paca.limits import GOAL_ATTEMPTS, check_intrinsics, check_mode
from paca.words import split_objects
from proto import paca_pb2 as pb
from proto.http import (
    MAX_PROMPT_CHARS,
    Frame,
    Goal,
    Intrinsics,
    ObjectPlanOut,
    ObjectRef,
    RearrangeRequest,
    RearrangeResponse,
    Tolerance,
    Track,
)
from proto.wire import ANY, Shape, check_shape

# -- keys --------------------------------------------------------------------------------------------
PREFIX = "paca/robots"
CHANNELS = ("rgbd", "task", "plan", "status", "alive")
DEPTH_MM = 0.001  # DepthImage.scale for millimetres
MAX_SEED = 2**63 - 1
FINAL_STATES = (pb.STATE_DONE, pb.STATE_INCOMPLETE, pb.STATE_CANCELLED)
# -- ids: one rule for robots and tasks, on the wire, in file names, in certificates and in logs --------------
# A letter or digit, then letters, digits, '.', '_' or '-': no path ('..', '.', '/'), no key wildcard, no control
# character or space (a newline would forge a log line), nothing a shell or a file system reads otherwise.
ID_RULE = "1 to {n} of A-Z a-z 0-9 . _ -, starting with a letter or digit"
MAX_ROBOT_ID, MAX_TASK_ID = 64, 128
MAX_TASK_OBJECTS, MAX_WORD_CHARS = 32, 100  # object words of one task, each a word of its prompt (77 CLIP tokens)
# A Task at its bounds serialises to under 18 KiB (a 1000-character prompt and 32 words of 100 characters, all of
# 4-byte characters, a 128-character id): a larger one is dropped by its size, before a byte of it is parsed.
MAX_TASK_BYTES = 32 * 2**10
_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def shown(value: object, limit: int = 40) -> str:
    """A value a client sent, as a message or a log line may carry it: quoted, control characters escaped,
    cut to `limit` characters (a 1 MB id is named by its start and its length)."""
    text = value if isinstance(value, str) else repr(value)
    return repr(text) if len(text) <= limit else f"{text[:limit]!r}... ({len(text)} characters)"


def valid_id(value: str, max_len: int) -> bool:
    return isinstance(value, str) and 0 < len(value) <= max_len and _ID.fullmatch(value) is not None


def check_id(value: str, field: str, max_len: int) -> str:
    """`value` if it follows the id rule, else an InputError naming `field`, the rule and (quoted) the value."""
    if not valid_id(value, max_len):
        raise InputError(field, f"must be {ID_RULE.format(n=max_len)}, got {shown(value)}")
    return value


def check_robot_id(robot_id: str, field: str = "robot_id") -> str:
    """A robot id: a key chunk, a folder name under recordings and sites, part of a certificate's name."""
    return check_id(robot_id, field, MAX_ROBOT_ID)


def valid_robot_id(robot_id: str) -> bool:
    return valid_id(robot_id, MAX_ROBOT_ID)


def check_task_id(task_id: str, field: str = "task.task_id") -> str:
    """A task id, or '' (the bridge then assigns `{robot}-{8 hex digits}`)."""
    return task_id and check_id(task_id, field, MAX_TASK_ID)


def robot_key(robot_id: str, channel: str) -> str:
    """`paca/robots/{id}/{channel}`, the documented key of one robot's stream."""
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
    return f"{PREFIX}/{check_robot_id(robot_id)}/{channel}"


def all_robots_key(channel: str, robots: str = "*") -> str:
    """`paca/robots/{robots}/{channel}`: what the bridge subscribes to; `robots` is one key chunk, `*` for every
    robot or a zenoh chunk pattern such as `lab1-$*` (the ids that start with `lab1-`)."""
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
    return f"{PREFIX}/{check_robots_pattern(robots)}/{channel}"


def check_robots_pattern(robots: str) -> str:
    if not robots or set("/?#") & set(robots) or ("*" in robots.replace("$*", "") and robots != "*"):
        raise ValueError(f"must be one key chunk: '*' or ids with '$*' wildcards (e.g. 'lab1-$*'), got {robots!r}")
    return robots


def split_key(key: str) -> tuple[str, str]:
    """(robot id, channel) of `paca/robots/{id}/{channel}`."""
    parts = str(key).split("/")
    if len(parts) != 4 or "/".join(parts[:2]) != PREFIX or parts[3] not in CHANNELS or not parts[2]:
        raise InputError("key", f"is not paca/robots/{{id}}/{{channel}}: {key!r}")
    return parts[2], parts[3]


# -- time, modes, status -------------------------------------------------------------------------------
def timestamp(seconds: float | None = None) -> Timestamp:
    ts = Timestamp()
    ts.FromNanoseconds(int((time.time() if seconds is None else seconds) * 1e9))
    return ts


def mode_name(mode: int) -> str:
    """The HTTP spelling of a wire Mode: unspecified means 3-DoF."""
    if mode == pb.MODE_6DOF:
        return "6dof"
    if mode in (pb.MODE_UNSPECIFIED, pb.MODE_3DOF):
        return "3dof"
    raise InputError("task.mode", f"must be MODE_3DOF or MODE_6DOF, got {mode}")


def mode_enum(mode: str) -> int:
    check_mode(mode)
    return pb.MODE_6DOF if mode == "6dof" else pb.MODE_3DOF


def make_status(robot_id: str, task_id: str, state: int, message: str = "", progress: float = 0.0, *,
                final: bool | None = None) -> pb.Status:
    """A Status; DONE, INCOMPLETE and CANCELLED are final, and an ERROR says whether it is (`final`).

    An ERROR may end its task (a refusal) or not (an outage being retried, a bad frame skipped): only
    the sender knows which, so it must say so, and robots read the flag instead of the message.
    """
    if final is None:
        if state == pb.STATE_ERROR:
            raise ValueError("an ERROR status needs final=True (its task is over) or final=False (it goes on)")
        final = state in FINAL_STATES
    return pb.Status(task_id=task_id, robot_id=robot_id, timestamp=timestamp(), state=state, message=message,
                     progress=float(min(max(progress, 0.0), 1.0)), final=final)


def state_name(state: int) -> str:
    return pb.State.Name(state).removeprefix("STATE_")


# -- parsing -----------------------------------------------------------------------------------------
# What an RGBDFrame may hold, read from its bytes before they are parsed (proto.wire): only image data is large.
_TIMESTAMP, _NAME = ("timestamp", 64, None), 1024
_COMPRESSED = Shape("CompressedImage", {1: _TIMESTAMP, 2: ("data", ANY, None), 3: ("format", 64, None),
                                        4: ("frame_id", _NAME, None)}, max_fields=16)
_RAW = Shape("RawImage", {1: _TIMESTAMP, 4: ("encoding", 64, None), 6: ("data", ANY, None),
                          7: ("frame_id", _NAME, None)}, max_fields=16)
FRAME_SHAPE = Shape("RGBDFrame", {
    1: _TIMESTAMP, 2: ("frame_id", _NAME, None), 3: ("robot_id", _NAME, None), 5: ("color", ANY, _COMPRESSED),
    6: ("depth", ANY, Shape("DepthImage", {1: ("compressed", ANY, _COMPRESSED), 2: ("raw", ANY, _RAW)},
                            max_fields=16)),
    7: ("calibration", 16 * 2**10, None), 8: ("camera_to_base", 4096, None), 9: ("executed", 64 * 2**10, None)})


def parse_frame(payload: bytes) -> pb.RGBDFrame:
    """An RGBDFrame from wire bytes, with its shape checked before it is parsed and its structure after (images
    are decoded later, off the loop)."""
    check_shape(payload, FRAME_SHAPE, "rgbd")
    frame = pb.RGBDFrame()
    try:
        frame.ParseFromString(bytes(payload))
    except DecodeError as exc:
        raise InputError("rgbd", f"is not an RGBDFrame protobuf ({len(payload)} bytes: {exc})") from exc
    check_frame(frame)
    return frame


def check_frame(frame: pb.RGBDFrame) -> None:
    if not frame.HasField("color") or not frame.color.data:
        raise InputError("rgbd.color", "is missing: a frame needs a color image")
    if frame.color.format.lower() not in ("png", "jpeg", "jpg"):
        raise InputError("rgbd.color.format", f"must be 'png' or 'jpeg', got {frame.color.format!r}")
    if frame.HasField("depth"):
        kind = frame.depth.WhichOneof("image")
        if kind is None:
            raise InputError("rgbd.depth", "has neither a compressed nor a raw image")
        if frame.depth.scale < 0:
            raise InputError("rgbd.depth.scale", f"must be positive (metres per unit), got {frame.depth.scale}")
        if kind == "compressed" and frame.depth.compressed.format.lower() != "png":
            raise InputError("rgbd.depth.compressed.format",
                             f"must be 'png' (16-bit), got {frame.depth.compressed.format!r}")
        if kind == "raw":
            _check_raw(frame.depth.raw)
    if frame.HasField("calibration") and len(frame.calibration.K) not in (0, 9):
        raise InputError("rgbd.calibration.K", f"must hold 9 values (3x3 row-major), got {len(frame.calibration.K)}")


def parse_task(payload: bytes) -> pb.Task:
    if len(payload) > MAX_TASK_BYTES:  # a Task at its bounds is far smaller: not parsed at all
        raise InputError("task", f"is {len(payload)} bytes, more than a task can be ({MAX_TASK_BYTES})")
    task = pb.Task()
    try:
        task.ParseFromString(bytes(payload))
    except DecodeError as exc:
        raise InputError("task", f"is not a Task protobuf ({len(payload)} bytes: {exc})") from exc
    check_task(task)
    return task


def check_task(task: pb.Task) -> None:
    """A Task's bounds first (each a length, read in constant time), then what they hold."""
    if len(task.prompt) > MAX_PROMPT_CHARS:
        raise InputError("task.prompt", f"is {len(task.prompt)} characters, more than {MAX_PROMPT_CHARS}")
    if len(task.objects) > MAX_TASK_OBJECTS:
        raise InputError("task.objects", f"holds {len(task.objects)} words, more than {MAX_TASK_OBJECTS}")
    check_task_id(task.task_id)
    if not task.prompt.strip():
        raise InputError("task.prompt", "must not be empty")
    mode_name(task.mode)
    if task.seed > MAX_SEED:
        raise InputError("task.seed", f"must be at most {MAX_SEED}, got {task.seed}")
    if any(len(w) > MAX_WORD_CHARS for w in task.objects):
        raise InputError("task.objects", f"holds a word of more than {MAX_WORD_CHARS} characters")
    if any(not w.strip() for w in task.objects):
        raise InputError("task.objects", "must not hold empty words")
    if not (list(task.objects) or split_objects(task.prompt)):
        raise InputError("task.prompt", "names no object (comma-separated words)")


# -- RGBDFrame -> HTTP ----------------------------------------------------------------------------------
_RAW_DTYPES = {"16uc1": np.dtype("<u2"), "mono16": np.dtype("<u2"), "32fc1": np.dtype("<f4")}


def _check_raw(raw: pb.RawImage) -> None:
    field = "rgbd.depth.raw"
    dtype = _RAW_DTYPES.get(raw.encoding.lower())
    if dtype is None:
        raise InputError(f"{field}.encoding", f"must be '16UC1', 'mono16' or '32FC1', got {raw.encoding!r}")
    if raw.width == 0 or raw.height == 0:
        raise InputError(field, f"is {raw.width}x{raw.height}: width and height must be positive")
    if raw.width * raw.height > codec.MAX_PIXELS:
        raise InputError(field, f"is {raw.width}x{raw.height}, more than {codec.MAX_PIXELS} pixels")
    if raw.step < raw.width * dtype.itemsize:
        raise InputError(f"{field}.step", f"is {raw.step} bytes, less than width x {dtype.itemsize}")
    if len(raw.data) < raw.step * raw.height:
        raise InputError(f"{field}.data", f"holds {len(raw.data)} bytes, step x height = {raw.step * raw.height}")


def depth_metres(depth: pb.DepthImage, field: str = "rgbd.depth") -> np.ndarray:
    """Depth in metres (float64), 0 where there is no reading, from either wire form."""
    kind = depth.WhichOneof("image")
    if kind == "compressed":
        raw = codec.decode_gray(base64.b64encode(depth.compressed.data).decode("ascii"), f"{field}.compressed")
        if raw.dtype != np.uint16:
            raise InputError(f"{field}.compressed", "must be a 16-bit PNG")
        return raw.astype(np.float64) * (depth.scale or DEPTH_MM)
    if kind == "raw":
        img = depth.raw
        _check_raw(img)
        dtype = _RAW_DTYPES[img.encoding.lower()]
        rows = np.frombuffer(img.data, dtype=np.uint8, count=img.step * img.height).reshape(img.height, img.step)
        values = rows[:, : img.width * dtype.itemsize].copy().view(dtype).reshape(img.height, img.width)
        scale = depth.scale or (1.0 if dtype.kind == "f" else DEPTH_MM)
        out = values.astype(np.float64) * scale
        return np.where(np.isfinite(out) & (out > 0), out, 0.0)
    raise InputError(field, "has neither a compressed nor a raw image")


def depth_mm_png(depth: pb.DepthImage, field: str = "rgbd.depth") -> str:
    """Any wire depth as the HTTP form: base64 16-bit PNG in millimetres (as is when it already is one)."""
    if depth.WhichOneof("image") == "compressed" and depth.scale in (0.0, DEPTH_MM):
        data = base64.b64encode(depth.compressed.data).decode("ascii")
        if codec.decode_gray(data, f"{field}.compressed").dtype != np.uint16:
            raise InputError(f"{field}.compressed", "must be a 16-bit PNG")
        return data
    metres = depth_metres(depth, field)
    if metres.max(initial=0.0) > 65.535:
        raise InputError(field, f"reaches {metres.max():.1f} m, beyond 16-bit millimetres (65.535 m); check scale")
    return codec.encode_depth_mm(metres)


def intrinsics_from_calibration(cal: pb.CameraCalibration) -> Intrinsics | None:
    """fx, fy, cx, cy from K = [fx 0 cx; 0 fy cy; 0 0 1] (row-major); None without K."""
    if not cal.K:
        return None
    if len(cal.K) != 9:
        raise InputError("rgbd.calibration.K", f"must hold 9 values (3x3 row-major), got {len(cal.K)}")
    fx, fy, cx, cy = cal.K[0], cal.K[4], cal.K[2], cal.K[5]
    check_intrinsics(fx, fy, cx, cy, "rgbd.calibration.K")
    return Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy)


def task_fields(task: pb.Task) -> dict:
    """The RearrangeRequest fields a Task carries: prompt, objects, mode, seed."""
    check_task(task)
    return {"prompt": task.prompt, "objects": list(task.objects) or None, "mode": mode_name(task.mode),
            "seed": int(task.seed)}


def rearrange_request(task: pb.Task, frame: Frame, *, goal: Goal | None = None, steps: int = 50,
                      tolerance: Tolerance | None = None, goal_attempts: int = GOAL_ATTEMPTS,
                      track: Track | None = None, moved: list[ObjectRef] | None = None) -> RearrangeRequest:
    return RearrangeRequest(**task_fields(task), steps=steps, frame=frame, goal=goal, track=track, moved=moved,
                            tolerance=tolerance or Tolerance(), goal_attempts=goal_attempts)


def executed_moves(frame: pb.RGBDFrame, iteration: int, track: Track | None) -> list[ObjectRef] | None:
    """What the robot says it moved of plan `iteration` before this frame; None if it does not say.

    Objects the track does not hold (a robot's slip) are left out: the rest of its word still counts.
    """
    if track is None or not frame.HasField("executed") or frame.executed.iteration != iteration:
        return None
    known = {(t.word, t.id) for t in track.objects}
    return [ObjectRef(word=r.word, instance=r.instance) for r in frame.executed.moved if (r.word, r.instance) in known]


def executed(iteration: int, moved: list[tuple[str, int]]) -> pb.Executed:
    """A robot's report of what it moved of plan `iteration`."""
    return pb.Executed(iteration=iteration, moved=[pb.ObjectRef(word=w, instance=i) for w, i in moved])


# -- HTTP -> Plan --------------------------------------------------------------------------------------
def _pose(position: list[float], orientation: list[float]) -> pb.Pose:
    x, y, z = [*position, 0.0, 0.0, 0.0][:3]
    qx, qy, qz, qw = orientation
    return pb.Pose(position=pb.Vector3(x=x, y=y, z=z), orientation=pb.Quaternion(x=qx, y=qy, z=qz, w=qw))


def object_plan(o: ObjectPlanOut) -> pb.ObjectPlan:
    return pb.ObjectPlan(
        word=o.word, instance=o.instance, goal_instance=o.goal_instance,
        pick=_pose(o.pick.position, o.pick.orientation), place=_pose(o.place.position, o.place.orientation),
        transform=[float(v) for row in o.transform for v in row],
        dx=o.delta.get("x", 0.0), dy=o.delta.get("y", 0.0), dz=o.delta.get("z", 0.0),
        theta=o.delta.get("theta", 0.0), fitness=o.fitness, rmse=math.inf if o.rmse is None else o.rmse,
        within_tolerance=o.within_tolerance, units=o.units, readings=o.readings, step=o.step, staged=o.staged,
        carries=[pb.ObjectRef(word=c.word, instance=c.instance) for c in o.carries], disturbed=o.disturbed,
        overlaps=o.overlaps,
    )


def plan_from_response(resp: RearrangeResponse, *, task_id: str, robot_id: str, frame: pb.RGBDFrame,
                       iteration: int, last: bool = False) -> pb.Plan:
    """The Plan for one orchestrator answer; the goal image rides along on the first plan only. `last`: no
    look follows it (the re-observation limit), as a done plan's none does."""
    plan = pb.Plan(
        task_id=task_id, robot_id=robot_id, timestamp=timestamp(), frame_sequence=frame.sequence,
        iteration=iteration, objects=[object_plan(o) for o in resp.objects], done=resp.done,
        last=last or resp.done,
        unmatched=[pb.Unmatched(word=u.word, instance=-1 if u.instance is None else u.instance, side=u.side,
                                reason=u.reason, detail=u.detail) for u in resp.unmatched],
    )
    if frame.HasField("timestamp"):
        plan.frame_timestamp.CopyFrom(frame.timestamp)
    if resp.table_frame is not None:
        plan.table.CopyFrom(_pose(resp.table_frame.position, resp.table_frame.orientation))
    if iteration == 0:
        plan.goal_image.CopyFrom(pb.CompressedImage(timestamp=plan.timestamp, frame_id=frame.frame_id,
                                                    data=base64.b64decode(resp.goal.image), format="png"))
    return plan


def transform_matrix(obj: pb.ObjectPlan) -> np.ndarray:
    """The 4x4 real -> goal transform of an ObjectPlan."""
    if len(obj.transform) != 16:
        raise InputError("plan.objects.transform", f"must hold 16 values, got {len(obj.transform)}")
    return np.asarray(obj.transform, dtype=np.float64).reshape(4, 4)


# -- numpy <-> RGBDFrame (robots, simulation, tests) ----------------------------------------------------
def quaternion_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """[qx, qy, qz, qw] of a rotation matrix, qw >= 0: SciPy's `Rotation.from_matrix(...).as_quat(canonical=True)`
    to the bit (tested against it), without SciPy. A matrix that is not quite orthogonal is taken as its
    nearest rotation, as SciPy does; a reflection raises ValueError."""
    m = np.asarray(rotation, dtype=np.float64)
    if m.shape != (3, 3) or not np.linalg.det(m) > 0:
        raise ValueError(f"expected a 3x3 rotation matrix (positive determinant), got {m.tolist()}")
    if not np.all(np.isclose(m @ m.T, np.eye(3), atol=1e-12)):
        u, _, vt = np.linalg.svd(m, full_matrices=False)
        m = u @ vt
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    choice = int(np.argmax([m[0, 0], m[1, 1], m[2, 2], trace]))
    if choice == 3:
        q = [m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], 1 + trace]
    else:  # Shepperd's method, from the largest diagonal entry
        i, j, k = choice, (choice + 1) % 3, (choice + 2) % 3
        q = [0.0] * 4
        q[i], q[j], q[k], q[3] = 1 - trace + 2 * m[i, i], m[j, i] + m[i, j], m[k, i] + m[i, k], m[k, j] - m[j, k]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    out = np.array([v / norm for v in q])
    first = out[3] if out[3] != 0 else next((v for v in out if v != 0), 0.0)
    return -out if first < 0 else out


def _png_bytes(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def make_frame(rgb: np.ndarray, depth_m: np.ndarray | None, intrinsics: tuple[float, float, float, float] | None,
               *, robot_id: str = "", sequence: int = 0, frame_id: str = "camera", depth_encoding: str = "png",
               camera_to_base: np.ndarray | None = None, stamp: float | None = None) -> pb.RGBDFrame:
    """An RGBDFrame as a robot sends it: PNG color, depth as 16-bit PNG mm ("png") or raw "16UC1" mm."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w = rgb.shape[:2]
    ts = timestamp(stamp)
    frame = pb.RGBDFrame(timestamp=ts, frame_id=frame_id, robot_id=robot_id, sequence=sequence,
                         color=pb.CompressedImage(timestamp=ts, frame_id=frame_id, format="png",
                                                  data=_png_bytes(Image.fromarray(rgb, mode="RGB"))))
    if depth_m is not None:
        mm = np.clip(np.round(np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0) * 1000.0), 0, 65535)
        mm = mm.astype("<u2")
        if depth_encoding == "png":
            image = pb.CompressedImage(timestamp=ts, frame_id=frame_id, format="png",
                                       data=base64.b64decode(codec.encode_u16(mm)))
            frame.depth.CopyFrom(pb.DepthImage(compressed=image, scale=DEPTH_MM))
        elif depth_encoding == "16UC1":
            raw = pb.RawImage(timestamp=ts, frame_id=frame_id, width=w, height=h, encoding="16UC1", step=2 * w,
                              data=mm.tobytes())
            frame.depth.CopyFrom(pb.DepthImage(raw=raw, scale=DEPTH_MM))
        else:
            raise ValueError(f"depth_encoding must be 'png' or '16UC1', got {depth_encoding!r}")
    if intrinsics is not None:
        fx, fy, cx, cy = intrinsics
        frame.calibration.CopyFrom(pb.CameraCalibration(
            timestamp=ts, frame_id=frame_id, width=w, height=h, distortion_model="plumb_bob", D=[0.0] * 5,
            K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0], R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]))
    if camera_to_base is not None:
        t = np.asarray(camera_to_base, dtype=np.float64)
        qx, qy, qz, qw = quaternion_from_matrix(t[:3, :3])
        frame.camera_to_base.CopyFrom(pb.FrameTransform(
            timestamp=ts, parent_frame_id="base", child_frame_id=frame_id,
            translation=pb.Vector3(x=t[0, 3], y=t[1, 3], z=t[2, 3]), rotation=pb.Quaternion(x=qx, y=qy, z=qz, w=qw)))
    return frame


def frame_from_scene(scene, robot_id: str = "", sequence: int = 0, *, depth_encoding: str = "png") -> pb.RGBDFrame:
    """The RGBDFrame of a `paca.scenes.Scene` (the simulated robot's camera); the table is the base frame."""
    return make_frame(scene.rgb, scene.depth, scene.intrinsics, robot_id=robot_id, sequence=sequence,
                      depth_encoding=depth_encoding, camera_to_base=scene.table_from_camera)


def make_task(prompt: str, *, objects: list[str] | None = None, mode: str = "3dof", seed: int = 0,
              task_id: str | None = None) -> pb.Task:
    return pb.Task(task_id=task_id or uuid.uuid4().hex[:12], prompt=prompt, objects=objects or [],
                   mode=mode_enum(mode), seed=seed)
