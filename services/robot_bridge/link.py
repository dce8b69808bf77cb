"""The zenoh side of the bridge: one session, three subscribers, puts; messages handed to `Bridge` on its loop.

Zenoh calls back on its own threads. Each callback only stores the payload as the latest of its
(robot, channel) and wakes the loop once, so a robot sending faster than the bridge reads never grows a
queue: what was replaced unread is counted as stale. A client session needs its router to open; until it
is reachable the session is retried with backoff, and once open zenoh itself reconnects after a router
restart (its `connect/retry` settings below), which `watch` notices to tell the bridge the link is back.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Callable

import zenoh

from proto import convert
from proto.session import zenoh_config
from services.robot_bridge import cdr
from services.robot_bridge.bridge import UNREAD, Bridge
from services.robot_bridge.ros2 import Ros2Robots
from services.robot_bridge.settings import BridgeSettings

log = logging.getLogger("paca.robot_bridge.zenoh")
# Channels whose messages are small whatever the robot: their own caps, below PACA_MAX_PAYLOAD_BYTES.
CAPS = {"task": (convert.MAX_TASK_BYTES, "a task's largest size"),
        "ros2:task": (cdr.MAX_TEXT_BYTES, "a ROS 2 task's largest size"),
        "ros2:info": (cdr.MAX_INFO_BYTES, "a CameraInfo's largest size")}


def open_session(config: zenoh.Config) -> zenoh.Session:
    return zenoh.open(config)


def is_connected(session: zenoh.Session) -> bool:
    """Whether the session reaches anyone (a router in client mode; a router or a peer in peer mode)."""
    info = session.info
    return bool(info.routers_zid() or info.peers_zid())


class ZenohLink:
    def __init__(self, settings: BridgeSettings, bridge: Bridge) -> None:
        self.settings = settings
        self.bridge = bridge
        self.session: zenoh.Session | None = None
        self.connected = False
        self.error = "zenoh session not opened yet"
        self._entities: list = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self._latest: dict[tuple[str, str], bytes] = {}
        self._runner: asyncio.Task | None = None
        self.closing = False
        self.ros2 = Ros2Robots(settings, bridge) if settings.ros2_robot_namespaces() else None

    @property
    def is_open(self) -> bool:
        return self.session is not None and not self.session.is_closed()

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.bridge.publish = self.publish
        self._runner = asyncio.create_task(self._run(), name="paca-bridge-zenoh")

    async def stop(self) -> None:
        self.closing = True
        if self._runner is not None:
            self._runner.cancel()
            await asyncio.gather(self._runner, return_exceptions=True)
        session, self.session = self.session, None
        if session is not None:
            for entity in self._entities:
                entity.undeclare()
            self._entities.clear()
            await asyncio.to_thread(session.close)

    # -- session ---------------------------------------------------------------------------------------
    async def _run(self) -> None:
        s = self.settings
        # zenoh drops a message over twice the limit silently, before reassembly; one between the two is read
        # only for its size, so the robot hears why (on_oversize).
        config_args = (s.zenoh_mode, s.connect_endpoints(), s.listen_endpoints(), s.zenoh_retry_ms, s.zenoh_identity,
                       2 * s.max_payload_bytes)
        delay = s.zenoh_retry_ms / 1000
        while self.session is None:
            try:
                session = await asyncio.to_thread(open_session, zenoh_config(*config_args))
            except zenoh.ZError as exc:
                self.error = f"zenoh {s.zenoh_mode} cannot open ({s.zenoh_connect}): {exc}"
                log.warning("%s; retrying in %.1f s", self.error, delay)
                await asyncio.sleep(delay)
                delay = min(delay * 2, 4 * s.zenoh_retry_ms / 1000)
                continue
            self._declare(session)
            self.session = session
            if self.ros2 is not None:
                self.ros2.start()
            self.error = "zenoh session open, checking its link"
            log.info("zenoh %s session open (%s)", s.zenoh_mode, s.zenoh_connect)
        await self._watch()

    def _declare(self, session: zenoh.Session) -> None:
        self._entities = [
            session.declare_subscriber(self._key("rgbd"), self._on_sample("rgbd")),
            session.declare_subscriber(self._key("task"), self._on_sample("task")),
            session.liveliness().declare_subscriber(self._key("alive"), self._on_alive, history=True),
        ]
        for key, robot_id, name in self.ros2.subscriptions() if self.ros2 is not None else []:
            self._entities.append(session.declare_subscriber(key, self._on_sample(f"ros2:{name}", robot_id)))

    def _key(self, channel: str) -> str:
        return convert.all_robots_key(channel, self.settings.robots)

    async def _watch(self) -> None:
        """Follow the link's state: the bridge waits before cancelling work while it cannot see robots."""
        while True:
            session = self.session
            up = session is not None and not session.is_closed() and is_connected(session)
            if up != self.connected:
                self.connected = up
                self.error = "zenoh session open" if up else "zenoh session open, no router or peer reachable"
                log.info("zenoh link %s", "up" if up else "down")
                self.bridge.on_link(up)
            await asyncio.sleep(0.2)

    # -- zenoh threads -> loop -------------------------------------------------------------------------
    def _call(self, fn: Callable, *args) -> None:
        loop = self._loop
        if loop is None or self.closing:
            return
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(fn, *args)

    def _on_sample(self, channel: str, ros2_robot: str | None = None) -> Callable[[zenoh.Sample], None]:
        """`channel` rgbd or task of any robot (the id is in the key), or `ros2:{input}` of one ROS 2 robot.

        Everything a message is judged on before it is copied is read here, on zenoh's thread: the id in its
        key and its size against its channel's cap (a task or a CameraInfo is kilobytes; only images are
        large). What fails is dropped unread, so no message costs the bridge's loop more than its cap's parse.
        """
        counted_as = "task" if channel in ("task", "ros2:task") else "rgbd"
        counts_stale = channel in ("rgbd", "task", "ros2:color", "ros2:task")
        limit, name = self.settings.max_payload_bytes, "PACA_MAX_PAYLOAD_BYTES"
        if channel in CAPS:
            limit, name = CAPS[channel]

        def callback(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            key = str(sample.key_expr)
            robot_id = ros2_robot or (key.split("/")[2] if key.count("/") == 3 else key)
            if ros2_robot is None and not convert.valid_robot_id(robot_id):
                self._call(self.bridge.on_invalid_id, robot_id[:256], counted_as)
                return
            size = len(sample.payload)
            if size > limit:  # not copied, not kept: only counted and answered
                self._call(self.bridge.on_oversize, robot_id, counted_as, size, limit, name)
                return
            # A frame of a robot the bridge does not track is not read (Bridge.on_frame answers it unparsed): the
            # copy of 60 MB alone is tens of milliseconds. Read from zenoh's thread, the table may be a moment
            # behind the loop: a robot whose token has just come loses at most that frame.
            tracked = ros2_robot is not None or channel != "rgbd" or robot_id in self.bridge.robots
            payload = sample.payload.to_bytes() if tracked else UNREAD
            with self._lock:
                replaced = (robot_id, channel) in self._latest
                self._latest[(robot_id, channel)] = payload
            if replaced:
                if counts_stale:
                    self._call(self.bridge.on_stale, robot_id, counted_as)
            else:
                self._call(self._deliver, robot_id, channel)

        return callback

    def _deliver(self, robot_id: str, channel: str) -> None:
        with self._lock:
            payload = self._latest.pop((robot_id, channel), None)
        if payload is None:
            return
        if channel == "rgbd":
            self.bridge.on_frame(robot_id, payload)
        elif channel == "task":
            self.bridge.on_task(robot_id, payload)
        elif self.ros2 is not None:
            self.ros2.on_input(robot_id, channel.removeprefix("ros2:"), payload)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) == 4 and not convert.valid_robot_id(parts[2]):
            self._call(self.bridge.on_invalid_id, parts[2][:256], "alive")
        elif len(parts) == 4:
            self._call(self.bridge.on_alive, parts[2], sample.kind == zenoh.SampleKind.PUT)

    # -- loop -> zenoh ---------------------------------------------------------------------------------
    def publish(self, key: str, data: bytes) -> None:
        session = self.session
        if session is None or session.is_closed():
            log.warning("zenoh session not open: %s dropped", key)
            return
        session.put(key, data)
        if self.ros2 is not None:  # a ROS 2 robot also hears it on its own topics
            robot_id, channel = convert.split_key(key)
            for ros_key, payload, attachment in self.ros2.outputs(robot_id, channel, data):
                session.put(ros_key, payload, attachment=attachment)
