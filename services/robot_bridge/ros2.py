"""ROS 2 robots for the bridge: their topics on zenoh in, as RGBDFrames and Tasks; plans and statuses out as topics.

Configured robots (`PACA_ROS2_ROBOTS`) hold no liveliness token: they count as present while the bridge
runs. Colour, depth and CameraInfo come on separate topics; the latest of each is kept (the link's
mailboxes), and at most `ros2_rate_hz` times a second the latest colour is paired with the depth of the
same stamp (within `ros2_sync_s`) and the latest CameraInfo into one frame, off the loop (decoding and
PNG-encoding a 1280x720 image is tens of milliseconds). From there a ROS robot is any robot: the same
task loop, limits and errors. Its plans go out both as `paca.v1.Plan` on its PACA key and as ROS topics.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from dataclasses import dataclass, field

from paca.errors import InputError
from proto import paca_pb2 as pb
from services.robot_bridge import cdr
from services.robot_bridge.bridge import Bridge
from services.robot_bridge.settings import BridgeSettings

log = logging.getLogger("paca.robot_bridge.ros2")
PARTS_WAIT_S = 2.0  # depth and CameraInfo may come this long after the first colour before their absence is an error
OUTPUTS = {"picks": cdr.POSE_ARRAY, "places": cdr.POSE_ARRAY, "markers": cdr.MARKER_ARRAY,
           "plan": cdr.STRING, "status": cdr.STRING}


@dataclass
class Ros2Robot:
    id: str
    namespace: str
    color: bytes | None = None  # the latest CDR payloads, read only when a frame is assembled
    depth: bytes | None = None
    info: pb.CameraCalibration | None = None
    frame_id: str = ""  # the colour camera's frame, for the poses sent back
    sequence: int = 0
    last_assembly: float = -1e9
    first_color: float | None = None
    assembling: bool = False
    publish_sequence: dict[str, int] = field(default_factory=dict)


def input_topics(settings: BridgeSettings) -> dict[str, tuple[str, str]]:
    """The topics the bridge reads of every ROS 2 robot: input name -> (topic, type); empty topics are off."""
    color = settings.ros2_color_topic
    color_type = cdr.COMPRESSED if color.rstrip("/").endswith("/compressed") else cdr.IMAGE
    return {"color": (color, color_type), "depth": (settings.ros2_depth_topic, cdr.IMAGE),
            "info": (settings.ros2_info_topic, cdr.CAMERA_INFO), "task": (settings.ros2_task_topic, cdr.STRING)}


def topic_keys(settings: BridgeSettings, namespace: str) -> dict[str, list[str]]:
    """One ROS 2 robot's keys the bridge reads (`in`) and writes (`out`), in the settings' key style, rmw_zenoh's
    type hash a wildcard (the robot's side hashes its own definitions): what a site router must let through
    for it (`paca certs robot ID --ros2`), and nothing more."""
    style = cdr.KeyStyle(settings.ros2_keys, settings.ros2_domain, settings.ros2_distro)
    ins = [style.key(namespace, topic, typename, subscribe=True)
           for topic, typename in input_topics(settings).values() if topic]
    outs = [style.key(namespace, f"{settings.ros2_output_prefix}/{name}", typename, subscribe=True)
            for name, typename in OUTPUTS.items()]
    return {"in": ins, "out": outs}


class Ros2Robots:
    def __init__(self, settings: BridgeSettings, bridge: Bridge) -> None:
        self.settings = settings
        self.bridge = bridge
        self.style = cdr.KeyStyle(settings.ros2_keys, settings.ros2_domain, settings.ros2_distro)
        self.distro = settings.ros2_distro
        self.robots = {rid: Ros2Robot(rid, ns) for rid, ns in settings.ros2_robot_namespaces().items()}
        self.topics = input_topics(settings)
        self.color_type = self.topics["color"][1]
        self.gid = os.urandom(16)  # rmw_zenoh's publisher id for the bridge

    def subscriptions(self) -> list[tuple[str, str, str]]:
        """(key, robot id, input) for every topic to subscribe to."""
        out = []
        for robot in self.robots.values():
            for name, (topic, typename) in self.topics.items():
                if topic:
                    out.append((self.style.key(robot.namespace, topic, typename, subscribe=True), robot.id, name))
        return out

    def start(self) -> None:
        """Configured robots are present from the start: ROS 2 topics carry no PACA liveliness token."""
        for robot_id in self.robots:
            self.bridge.on_alive(robot_id, True)

    # -- in (on the loop) -------------------------------------------------------------------------------
    def on_input(self, robot_id: str, name: str, payload: bytes) -> None:
        robot = self.robots[robot_id]
        try:
            if name == "task":
                text = cdr.decode(payload, cdr.STRING, "task", self.distro).data
                self.bridge.on_task(robot_id, cdr.task_from_text(text).SerializeToString())
            elif name == "info":
                robot.info = cdr.calibration(cdr.decode(payload, cdr.CAMERA_INFO, "camera_info", self.distro))
            elif name == "depth":
                robot.depth = payload
            else:
                robot.color = payload
                robot.first_color = robot.first_color or time.monotonic()
                self._maybe_assemble(robot)
        except InputError as exc:
            channel = "task" if name == "task" else "rgbd"
            self.bridge.refuse(robot_id, channel, InputError(f"ros2.{exc.field}", exc.message))

    def _maybe_assemble(self, robot: Ros2Robot) -> None:
        now = time.monotonic()
        if robot.assembling or now - robot.last_assembly < 1.0 / self.settings.ros2_rate_hz:
            return  # the bridge plans on the latest frame; colour arriving faster is dropped unread
        robot.assembling, robot.last_assembly = True, now
        asyncio.get_running_loop().create_task(self._assemble(robot))

    async def _assemble(self, robot: Ros2Robot) -> None:
        color, depth, info = robot.color, robot.depth, robot.info
        try:
            frame = await asyncio.to_thread(self._frame, robot, color, depth, info)
        except InputError as exc:
            self.bridge.refuse(robot.id, "rgbd", InputError(f"ros2.{exc.field}", exc.message))
            return
        finally:
            robot.assembling = False
        if frame is not None:
            self.bridge.on_frame(robot.id, frame.SerializeToString())

    def _frame(self, robot: Ros2Robot, color_cdr: bytes, depth_cdr: bytes | None,
               info: pb.CameraCalibration | None) -> pb.RGBDFrame | None:
        """One RGBDFrame of the latest colour; None while its depth has not come (a later colour will pair)."""
        s = self.settings
        msg = cdr.decode(color_cdr, self.color_type, "color", self.distro)
        color = cdr.color_image(msg, self.color_type)
        depth = None
        starting = time.monotonic() - (robot.first_color or 0.0) < PARTS_WAIT_S  # topics arrive in any order
        if s.ros2_depth_topic:
            if depth_cdr is None and starting:
                return None
            if depth_cdr is None:
                raise InputError("depth", f"has not arrived on {s.ros2_depth_topic} (set PACA_ROS2_DEPTH_TOPIC= "
                                          "for colour only)")
            depth_msg = cdr.decode(depth_cdr, cdr.IMAGE, "depth", self.distro)
            gap = (cdr.stamp_ns(depth_msg) - cdr.stamp_ns(msg)) / 1e9
            if abs(gap) > s.ros2_sync_s:
                if -1.0 < gap < 0:
                    return None  # this colour's depth is on its way
                raise InputError("depth.header.stamp", f"is {gap:+.3f} s from the colour's: not one moment "
                                                       f"(PACA_ROS2_SYNC_S is {s.ros2_sync_s:g} s)")
            depth = cdr.depth_image(depth_msg)
        if s.ros2_info_topic and info is None:
            if starting:
                return None
            raise InputError("camera_info", f"has not arrived on {s.ros2_info_topic} (set PACA_ROS2_INFO_TOPIC= "
                                            "for pixel plans)")
        robot.sequence += 1
        robot.frame_id = msg.header.frame_id
        return cdr.rgbd_frame(robot.id, robot.sequence, color, depth, info)

    # -- out ----------------------------------------------------------------------------------------------
    def outputs(self, robot_id: str, channel: str, data: bytes) -> list[tuple[str, bytes, bytes | None]]:
        """(key, CDR payload, rmw_zenoh attachment) of the ROS topics for one of the bridge's publications."""
        robot = self.robots.get(robot_id)
        if robot is None or channel not in ("plan", "status"):
            return []
        if channel == "plan":
            messages = cdr.plan_messages(pb.Plan.FromString(data), robot.frame_id, self.distro)
        else:
            messages = {"status": cdr.text_message(cdr.status_json(pb.Status.FromString(data)), self.distro)}
        out = []
        for name, payload in messages.items():
            key = self.style.key(robot.namespace, f"{self.settings.ros2_output_prefix}/{name}", OUTPUTS[name])
            attachment = None
            if self.style.style == "rmw_zenoh":
                n = robot.publish_sequence[name] = robot.publish_sequence.get(name, 0) + 1
                attachment = cdr.rmw_attachment(n, time.time_ns(), self.gid)
            out.append((key, payload, attachment))
        return out

