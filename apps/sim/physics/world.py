"""The toy world's tables as rigid bodies in pybullet: the same objects, sizes, colours and seeded layouts.

`PhysicsWorld.from_scene(world_scene(...))` builds the table and one body per `SceneObject` (its boxes
and upright cylinders, each primitive a link of a fixed-joint multibody with its own colour, mass from
its volume and the kind's material), at the scene's poses, so a seed gives the same table in both
worlds. The world frame is the toy world's table frame: z up, the table top at z = 0.

Rendering uses pybullet's CPU renderer (`ER_TINY_RENDERER`, no OpenGL) with the toy renderer's light:
ambient 0.6 plus 0.4 of a diffuse light from (0.3, -0.4, 1), no specular, no shadows; cylinders are
meshes with flat caps (pybullet's own cylinder shades its caps with the side's normals) and the table
top carries the toy renderer's wood grain as a texture. What the camera sees then differs from the toy
renderer's frame of the same table by about 2 levels a pixel (`tests/test_physics.py`).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb
from PIL import Image
from scipy.spatial.transform import Rotation

from paca.scenes.camera import Camera
from paca.scenes.objects import Primitive, SceneObject
from paca.scenes.render import AMBIENT, BACKGROUND_COLOUR, DIFFUSE, LIGHT, table_texture
from paca.scenes.scene import Scene

TIME_STEP_S = 1.0 / 240.0  # pybullet's default step
NEAR_M, FAR_M = 0.01, 6.0  # the renderer's clip planes
TABLE_THICKNESS_M = 0.04
TEXTURE_PX = 1024
DENSITY = {"plate": 1200.0, "fork": 3000.0, "knife": 3000.0, "spoon": 3000.0, "keyboard": 400.0,
           "mouse": 400.0, "book": 700.0, "stapler": 1500.0, "pen": 1000.0}  # kg/m^3; others 600
DEFAULT_DENSITY = 600.0
FRICTION = 0.6
UPRIGHT_DEG = 15.0  # tilted further than this, an object has toppled
RESTING_M = 0.004  # a base higher than this over the table rests on something


@dataclass(frozen=True)
class BodyState:
    """Where one object's body is, read from the engine (ground truth, not a camera)."""

    word: str
    instance: int
    x: float
    y: float
    theta: float
    z: float  # the object frame's origin (its base) above the table top
    tilt_deg: float  # its z axis from vertical
    on_table: bool  # its origin over the table top (not fallen off)
    resting_on: tuple[str, int] | None  # the object under it, if it stands on one

    @property
    def upright(self) -> bool:
        return self.tilt_deg <= UPRIGHT_DEG


def gl_matrices(camera: Camera, near: float = NEAR_M, far: float = FAR_M) -> tuple[list[float], list[float]]:
    """pybullet's (view, projection) matrices for an OpenCV camera: same pose, same K, same pixel centres.

    The tiny renderer puts pixel row v at GL y = 1 - 2 (v + 1) / H and column u at x = 2 u / W - 1
    (measured: with these the rendered depth of a tilted table equals the ray caster's to 1 um, and
    the objects' pixels are the ray caster's to the pixel in both views).
    """
    view = np.diag([1.0, -1.0, -1.0, 1.0]) @ camera.camera_from_table
    w, h = camera.width, camera.height
    proj = np.array([
        [2 * camera.fx / w, 0.0, 1 - 2 * camera.cx / w, 0.0],
        [0.0, 2 * camera.fy / h, 2 * (camera.cy + 1.0) / h - 1, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0]])
    return view.T.flatten().tolist(), proj.T.flatten().tolist()


@dataclass
class Frame:
    """One render: colour, clean depth (camera z in metres, 0 = nothing), and pybullet's body ids."""

    rgb: np.ndarray
    depth: np.ndarray
    body_ids: np.ndarray  # -1 where nothing was hit


def _rgba(colour: Sequence[int]) -> list[float]:
    return [colour[0] / 255.0, colour[1] / 255.0, colour[2] / 255.0, 1.0]


def cylinder_mesh(radius: float, height: float, segments: int = 48) -> tuple[list, list, list]:
    """Vertices, triangle indices and normals of an upright cylinder about its centre, with flat caps."""
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    cs, sn = np.cos(a), np.sin(a)
    verts, normals, index = [], [], []
    for zc, nz in ((height / 2, 1.0), (-height / 2, -1.0)):
        centre = len(verts)
        verts.append([0.0, 0.0, zc])
        normals.append([0.0, 0.0, nz])
        for k in range(segments):
            verts.append([radius * cs[k], radius * sn[k], zc])
            normals.append([0.0, 0.0, nz])
        for k in range(segments):
            i0, i1 = centre + 1 + k, centre + 1 + (k + 1) % segments
            index += [centre, i0, i1] if nz > 0 else [centre, i1, i0]
    side = len(verts)
    for k in range(segments):
        verts += [[radius * cs[k], radius * sn[k], height / 2], [radius * cs[k], radius * sn[k], -height / 2]]
        normals += [[cs[k], sn[k], 0.0]] * 2
    for k in range(segments):
        t0, b0 = side + 2 * k, side + 2 * k + 1
        t1, b1 = side + 2 * ((k + 1) % segments), side + 2 * ((k + 1) % segments) + 1
        index += [t0, b0, b1, t0, b1, t1]
    return verts, index, normals


def _volume(prim: Primitive) -> float:
    if prim.shape == "cylinder":
        return math.pi * prim.size[0] ** 2 * prim.size[2]
    return float(np.prod(prim.size))


class PhysicsWorld:
    """A pybullet client holding one table and its objects; `step`, `render` and `states` read it."""

    def __init__(self, table_size: tuple[float, float], *, gravity: float = -9.81) -> None:
        self.client = pb.connect(pb.DIRECT)
        self.table_size = (float(table_size[0]), float(table_size[1]))
        self._tmp = tempfile.TemporaryDirectory(prefix="paca-physics-")
        pb.setGravity(0, 0, gravity, physicsClientId=self.client)
        pb.setTimeStep(TIME_STEP_S, physicsClientId=self.client)
        self.table = self._make_table()
        self.objects: list[SceneObject] = []
        self.bodies: list[int] = []
        self._offsets: list[np.ndarray] = []  # object frame -> body base frame, per object
        self.sim_time_s = 0.0
        self.on_step: list = []  # callables run after every step (the video's clock)

    @classmethod
    def from_scene(cls, scene: Scene) -> PhysicsWorld:
        """The scene's table and objects, at the scene's poses, at rest."""
        world = cls(scene.table_size)
        for obj in scene.objects:
            world.add_object(obj)
        return world

    # -- building ---------------------------------------------------------------------------------------
    def _make_table(self) -> int:
        hx, hy = self.table_size[0] / 2, self.table_size[1] / 2
        xs, ys = np.meshgrid(np.linspace(-hx, hx, TEXTURE_PX), np.linspace(-hy, hy, TEXTURE_PX))
        texture = Path(self._tmp.name) / "table.png"
        Image.fromarray(np.clip(np.rint(table_texture(xs, ys)), 0, 255).astype(np.uint8)[::-1]).save(texture)
        vis = pb.createVisualShape(pb.GEOM_MESH, vertices=[[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]],
                                   indices=[0, 1, 2, 0, 2, 3], uvs=[[0, 0], [1, 0], [1, 1], [0, 1]],
                                   normals=[[0, 0, 1]] * 4, physicsClientId=self.client)
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[hx, hy, TABLE_THICKNESS_M / 2],
                                      collisionFramePosition=[0, 0, -TABLE_THICKNESS_M / 2],
                                      physicsClientId=self.client)
        table = pb.createMultiBody(0, col, vis, [0, 0, 0], physicsClientId=self.client)
        tex = pb.loadTexture(str(texture), physicsClientId=self.client)
        pb.changeVisualShape(table, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=self.client)
        pb.changeDynamics(table, -1, lateralFriction=FRICTION, physicsClientId=self.client)
        return table

    def _shapes(self, prim: Primitive) -> tuple[int, int]:
        c = self.client
        if prim.shape == "box":
            half = [v / 2 for v in prim.size]
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=_rgba(prim.colour),
                                       specularColor=[0, 0, 0], physicsClientId=c)
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        elif prim.shape == "cylinder":
            verts, index, normals = cylinder_mesh(prim.size[0], prim.size[2])
            vis = pb.createVisualShape(pb.GEOM_MESH, vertices=verts, indices=index, normals=normals,
                                       uvs=[[0, 0]] * len(verts), rgbaColor=_rgba(prim.colour),
                                       specularColor=[0, 0, 0], physicsClientId=c)
            col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=prim.size[0], height=prim.size[2],
                                          physicsClientId=c)
        else:
            raise ValueError(f"unknown primitive shape {prim.shape!r}")
        return vis, col

    def add_object(self, obj: SceneObject) -> int:
        """One rigid body for the object: its first primitive is the base, the others fixed links."""
        density = DENSITY.get(obj.word, DEFAULT_DENSITY)
        parts = [(*self._shapes(p), p) for p in obj.primitives]
        base_vis, base_col, base = parts[0]
        base_rot = Rotation.from_euler("z", base.yaw)

        def rel(p: Primitive) -> tuple[list[float], list[float]]:  # a primitive's frame in the base's
            pos = base_rot.inv().apply(np.subtract(p.centre, base.centre))
            return pos.tolist(), Rotation.from_euler("z", p.yaw - base.yaw).as_quat().tolist()

        links = parts[1:]
        body = pb.createMultiBody(
            baseMass=max(density * _volume(base), 0.005), baseCollisionShapeIndex=base_col,
            baseVisualShapeIndex=base_vis,
            linkMasses=[max(density * _volume(p), 0.002) for _, _, p in links],
            linkCollisionShapeIndices=[c for _, c, _ in links], linkVisualShapeIndices=[v for v, _, _ in links],
            linkPositions=[rel(p)[0] for _, _, p in links], linkOrientations=[rel(p)[1] for _, _, p in links],
            linkInertialFramePositions=[[0, 0, 0]] * len(links),
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * len(links), linkParentIndices=[0] * len(links),
            linkJointTypes=[pb.JOINT_FIXED] * len(links), linkJointAxis=[[0, 0, 1]] * len(links),
            physicsClientId=self.client)
        for link in range(-1, len(links)):
            pb.changeDynamics(body, link, lateralFriction=FRICTION, rollingFriction=1e-4, spinningFriction=1e-3,
                              physicsClientId=self.client)
        offset = np.eye(4)  # the base frame in the object frame
        offset[:3, :3] = base_rot.as_matrix()
        offset[:3, 3] = base.centre
        self.objects.append(obj)
        self.bodies.append(body)
        self._offsets.append(offset)
        self.set_pose(len(self.objects) - 1, obj.x, obj.y, obj.theta)
        return body

    def set_pose(self, index: int, x: float, y: float, theta: float, z: float = 0.0) -> None:
        """Put an object at a planar table pose, at rest (for building tables; robots carry objects)."""
        table_from_object = np.eye(4)
        table_from_object[:3, :3] = Rotation.from_euler("z", theta).as_matrix()
        table_from_object[:3, 3] = [x, y, z]
        base = table_from_object @ self._offsets[index]
        pb.resetBasePositionAndOrientation(self.bodies[index], base[:3, 3].tolist(),
                                           Rotation.from_matrix(base[:3, :3]).as_quat().tolist(),
                                           physicsClientId=self.client)
        pb.resetBaseVelocity(self.bodies[index], [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    # -- running ----------------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.client)
            self.sim_time_s += TIME_STEP_S
            for hook in self.on_step:
                hook()

    def settle(self, max_s: float = 2.0, speed: float = 2e-3) -> float:
        """Step until every object is still (or `max_s` passed); returns the simulated seconds it took."""
        t0 = self.sim_time_s
        while self.sim_time_s - t0 < max_s:
            self.step(12)
            if all(np.linalg.norm(pb.getBaseVelocity(b, physicsClientId=self.client)[0]) < speed
                   for b in self.bodies):
                break
        return self.sim_time_s - t0

    def render(self, camera: Camera) -> Frame:
        view, proj = gl_matrices(camera)
        w, h = camera.width, camera.height
        _, _, rgba, zbuf, seg = pb.getCameraImage(
            w, h, view, proj, renderer=pb.ER_TINY_RENDERER, lightDirection=LIGHT.tolist(),
            lightColor=[1, 1, 1], lightAmbientCoeff=AMBIENT, lightDiffuseCoeff=DIFFUSE, lightSpecularCoeff=0.0,
            shadow=0, physicsClientId=self.client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3].copy()
        ids = np.asarray(seg, dtype=np.int64).reshape(h, w)
        ids = np.where(ids < 0, -1, ids & ((1 << 24) - 1))
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(h, w)
        depth = FAR_M * NEAR_M / (FAR_M - (FAR_M - NEAR_M) * zbuf)
        nothing = ids < 0
        rgb[nothing] = BACKGROUND_COLOUR.astype(np.uint8)  # the toy world's backdrop: out of range, dark
        depth[nothing] = 0.0
        return Frame(rgb, depth.astype(np.float32), ids)

    # -- reading ----------------------------------------------------------------------------------------
    def table_from_object(self, index: int) -> np.ndarray:
        pos, quat = pb.getBasePositionAndOrientation(self.bodies[index], physicsClientId=self.client)
        base = np.eye(4)
        base[:3, :3] = Rotation.from_quat(quat).as_matrix()
        base[:3, 3] = pos
        return base @ np.linalg.inv(self._offsets[index])

    def state(self, index: int) -> BodyState:
        obj = self.objects[index]
        pose = self.table_from_object(index)
        z_axis = pose[:3, 2]
        tilt = math.degrees(math.acos(float(np.clip(z_axis[2], -1.0, 1.0))))
        x, y, z = pose[:3, 3]
        theta = math.atan2(pose[1, 0], pose[0, 0])
        hx, hy = self.table_size[0] / 2, self.table_size[1] / 2
        on_table = abs(x) <= hx and abs(y) <= hy and z > -0.05
        under = None
        if z > RESTING_M:
            for j, other in enumerate(self.bodies):
                touching = j != index and pb.getContactPoints(self.bodies[index], other, physicsClientId=self.client)
                if touching and self.table_from_object(j)[2, 3] < z:
                    under = (self.objects[j].word, self.objects[j].instance)
                    break
        return BodyState(obj.word, obj.instance, float(x), float(y), float(theta), float(z), tilt, on_table, under)

    def states(self) -> list[BodyState]:
        return [self.state(i) for i in range(len(self.bodies))]

    def scene_objects(self) -> list[SceneObject]:
        """The objects at their current planar poses, for the toy world's bookkeeping (`paca.scenes`)."""
        return [o.moved(s.x, s.y, s.theta) for o, s in zip(self.objects, self.states(), strict=True)]

    def index_of(self, body: int) -> int | None:
        try:
            return self.bodies.index(body)
        except ValueError:
            return None

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None
        self._tmp.cleanup()

    def __enter__(self) -> PhysicsWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
