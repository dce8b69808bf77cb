"""UFactory's xArm 6 from `pybullet_data`, with a suction cup or its own parallel gripper, moved by IK.

The arm is the published URDF (`xarm/xarm6_robot.urdf`, or `xarm6_with_gripper.urdf` for the
gripper), fixed beside the table. Inverse kinematics is pybullet's (damped least squares within the
joint limits) on a second, kinematics-only copy of the arm, refined with scipy's bounded least squares
when pybullet's answer is more than half a millimetre off; the arm then follows the joint path under
position control, so it moves at its motors' pace and pushes what it meets.

- Suction (the paper's vacuum gripper, built as Ravens builds its suction tool): a cup body held at
  the flange by a fixed constraint; turning suction on while the cup's tip touches an object holds it
  by a second fixed constraint, which fails above `SUCTION_MAX_N` (a heavy or badly held object drops).
- Parallel gripper: the model's own fingers (every joint of its linkage driven to the same angle, as
  its URDF's `mimic` tags say), holding by friction, so a badly placed grasp slips.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import pybullet_data
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

from apps.sim.physics.world import PhysicsWorld

URDF = {"suction": "xarm/xarm6_robot_white.urdf", "gripper": "xarm/xarm6_with_gripper.urdf"}
TOOLS = tuple(URDF)
ARM_JOINTS = (1, 2, 3, 4, 5, 6)  # joint1..joint6; link 6 is the flange
FLANGE = 6
FINGER_JOINTS = (8, 9, 10, 11, 12, 13)  # drive_joint and its five mimics
DRIVES = (8, 11)  # the outer knuckles, driven with the grip's force
LINKAGE = {9: 8, 10: 8, 12: 11, 13: 11}  # finger and inner knuckle -> the knuckle they follow (mimic, x1)
PADS = (9, 12)
FINGER_CLOSED = 0.85
PAD_HALF_M = 0.012  # the finger ends are this far below the tool point
GRIP_N = 10.0  # the drive's torque limit while closing (N m on the knuckle)
HOME = np.array([0.0, -0.6, -0.9, 0.0, 1.5, 0.0])  # elbow up, flange down: IK's first guess
CUP_LENGTH_M = 0.065  # flange to the suction cup's tip
CUP_RADIUS_M = 0.012
SUCTION_MAX_N = 40.0
JOINT_SPEED = 1.6  # rad/s along a joint path (the xArm's motors allow 3.14)
IK_TOLERANCE_M = 5e-4


def _pose(pos, quat) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat(quat).as_matrix()
    out[:3, 3] = pos
    return out


@dataclass
class Reach:
    """An IK answer: joint angles, and how far the flange would be from the asked pose."""

    q: np.ndarray
    position_error_m: float
    angle_error_rad: float

    @property
    def ok(self) -> bool:
        return self.position_error_m <= 2e-3 and self.angle_error_rad <= math.radians(1.0)


class Arm:
    """One xArm 6 in a `PhysicsWorld`, its tool, and the moves a pick and a place are made of."""

    def __init__(self, world: PhysicsWorld, base: tuple[float, float, float], tool: str = "suction",
                 base_yaw: float = 0.0) -> None:
        if tool not in TOOLS:
            raise ValueError(f"tool must be one of {TOOLS}, got {tool!r}")
        self.world = world
        self.tool = tool
        c = world.client
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        quat = Rotation.from_euler("z", base_yaw).as_quat().tolist()
        self.body = pb.loadURDF(URDF[tool], list(base), quat, useFixedBase=True, physicsClientId=c)
        self.base_pose = _pose(base, quat)
        info = [pb.getJointInfo(self.body, j, physicsClientId=c) for j in ARM_JOINTS]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.effort = [i[10] for i in info]
        # the kinematics-only twin: IK and FK there never disturb the simulated arm
        self._kin_client = pb.connect(pb.DIRECT)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self._kin_client)
        self._kin = pb.loadURDF(URDF[tool], list(base), quat, useFixedBase=True, physicsClientId=self._kin_client)
        self.held: int | None = None  # the body index in the world that the tool holds
        self._grip: int | None = None  # the suction constraint
        self.flange_from_tool = np.eye(4)
        if tool == "suction":
            self._make_cup()
        else:
            for knuckle in (10, 13):  # the inner knuckles only carry the linkage: the pads do the touching
                for other in range(-1, pb.getNumJoints(self.body, physicsClientId=c)):
                    pb.setCollisionFilterPair(self.body, self.body, knuckle, other, 0, physicsClientId=c)
                pb.setCollisionFilterGroupMask(self.body, knuckle, 0, 0, physicsClientId=c)
            for pad in PADS:  # rubber pads
                pb.changeDynamics(self.body, pad, lateralFriction=1.0, spinningFriction=0.005, physicsClientId=c)
            self._fingers(0.0)
            world.on_step.append(self._linkage)
            self.flange_from_tool[2, 3] = self._fingertip_depth()
        self.set_joints(HOME)

    # -- the tools --------------------------------------------------------------------------------------
    def _make_cup(self) -> None:
        c = self.world.client
        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=CUP_RADIUS_M + 0.004, length=CUP_LENGTH_M,
                                   visualFramePosition=[0, 0, CUP_LENGTH_M / 2], rgbaColor=[0.2, 0.2, 0.22, 1],
                                   physicsClientId=c)
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=CUP_RADIUS_M, height=CUP_LENGTH_M,
                                      collisionFramePosition=[0, 0, CUP_LENGTH_M / 2], physicsClientId=c)
        flange = self.flange_pose()
        self.cup = pb.createMultiBody(0.05, col, vis, flange[:3, 3].tolist(),
                                      Rotation.from_matrix(flange[:3, :3]).as_quat().tolist(), physicsClientId=c)
        attach(c, self.body, FLANGE, self.cup, np.eye(4))
        for link in range(-1, pb.getNumJoints(self.body, physicsClientId=c)):
            pb.setCollisionFilterPair(self.body, self.cup, link, -1, 0, physicsClientId=c)
        self.flange_from_tool[2, 3] = CUP_LENGTH_M

    def _fingers(self, angle: float, force: float = GRIP_N) -> None:
        """Drive both knuckles towards `angle`; the linkage follows them (`_linkage`, every step)."""
        pb.setJointMotorControlArray(self.body, list(DRIVES), pb.POSITION_CONTROL, targetPositions=[angle] * 2,
                                     forces=[force] * 2, positionGains=[0.05] * 2, physicsClientId=self.world.client)

    def _linkage(self) -> None:
        """pybullet ignores URDF `mimic` tags: each finger and inner knuckle is held at its knuckle's
        angle, stiffly, so the pads stay parallel as the real four-bar linkage keeps them."""
        c = self.world.client
        angles = {j: pb.getJointState(self.body, j, physicsClientId=c)[0] for j in DRIVES}
        pb.setJointMotorControlArray(self.body, list(LINKAGE), pb.POSITION_CONTROL,
                                     targetPositions=[angles[d] for d in LINKAGE.values()], forces=[200.0] * 4,
                                     physicsClientId=c)

    def _fingertip_depth(self) -> float:
        """How far below the flange the finger pads end (the gripper's tool point: between its pads)."""
        c = self._kin_client
        flange = _pose(*pb.getLinkState(self._kin, FLANGE, computeForwardKinematics=True, physicsClientId=c)[4:6])
        lowest = 0.0
        for link in PADS:
            lo, hi = pb.getAABB(self._kin, link, physicsClientId=c)
            for corner in np.array(np.meshgrid(*zip(lo, hi, strict=True))).T.reshape(-1, 3):
                lowest = max(lowest, float((np.linalg.inv(flange) @ np.append(corner, 1.0))[2]))
        return lowest - PAD_HALF_M  # the pads' centre, a little above their ends

    def contacts(self) -> set[int]:
        """World bodies (object indices and -1 for the table) the tool's tip touches now."""
        c = self.world.client
        touching: set[int] = set()
        if self.tool == "suction":
            points = pb.getContactPoints(self.cup, physicsClientId=c)
        else:
            points = [pt for link in PADS for pt in pb.getContactPoints(self.body, linkIndexA=link,
                                                                          physicsClientId=c)]
        for pt in points:
            other = pt[2]
            if other == self.world.table:
                touching.add(-1)
            elif (i := self.world.index_of(other)) is not None:
                touching.add(i)
        return touching

    def grasp(self) -> int | None:
        """Suction on, or fingers closed: the object it now holds (its index in the world), or None."""
        c = self.world.client
        if self.tool == "suction":
            touching = sorted(i for i in self.contacts() if i >= 0)
            if not touching:
                return None
            index = touching[0]
            body = self.world.bodies[index]
            cup = _pose(*pb.getBasePositionAndOrientation(self.cup, physicsClientId=c))
            obj = _pose(*pb.getBasePositionAndOrientation(body, physicsClientId=c))
            rel = np.linalg.inv(cup) @ obj  # hold the object where it is against the cup
            self._grip = pb.createConstraint(self.cup, -1, body, -1, pb.JOINT_FIXED, [0, 0, 0],
                                             rel[:3, 3].tolist(), [0, 0, 0],
                                             Rotation.from_matrix(rel[:3, :3]).as_quat().tolist(),
                                             physicsClientId=c)
            pb.changeConstraint(self._grip, maxForce=SUCTION_MAX_N, physicsClientId=c)
            self.held = index
            return index
        self._fingers(FINGER_CLOSED)
        self.world.step(180)
        self.held = self._pinched()
        return self.held

    def _pinched(self) -> int | None:
        """The object both pads press on (one pad touching is no grasp)."""
        c = self.world.client
        sides = [{self.world.index_of(pt[2])
                  for pt in pb.getContactPoints(self.body, linkIndexA=pad, physicsClientId=c)}
                 for pad in PADS]
        both = sorted(i for i in sides[0] & sides[1] if i is not None)
        return both[0] if both else None

    def release(self) -> None:
        c = self.world.client
        if self._grip is not None:
            pb.removeConstraint(self._grip, physicsClientId=c)
            self._grip = None
        if self.tool == "gripper":
            self._fingers(0.0)
            self.world.step(90)
        self.held = None

    def holding(self) -> int | None:
        """What it still holds: suction holds while its constraint does; fingers while they touch it."""
        if self.held is None:
            return None
        if self.tool == "gripper" and self._pinched() != self.held:
            self.held = None
        return self.held

    # -- kinematics --------------------------------------------------------------------------------------
    def joints(self) -> np.ndarray:
        return np.array([s[0] for s in pb.getJointStates(self.body, list(ARM_JOINTS),
                                                          physicsClientId=self.world.client)])

    def _kin_flange(self, q: np.ndarray) -> np.ndarray:
        c = self._kin_client
        for j, v in zip(ARM_JOINTS, q, strict=True):
            pb.resetJointState(self._kin, j, float(v), physicsClientId=c)
        return _pose(*pb.getLinkState(self._kin, FLANGE, computeForwardKinematics=True, physicsClientId=c)[4:6])

    def flange_pose(self) -> np.ndarray:
        st = pb.getLinkState(self.body, FLANGE, computeForwardKinematics=True, physicsClientId=self.world.client)
        return _pose(st[4], st[5])

    def tool_pose(self) -> np.ndarray:
        return self.flange_pose() @ self.flange_from_tool

    def ik(self, flange: np.ndarray, q0: np.ndarray | None = None) -> Reach:
        """Joint angles putting the flange at `flange` (4x4, world), starting from `q0` (default: now)."""
        q0 = self.joints() if q0 is None else np.asarray(q0, dtype=np.float64)
        target_pos, target_rot = flange[:3, 3], Rotation.from_matrix(flange[:3, :3])

        def error(q: np.ndarray) -> np.ndarray:
            got = self._kin_flange(q)
            turn = (Rotation.from_matrix(got[:3, :3]).inv() * target_rot).as_rotvec()
            return np.concatenate([got[:3, 3] - target_pos, 0.1 * turn])

        best = None
        for start in (q0, HOME):
            self._kin_flange(start)
            q = np.array(pb.calculateInverseKinematics(
                self._kin, FLANGE, target_pos.tolist(), target_rot.as_quat().tolist(),
                lowerLimits=self.lower.tolist(), upperLimits=self.upper.tolist(),
                jointRanges=(self.upper - self.lower).tolist(), restPoses=list(start), maxNumIterations=200,
                residualThreshold=1e-7, physicsClientId=self._kin_client))[:6]
            q = np.clip(q, self.lower, self.upper)
            if np.linalg.norm(error(q)[:3]) > IK_TOLERANCE_M:
                q = least_squares(error, q, bounds=(self.lower, self.upper), diff_step=1e-5, xtol=1e-12,
                                  ftol=1e-12, max_nfev=400).x
            e = error(q)
            reach = Reach(q, float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]) / 0.1))
            if reach.ok:
                return reach
            if best is None or reach.position_error_m < best.position_error_m:
                best = reach
        assert best is not None
        return best

    # -- motion ------------------------------------------------------------------------------------------
    def set_joints(self, q: np.ndarray) -> None:
        """Put the arm at `q` at once (building the world only; plans are executed by `move`)."""
        for j, v in zip(ARM_JOINTS, q, strict=True):
            pb.resetJointState(self.body, j, float(v), physicsClientId=self.world.client)
        self._command(q)
        if self.tool == "suction":
            flange = self.flange_pose()
            pb.resetBasePositionAndOrientation(self.cup, flange[:3, 3].tolist(),
                                               Rotation.from_matrix(flange[:3, :3]).as_quat().tolist(),
                                               physicsClientId=self.world.client)

    def _command(self, q: np.ndarray) -> None:
        pb.setJointMotorControlArray(self.body, list(ARM_JOINTS), pb.POSITION_CONTROL, targetPositions=list(q),
                                     forces=self.effort, positionGains=[0.3] * 6,
                                     physicsClientId=self.world.client)

    def move(self, q: np.ndarray, speed: float = JOINT_SPEED, until=None, settle_s: float = 0.4) -> bool:
        """Follow the straight joint path to `q`; stop early when `until()` is true (returns True then)."""
        start = self.joints()
        q = np.asarray(q, dtype=np.float64)
        steps = max(1, math.ceil(float(np.max(np.abs(q - start))) / (speed * 1 / 240.0)))
        for k in range(1, steps + 1):
            self._command(start + (q - start) * k / steps)
            self.world.step()
            if until is not None and until():
                self._command(self.joints())
                return True
        for _ in range(int(settle_s * 240)):
            self.world.step()
            if until is not None and until():
                self._command(self.joints())
                return True
            if np.max(np.abs(self.joints() - q)) < 2e-3:
                break
        return False

    def move_tool(self, tool: np.ndarray, speed: float = JOINT_SPEED) -> Reach:
        """Move so the tool point is at `tool` (4x4, world), along the joint path IK gives."""
        reach = self.ik(tool @ np.linalg.inv(self.flange_from_tool))
        if reach.ok:
            self.move(reach.q, speed)
        return reach

    def move_line(self, tool: np.ndarray, step_m: float = 0.004, until=None, speed: float = 0.6) -> bool:
        """Move the tool point along a straight line to `tool`, a waypoint each `step_m`; stops when
        `until()` is true (True) or at the end (False). Descents to a pick or a place use it."""
        start = self.tool_pose()
        n = max(1, math.ceil(float(np.linalg.norm(tool[:3, 3] - start[:3, 3])) / step_m))
        rots = Rotation.from_matrix(np.stack([start[:3, :3], tool[:3, :3]]))
        q = self.joints()
        for k in range(1, n + 1):
            way = np.eye(4)
            way[:3, 3] = start[:3, 3] + (tool[:3, 3] - start[:3, 3]) * k / n
            way[:3, :3] = _slerp(rots, k / n)
            reach = self.ik(way @ np.linalg.inv(self.flange_from_tool), q)
            if not reach.ok:
                return False
            q = reach.q
            if self.move(q, speed, until, settle_s=0.0):
                return True
        self.world.step(24)
        return bool(until is not None and until())

    def close(self) -> None:
        if pb.isConnected(self._kin_client):
            pb.disconnect(self._kin_client)


def attach(client: int, body: int, link: int, child: int, link_from_child: np.ndarray) -> int:
    """Hold `child` rigidly at `link_from_child` in `body`'s link frame (a fixed constraint; pybullet
    places its joint frames at the link's centre of mass, not at the link frame)."""
    info = pb.getDynamicsInfo(body, link, physicsClientId=client)
    com = _pose(info[3], info[4])
    joint = np.linalg.inv(com) @ link_from_child
    state = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
    world = _pose(state[4], state[5]) @ link_from_child
    pb.resetBasePositionAndOrientation(child, world[:3, 3].tolist(), Rotation.from_matrix(world[:3, :3]).as_quat(),
                                       physicsClientId=client)
    return pb.createConstraint(body, link, child, -1, pb.JOINT_FIXED, [0, 0, 0], joint[:3, 3].tolist(), [0, 0, 0],
                               Rotation.from_matrix(joint[:3, :3]).as_quat().tolist(), physicsClientId=client)


def _slerp(rots: Rotation, t: float) -> np.ndarray:
    return Slerp([0.0, 1.0], rots)(t).as_matrix()
