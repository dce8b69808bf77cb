"""A RealSense D405-like camera on the arm's flange.

848x480 colour with depth aligned to it, in millimetres, through the D405's 7 cm minimum range and its
stereo noise and dropout (`paca.scenes.noise.DepthNoise`: error growing with depth squared, holes at
depth edges and random spots). Its field of view is the toy world camera's 60 degrees across the short
side (the D405's is 58 x 87 degrees; this one is 60 x 91), so the frame's centre square sees exactly
what the toy model was trained on when the camera stands at the toy world's camera pose: the robot's
observation pose.

The camera sits 8 cm off the tool axis and leans 25 degrees away from it, so neither the suction cup
nor the gripper's fingers come into view (a parallel mount would show the fingers in the frame's lower
third); the flange is tilted that much at the observation pose, which costs the arm nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from paca.scenes.camera import Camera, widened
from paca.scenes.noise import DepthNoise
from paca.scenes.world import world_camera

D405_FRAME = (848, 480)
D405_NOISE = DepthNoise(min_range=0.07, max_range=1.0)
MOUNT_OFFSET_M = (-0.085, 0.0, 0.02)  # flange frame: beside the tool, across from where the fingers close
MOUNT_LEAN_DEG = 25.0
BODY_SIZE_M = (0.042, 0.042, 0.023)  # the D405 case (the lens on its front face), for the third-person view


def _mount() -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler("y", -MOUNT_LEAN_DEG, degrees=True).as_matrix()
    out[:3, 3] = MOUNT_OFFSET_M
    return out


@dataclass(frozen=True)
class WristCamera:
    width: int = D405_FRAME[0]
    height: int = D405_FRAME[1]
    noise: DepthNoise | None = field(default=D405_NOISE)
    flange_from_camera: np.ndarray = field(default_factory=_mount)

    def __post_init__(self) -> None:
        if min(self.width, self.height) < 16:
            raise ValueError(f"the wrist camera's frame must be at least 16 px a side, got {self.width}x{self.height}")

    def at(self, flange: np.ndarray) -> Camera:
        """The camera (intrinsics and pose on the table) when the flange is at `flange` (4x4, world)."""
        square = world_camera("3dof")  # the toy world's 60-degree camera; only its intrinsics are kept
        wide = widened(square, self.width, self.height)
        return Camera(wide.width, wide.height, wide.fx, wide.fy, wide.cx, wide.cy, flange @ self.flange_from_camera)

    def sensor(self, camera: Camera) -> Camera:
        """`camera` at the D405's own pixel pitch, for a frame smaller than the D405's.

        Such a frame is the sensor's frame resized: its depth holes are the D405's (a sensor pixel or two
        at each edge), not a frame pixel or two. At 64 px, noise drawn on the frame's own pixels left 29%
        of the object pixels of ten top-down fruit tables without depth; drawn on the sensor's, 5%.
        """
        scale = min(D405_FRAME) / min(camera.width, camera.height)
        if self.noise is None or scale <= 1.0:  # clean depth has no holes to size
            return camera
        wide = replace(self, width=round(camera.width * scale), height=round(camera.height * scale))
        return wide.at(self.flange_for(camera.table_from_camera))

    def read_depth(self, sensor_depth: np.ndarray, camera: Camera, rng: np.random.Generator) -> np.ndarray:
        """The frame's depth from the sensor's clean depth (`sensor`'s): its noise, then the reading nearest
        each frame pixel's centre, so no depth is invented across an edge."""
        depth = sensor_depth if self.noise is None else self.noise.apply(sensor_depth, rng)
        if depth.shape == (camera.height, camera.width):
            return depth
        return cv2.resize(depth, (camera.width, camera.height), interpolation=cv2.INTER_NEAREST_EXACT)

    def flange_for(self, camera_pose: np.ndarray) -> np.ndarray:
        """Where the flange must be for the camera to stand at `camera_pose` (table_from_camera)."""
        return camera_pose @ np.linalg.inv(self.flange_from_camera)

    def attach(self, client: int, arm_body: int, flange_link: int) -> int:
        """A D405 case on the flange that touches nothing, so the third-person view shows the camera."""
        from apps.sim.physics.arm import attach

        case = np.eye(4)
        case[2, 3] = -BODY_SIZE_M[2] / 2  # behind the lens
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[s / 2 for s in BODY_SIZE_M],
                                   rgbaColor=[0.15, 0.15, 0.17, 1], physicsClientId=client)
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[s / 2 for s in BODY_SIZE_M], physicsClientId=client)
        body = pb.createMultiBody(0.02, col, vis, physicsClientId=client)  # a body without a shape has no inertia
        pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=client)  # it touches nothing
        attach(client, arm_body, flange_link, body, self.flange_from_camera @ case)
        return body
