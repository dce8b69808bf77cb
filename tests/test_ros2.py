"""ROS 2 robots with no PACA code on them: a robot's topics as zenoh-bridge-ros2dds (or rmw_zenoh) puts them on
zenoh, CDR bytes from rosbags, through the real bridge, router, orchestrator and services (tiny model).

The conversions are checked on their own first (no stack), then whole tasks: the ROS robot's poses, decoded
back with rosbags, must equal the plan the protobuf path gives for the same frame.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from contextlib import contextmanager

import httpx
import numpy as np
import pytest
import zenoh

from paca.errors import InputError
from paca.scenes.world import world_scene
from proto import convert
from proto import paca_pb2 as pb
from proto.http import RearrangeResponse
from proto.session import zenoh_config
from services.robot_bridge import cdr as ros2
from services.robot_bridge import frames
from services.robot_bridge.ros2 import OUTPUTS, Ros2Robots
from services.robot_bridge.settings import BridgeSettings
from tests.conftest import free_port
from tests.test_bridge import PROMPT, SIZE, STEPS, Router, bridge, orchestrator, router, wait_for  # noqa: F401

pytestmark = pytest.mark.timeout(240)
COLOR, DEPTH, INFO = ("/camera/camera/color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw",
                      "/camera/camera/color/camera_info")
TS = ros2.typestore("jazzy")
T = TS.types


def header(ns: int, frame_id: str = "camera_color_optical_frame"):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id=frame_id)


def image(pixels: np.ndarray, encoding: str, ns: int, *, pad: int = 0, bigendian: bool = False):
    h, w = pixels.shape[:2]
    raw = pixels.astype(pixels.dtype.newbyteorder(">" if bigendian else "<")).reshape(h, -1).view(np.uint8)
    rows = np.concatenate([raw, np.zeros((h, pad), np.uint8)], axis=1)
    return T[ros2.IMAGE](header=header(ns), height=h, width=w, encoding=encoding, is_bigendian=int(bigendian),
                         step=rows.shape[1], data=rows.reshape(-1))


def camera_info(w: int, h: int, k: tuple[float, float, float, float], ns: int):
    fx, fy, cx, cy = k
    return T[ros2.CAMERA_INFO](
        header=header(ns), height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5),
        k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]), r=np.eye(3).reshape(-1),
        p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0]), binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def cdr(msg) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__, little_endian=True))


# -- conversions -------------------------------------------------------------------------------------------
def test_images_depth_and_camera_info_become_the_frame_they_describe():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (6, 5, 3), dtype=np.uint8)
    mm = rng.integers(300, 2000, (6, 5)).astype(np.uint16)
    k = (50.0, 51.0, 2.5, 3.0)
    frame = ros2.rgbd_frame("r1", 7, ros2.color_image(image(rgb[..., ::-1], "bgr8", 5 * 10**9, pad=3), ros2.IMAGE),
                            ros2.depth_image(image(mm, "16UC1", 5 * 10**9, pad=2, bigendian=True)),
                            ros2.calibration(camera_info(5, 6, k, 5 * 10**9)))
    got_rgb, got_depth, got_k = frames.frame_arrays(frame)
    assert np.array_equal(got_rgb, rgb)  # bgr8 turned, row padding dropped
    assert np.allclose(got_depth, mm / 1000.0, atol=1e-9)  # big-endian millimetres read as such
    assert got_k == k and frame.sequence == 7 and frame.timestamp.ToNanoseconds() == 5 * 10**9
    metres = ros2.depth_image(image((mm / 1000.0).astype(np.float32), "32FC1", 0))
    assert np.allclose(convert.depth_metres(metres), mm / 1000.0, atol=1e-6)


@pytest.mark.parametrize("kind", ["png", "jpeg"])
def test_a_compressed_colour_is_passed_on_as_it_came(kind):
    import cv2

    rgb = np.zeros((16, 32, 3), np.uint8)
    rgb[:, :16] = (200, 30, 30)
    _, data = cv2.imencode(f".{kind}", rgb[..., ::-1])
    msg = T[ros2.COMPRESSED](header=header(10**9), format=f"rgb8; {kind} compressed bgr8",
                             data=np.frombuffer(data.tobytes(), np.uint8))
    color = ros2.color_image(ros2.decode(cdr(msg), ros2.COMPRESSED, "color"), ros2.COMPRESSED)
    assert color.format == kind and color.data == data.tobytes()
    got, _, _ = frames.frame_arrays(ros2.rgbd_frame("r1", 1, color, None, None))
    error = np.abs(got.astype(int) - rgb)
    assert error.max() == 0 if kind == "png" else error.mean() < 3  # the JPEG decoded, not reinterpreted
    settings = BridgeSettings(ros2_robots="r1", ros2_color_topic="/camera/camera/color/image_raw/compressed")
    assert Ros2Robots(settings, bridge=None).color_type == ros2.COMPRESSED
    with pytest.raises(InputError, match="neither JPEG nor PNG"):
        ros2.color_image(T[ros2.COMPRESSED](header=header(0), format="bmp", data=np.zeros(8, np.uint8)),
                         ros2.COMPRESSED)


@pytest.mark.parametrize(("msg", "field"), [
    (image(np.zeros((4, 4, 2), np.uint8), "yuv422", 0), "color.encoding"),
    (T[ros2.IMAGE](header=header(0), height=4, width=4, encoding="rgb8", is_bigendian=0, step=12,
                   data=np.zeros(20, np.uint8)), "color.data"),
    (T[ros2.IMAGE](header=header(0), height=4, width=4, encoding="rgb8", is_bigendian=0, step=8,
                   data=np.zeros(48, np.uint8)), "color.step"),
    (T[ros2.IMAGE](header=header(0), height=60000, width=60000, encoding="rgb8", is_bigendian=0, step=180000,
                   data=np.zeros(48, np.uint8)), "color"),  # its pixels are counted before its bytes
])
def test_an_image_that_is_not_what_it_says_is_refused_by_field(msg, field):
    with pytest.raises(InputError) as err:
        ros2.color_image(msg, ros2.IMAGE)
    assert err.value.field == field


def test_tasks_are_a_prompt_or_a_json_task_and_bad_ones_name_the_field():
    assert ros2.task_from_text("apple, plate").prompt == "apple, plate"
    task = ros2.task_from_text('{"prompt": "apple, pen", "mode": "6dof", "seed": 3, "task_id": "t1"}')
    assert (task.task_id, task.mode, task.seed) == ("t1", pb.MODE_6DOF, 3)
    for text, field in [("", "task.prompt"), ('{"prompt": "a", "mode": "9dof"}', "task.mode"),
                        ('{"prompt": "a", "speed": 2}', "task.speed"), ('{"prompt": 3}', "task.prompt"),
                        ("{oops", "task"), ('{"prompt": "a", "seed": -1}', "task.seed")]:
        with pytest.raises(InputError) as err:
            ros2.task_from_text(text)
        assert err.value.field == field, text
    with pytest.raises(InputError) as err:
        ros2.decode(b"\x07garbage", ros2.STRING, "task")
    assert err.value.field == "task"


def test_keys_follow_the_ros2dds_bridge_and_rmw_zenoh():
    assert ros2.KeyStyle().key("robot1", COLOR, ros2.IMAGE) == "robot1/camera/camera/color/image_raw"
    assert ros2.KeyStyle().key("", "/paca/task", ros2.STRING) == "paca/task"
    rmw = ros2.KeyStyle("rmw_zenoh", domain=3)
    assert rmw.key("robot1", "/paca/task", ros2.STRING) == (
        "3/robot1/paca/task/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")  # rmw_zenoh's design.md
    assert rmw.key("robot1", COLOR, ros2.IMAGE, subscribe=True).endswith("/sensor_msgs::msg::dds_::Image_/*")
    att = ros2.rmw_attachment(5, 123, bytes(range(16)))
    assert len(att) == 33 and struct.unpack_from("<qqB", att) == (5, 123, 16) and att[17:] == bytes(range(16))


def test_ros2_robots_setting_names_ids_and_namespaces():
    s = BridgeSettings(ros2_robots="arm1, arm2=/lab/arm2, solo=")
    assert s.ros2_robot_namespaces() == {"arm1": "arm1", "arm2": "lab/arm2", "solo": ""}
    with pytest.raises(ValueError, match="PACA_ROS2_ROBOTS"):
        BridgeSettings(ros2_robots="a/b")


# -- whole tasks -------------------------------------------------------------------------------------------
class Ros2Robot:
    """What zenoh-bridge-ros2dds puts on zenoh for a RealSense robot: CDR on topic keys, nothing else."""

    def __init__(self, endpoint: str, namespace: str, style: ros2.KeyStyle, scene, task: str, rate_hz: float = 4,
                 identity=None):
        self.session = zenoh.open(zenoh_config("client", [endpoint], identity=identity))
        self.ns, self.style, self.scene, self.task, self.rate = namespace, style, scene, task, rate_hz
        self.received: dict[str, list[tuple[bytes, bytes | None]]] = {}
        self.color_override = None  # a function of the stamp giving the colour's CDR instead of the scene's
        self._stop = threading.Event()
        self.subs = [self.session.declare_subscriber(style.key(namespace, f"/paca/{name}", typename),
                                                     self._record(name)) for name, typename in OUTPUTS.items()]
        self.thread = threading.Thread(target=self._stream, daemon=True)

    def _record(self, name):
        def callback(sample):
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            self.received.setdefault(name, []).append((sample.payload.to_bytes(), att))
        return callback

    def put(self, topic: str, typename: str, payload: bytes) -> None:
        self.session.put(self.style.key(self.ns, topic, typename), payload)

    def _stream(self) -> None:
        h, w = self.scene.rgb.shape[:2]
        mm = np.round(self.scene.depth * 1000).astype(np.uint16)
        sent_task = 0.0
        while not self._stop.is_set():
            ns = time.time_ns()
            self.put(INFO, ros2.CAMERA_INFO, cdr(camera_info(w, h, self.scene.intrinsics, ns)))
            self.put(DEPTH, ros2.IMAGE, cdr(image(mm, "16UC1", ns)))
            self.put(COLOR, ros2.IMAGE, (self.color_override or self.color)(ns))
            if not self.statuses() and time.monotonic() - sent_task > 1.0:  # zenoh keeps nothing: resend
                self.put("/paca/task", ros2.STRING, cdr(T[ros2.STRING](data=self.task)))
                sent_task = time.monotonic()
            time.sleep(1 / self.rate)

    def color(self, ns: int) -> bytes:
        return cdr(image(self.scene.rgb, "rgb8", ns))

    def statuses(self) -> list[dict]:
        return [json.loads(ros2.decode(p, ros2.STRING, "status").data) for p, _ in self.received.get("status", [])]

    def decoded(self, name: str, typename: str) -> list:
        return [ros2.decode(p, typename, name) for p, _ in self.received.get(name, [])]

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self.thread.join(5)
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def scene_frame(scene) -> pb.RGBDFrame:
    return convert.make_frame(scene.rgb, scene.depth, scene.intrinsics, depth_encoding="16UC1")


@contextmanager
def ros2_bridge(orchestrator, router, style: str, **overrides):  # noqa: F811
    with bridge(orchestrator, router, ros2_robots="rosbot", ros2_keys=style, ros2_domain=7, max_iterations=1,
                **overrides) as url:
        yield url


@pytest.mark.parametrize("style", ["ros2dds", "rmw_zenoh"])
def test_a_ros2_robot_is_served_by_configuration_alone(orchestrator, router, style):  # noqa: F811
    scene = world_scene(PROMPT, "3dof", 6, SIZE)  # a table the tiny model plans three moves on
    task = json.dumps({"prompt": PROMPT, "seed": 6, "task_id": f"ros-{style}"})
    keys = ros2.KeyStyle(style, domain=7)
    with ros2_bridge(orchestrator, router, style), Ros2Robot(router.endpoint, "rosbot", keys, scene, task) as bot:
        wait_for(lambda: any(s["final"] for s in bot.statuses()), 200, "the ROS robot's final status")
        time.sleep(0.3)
    states = [s["state"] for s in bot.statuses()]
    messages = [s["message"] for s in bot.statuses()]
    assert states[-1] == "INCOMPLETE" and "ERROR" not in states, messages  # tiny model: planned, never done
    assert {s["task_id"] for s in bot.statuses()} == {f"ros-{style}"}
    plans = [json.loads(m.data) for m in bot.decoded("plan", ros2.STRING)]
    picks, places = bot.decoded("picks", ros2.POSE_ARRAY), bot.decoded("places", ros2.POSE_ARRAY)
    assert [p.get("iteration", 0) for p in plans] == [0, 1] and len(picks) == len(places) == 2
    for arr in picks + places:  # stamped with the frame they answer, in the camera's frame
        assert arr.header.frame_id == "camera_color_optical_frame" and arr.header.stamp.sec > 0
    if style == "rmw_zenoh":  # rmw_zenoh subscribers drop samples without their attachment
        atts = [att for _, att in bot.received["picks"]]
        assert all(a is not None and len(a) == 33 for a in atts)
        assert [struct.unpack_from("<q", a)[0] for a in atts] == [1, 2]

    # The protobuf path, for the same frame, prompt, seed and steps, gives the same poses.
    body = convert.rearrange_request(ros2.task_from_text(task), frames.frame_to_http(scene_frame(scene)),
                                     steps=STEPS, goal_attempts=BridgeSettings().goal_attempts)
    r = httpx.post(orchestrator.url + "/v1/rearrange", content=body.model_dump_json(exclude_none=True),
                   headers={"content-type": "application/json"}, timeout=120)
    assert r.status_code == 200, r.text
    expected = [o for o in RearrangeResponse.model_validate_json(r.content).objects if not o.within_tolerance]
    assert expected and all(o.units == "m" for o in expected)
    assert [(m["word"], m["instance"]) for m in plans[0]["moves"]] == [(o.word, o.instance) for o in expected]
    for pose, o in zip(picks[0].poses, expected, strict=True):
        assert np.allclose([pose.position.x, pose.position.y, pose.position.z], o.pick.position, atol=1e-9)
        assert np.allclose([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w],
                           o.pick.orientation, atol=1e-9)
    for pose, o in zip(places[0].poses, expected, strict=True):
        assert np.allclose([pose.position.x, pose.position.y, pose.position.z], o.place.position, atol=1e-9)
    markers = bot.decoded("markers", ros2.MARKER_ARRAY)[0].markers
    assert markers[0].action == ros2.DELETEALL and len(markers) == len(expected) + 1
    for m, o in zip(markers[1:], expected, strict=True):  # an arrow from pick to place for RViz
        assert m.type == ros2.ARROW and m.text == f"{o.word}#{o.instance}"
        assert np.allclose([m.points[0].x, m.points[0].y, m.points[0].z], o.pick.position, atol=1e-9)
        assert np.allclose([m.points[1].x, m.points[1].y, m.points[1].z], o.place.position, atol=1e-9)


def test_a_ros2_robots_bad_messages_get_errors_naming_the_field(orchestrator, router):  # noqa: F811
    scene = world_scene(PROMPT, "3dof", 1, SIZE)
    keys = ros2.KeyStyle()
    with ros2_bridge(orchestrator, router, "ros2dds"), Ros2Robot(router.endpoint, "rosbot", keys, scene,
                                                                 '{"prompt": "apple", "mode": "9dof"}') as bot:
        wait_for(lambda: any("ros2.task.mode" in s["message"] for s in bot.statuses()), 30, "the task's refusal")
        bot.color_override = lambda ns: cdr(image(np.zeros((SIZE, SIZE, 2), np.uint8), "yuv422", ns))
        wait_for(lambda: any("ros2.color.encoding" in s["message"] for s in bot.statuses()), 30, "the frame's")
        bot.color_override = lambda ns: bot.color(ns - 3 * 10**9)  # a colour 3 s older than its depth
        wait_for(lambda: any("ros2.depth.header.stamp" in s["message"] for s in bot.statuses()), 30, "stamps'")
        bot.color_override = lambda ns: b"\x00\x01\x00\x00garbage"
        wait_for(lambda: any("ros2.color: is not a CDR" in s["message"] for s in bot.statuses()), 30, "garbage's")
    errors = [s for s in bot.statuses() if s["state"] == "ERROR"]
    assert errors and all(s["robot_id"] == "rosbot" for s in errors)
    task_error = next(s for s in errors if "ros2.task.mode" in s["message"])
    assert task_error["final"] is True


@pytest.mark.parametrize("style", ["ros2dds", "rmw_zenoh"])
def test_a_ros2_robot_enrolled_by_paca_certs_is_served_over_the_sites_mutual_tls(orchestrator, tmp_path, capsys,  # noqa: F811
                                                                                 style):
    """A secured site serves a ROS 2 robot by configuration alone: `paca certs robot --ros2` gives it the rules of
    exactly its topics, the router checks them over mutual TLS, and its task runs to its end."""
    from apps.cli import main
    from services.zenoh_site.router import open_router

    site = tmp_path / "site"
    assert main(["certs", "--site", str(site), "init", "--robot", "r1"]) == 0
    capsys.readouterr()
    assert main(["certs", "--site", str(site), "robot", "arm1", "--ros2", "--keys", style, "--domain", "7"]) == 0
    out = capsys.readouterr().out
    assert f"PACA_ROS2_ROBOTS=arm1=arm1 PACA_ROS2_KEYS={style}" in out, out
    port = free_port()
    router_session = open_router([f"tls/127.0.0.1:{port}"], site)
    site_router = Router()
    site_router.endpoint = f"tls/localhost:{port}"
    scene = world_scene(PROMPT, "3dof", 6, SIZE)
    task = json.dumps({"prompt": PROMPT, "seed": 6, "task_id": f"site-{style}"})
    try:
        with (bridge(orchestrator, site_router, zenoh_identity=site / "bridge", ros2_robots="arm1", ros2_keys=style,
                     ros2_domain=7, max_iterations=1),
              Ros2Robot(site_router.endpoint, "arm1", ros2.KeyStyle(style, domain=7), scene, task,
                        identity=site / "robots" / "arm1") as bot):
            wait_for(lambda: any(s["final"] for s in bot.statuses()), 200, "the ROS robot's final status")
    finally:
        router_session.close()
    states = [s["state"] for s in bot.statuses()]
    assert states[-1] == "INCOMPLETE" and "ERROR" not in states, [s["message"] for s in bot.statuses()]
    assert len(bot.decoded("picks", ros2.POSE_ARRAY)) == 2 and len(bot.decoded("plan", ros2.STRING)) == 2
