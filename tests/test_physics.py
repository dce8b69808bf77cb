"""The physics robot: the toy world's tables in pybullet, an xArm 6 with suction or its gripper, a wrist camera.

Plans here are written from the engine's ground truth (the pick at an object's top centre, a known planar
move), so what is tested is the arm and the world: what it picks, where it puts it, what the camera sees.
The robot on the wire, through the real stack, is at the end.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from apps.sim.physics.camera import WristCamera
from apps.sim.physics.robot import PhysicsBody
from apps.sim.physics.world import PhysicsWorld
from paca.scenes.world import iou, world_camera, world_scene
from proto import paca_pb2 as pb


def _pose(t: np.ndarray) -> pb.Pose:
    q = Rotation.from_matrix(t[:3, :3]).as_quat()
    return pb.Pose(position=pb.Vector3(x=t[0, 3], y=t[1, 3], z=t[2, 3]),
                   orientation=pb.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def entry(body: PhysicsBody, index: int, dx: float, dy: float, dtheta: float,
          at: tuple[float, float, float] | None = None, to: tuple[float, float, float] | None = None) -> pb.ObjectPlan:
    """A metric plan entry for object `index`: pick at its top centre (or `at`, table frame), then turn it by
    `dtheta` about its origin and shift it by (dx, dy), or put the pick point at `to`; camera frame, as PACA's."""
    cam = body.camera()
    s, obj = body.world.state(index), body.world.objects[index]
    pick = np.eye(4)
    pick[:3, :3] = (Rotation.from_euler("z", s.theta) * Rotation.from_euler("x", 180, degrees=True)).as_matrix()
    pick[:3, 3] = at if at is not None else (s.x, s.y, obj.top)
    move = np.eye(4)
    move[:3, :3] = Rotation.from_euler("z", dtheta).as_matrix()
    centre = np.array([s.x, s.y, 0.0])
    move[:3, 3] = centre + np.array([dx, dy, 0.0]) - move[:3, :3] @ centre
    if to is not None:
        move[:3, 3] += np.asarray(to) - (move @ pick)[:3, 3]
    cf = cam.camera_from_table
    return pb.ObjectPlan(word=obj.word, instance=obj.instance, pick=_pose(cf @ pick), place=_pose(cf @ move @ pick),
                         transform=(cf @ move @ cam.table_from_camera).flatten().tolist(), units="m", dx=dx, dy=dy,
                         theta=dtheta)


def plan_of(body: PhysicsBody, *entries: pb.ObjectPlan) -> pb.Plan:
    plan = pb.Plan(objects=list(entries))
    origin = body.camera().camera_from_table[:3, 3]  # the table frame's origin, in the camera frame
    plan.table.position.x, plan.table.position.y, plan.table.position.z = origin
    plan.table.orientation.w = 1.0
    return plan


@pytest.fixture
def said():
    lines: list[str] = []
    yield lines.append
    print("\n".join(lines))


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_the_engine_sees_the_toy_worlds_table_as_its_ray_caster_does(mode):
    scene = world_scene(["apple", "fork", "plate"], mode, 3)
    with PhysicsWorld.from_scene(scene) as world:
        frame = world.render(scene.camera)
        assert np.abs(frame.rgb.astype(int) - scene.rgb.astype(int)).mean() < 1.0  # levels per channel
        both = (frame.depth > 0) & (scene.depth_clean > 0)
        assert both.mean() > 0.5
        assert np.median(np.abs(frame.depth - scene.depth_clean)[both]) < 1e-3
        for k, obj in enumerate(scene.objects):
            assert iou(frame.body_ids == world.bodies[k], scene.ids == k) > 0.98, obj.word  # to the pixel
        for obj, state in zip(scene.objects, world.states(), strict=True):  # the seed's layout, at rest
            assert math.hypot(state.x - obj.x, state.y - obj.y) < 1e-3 and state.upright and state.on_table


def test_suction_takes_what_is_under_the_cup_and_moves_it_as_the_plan_says(said):
    body = PhysicsBody(world_scene(["mug", "apple", "plate"], "3dof", 1), "3dof", "suction")
    try:
        before = body.world.states()
        moved = body.execute(plan_of(body, entry(body, 1, -0.05, 0.04, 0.8)), said)
        after = body.world.states()
        assert moved == [("apple", 0)]
        apple = after[1]
        assert math.hypot(apple.x - before[1].x + 0.05, apple.y - before[1].y - 0.04) < 0.005
        assert abs(math.remainder(apple.theta - before[1].theta - 0.8, 2 * math.pi)) < math.radians(2)
        assert apple.upright and apple.on_table and apple.resting_on is None
        for i in (0, 2):  # nothing else moved
            assert math.hypot(after[i].x - before[i].x, after[i].y - before[i].y) < 0.003
        assert body.counts.took_wrong == 0 and body.counts.took_nothing == 0 and body.counts.dropped == 0
        assert max(body.looks or [0.0]) < 1e-3  # it went back to the observation pose
        body.observe(1)
        assert body.looks[-1] < 1e-3

        mug = body.world.state(0)  # an entry for the apple whose pick lies on the mug: the cup takes the mug
        wrong = entry(body, 1, 0.03, 0.0, 0.0, at=(mug.x, mug.y, body.world.objects[0].top))
        assert body.execute(plan_of(body, wrong), said) == [("apple", 0)]
        assert body.counts.took_wrong == 1
        assert math.hypot(body.world.state(0).x - mug.x - 0.03, body.world.state(0).y - mug.y) < 0.01
    finally:
        body.close()


def test_a_pick_on_the_bare_table_moves_nothing(said):
    body = PhysicsBody(world_scene(["apple", "orange"], "3dof", 2), "3dof", "suction")
    try:
        before = body.world.states()
        far = max(((x, y) for x in np.linspace(-0.2, 0.2, 9) for y in np.linspace(-0.2, 0.2, 9)),
                  key=lambda p: min(math.hypot(p[0] - s.x, p[1] - s.y) for s in before))
        nowhere = entry(body, 0, 0.05, 0.0, 0.0, at=(far[0], far[1], 0.03))
        assert body.execute(plan_of(body, nowhere), said) == []
        assert body.counts.took_nothing == 1
        for b, a in zip(before, body.world.states(), strict=True):
            assert math.hypot(a.x - b.x, a.y - b.y) < 0.002
    finally:
        body.close()


def test_an_object_set_down_over_the_table_edge_falls_and_is_counted_dropped_not_knocked(said):
    """The 6-DoF table (0.6 x 0.5 m): a mug set down with its centre 1 cm past the side edge falls from its
    place, which the robot counts as a drop of that mug, not as a knock by the next move."""
    body = PhysicsBody(world_scene(["mug", "apple"], "6dof", 1), "6dof", "suction")
    try:
        apple = body.world.state(1)
        edge = body.world.table_size[1] / 2
        over = entry(body, 0, 0.0, 0.0, 0.0, to=(0.0, edge + 0.01, body.world.objects[0].top))
        after = entry(body, 1, 0.02 if apple.x < 0.2 else -0.02, 0.0, 0.0)
        assert body.execute(plan_of(body, over, after), said) == [("mug", 0), ("apple", 0)]
        assert not body.world.state(0).on_table and body.world.state(1).on_table
        assert body.counts.dropped == 1 and body.counts.knocked == 0
    finally:
        body.close()


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_a_place_on_the_plate_leaves_the_object_resting_on_the_plate(mode, said):
    body = PhysicsBody(world_scene(["apple", "plate"], mode, 4), mode, "suction")
    try:
        plate = body.world.state(1)
        top = body.world.objects[0].top + body.world.objects[1].top  # the apple's top when it stands on the plate
        body.execute(plan_of(body, entry(body, 0, 0, 0, 0.3, to=(plate.x, plate.y, top))), said)
        apple = body.world.state(0)
        assert apple.resting_on == ("plate", 0)
        assert apple.upright
        assert abs(apple.z - body.world.objects[1].top) < 0.004  # on the plate's top, not in it or above it
        assert math.hypot(apple.x - plate.x, apple.y - plate.y) < 0.01
    finally:
        body.close()


@pytest.mark.parametrize("word", ["fork", "mug"])
def test_the_gripper_closes_across_the_grasp_axis_and_carries_the_object(word, said):
    body = PhysicsBody(world_scene([word, "apple", "plate"], "3dof", 1), "3dof", "gripper")
    try:
        before = body.world.state(0)
        assert body.execute(plan_of(body, entry(body, 0, 0.04, -0.05, 0.5)), said) == [(word, 0)]
        after = body.world.state(0)
        assert math.hypot(after.x - before.x - 0.04, after.y - before.y + 0.05) < 0.01
        assert abs(math.remainder(after.theta - before.theta - 0.5, 2 * math.pi)) < math.radians(5)
        assert body.counts.dropped == 0 and after.upright
    finally:
        body.close()


def test_the_wrist_camera_stands_at_the_toy_worlds_camera_pose_with_a_realsense_frame():
    body = PhysicsBody(world_scene(["apple", "orange", "plate"], "6dof", 3), "6dof", "suction")
    try:
        look = body.observe(1)
        assert look.rgb.shape == (480, 848, 3) and look.depth.shape == (480, 848)
        toy = world_camera("6dof")
        assert np.allclose(look.camera.table_from_camera, toy.table_from_camera, atol=1e-3)
        assert look.camera.fy == pytest.approx(240 / math.tan(math.radians(30)), rel=1e-6)  # 60 degrees high
        clean = body._look[2]
        valid = (look.depth > 0) & (clean > 0)
        err = np.abs(look.depth - clean)[valid]
        assert 0 < np.median(err) < 0.004 and ((clean > 0) & (look.depth == 0)).mean() > 0.001  # noise, dropout
        assert look.depth[look.depth > 0].min() >= WristCamera().noise.min_range
        assert not np.array_equal(look.depth, body.observe(2).depth)  # each frame its own noise
    finally:
        body.close()


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_a_small_frame_has_the_realsenses_depth_holes_not_wider_ones(mode):
    """A 64 px frame is the D405's frame resized: its holes are a sensor pixel wide at edges, not a frame pixel."""
    body = PhysicsBody(world_scene(["apple", "orange", "plate"], mode, 3), mode, "suction",
                       camera=WristCamera(64, 64))
    try:
        look = body.observe(1)
        frame = body.world.render(look.camera)
        assert look.depth.shape == (64, 64) and body._look[2].shape == (480, 480)
        objects = np.isin(frame.body_ids, body.world.bodies)
        valid = (look.depth > 0) & (frame.depth > 0)
        assert np.median(np.abs(look.depth - frame.depth)[valid]) < 0.004  # the frame's own rays, with noise
        holes = (look.depth[objects] == 0).mean()
        on_frame_pixels = (WristCamera().noise.apply(frame.depth, np.random.default_rng(1))[objects] == 0).mean()
        assert holes < 0.08 and on_frame_pixels > 2 * holes, (holes, on_frame_pixels)
    finally:
        body.close()


def test_a_physics_robot_runs_its_task_through_the_bridge_and_films_it(tmp_path):
    """The real stack (the toy model at 10 steps: rough plans, carried out all the same) over zenoh."""
    import imageio.v2 as imageio

    from apps.sim.cli import physics_body
    from apps.sim.robot import SimRobot
    from tests.test_bridge import PROMPT, Router, bridge, orchestrator_server

    router = Router()
    router.start()
    try:
        with orchestrator_server("toy") as orchestrator, bridge(orchestrator, router, max_iterations=1, steps=10):
            body = physics_body(PROMPT, "3dof", 0, "suction", None, video=str(tmp_path / "task.mp4"))
            robot = SimRobot("arm1", connect=router.endpoint, prompt=PROMPT, seed=0, rate_hz=4.0, body=body)
            result = robot.run(180)
            body.close()
    finally:
        router.stop()
    assert result.final_state in ("DONE", "INCOMPLETE") and len(result.plans) >= 1
    assert body.counts.picks >= 1 and result.moves == body.counts.picks - body.counts.took_nothing \
        - body.counts.unreachable
    assert len(body.looks) == result.frames and max(body.looks) < 1e-3  # every frame from the observation pose
    reader = imageio.get_reader(tmp_path / "task.mp4")
    frames = [f for f in reader]
    assert len(frames) == body.video.frames >= 10 and frames[0].shape == (360, 480 + 636, 3)
    assert np.std(frames[len(frames) // 2]) > 10  # a picture, not a blank


@pytest.mark.parametrize("style", ["ros2dds", "rmw_zenoh"])
def test_the_physics_arm_drives_the_ros2_path(style):
    """The same arm as a ROS 2 robot: RealSense topics as CDR in, PoseArrays out and carried out."""
    import json

    from apps.sim.cli import physics_body
    from apps.sim.ros2 import Ros2SimRobot
    from services.robot_bridge import cdr as ros2
    from tests.test_bridge import PROMPT, Router, bridge, orchestrator_server

    router = Router()
    router.start()
    try:
        with orchestrator_server("toy") as orchestrator, bridge(orchestrator, router, max_iterations=1, steps=10,
                                                                 ros2_robots="arm2", ros2_keys=style, ros2_domain=3):
            body = physics_body(PROMPT, "3dof", 0, "suction", (424, 240))
            bot = Ros2SimRobot(body, router.endpoint, "arm2", json.dumps({"prompt": PROMPT, "task_id": "ros-arm"}),
                               style=ros2.KeyStyle(style, domain=3))
            statuses = bot.run(180)
            body.close()
    finally:
        router.stop()
    assert statuses and statuses[-1]["final"] and statuses[-1]["state"] in ("DONE", "INCOMPLETE"), statuses
    assert len(bot.plans) >= 1 and bot.moves >= 1 and body.counts.picks >= bot.moves
    assert max(body.looks) < 1e-3  # its camera was relayed only from the observation pose
