"""An xArm 6 at the toy world's table that executes plans as an arm does: look, pick, carry, place, look.

The robot looks from its observation pose (the wrist camera at the toy world's camera pose: straight
above the table in 3-DoF, 45 degrees oblique in 6-DoF), so frames leave only while it stands there.
For each plan entry not yet in place, in the plan's order: above the pick by `APPROACH_M`, down until
the tool touches something, suction on (or fingers closed), up to a carrying height, across, down above
the place until the carried object touches something (the table, or the plate it goes on), release, up.
Then back to the observation pose, and the physics settles before the next look. Plan poses are in the
camera frame of the look the plan answers; the robot turns them into its world with that camera's pose.

What the engine knows and the robot's sensors would not is kept apart, in `Counts`: picks that took
nothing or an object of another word, drops, knocks. The executed report says only what a vacuum or a
gripper's own sensor tells: which entries had an object in the tool when it lifted.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from apps.sim.body import Counts, Observation, moves
from apps.sim.physics.arm import FLANGE, PAD_HALF_M, Arm
from apps.sim.physics.camera import WristCamera
from apps.sim.physics.world import PhysicsWorld
from paca.scenes import Scene, render_scene
from paca.scenes.camera import Camera, rigid_inverse
from paca.scenes.world import world_camera
from proto import paca_pb2 as pb

ARM_BASE = {"3dof": (-0.40, 0.0, 0.0), "6dof": (-0.40, 0.0, -0.05)}  # beside the table, out of the model's view
APPROACH_M = 0.10  # above a pick or a place before going down
CARRY_CLEARANCE_M = 0.12  # the tool's height over the pick and the place while it carries
PRESS_M = 0.03  # how far past the pose a descent may go looking for contact
GRASP_DEPTH_M = 0.03  # fingers close at most this far below an object's top (or halfway down a flat one)
PAD_CLEARANCE_M = 0.006  # finger ends over the table as they start to close: closing, they sweep 5 mm down
KNOCK_M = 0.01


def _pose(position: pb.Vector3, orientation: pb.Quaternion) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat([orientation.x, orientation.y, orientation.z, orientation.w]).as_matrix()
    out[:3, 3] = [position.x, position.y, position.z]
    return out


def _raised(pose: np.ndarray, z: float) -> np.ndarray:
    out = pose.copy()
    out[2, 3] = z
    return out


class PhysicsBody:
    """The toy world's table in pybullet, an xArm 6 beside it with `tool`, and its wrist camera."""

    def __init__(self, scene: Scene, mode: str = "3dof", tool: str = "suction", *, seed: int = 0,
                 camera: WristCamera | None = None) -> None:
        self.mode = "6dof" if mode == "6dof" else "3dof"
        self.seed = seed
        self.world = PhysicsWorld.from_scene(scene)
        self.arm = Arm(self.world, ARM_BASE[self.mode], tool)
        self.wrist = camera or WristCamera()
        self.wrist.attach(self.world.client, self.arm.body, FLANGE)
        self.counts = Counts()
        observe = self.arm.ik(self.wrist.flange_for(world_camera(self.mode).table_from_camera))
        if not observe.ok:
            raise RuntimeError(f"the arm cannot reach the {self.mode} observation pose "
                               f"({observe.position_error_m * 1000:.1f} mm off)")
        self.observe_q = observe.q
        self.arm.set_joints(self.observe_q)
        self.world.settle()
        self._look: tuple[Camera, np.ndarray, np.ndarray] | None = None  # camera, colour, the sensor's clean depth
        self.looks: list[float] = []  # per frame sent: how far the camera stood from the observation pose (m)
        self.on_plan: list[Callable[[pb.Plan, Camera], None]] = []  # the video draws the plan's arrows
        self.on_look: list[Callable[[np.ndarray, Camera], None]] = []  # and shows each look
        self.video = None  # a TaskVideo, finished on close
        self._busy = threading.RLock()  # one thread in the engine at a time: close waits for a plan to finish

    # -- looking ----------------------------------------------------------------------------------------
    def camera(self) -> Camera:
        return self.wrist.at(self.arm.flange_pose())

    def observe(self, sequence: int) -> Observation:
        with self._busy:
            return self._observe(sequence)

    def _observe(self, sequence: int) -> Observation:
        if self.world.client is None and self._look is None:  # closed while its robot was stopping
            cam = self.wrist.at(self.wrist.flange_for(world_camera(self.mode).table_from_camera))
            self._look = (cam, np.zeros((cam.height, cam.width, 3), np.uint8), np.zeros((cam.height, cam.width)))
        if self._look is None:
            cam = self.camera()
            frame = self.world.render(cam)
            sensor = self.wrist.sensor(cam)
            self._look = (cam, frame.rgb, frame.depth if sensor is cam else self.world.render(sensor).depth)
            for hook in self.on_look:
                hook(frame.rgb, cam)
        cam, rgb, clean = self._look
        depth = self.wrist.read_depth(clean, cam, np.random.default_rng([self.seed, sequence, 11]))
        if self.world.client is None:
            return Observation(rgb, depth, cam, None)
        self.looks.append(float(np.linalg.norm(cam.position - world_camera(self.mode).position)))
        return Observation(rgb, depth, cam, rigid_inverse(self.arm.base_pose) @ cam.table_from_camera)

    def judged(self) -> Scene:
        """The objects where they stand now (planar poses, as the toy world's bookkeeping keeps them)."""
        with self._busy:
            return self._judged()

    def _judged(self) -> Scene:
        cam = self._look[0] if self._look is not None else self.camera()
        square = world_camera(self.mode, 16)
        small = Camera(16, 16, square.fx, square.fy, square.cx, square.cy, cam.table_from_camera)
        return render_scene(self.world.scene_objects(), small, table_size=self.world.table_size)

    # -- acting -----------------------------------------------------------------------------------------
    def execute(self, plan: pb.Plan, say: Callable[[str], None]) -> list[tuple[str, int]]:
        with self._busy:
            if self.world.client is None:
                return []
            return self._execute(plan, say)

    def _execute(self, plan: pb.Plan, say: Callable[[str], None]) -> list[tuple[str, int]]:
        cam = self._look[0] if self._look is not None else self.camera()
        for hook in self.on_plan:
            hook(plan, cam)
        table_z = 0.0  # the plan's table plane, in this robot's world (the arm knows no other)
        if plan.HasField("table"):
            p = plan.table.position
            table_z = float((cam.table_from_camera @ np.array([p.x, p.y, p.z, 1.0]))[2])
        said = [(e.word, e.instance) for e in moves(plan, say) if self._move(e, cam, table_z, say)]
        self.arm.move(self.observe_q)
        self.world.settle()
        self._look = None
        return said

    def _move(self, entry: pb.ObjectPlan, cam: Camera, table_z: float, say: Callable[[str], None]) -> bool:
        """One entry: True when the tool held an object as it lifted (what the robot can know)."""
        name = f"{entry.word} {entry.instance}"
        world_from_cam = cam.table_from_camera
        pick = world_from_cam @ _pose(entry.pick.position, entry.pick.orientation)
        place = world_from_cam @ _pose(entry.place.position, entry.place.orientation)
        carry = max(pick[2, 3], place[2, 3]) + CARRY_CLEARANCE_M
        before = [s for s in self.world.states()]
        self.counts.picks += 1
        if not self.arm.move_tool(_raised(pick, pick[2, 3] + APPROACH_M)).ok:
            self.counts.unreachable += 1
            say(f"{name}: the pick at {np.round(pick[:3, 3], 3).tolist()} (table frame) is out of reach")
            return False
        self._descend_to_grasp(pick, table_z)
        held = self.arm.grasp()
        if held is None:
            self.counts.took_nothing += 1
            x, y = pick[0, 3], pick[1, 3]
            near = min(before, key=lambda s: math.hypot(s.x - x, s.y - y), default=None)
            where = "" if near is None else (f"; nearest {near.word} {near.instance}, its centre "
                                             f"{math.hypot(near.x - x, near.y - y) * 100:.1f} cm away")
            say(f"{name}: the {self.arm.tool} took nothing at the pick {np.round(pick[:3, 3], 3).tolist()} "
                f"(table frame){where}")
            self.arm.release()
            self.arm.move_line(_raised(pick, carry))
            return False
        got = self.world.objects[held]
        if got.word != entry.word:
            self.counts.took_wrong += 1
            say(f"{name}: the pick took {got.word} {got.instance}")
        self.arm.move_line(_raised(pick, carry))
        self.arm.move_line(_raised(place, carry), step_m=0.02)
        if not self.arm.ik(_raised(place, place[2, 3]) @ np.linalg.inv(self.arm.flange_from_tool)).ok:
            self.counts.unreachable += 1
            say(f"{name}: the place at {np.round(place[:3, 3], 3).tolist()} is out of reach; put down here")
        body = self.world.bodies[held]
        self.arm.move_line(_raised(place, place[2, 3] - PRESS_M),
                           until=lambda: self.arm.holding() is None or self._touches(body))
        if self.arm.holding() is None:
            self.counts.dropped += 1
            say(f"{name}: {got.word} {got.instance} dropped on the way")
        self.arm.release()
        self.arm.move_line(_raised(place, carry))
        after = self.world.states()
        if not (after[held].on_table and after[held].upright):  # set down over the edge, or on another's rim
            self.counts.dropped += 1
            how = "off the table" if not after[held].on_table else f"tipped {after[held].tilt_deg:.0f} degrees"
            say(f"{name}: {got.word} {got.instance} fell from its place ({how})")
        for i, (b, a) in enumerate(zip(before, after, strict=True)):
            if i != held and b.on_table and math.hypot(a.x - b.x, a.y - b.y) > KNOCK_M:  # not one already falling
                self.counts.knocked += 1
                say(f"{name}: {a.word} {a.instance} was knocked {math.hypot(a.x - b.x, a.y - b.y) * 100:.1f} cm")
        say(f"moved {name} by dx={entry.dx:+.3f} dy={entry.dy:+.3f} theta={entry.theta:+.2f}")
        return True

    def _descend_to_grasp(self, pick: np.ndarray, table_z: float) -> None:
        """Suction: down until the cup touches anything. Fingers: down around the object, to where they
        close (halfway down a flat object, at most `GRASP_DEPTH_M` below a tall one's top), stopping on
        the table or on whatever they land on."""
        top = pick[2, 3]
        if self.arm.tool == "suction":
            self.arm.move_line(_raised(pick, top - PRESS_M), until=lambda: bool(self.arm.contacts()))
            return
        grasp_z = max(table_z + PAD_HALF_M + PAD_CLEARANCE_M, top - min(GRASP_DEPTH_M, (top - table_z) / 2))
        self.arm.move_line(_raised(pick, grasp_z), until=lambda: bool(self.arm.contacts()))

    def _touches(self, body: int) -> bool:
        """The carried body rests on something other than the tool that carries it."""
        import pybullet as p

        tool_bodies = {self.arm.body, getattr(self.arm, "cup", -1)}
        return any(pt[2] not in tool_bodies for pt in p.getContactPoints(body, physicsClientId=self.world.client))

    def close(self) -> None:
        with self._busy:
            if self.video is not None:
                self.video.close()
            self.arm.close()
            self.world.close()
