"""Pinhole cameras looking at a table whose frame has z up and the table top at z = 0."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """An OpenCV-convention pinhole camera (x right, y down, z forward) placed over the table.

    `table_from_camera` maps camera coordinates to table coordinates; depth is the camera z, as a
    RealSense reports it, so a top-down camera at height h sees the bare table at depth exactly h.
    Pixel (u, v) = (column, row) has its centre at integer coordinates.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    table_from_camera: np.ndarray

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy), the order the HTTP APIs and the matcher use."""
        return (self.fx, self.fy, self.cx, self.cy)

    @property
    def camera_from_table(self) -> np.ndarray:
        """Inverse of `table_from_camera`."""
        return rigid_inverse(self.table_from_camera)

    @property
    def position(self) -> np.ndarray:
        """Camera centre in the table frame."""
        return self.table_from_camera[:3, 3].copy()

    @property
    def table_plane(self) -> tuple[np.ndarray, float]:
        """Table plane in the camera frame as (n, d) with n . p + d = 0 and n pointing at the camera."""
        rot = self.table_from_camera[:3, :3]
        normal = rot.T @ np.array([0.0, 0.0, 1.0])
        return normal, float(self.table_from_camera[2, 3])

    def table_points(self, us: np.ndarray, vs: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Where the rays through pixels (us, vs) meet the plane at height z, (..., 2); NaN where they miss."""
        us, vs = np.asarray(us, float), np.asarray(vs, float)
        rays = np.stack([(us - self.cx) / self.fx, (vs - self.cy) / self.fy, np.ones_like(us)], -1)
        d = rays @ self.table_from_camera[:3, :3].T
        down = d[..., 2] < -1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(down, (z - self.position[2]) / d[..., 2], np.nan)
        return self.position[:2] + t[..., None] * d[..., :2]

    def project(self, points_table: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) and camera depth (N,) of table-frame points, as (N, 3) [u, v, z]."""
        pts = np.asarray(points_table, dtype=np.float64).reshape(-1, 3)
        cam = (self.camera_from_table[:3, :3] @ pts.T).T + self.camera_from_table[:3, 3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * cam[:, 0] / z + self.cx
            v = self.fy * cam[:, 1] / z + self.cy
        return np.stack([u, v, z], axis=1)


def rigid_inverse(transform: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform without a general matrix inverse."""
    out = np.eye(4)
    rot = transform[:3, :3]
    out[:3, :3] = rot.T
    out[:3, 3] = -rot.T @ transform[:3, 3]
    return out


def _intrinsics(size: int | tuple[int, int], fov_deg: float) -> tuple[int, int, float, float, float, float]:
    width, height = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
    if width <= 0 or height <= 0:
        raise ValueError(f"size must be positive, got {size!r}")
    if not 1.0 < fov_deg < 179.0:
        raise ValueError(f"fov_deg must be in (1, 179), got {fov_deg!r}")
    focal = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    return width, height, focal, focal, (width - 1) / 2.0, (height - 1) / 2.0


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """table_from_camera for a camera at `position` looking at `target`, image x along table x."""
    position = np.asarray(position, dtype=np.float64)
    z_axis = np.asarray(target, dtype=np.float64) - position
    z_axis /= np.linalg.norm(z_axis)
    x_axis = np.array([1.0, 0.0, 0.0]) - z_axis[0] * z_axis
    if np.linalg.norm(x_axis) < 1e-9:
        raise ValueError("camera must not look along the table x axis")
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = x_axis, y_axis, z_axis, position
    return out


def top_down_camera(size: int | tuple[int, int] = 256, height: float = 0.6, fov_deg: float = 60.0) -> Camera:
    """Camera straight above the table origin (the 3-DoF set-up: image plane parallel to the table)."""
    if height <= 0:
        raise ValueError(f"height must be positive, got {height!r}")
    w, h, fx, fy, cx, cy = _intrinsics(size, fov_deg)
    pose = look_at(np.array([0.0, 0.0, height]), np.zeros(3))
    return Camera(w, h, fx, fy, cx, cy, pose)


def oblique_camera(
    size: int | tuple[int, int] = 256,
    tilt_deg: float = 45.0,
    distance: float = 0.6,
    fov_deg: float = 60.0,
    target: tuple[float, float] = (0.0, 0.0),
) -> Camera:
    """Camera tilted `tilt_deg` from vertical towards -y, looking at `target` (the 6-DoF set-up)."""
    if not 0.0 <= tilt_deg < 80.0:
        raise ValueError(f"tilt_deg must be in [0, 80), got {tilt_deg!r}")
    if distance <= 0:
        raise ValueError(f"distance must be positive, got {distance!r}")
    w, h, fx, fy, cx, cy = _intrinsics(size, fov_deg)
    tilt = math.radians(tilt_deg)
    tgt = np.array([target[0], target[1], 0.0])
    pos = tgt + distance * np.array([0.0, -math.sin(tilt), math.cos(tilt)])
    return Camera(w, h, fx, fy, cx, cy, look_at(pos, tgt))


def widened(camera: Camera, width: int, height: int) -> Camera:
    """`camera` with a width x height sensor whose centre square sees what the square `camera` saw.

    A real camera's frame (848x480, 1280x720) around the toy world's view: the same pose and field
    of view across the shorter side, more of the table at the sides.
    """
    if camera.width != camera.height:
        raise ValueError(f"camera must be square, got {camera.width}x{camera.height}")
    s = min(width, height) / camera.width
    return Camera(width, height, camera.fx * s, camera.fy * s, (width - 1) / 2.0, (height - 1) / 2.0,
                  camera.table_from_camera)
