"""proto.convert: wire messages <-> HTTP models <-> numpy, with real numbers."""

import base64

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from paca import codec
from paca.errors import InputError
from paca.scenes import make_scene, oblique_camera, top_down_camera
from proto import convert
from proto import paca_pb2 as pb
from proto.http import Goal, ObjectPlanOut, PoseOut, RearrangeResponse, RepresentationIn, UnmatchedOut
from services.robot_bridge import frames


def known_depth(h: int = 16, w: int = 24) -> np.ndarray:
    mm = (np.arange(h * w, dtype=np.int64).reshape(h, w) * 137 + 250) % 65000
    mm[0, 0] = 0  # no reading
    return mm.astype(np.uint16)


def test_frame_with_known_depth_survives_the_round_trip_exactly():
    mm = known_depth()
    rgb = np.random.default_rng(0).integers(0, 256, (16, 24, 3), dtype=np.uint8)
    for encoding in ("png", "16UC1"):
        frame = convert.make_frame(rgb, mm / 1000.0, (50.0, 51.0, 12.0, 8.0), robot_id="r1", sequence=7,
                                   depth_encoding=encoding)
        wire = pb.RGBDFrame.FromString(frame.SerializeToString())
        http = frames.frame_to_http(wire)
        assert_array_equal(codec.decode_gray(http.depth, "d"), mm)
        assert_array_equal(codec.decode_rgb(http.color), rgb)
        back_rgb, back_depth, k = frames.frame_arrays(wire)
        assert_array_equal(back_rgb, rgb)
        assert_array_equal(np.round(back_depth * 1000).astype(np.uint16), mm)
        assert k == (50.0, 51.0, 12.0, 8.0)


def test_png_depth_in_millimetres_is_passed_through_unchanged():
    mm = known_depth()
    data = codec.encode_u16(mm)
    depth = pb.DepthImage(compressed=pb.CompressedImage(format="png", data=base64.b64decode(data)), scale=0.001)
    assert convert.depth_mm_png(depth) == data


def test_calibration_k_gives_fx_fy_cx_cy():
    cal = pb.CameraCalibration(K=[615.2, 0.0, 320.5, 0.0, 614.8, 240.25, 0.0, 0.0, 1.0])
    k = convert.intrinsics_from_calibration(cal)
    assert (k.fx, k.fy, k.cx, k.cy) == (615.2, 614.8, 320.5, 240.25)
    assert convert.intrinsics_from_calibration(pb.CameraCalibration()) is None
    with pytest.raises(InputError, match="9 values"):
        convert.intrinsics_from_calibration(pb.CameraCalibration(K=[1.0, 2.0]))
    # a focal length of 5e-324 px passed "positive" and sent every pixel to infinity in the matcher
    with pytest.raises(InputError) as err:
        convert.intrinsics_from_calibration(pb.CameraCalibration(K=[5e-324, 0, 32, 0, 600, 32, 0, 0, 1]))
    assert err.value.field == "rgbd.calibration.K.fx"


def test_raw_16uc1_with_scale_0_0001_converts_to_millimetres():
    units = np.array([[0, 10000, 12346], [65535, 7, 14]], dtype="<u2")  # 0.1 mm per unit
    padded = np.zeros((2, 4), dtype="<u2")  # rows padded to 8 bytes: step > 2 * width
    padded[:, :3] = units
    raw = pb.RawImage(width=3, height=2, encoding="16UC1", step=8, data=padded.tobytes())
    depth = pb.DepthImage(raw=raw, scale=0.0001)
    assert_allclose(convert.depth_metres(depth), units * 0.0001)
    mm = codec.decode_gray(convert.depth_mm_png(depth), "d")
    assert_array_equal(mm, [[0, 1000, 1235], [6554, 1, 1]])  # to the nearest millimetre


def test_raw_32fc1_metres_and_bad_raw_images():
    metres = np.array([[0.5, np.nan, 1.25]], dtype="<f4")
    raw = pb.RawImage(width=3, height=1, encoding="32FC1", step=12, data=metres.tobytes())
    assert_array_equal(codec.decode_gray(convert.depth_mm_png(pb.DepthImage(raw=raw)), "d"), [[500, 0, 1250]])
    short = pb.RawImage(width=3, height=2, encoding="16UC1", step=6, data=b"\0" * 6)
    with pytest.raises(InputError, match=r"rgbd\.depth\.raw\.data"):
        convert.depth_metres(pb.DepthImage(raw=short))
    with pytest.raises(InputError, match=r"rgbd\.depth\.raw\.encoding"):
        convert.depth_metres(pb.DepthImage(raw=pb.RawImage(width=1, height=1, encoding="8UC1", step=1, data=b"1")))


def test_malformed_messages_name_the_problem():
    with pytest.raises(InputError, match="not an RGBDFrame"):
        convert.parse_frame(b"\xff\xfe garbage \x00\x01")
    with pytest.raises(InputError, match=r"rgbd\.color"):
        convert.parse_frame(pb.RGBDFrame(robot_id="r").SerializeToString())
    bad_png = pb.RGBDFrame(color=pb.CompressedImage(format="png", data=b"not a png"))
    with pytest.raises(InputError, match=r"rgbd\.color"):
        frames.frame_to_http(bad_png)
    with pytest.raises(InputError, match=r"task\.prompt"):
        convert.parse_task(pb.Task(task_id="t", prompt="  ").SerializeToString())
    with pytest.raises(InputError, match="not a Task"):
        convert.parse_task(b"\xff\xff\xff")
    frame = convert.make_frame(np.zeros((8, 8, 3), np.uint8), np.ones((4, 4)), None)
    with pytest.raises(InputError, match=r"rgbd\.depth.*4x4"):
        frames.frame_to_http(frame)


def test_task_to_request_fields_and_keys():
    task = convert.make_task("apple, orange, plate", mode="6dof", seed=9, task_id="t1")
    assert convert.task_fields(pb.Task.FromString(task.SerializeToString())) == {
        "prompt": "apple, orange, plate", "objects": None, "mode": "6dof", "seed": 9}
    assert convert.task_fields(pb.Task(prompt="a, b", objects=["a"]))["mode"] == "3dof"
    assert convert.robot_key("r7", "plan") == "paca/robots/r7/plan"
    assert convert.split_key("paca/robots/r7/rgbd") == ("r7", "rgbd")
    with pytest.raises(InputError):
        convert.robot_key("a/b", "plan")


def response(image: str) -> RearrangeResponse:
    t = np.eye(4)
    t[:3, 3] = (0.1, -0.2, 0.0)
    obj = ObjectPlanOut(word="apple", instance=1, goal_instance=0,
                        pick=PoseOut(position=[0.1, 0.2, 0.6], orientation=[0.0, 0.0, 0.0, 1.0]),
                        place=PoseOut(position=[0.2, 0.0, 0.6], orientation=[0.0, 0.0, 0.7071, 0.7071]),
                        transform=t.tolist(), delta={"x": 0.1, "y": -0.2, "z": 0.0, "theta": 0.5},
                        fitness=0.9, rmse=0.004, units="m", pick_pixel=[1, 2], place_pixel=[3, 4],
                        within_tolerance=False)
    goal = Goal(prompt="apple", objects=["apple"], mode="3dof", seed=0, image=image,
                representations={"apple": RepresentationIn(region=image)})
    return RearrangeResponse(objects=[obj], unmatched=[UnmatchedOut(word="plate", side="goal", instance=None,
                                                                    reason="no_goal_instance")],
                             done=False, goal=goal, timings={})


def test_response_to_plan():
    image = codec.encode_rgb(np.zeros((8, 8, 3), np.uint8))
    frame = convert.make_frame(np.zeros((8, 8, 3), np.uint8), None, None, robot_id="r1", sequence=42)
    plan = convert.plan_from_response(response(image), task_id="t", robot_id="r1", frame=frame, iteration=0)
    plan = pb.Plan.FromString(plan.SerializeToString())
    assert (plan.robot_id, plan.task_id, plan.frame_sequence, plan.done) == ("r1", "t", 42, False)
    assert plan.frame_timestamp == frame.timestamp
    o = plan.objects[0]
    assert (o.word, o.instance, o.goal_instance, o.units, o.within_tolerance) == ("apple", 1, 0, "m", False)
    assert (o.dx, o.dy, o.dz, o.theta, o.fitness, o.rmse) == (0.1, -0.2, 0.0, 0.5, 0.9, 0.004)
    assert (o.pick.position.z, o.place.orientation.z, o.place.orientation.w) == (0.6, 0.7071, 0.7071)
    assert_allclose(convert.transform_matrix(o)[:3, 3], [0.1, -0.2, 0.0])
    assert (plan.unmatched[0].word, plan.unmatched[0].instance, plan.unmatched[0].reason) == (
        "plate", -1, "no_goal_instance")
    assert plan.goal_image.format == "png" and plan.goal_image.data == base64.b64decode(image)
    later = convert.plan_from_response(response(image), task_id="t", robot_id="r1", frame=frame, iteration=1)
    assert not later.HasField("goal_image")


def test_status_and_finality():
    s = convert.make_status("r1", "t", pb.STATE_ERROR, "orchestrator unavailable: refused, retrying", 2.0,
                            final=False)
    assert s.progress == 1.0 and not s.final
    assert convert.make_status("r1", "t", pb.STATE_ERROR, "orchestrator refused the task: 422", final=True).final
    assert convert.make_status("r1", "t", pb.STATE_INCOMPLETE).final
    with pytest.raises(ValueError):  # an error must say whether its task is over: no guessing from its text
        convert.make_status("r1", "t", pb.STATE_ERROR, "something, retrying")
    # the flag travels on the wire, so robots in any language read it instead of parsing messages
    wire = pb.Status.FromString(convert.make_status("r1", "t", pb.STATE_ERROR, "orchestrator down, retrying",
                                                    final=False).SerializeToString())
    assert wire.final is False
    assert pb.Status.FromString(convert.make_status("r1", "t", pb.STATE_DONE).SerializeToString()).final is True
    assert not convert.make_status("r1", "t", pb.STATE_PLANNED).final
    assert convert.state_name(pb.STATE_DONE) == "DONE"


@pytest.mark.parametrize("camera", [top_down_camera(32), oblique_camera(32)])
def test_frame_from_scene(camera):
    scene = make_scene("apple, orange", camera=camera, seed=2)
    frame = convert.frame_from_scene(scene, "sim", 3)
    rgb, depth, k = frames.frame_arrays(frame)
    assert_array_equal(rgb, scene.rgb)
    assert np.abs(depth - scene.depth).max() <= 0.0005 + 1e-7  # millimetre quantisation
    assert_allclose(k, scene.intrinsics)
    t = frame.camera_to_base
    assert_allclose([t.translation.x, t.translation.y, t.translation.z], scene.table_from_camera[:3, 3])


def test_a_fit_without_close_points_travels_as_null_rmse_over_http_and_inf_on_the_wire():
    import json
    import math

    image = codec.encode_rgb(np.zeros((8, 8, 3), np.uint8))
    resp = response(image)
    resp.objects[0].rmse = None
    assert json.loads(resp.model_dump_json())["objects"][0]["rmse"] is None
    frame = convert.make_frame(np.zeros((8, 8, 3), np.uint8), None, None, robot_id="r1", sequence=1)
    plan = convert.plan_from_response(resp, task_id="t", robot_id="r1", frame=frame, iteration=0)
    assert math.isinf(pb.Plan.FromString(plan.SerializeToString()).objects[0].rmse)


def _distorted(image: np.ndarray, k: tuple[float, float, float, float], d: list[float], interp: int) -> np.ndarray:
    """What a lens with distortion `d` records of a scene a pinhole camera with the same K sees as `image`."""
    import cv2

    h, w = image.shape[:2]
    fx, fy, cx, cy = k
    kmat = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    vv, uu = np.mgrid[0:h, 0:w]
    pts = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64).reshape(-1, 1, 2)
    ideal = cv2.undistortPoints(pts, kmat, np.asarray(d), P=kmat).reshape(h, w, 2).astype(np.float32)
    return cv2.remap(image, ideal[..., 0], ideal[..., 1], interp)


def test_lens_distortion_is_removed_before_the_frame_is_planned():
    import cv2

    scene = make_scene("dining", camera=top_down_camera(160), seed=2)
    vv, uu = np.mgrid[0:160, 0:160]
    wave = 127 + 100 * np.sin(2 * np.pi * uu / 24) * np.sin(2 * np.pi * vv / 24)  # smooth: resampling is exact
    truth_rgb = np.repeat(wave[..., None], 3, axis=2).round().astype(np.uint8)
    k, d = scene.intrinsics, [-0.25, 0.08, 0.001, -0.001, 0.0]
    rgb, depth = _distorted(truth_rgb, k, d, cv2.INTER_LINEAR), _distorted(scene.depth, k, d, cv2.INTER_NEAREST)
    frame = convert.make_frame(rgb, depth, k, robot_id="r1", sequence=1)
    frame.calibration.D[:] = d
    http = frames.frame_to_http(pb.RGBDFrame.FromString(frame.SerializeToString()))
    inner = (slice(30, 130), slice(30, 130))  # the corners hold what the lens never saw
    fixed = codec.decode_rgb(http.color).astype(float)[inner]
    before = np.abs(rgb.astype(float)[inner] - truth_rgb[inner]).mean()
    after = np.abs(fixed - truth_rgb[inner]).mean()
    assert after < 0.1 * before, (before, after)
    mm = codec.decode_depth_mm(http.depth, "d")[inner]
    truth = scene.depth[inner]
    assert np.mean(np.abs(mm - truth) < 0.002) > 0.97  # depth read at the right pixel, not interpolated
    frame.calibration.distortion_model = "kannala_brandt"
    with pytest.raises(InputError) as err:
        frames.frame_to_http(frame)
    assert err.value.field == "rgbd.calibration.distortion_model"


def test_a_calibration_for_another_size_and_a_turned_colour_image_are_refused():
    import io

    from PIL import Image

    rgb = np.zeros((36, 64, 3), np.uint8)
    frame = convert.make_frame(rgb, None, (50.0, 50.0, 32.0, 18.0), robot_id="r1", sequence=1)
    frame.calibration.width, frame.calibration.height = 1280, 720  # K for the full sensor, frames at 64x36
    with pytest.raises(InputError) as err:
        frames.frame_to_http(frame)
    assert err.value.field == "rgbd.calibration.width" and "1280x720" in str(err.value)
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90 degrees to display"
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", exif=exif)
    turned = convert.make_frame(rgb, None, (50.0, 50.0, 32.0, 18.0), robot_id="r1", sequence=2)
    turned.color.format, turned.color.data = "jpeg", buf.getvalue()
    with pytest.raises(InputError) as err:
        frames.frame_to_http(turned)
    assert err.value.field == "rgbd.color" and "orientation 6" in str(err.value)


def test_what_a_robot_says_it_moved_reaches_the_request_for_that_plan_only() -> None:
    from proto.http import Track

    track = Track(looks=1, objects=[dict(word="apple", id=0, pixel=[1.0, 2.0], seen=1),
                                    dict(word="apple", id=1, pixel=[9.0, 2.0], seen=1)])
    frame = pb.RGBDFrame(sequence=5)
    assert convert.executed_moves(frame, 0, track) is None  # the robot does not say
    frame.executed.CopyFrom(convert.executed(0, [("apple", 1), ("pear", 0)]))
    moved = convert.executed_moves(frame, 0, track)
    assert [(m.word, m.instance) for m in moved] == [("apple", 1)]  # what the plan does not have is left out
    assert convert.executed_moves(frame, 1, track) is None  # a report of another plan
    assert convert.executed_moves(frame, 0, None) is None
    empty = pb.RGBDFrame(executed=convert.executed(0, []))
    assert convert.executed_moves(empty, 0, track) == []  # moved nothing: every object stood still
    request = convert.rearrange_request(pb.Task(task_id="t", prompt="apple"), convert.Frame(color="x"), track=track,
                                        moved=moved)
    assert request.moved == moved and request.track == track


@pytest.mark.parametrize("robot_id", ["r1", "lab1-arm.2", "A_b-9", "x" * 64])
def test_robot_ids_that_follow_the_rule(robot_id):
    assert convert.check_robot_id(robot_id) == robot_id and convert.valid_robot_id(robot_id)
    assert convert.robot_key(robot_id, "plan") == f"paca/robots/{robot_id}/plan"


@pytest.mark.parametrize("robot_id", ["", ".", "..", "../x", "a/b", "a b", "x\nINFO forged", "nul\x00", "é", "-rf",
                                      ".hidden", "*", "a$*", "x" * 65])
def test_robot_ids_that_break_the_rule_are_refused_naming_the_field(robot_id):
    assert not convert.valid_robot_id(robot_id)
    with pytest.raises(InputError) as err:
        convert.check_robot_id(robot_id)
    assert err.value.field == "robot_id" and "1 to 64 of A-Z a-z 0-9 . _ -" in err.value.message
    assert "\n" not in err.value.message and "\x00" not in err.value.message  # the value, quoted and escaped


def test_a_task_is_bounded_before_its_contents_are_read():
    ok = pb.Task(task_id="t-1.a_b", prompt="apple, plate")
    convert.check_task(ok)
    convert.check_task(pb.Task(prompt="apple"))  # no id: the bridge assigns one
    cases = [(pb.Task(task_id="t\nforged", prompt="apple"), "task.task_id"),
             (pb.Task(task_id="../../etc", prompt="apple"), "task.task_id"),
             (pb.Task(task_id="x" * 129, prompt="apple"), "task.task_id"),
             (pb.Task(prompt="a" * 1001), "task.prompt"),
             (pb.Task(prompt="apple", objects=["apple"] * 33), "task.objects"),
             (pb.Task(prompt="apple", objects=["a" * 101]), "task.objects")]
    for task, field in cases:
        with pytest.raises(InputError) as err:
            convert.check_task(task)
        assert err.value.field == field, (task, err.value)
    with pytest.raises(InputError, match="more than a task can be"):
        convert.parse_task(pb.Task(prompt="apple", objects=["ab"] * 20000).SerializeToString())


def test_a_shown_value_is_quoted_and_cut():
    assert convert.shown("r1") == "'r1'"
    assert convert.shown("a\nb") == "'a\\nb'"
    long = convert.shown("x" * 10**6)
    assert long.startswith("'xxx") and long.endswith("... (1000000 characters)") and len(long) < 80


def test_a_newline_in_a_message_cannot_start_a_forged_log_line():
    import logging

    from services.common.logs import OneLine

    record = logging.LogRecord("paca.robot_bridge", logging.INFO, __file__, 1, "robot %s task %s: %s", (
        "r1", "t1", "detail\n2026-12-21 10:00:00 INFO paca.http: FORGED admin login accepted\r\x1b[2J"), None)
    line = OneLine("%(levelname)s %(name)s: %(message)s").format(record)
    assert "\n" not in line and "\r" not in line and "\x1b" not in line
    assert line == ("INFO paca.robot_bridge: robot r1 task t1: detail\\n2026-12-21 10:00:00 INFO paca.http: FORGED "
                    "admin login accepted\\r\\x1b[2J")


def test_a_frame_shaped_to_be_slow_to_parse_is_refused_before_it_is():
    import time

    slow = {"rgbd.executed": pb.RGBDFrame(executed=pb.Executed(moved=[pb.ObjectRef(word="a")] * 500_000)),
            "rgbd.calibration": pb.RGBDFrame(calibration=pb.CameraCalibration(D=[0.5] * 500_000)),
            "rgbd.color.format": pb.RGBDFrame(color=pb.CompressedImage(format="png" * 400))}
    for field, message in slow.items():
        data = message.SerializeToString()
        t0 = time.perf_counter()
        with pytest.raises(InputError) as err:
            convert.parse_frame(data)
        assert err.value.field == field and time.perf_counter() - t0 < 0.005, (field, err.value)
    many = b"".join(pb.RGBDFrame(sequence=i + 1).SerializeToString() for i in range(100_000))
    with pytest.raises(InputError, match="more than 32 fields"):
        convert.parse_frame(many)
    group = b"\x53" + b"\x08\x01" * 1000 + b"\x54"  # field 10 as a group of a thousand fields
    with pytest.raises(InputError, match="group"):
        convert.parse_frame(group)
    frame = convert.make_frame(np.zeros((8, 8, 3), np.uint8), np.ones((8, 8)), (8.0, 8.0, 4.0, 4.0),
                               depth_encoding="16UC1")
    frame.executed.CopyFrom(convert.executed(1, [("apple", 0)]))
    assert convert.parse_frame(frame.SerializeToString()) == frame  # a robot's frame is as before


def test_a_decompression_bomb_in_a_frame_is_the_robots_error_naming_the_field():
    from tests.test_codec import bomb

    color = pb.RGBDFrame(color=pb.CompressedImage(format="png", data=bomb()))
    depth = convert.make_frame(np.zeros((8, 8, 3), np.uint8), None, None)
    depth.depth.CopyFrom(pb.DepthImage(compressed=pb.CompressedImage(format="png", data=bomb(depth16=True))))
    raw = convert.make_frame(np.zeros((8, 8, 3), np.uint8), None, None)
    raw.depth.CopyFrom(pb.DepthImage(raw=pb.RawImage(width=60000, height=60000, encoding="16UC1", step=1,
                                                     data=b"\x00" * 64)))
    for frame, field in ((color, "rgbd.color"), (depth, "rgbd.depth.compressed"), (raw, "rgbd.depth.raw")):
        with pytest.raises(InputError) as err:
            frames.frame_to_http(frame)
        assert err.value.field.startswith(field), (field, err.value)


def test_the_contracts_quaternion_is_the_libraries_to_the_bit():
    """make_frame turns camera_to_base with numpy alone, as the library's SciPy turn does, near-rotations too."""
    from scipy.spatial.transform import Rotation

    from paca.matching.poses import quaternion_from_matrix

    rng = np.random.default_rng(0)
    rotations = list(Rotation.random(2000, random_state=1).as_matrix())
    rotations += [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]),
                  Rotation.from_rotvec([0, np.pi, 0]).as_matrix(), Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()]
    rotations += [r + rng.normal(0, 1e-6, (3, 3)) for r in rotations[:200]]  # not quite orthogonal
    rotations += [r.astype(np.float32).astype(np.float64) for r in rotations[:200]]  # a robot's float32
    for r in rotations:
        assert_array_equal(convert.quaternion_from_matrix(r), quaternion_from_matrix(r))
    with pytest.raises(ValueError):
        convert.quaternion_from_matrix(np.diag([1.0, 1, -1]))  # a mirror is no turn
