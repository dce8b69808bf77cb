"""A simulated ROS 2 robot: its body's camera as the RealSense driver's topics, its arm driven by PACA's outputs.

What a ROS 2 robot with `zenoh-bridge-ros2dds` (or `rmw_zenoh`) puts on zenoh: CDR `sensor_msgs/Image`
colour (rgb8) and aligned depth (16UC1, mm), `CameraInfo`, a `std_msgs/String` task; and what it reads:
the bridge's `picks` and `places` (`geometry_msgs/PoseArray`, index i = the i-th move) and `plan` and
`status` (JSON strings). The arm takes pick i to place i, in the camera frame of the frame the arrays
are stamped with. A RealSense driver streams all the time; this robot relays its camera only while the
arm stands at its observation pose (as a relay node gating the driver's topics would), so no frame
shows the arm at work. It has no `executed` to report: the bridge judges from the frames what moved.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from apps.sim.body import Body
from proto import paca_pb2 as pb
from proto.session import zenoh_config
from services.robot_bridge import cdr as ros2
from services.robot_bridge.ros2 import OUTPUTS
from services.robot_bridge.settings import BridgeSettings

_DEFAULTS = BridgeSettings.model_fields
COLOR_TOPIC = _DEFAULTS["ros2_color_topic"].default
DEPTH_TOPIC = _DEFAULTS["ros2_depth_topic"].default
INFO_TOPIC = _DEFAULTS["ros2_info_topic"].default
TASK_TOPIC = _DEFAULTS["ros2_task_topic"].default
OUTPUT_PREFIX = _DEFAULTS["ros2_output_prefix"].default
FRAME_ID = "camera_color_optical_frame"  # the RealSense driver's optical frame


def _stamp(ns: int, distro: str):
    t = ros2.typestore(distro).types
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id=FRAME_ID)


def image_message(pixels: np.ndarray, encoding: str, ns: int, distro: str = "jazzy"):
    """`sensor_msgs/Image` of an (h, w[, c]) array, little-endian, rows unpadded."""
    h, w = pixels.shape[:2]
    raw = np.ascontiguousarray(pixels.astype(pixels.dtype.newbyteorder("<"))).reshape(h, -1).view(np.uint8)
    return ros2.typestore(distro).types[ros2.IMAGE](header=_stamp(ns, distro), height=h, width=w, encoding=encoding,
                                                    is_bigendian=0, step=raw.shape[1], data=raw.reshape(-1))


def camera_info_message(width: int, height: int, k: tuple[float, float, float, float], ns: int,
                        distro: str = "jazzy"):
    fx, fy, cx, cy = k
    t = ros2.typestore(distro).types
    return t[ros2.CAMERA_INFO](
        header=_stamp(ns, distro), height=height, width=width, distortion_model="plumb_bob", d=np.zeros(5),
        k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]), r=np.eye(3).reshape(-1),
        p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0]), binning_x=0, binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def _pose(p) -> pb.Pose:
    return pb.Pose(position=pb.Vector3(x=p.position.x, y=p.position.y, z=p.position.z),
                   orientation=pb.Quaternion(x=p.orientation.x, y=p.orientation.y, z=p.orientation.z,
                                             w=p.orientation.w))


class Ros2SimRobot:
    """One ROS 2 robot on zenoh: `namespace` as `zenoh-bridge-ros2dds --namespace` gives it, keys of `style`."""

    def __init__(self, body: Body, endpoint: str, namespace: str, task: str, *,
                 style: ros2.KeyStyle | None = None, rate_hz: float = 4.0,
                 on_event: Callable[[str], None] | None = None) -> None:
        self.body = body
        self.endpoint, self.ns, self.task = endpoint, namespace, task
        self.style = style or ros2.KeyStyle()
        self.rate_hz = rate_hz
        self.on_event = on_event or (lambda line: None)
        self.statuses: list[dict] = []
        self.plans: list[dict] = []
        self.moves = 0
        self._arrays: dict[str, dict[int, list[pb.Pose]]] = {"picks": {}, "places": {}}
        self._todo: list[dict] = []
        self._lock = threading.Lock()
        self._ended = threading.Event()
        self._stop = threading.Event()
        self._sequence = 0
        self._gid = os.urandom(16)
        self.session: zenoh.Session | None = None
        self._subs: list = []
        self._thread: threading.Thread | None = None

    def _key(self, topic: str, typename: str, subscribe: bool = False) -> str:
        return self.style.key(self.ns, topic, typename, subscribe=subscribe)

    def start(self) -> Ros2SimRobot:
        self.session = zenoh.open(zenoh_config("client", [self.endpoint]))
        for name in ("plan", "status", "picks", "places"):
            self._subs.append(self.session.declare_subscriber(
                self._key(f"{OUTPUT_PREFIX}/{name}", OUTPUTS[name], subscribe=True), self._receiver(name)))
        self._thread = threading.Thread(target=self._loop, name=f"ros2-sim-{self.ns}", daemon=True)
        self._thread.start()
        return self

    def run(self, timeout_s: float) -> list[dict]:
        """Until a final status (or the timeout); the statuses it received."""
        self.start()
        try:
            self._ended.wait(timeout_s)
        finally:
            self.stop()
        return self.statuses

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10)
        for sub in self._subs:
            sub.undeclare()
        self._subs = []
        if self.session is not None:
            self.session.close()
            self.session = None

    # -- what the bridge sends --------------------------------------------------------------------------
    def _receiver(self, name: str):
        def callback(sample: zenoh.Sample) -> None:
            msg = ros2.decode(sample.payload.to_bytes(), OUTPUTS[name], name, self.style.distro)
            with self._lock:
                if name in self._arrays:
                    self._arrays[name][ros2.stamp_ns(msg)] = [_pose(p) for p in msg.poses]
                elif name == "plan":
                    plan = json.loads(msg.data)
                    self.plans.append(plan)
                    self._todo.append(plan)
                else:
                    status = json.loads(msg.data)
                    self.statuses.append(status)
                    self.on_event(f"{self.ns}: {status['state']} {status['message']}")
                    if status["final"]:
                        self._ended.set()
        return callback

    def _plan(self, plan: dict) -> pb.Plan | None:
        """The plan's moves as PoseArray poses (by the stamp of the frame it answers) with the JSON's words."""
        stamp = plan.get("frameTimestamp")
        ns = _nanoseconds(stamp) if stamp else None
        picks, places = (self._arrays[k].get(ns) if ns is not None else None for k in ("picks", "places"))
        if picks is None or places is None:
            return None
        out = pb.Plan(iteration=int(plan.get("iteration", 0)), done=bool(plan.get("done")))
        if "table" in plan:
            t = plan["table"]
            out.table.position.x, out.table.position.y, out.table.position.z = (
                t["position"].get(k, 0.0) for k in ("x", "y", "z"))
        for move, pick, place in zip(plan["moves"], picks, places, strict=True):
            out.objects.append(pb.ObjectPlan(word=move["word"], instance=int(move["instance"]), pick=pick,
                                             place=place, units="m"))
        return out

    # -- the robot's own thread: camera, task, arm -----------------------------------------------------
    def _loop(self) -> None:
        period, next_frame, sent_task = 1.0 / self.rate_hz, 0.0, 0.0
        while not self._stop.is_set():
            with self._lock:
                ready = [(p, self._plan(p)) for p in self._todo]
                self._todo = [p for p, plan in ready if plan is None and not p.get("done")]
            for raw, plan in ready:
                if plan is not None and not raw.get("done"):
                    self.moves += len(self.body.execute(plan, lambda line: self.on_event(f"{self.ns}: {line}")))
            now = time.monotonic()
            if now >= next_frame:
                self._publish_look()
                next_frame = now + period
            if not self.statuses and now - sent_task > 1.0:  # zenoh keeps nothing for late subscribers
                self._put(TASK_TOPIC, ros2.STRING, ros2.text_message(self.task, self.style.distro))
                sent_task = now
            self._stop.wait(0.02)

    def _publish_look(self) -> None:
        self._sequence += 1
        look = self.body.observe(self._sequence)
        ns, d = time.time_ns(), self.style.distro
        h, w = look.rgb.shape[:2]
        self._put(INFO_TOPIC, ros2.CAMERA_INFO, ros2.encode(camera_info_message(w, h, look.camera.intrinsics, ns, d),
                                                              ros2.CAMERA_INFO, d))
        if look.depth is not None:
            mm = np.clip(np.round(look.depth * 1000.0), 0, 65535).astype(np.uint16)
            self._put(DEPTH_TOPIC, ros2.IMAGE, ros2.encode(image_message(mm, "16UC1", ns, d), ros2.IMAGE, d))
        self._put(COLOR_TOPIC, ros2.IMAGE, ros2.encode(image_message(look.rgb, "rgb8", ns, d), ros2.IMAGE, d))

    def _put(self, topic: str, typename: str, payload: bytes) -> None:
        session = self.session
        if session is None:
            return
        attachment = ros2.rmw_attachment(self._sequence, time.time_ns(), self._gid) \
            if self.style.style == "rmw_zenoh" else None
        try:
            session.put(self._key(topic, typename), payload, attachment=attachment)
        except zenoh.ZError as exc:
            self.on_event(f"{self.ns}: {topic} not sent ({exc})")


def _nanoseconds(stamp: str) -> int:
    """An RFC 3339 timestamp (protobuf's JSON mapping of a Timestamp) in nanoseconds since the epoch."""
    from google.protobuf.timestamp_pb2 import Timestamp

    ts = Timestamp()
    ts.FromJsonString(stamp)
    return ts.ToNanoseconds()
